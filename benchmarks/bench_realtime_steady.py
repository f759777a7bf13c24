"""Real time, in process, steady state: what the one-wake cycle and the direct wait each change.

Runs the default network on RealtimeClock for --seconds (the first second, start-up and the lead-in are left out of
the CPU figure) with the clock's direct wait on or off and the master's one-wake cycle on or off, interleaved
--repeat times, with or without the live pose (--pose). Prints per run: process CPU % and per cycle, the CPU the spin
took, the spin budget, wake-ups per cycle, cycle-start lateness p50/p99/max and overruns. Prints the load average.

    .venv/bin/python benchmarks/bench_realtime_steady.py [--seconds 8] [--repeat 2] [--pose]
"""
from __future__ import annotations

import argparse
import asyncio
import os
import time

from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.network import VirtualNetwork


def one(cfg: Config, direct: bool, one_wake: bool, seconds: float, live) -> str:
    clock = RealtimeClock(cfg.run.spin_us, cfg.run.spin_adaptive, direct=direct, late_us=cfg.run.spin_late_us)
    marks = {}

    async def main():
        net = VirtualNetwork(cfg, clock)
        net.master.one_wake = one_wake

        async def mark(net):
            await asyncio.sleep(1.0)
            marks.update(cpu=time.process_time(), wall=time.perf_counter(), spun=clock.spun_ns, cycles=net.master.cycles,
                         wakeups=clock.wakeups)

        consumers = [lambda net: live.attach(net, cfg.run.queue_length)] if live is not None else []
        await net.run(int(seconds * cfg.protocol.cycle_hz), status=mark, consumers=consumers)
        cpu, wall = time.process_time() - marks["cpu"], time.perf_counter() - marks["wall"]
        m = net.master
        ran = m.cycles - marks["cycles"]
        lat = m.lateness.summary_us()
        return (f"direct {'on ' if direct else 'off'} one-wake {'on ' if one_wake else 'off'}: cpu {100 * cpu / wall:5.1f} % "
                f"({1e6 * cpu / max(ran, 1):5.0f} us/cycle)  spin {100 * (clock.spun_ns - marks['spun']) / 1e9 / wall:4.1f} % "
                f"(budget {clock.spin_ns / 1e3:3.0f} us)  {(clock.wakeups - marks['wakeups']) / max(ran, 1):.2f} wake-ups/cycle  "
                f"lateness p50 {lat['p50']:6.1f} p99 {lat['p99']:7.1f} max {lat['max']:7.0f} us  overruns {m.overruns}")

    return clock.run(main)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--pose", action="store_true", help="with the live pose estimator (the default calibration)")
    args = ap.parse_args()
    cfg = Config()
    live = None
    if args.pose:
        from legnet.analysis.calibration_cache import cached_virtual_calibration
        from legnet.analysis.estimation import LivePose

        calibration = cached_virtual_calibration(cfg, seed=cfg.run.seed)
    a, b, c = os.getloadavg()
    print(f"real time in process, {args.seconds:g} s per run (CPU after the first second){', live pose on' if args.pose else ''}; "
          f"load average {a:.2f} {b:.2f} {c:.2f}")
    for _ in range(args.repeat):
        for direct, one_wake in ((False, False), (True, False), (False, True), (True, True)):
            if args.pose:
                live = LivePose(calibration, cfg.robot.hip_positions_m)
            print("  " + one(cfg, direct, one_wake, args.seconds, live), flush=True)
    a, b, c = os.getloadavg()
    print(f"  load average {a:.2f} {b:.2f} {c:.2f}")


if __name__ == "__main__":
    main()
