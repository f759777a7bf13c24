"""Estimator speed: the batch path over one hour of cycles (1.08 million) on one core, and the live consumer's
per-cycle latency. Targets: batch at most 10 s; live p99 at most 200 us. Also ``update_batch`` with the
estimate digest, per record, at the chunk sizes the live pose could use on a virtual clock (legnet/analysis/estimation.py
POSE_CHUNK), next to ``update`` record by record.

    .venv/bin/python benchmarks/bench_estimator.py [--runs 3]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from host.estimator import PoseEstimator, records_to_arrays
from legnet.config import from_dict
from legnet.analysis.estimation import record_walk, virtual_calibration


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hours", type=float, default=1.0)
    args = ap.parse_args()
    cfg = from_dict({"run": {"clock": "virtual"}, "link": {"ber": 1e-4}})
    cal, _ = virtual_calibration(cfg)
    _, records = record_walk(cfg, 60 * 300)  # one minute of real records from the network, tiled to an hour
    cycles, t_ns, status, value, hips = records_to_arrays(records)
    reps = int(round(args.hours * 60))
    n = len(cycles) * reps
    period = int(1e9 / 300)
    big = (np.arange(n, dtype=np.int64), t_ns[0] + np.arange(n, dtype=np.int64) * period,
           np.tile(status, (reps, 1)), np.tile(value, (reps, 1)), np.tile(hips, (reps, 1)))
    walls = []
    for _ in range(args.runs):
        est = PoseEstimator(cal, cfg.robot.hip_positions_m)
        t = time.perf_counter()
        batch = est.estimate_batch(*big)
        walls.append(time.perf_counter() - t)
    print(f"batch path: {n} cycles ({args.hours:g} h at 300 Hz), {args.runs} runs: median {statistics.median(walls):.2f} s "
          f"(min {min(walls):.2f}, max {max(walls):.2f}); target <= 10 s; {100 * batch.valid.mean():.1f} % valid poses")
    est = PoseEstimator(cal, cfg.robot.hip_positions_m)
    lat = []
    for r in records:
        t = time.perf_counter_ns()
        est.update(r)
        lat.append(time.perf_counter_ns() - t)
    lat = np.array(lat) / 1e3
    print(f"live consumer: {len(lat)} updates: p50 {np.percentile(lat, 50):.1f} us, p99 {np.percentile(lat, 99):.1f} us, "
          f"max {lat.max():.1f} us; target p99 <= 200 us")
    from legnet.analysis.estimation import estimate_bytes, estimate_rows_bytes

    cols = records_to_arrays(records)
    line = []
    for chunk in (1, 64, 256, 1024, 2048, 4096):
        per = []
        for _ in range(args.runs):
            est = PoseEstimator(cal, cfg.robot.hip_positions_m)
            t = time.perf_counter()
            if chunk == 1:
                for r in records:
                    estimate_bytes(est.update(r))
            else:
                for i in range(0, len(records), chunk):
                    estimate_rows_bytes(est.update_batch(*(c[i:i + chunk] for c in cols)))
            per.append((time.perf_counter() - t) / len(records) * 1e6)
        line.append(f"{'update' if chunk == 1 else chunk} {statistics.median(per):.1f}")
    print(f"live pose per record with its digest, us (median of {args.runs}): " + ", ".join(line))


if __name__ == "__main__":
    main()
