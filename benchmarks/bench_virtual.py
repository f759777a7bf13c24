"""Virtual-clock speed of the full network (master, six slaves, virtual radio, virtual robot).

Target (issue 2): at least 100x real time, i.e. `legnet run --clock virtual --duration 60` in under 0.6 s of wall time.
Prints the median over --runs runs and the ratio, then where the time goes per cycle.

    .venv/bin/python benchmarks/bench_virtual.py [--duration 60] [--runs 5]
"""
from __future__ import annotations

import argparse
import statistics
import time

from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import VirtualNetwork, run_virtual_network
from protocol.frames import encode_sync


def breakdown(cycles: int = 6000) -> dict[str, float]:
    """Per-cycle cost of each stage, measured by driving the stages directly (no event loop)."""
    cfg = from_dict({"run": {"clock": "virtual"}})
    net = VirtualNetwork(cfg, VirtualClock())
    p, m = cfg.protocol, net.master
    syncs = [encode_sync(k % 64, None, p.preamble_chars) for k in range(64)]
    frames_by_cycle = []
    t = time.perf_counter()
    for k in range(cycles):
        deadline = net.epoch_ns + p.cycle_start_ns(k)
        net.port.send(syncs[k % 64], deadline)
        frames_by_cycle.append((deadline, net.port.receive(deadline + m._collect)))
    t_radio = time.perf_counter() - t
    t = time.perf_counter()
    records = [m._assemble(k, d, 0, f) for k, (d, f) in enumerate(frames_by_cycle)]
    t_assemble = time.perf_counter() - t
    t = time.perf_counter()
    for r in records:
        m._publish(r)
    t_publish = time.perf_counter() - t
    return {
        "radio + 6 slaves (sync delivery, firmware, ADC, robot, replies)": t_radio / cycles * 1e6,
        "master: classify and decode replies": t_assemble / cycles * 1e6,
        "master: publish (counters, digest, truth check)": t_publish / cycles * 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    cfg = from_dict({"run": {"clock": "virtual"}})
    n = round(args.duration * cfg.protocol.cycle_hz)
    walls = []
    for _ in range(args.runs):
        t = time.perf_counter()
        _, summary = run_virtual_network(cfg, VirtualClock(), n)
        walls.append(time.perf_counter() - t)
        assert summary["cycles"] == n
    med = statistics.median(walls)
    print(f"virtual clock, full network, {args.duration:g} link seconds ({n} cycles), {args.runs} runs")
    print(f"  wall seconds: median {med:.3f}  (min {min(walls):.3f}, max {max(walls):.3f})")
    print(f"  speed: {args.duration / med:.1f}x real time  (target 100x)   per cycle: {med / n * 1e6:.1f} us")
    parts = breakdown()
    total = med / n * 1e6
    print("  where the time goes, per cycle:")
    for name, us in parts.items():
        print(f"    {us:6.1f} us  {name}")
    print(f"    {total - sum(parts.values()):6.1f} us  the rest: asyncio loop, master cycle loop, clock")


if __name__ == "__main__":
    main()
