"""Sweep throughput: points per minute of `legnet sweep` on this machine with a LocalCluster of 1 and of 2
worker processes, and the scaling from 1 to 2. Each point is a MuJoCo run (the heavy robot jogging, where its steps
look like a SLIP) through the virtual force plate and the SLIP analysis, as `legnet sweep --world mujoco` runs them.
Cluster start-up and shutdown are timed apart from the points. The grid is the same for every run; each run writes a
fresh results file. Each run also prints the mean wall time of one point inside its worker: when it grows with the
number of workers, the workers are competing for cores (other processes on the machine), not waiting on Dask.

    .venv/bin/python benchmarks/bench_sweep.py [--points 12] [--duration 3] [--runs 3] [--world mujoco|slip]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from legnet.analysis import sweep as sw

FIXED = {"robot.body_mass_kg": 11.9, "robot.duty_factor": 0.45}


def one_run(workers: int, points, world: str, options: dict, header: dict) -> tuple[float, float, float, dict]:
    from distributed import Client

    t0 = time.perf_counter()
    cluster = sw.local_cluster(workers)
    client = Client(cluster)
    client.wait_for_workers(workers, timeout=120)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        results = sw.ResultsFile(Path(d) / "r.jsonl", header)
        rows = sw.run_sweep(points, world, options, results, client)
    t2 = time.perf_counter()
    client.close()
    cluster.close()
    t3 = time.perf_counter()
    counts = {k: sum(r["status"] == k for r in rows) for k in sw.STATUSES}
    counts["mean_point_wall_s"] = round(float(np.mean([r["wall_s"] for r in rows])), 3)  # inside the worker
    return t1 - t0, t2 - t1, t3 - t2, counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=12)
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per point")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--world", default="mujoco", choices=("mujoco", "slip"))
    args = ap.parse_args()
    n_t = max(1, args.points // 3)
    axes = {"robot.cycle_time_s": tuple(np.linspace(0.30, 0.40, n_t)), "robot.sweep_rad": (0.7, 0.8, 0.9)}
    points = sw.grid(axes, 0, FIXED)
    options = {"duration_s": args.duration, "spectrum_check": False}
    header = {"format": sw.RESULTS_FORMAT, "world": args.world, "axes": {k: list(v) for k, v in axes.items()},
              "fixed": FIXED, "options": options, "seed": 0}
    print(f"{len(points)} points, world {args.world}, {args.duration} s simulated each, {args.runs} runs per size")
    rates = {}
    for workers in (1, 2):
        rpm = []
        for run in range(args.runs):
            start, work, stop, counts = one_run(workers, points, args.world, options, header)
            rpm.append(len(points) / work * 60)
            print(f"  {workers} worker(s) run {run + 1}: start {start:.2f} s, {len(points)} points in {work:.2f} s "
                  f"= {rpm[-1]:.1f} points/min, shutdown {stop:.2f} s, {counts}")
        rates[workers] = statistics.median(rpm)
        print(f"{workers} worker(s): median {rates[workers]:.1f} points/min")
    print(f"scaling 1 -> 2 workers: x{rates[2] / rates[1]:.2f} (medians)")


if __name__ == "__main__":  # the workers are spawned processes
    main()
