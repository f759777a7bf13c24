"""What one timer wake-up costs on this machine, without the network: a 300 Hz loop on RealtimeClock doing nothing.

For each way of waiting (the clock's direct wait or a loop pass per wake-up; one or two waits per cycle, as the master
had before the real-time waiting work) and each fixed spin budget: the process CPU per cycle and in % of a core, and the
wake-up lateness against the deadline (p50/p99/max) and of the timer itself (what the adaptive spin is sized from).
Each case runs --seconds, the cases interleaved --repeat times; medians printed. Prints the load average.

    .venv/bin/python benchmarks/bench_wakeup.py [--seconds 5] [--repeat 3] [--spins 0,300]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

from legnet.clocks import RealtimeClock

PERIOD_NS = 3_333_333  # 300 Hz
COLLECT_NS = 2_455_000  # the default schedule's collect time (the master's second wait per cycle before the one-wake cycle)


def one(direct: bool, waits: int, spin_us: float, seconds: float) -> dict:
    clock = RealtimeClock(spin_us, adaptive=False, direct=direct)

    async def main():
        t0 = clock.now_ns() + 10_000_000
        await clock.sleep_until(t0 - 5_000_000)
        c0, w0, s0 = time.process_time(), time.perf_counter(), clock.spun_ns
        late = []
        n = int(seconds * 300)
        for k in range(n):
            deadline = t0 + k * PERIOD_NS
            now = await clock.sleep_until(deadline, precise=True)
            late.append(now - deadline)
            if waits == 2:
                await clock.sleep_until(now + COLLECT_NS)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        late.sort()
        timer = clock.spin.lateness_quantiles_ns((0.5, 0.99))
        return {"cpu_pct": 100 * cpu / wall, "us_per_cycle": 1e6 * cpu / n, "spin_pct": 100 * (clock.spun_ns - s0) / 1e9 / wall,
                "p50": late[n // 2] / 1e3, "p99": late[int(0.99 * n)] / 1e3, "max": late[-1] / 1e3,
                "timer_p50": timer[0] / 1e3, "timer_p99": timer[1] / 1e3}

    return clock.run(main)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--spins", default="0,300")
    args = ap.parse_args()
    cases = [(d, w, float(s)) for s in args.spins.split(",") for w in (2, 1) for d in (False, True)]
    a, b, c = os.getloadavg()
    print(f"a 300 Hz loop on RealtimeClock doing nothing, {args.seconds:g} s per case, median of {args.repeat}; "
          f"load average {a:.2f} {b:.2f} {c:.2f}")
    results = {case: [] for case in cases}
    for _ in range(args.repeat):
        for case in cases:
            results[case].append(one(*case, args.seconds))
    for (direct, waits, spin), rs in results.items():
        m = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        print(f"  {'direct wait' if direct else 'loop pass  '}  {waits} wait{'s' if waits > 1 else ' '}/cycle  spin {spin:3.0f} us: "
              f"cpu {m['cpu_pct']:5.2f} % ({m['us_per_cycle']:4.0f} us/cycle, spin {m['spin_pct']:.2f} %)  lateness p50 "
              f"{m['p50']:6.1f} p99 {m['p99']:7.1f} max {m['max']:7.0f} us  timer late p50 {m['timer_p50']:5.0f} "
              f"p99 {m['timer_p99']:5.0f} us")
    a, b, c = os.getloadavg()
    print(f"  load average {a:.2f} {b:.2f} {c:.2f}")


if __name__ == "__main__":
    main()
