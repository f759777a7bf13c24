"""Does recording at 300 Hz disturb the real-time cycle? Real-time runs with and without --record, interleaved.

Prints per-run and median cycle-start lateness (p50, p99, max), overruns and CPU for both, and the recording's size rate.

    .venv/bin/python benchmarks/bench_recording.py [--duration 60] [--runs 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

from legnet.clocks import RealtimeClock
from legnet.config import from_dict
from legnet.network import run_virtual_network
from legnet.records.recording import Recorder


def one(duration: float, record: bool) -> dict:
    cfg = from_dict({"run": {"clock": "realtime"}})
    n = round(duration * cfg.protocol.cycle_hz)
    path = None
    recorder = None
    if record:
        fd, path = tempfile.mkstemp(suffix=".mcap")
        os.close(fd)
        recorder = Recorder(path, config=cfg.to_dict(), seed=0)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    try:
        _, s = run_virtual_network(cfg, RealtimeClock(cfg.run.spin_us), n, recorder=recorder)
    finally:
        if recorder is not None:
            recorder.close()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    size = os.path.getsize(path) if path else 0
    if path:
        os.unlink(path)
    return {**s["lateness_us"], "overruns": s["overruns"], "cpu_pct": 100 * cpu / wall, "mb_per_min": size / 1e6 / duration * 60}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    print(f"real-time, full network, {args.duration:g} s per run, {args.runs} runs each, interleaved; "
          f"load average {os.getloadavg()[0]:.2f}")
    results = {False: [], True: []}
    for i in range(args.runs):
        for record in (False, True):
            r = one(args.duration, record)
            results[record].append(r)
            print(f"  run {i} {'record' if record else 'plain '}: lateness p50 {r['p50']:.1f} us  p99 {r['p99']:.1f} us  "
                  f"max {r['max']:.0f} us  overruns {r['overruns']}  cpu {r['cpu_pct']:.1f} %"
                  + (f"  {r['mb_per_min']:.1f} MB/min" if record else ""))
    for record in (False, True):
        rs = results[record]
        med = {k: statistics.median(r[k] for r in rs) for k in ("p50", "p99", "max", "overruns", "cpu_pct", "mb_per_min")}
        print(f"  median {'with recording' if record else 'without      '}: lateness p99 {med['p99']:.1f} us  max {med['max']:.0f} us  "
              f"overruns {med['overruns']:.0f}  cpu {med['cpu_pct']:.1f} %" + (f"  {med['mb_per_min']:.1f} MB/min" if record else ""))


if __name__ == "__main__":
    main()
