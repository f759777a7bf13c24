"""The whole network in emulated silicon (legnet/boards/avr_network.py): the C master, six C slave boards and one
radio medium in lock-step. How fast seven emulated MCUs run (x real time) at each driver step, and what the medium
did; the host's load average is printed beside (the figure depends on it).

    .venv/bin/python benchmarks/bench_avr_network.py [--cycles 3000] [--steps 100,150] [--ber 0]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter

from legnet.boards import avr
from legnet.boards.avr_master import build_master
from legnet.boards.avr_network import SlaveGroup, run_network
from legnet.links.radio import ChannelParams
from protocol.params import ProtocolParams


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000, help="cycles (default 3000 = 10 s)")
    ap.add_argument("--steps", default="100,150", help="driver steps to time, us (default 100,150)")
    ap.add_argument("--ber", type=float, default=0.0, help="bit error rate on every receiver (default 0)")
    args = ap.parse_args()
    missing = avr.missing_tools()
    if missing:
        print(f"needs {', '.join(missing)}: {avr.INSTALL_HINT}", file=sys.stderr)
        return 2
    master, slave = build_master(), avr.build()
    params = ProtocolParams()
    for step_us in (int(s) for s in args.steps.split(",")):
        boards = avr.LockstepHarness(slave, [avr.eeprom_image(i, True, 0) for i in range(6)])
        for i in range(6):
            boards.strain(i, 0, avr.front_end_uv(240.0 + 96.0 * i))
        load = os.getloadavg()[0]
        t = time.perf_counter()
        try:
            run = run_network([SlaveGroup(boards, list(range(6)))], args.cycles, params,
                              channel=ChannelParams(ber=args.ber), step_ns=step_us * 1000, build=master)
        finally:
            boards.close()
        wall = time.perf_counter() - t
        status = Counter(s.name for r in run.records for s in r.status)
        print(f"step {step_us} us: {len(run.records)} cycles, {run.emulated_ns / 1e9:.2f} s emulated in {wall:.2f} s "
              f"wall: {run.emulated_ns / 1e9 / wall:.2f}x real time (load average {load:.1f} -> "
              f"{os.getloadavg()[0]:.1f})")
        print(f"  samples {dict(status)}, undetected {run.undetected_errors}, medium {run.medium}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
