"""Real-time clock: cycle-start lateness and CPU of the full network on the real-time clock.

Targets (issue 2), 60 s on an idle machine: cycle-start lateness p99 at most 100 us; master process CPU at most 20 % of one
core. Prints each run and the medians over --runs runs.

    .venv/bin/python benchmarks/bench_realtime.py [--duration 60] [--runs 3] [--spin-us 300]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

from legnet.clocks import RealtimeClock
from legnet.config import from_dict
from legnet.network import run_virtual_network


def one_run(duration: float, spin_us: float, pose: bool = False) -> dict:
    cfg = from_dict({"run": {"clock": "realtime", "spin_us": spin_us}})
    n = round(duration * cfg.protocol.cycle_hz)
    consumers = []
    if pose:  # the live pose estimator on the stream, as `legnet run` has it by default
        from legnet.analysis.estimation import LivePose, virtual_calibration

        live = LivePose(virtual_calibration(cfg)[0], cfg.robot.hip_positions_m)
        consumers.append(lambda net: live.attach(net))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    _, s = run_virtual_network(cfg, RealtimeClock(spin_us), n, consumers=consumers)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    missing = sum(c["missing"] + c["corrupt"] + c["late"] for c in s["slaves"].values())
    return {**s["lateness_us"], "overruns": s["overruns"], "cpu_pct": 100 * cpu / wall, "cycles": s["cycles"], "bad_samples": missing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--spin-us", type=float, default=300.0)
    ap.add_argument("--pose", action="store_true", help="also run the live pose estimator on the stream")
    args = ap.parse_args()
    print(f"real-time clock, full network{' + live pose' if args.pose else ''}, {args.duration:g} s x {args.runs} runs, spin {args.spin_us:g} us, "
          f"load average {os.getloadavg()[0]:.2f}")
    runs = []
    for i in range(args.runs):
        r = one_run(args.duration, args.spin_us, args.pose)
        runs.append(r)
        print(f"  run {i}: lateness p50 {r['p50']:.1f} us  p99 {r['p99']:.1f} us  max {r['max']:.1f} us  "
              f"overruns {r['overruns']}/{r['cycles']}  cpu {r['cpu_pct']:.1f} %  bad samples {r['bad_samples']}")
    med = {k: statistics.median(r[k] for r in runs) for k in ("p50", "p99", "max", "cpu_pct", "overruns")}
    print(f"  median: lateness p50 {med['p50']:.1f} us  p99 {med['p99']:.1f} us (target <= 100)  max {med['max']:.1f} us  "
          f"overruns {med['overruns']:.0f}  cpu {med['cpu_pct']:.1f} % of one core (target <= 20)")


if __name__ == "__main__":
    main()
