"""Memory of a long virtual run: nothing may grow per cycle, so the resident set stays flat for hours.

Runs `legnet run --clock virtual` as the CLI does (master, six slaves, virtual radio and robot, the live pose estimator
on the stream, no recording) for --hours of link time and prints the resident set size (VmRSS) at the start, middle and
end, and the growth per link hour measured between the first and the last tenth of the run (start-up allocations and
the first estimator caches excluded). Before the bounded statistics (legnet/stats.py) a one-hour run grew 56.8 -> 106.4 MB,
linearly: LivePose.latency_ns (36 B a cycle) and the master's lateness array (8 B a cycle) kept every cycle.

    .venv/bin/python benchmarks/bench_memory.py [--hours 1] [--no-pose]
"""
from __future__ import annotations

import argparse
import time

from legnet.analysis.calibration_cache import cached_virtual_calibration
from legnet.analysis.estimation import LivePose
from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import run_virtual_network


def rss_mb() -> float:
    """Resident set size of this process (Linux /proc), MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="link hours to run (default 1: 1,080,000 cycles)")
    ap.add_argument("--no-pose", action="store_true", help="without the live pose estimator")
    args = ap.parse_args()
    cfg = from_dict({"run": {"clock": "virtual"}})
    n_cycles = round(args.hours * 3600 * cfg.protocol.cycle_hz)
    consumers, live = [], None
    if not args.no_pose:
        live = LivePose(cached_virtual_calibration(cfg, seed=0), cfg.robot.hip_positions_m)
        consumers.append(lambda net: live.attach(net, cfg.run.queue_length))
    marks = {round(n_cycles * f): f for f in (0.0, 0.1, 0.5, 0.9, 1.0)}
    samples: dict[float, tuple[float, float]] = {}
    wall0 = time.perf_counter()

    async def sampler(net):
        def on_record(rec):
            f = marks.get(rec.cycle + 1) if rec.cycle else 0.0
            if f is not None and f not in samples:
                samples[f] = (rss_mb(), time.perf_counter() - wall0)

        net.master.on_record.append(on_record)

    consumers.append(sampler)
    _, summary = run_virtual_network(cfg, VirtualClock(), n_cycles, consumers=consumers)
    print(f"{summary['cycles']} cycles ({summary['link_seconds'] / 3600:.2f} link h) in {summary['wall_seconds']:.0f} s wall,"
          f" pose {'off' if args.no_pose else 'on'}")
    for f in (0.0, 0.5, 1.0):
        mb, t = samples[f]
        print(f"  RSS at {'start' if f == 0 else 'middle' if f == 0.5 else 'end':<6} {mb:7.1f} MB  (wall {t:6.0f} s)")
    growth = (samples[0.9][0] - samples[0.1][0]) / (0.8 * args.hours)
    print(f"  growth between 10 % and 90 % of the run: {samples[0.9][0] - samples[0.1][0]:+.1f} MB, {growth:+.2f} MB per link hour")
    print(f"  lateness p99 {summary['lateness_us']['p99']:.1f} us; pose update p99 "
          + (f"{live.summary()['update_us']['p99']:.1f} us over {live.estimates} estimates" if live else "-"))


if __name__ == "__main__":
    main()
