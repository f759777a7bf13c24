"""Cost of the bit-level PHY (`[link] phy = "bits"`) against the frame-level radio, and what each gives.

Runs the virtual network (no pose) for --cycles cycles on each PHY, --runs times, interleaved, and prints the median wall
time per PHY, their ratio, whether the stream digests agree on the clean channel (they must), and, for the bit PHY under
each fault the SPEC rules out (space idle, noise idle, late key-up), how many samples the master still got.

    .venv/bin/python benchmarks/bench_bitphy.py [--cycles 3000] [--runs 3]
"""
from __future__ import annotations

import argparse
import statistics
import time

from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import VirtualNetwork


def run(link: dict, cycles: int, seed: int = 1):
    cfg = from_dict({"run": {"clock": "virtual", "seed": seed}, "link": link})
    clock = VirtualClock()
    net = VirtualNetwork(cfg, clock)
    t = time.perf_counter()

    async def main():
        await net.run(cycles)

    clock.run(main)
    return time.perf_counter() - t, net


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    times: dict[str, list[float]] = {"frames": [], "bits": []}
    digests: dict[str, set[str]] = {"frames": set(), "bits": set()}
    for _ in range(a.runs):
        for phy in ("frames", "bits"):
            wall, net = run({"phy": phy}, a.cycles)
            times[phy].append(wall)
            digests[phy].add(net.digest.hexdigest())
    f, b = statistics.median(times["frames"]), statistics.median(times["bits"])
    link_s = a.cycles / 300.0
    print(f"{a.cycles} cycles ({link_s:g} s of link time), median of {a.runs} runs each, interleaved")
    print(f"  frames: {f:.3f} s wall ({link_s / f:.0f}x real time)")
    print(f"  bits:   {b:.3f} s wall ({link_s / b:.1f}x real time), {b / f:.1f}x the frame model")
    print(f"  same stream digest on the clean channel: {digests['frames'] == digests['bits'] and len(digests['bits']) == 1}")
    n = min(a.cycles, 600)
    for name, link in (("idle = space", {"idle": "space"}), ("idle = noise", {"idle": "noise"}),
                       ("keyup_lead_us = 0 (late key-up)", {"keyup_lead_us": 0.0}), ("ber = 1e-3", {"ber": 1e-3})):
        _, net = run({"phy": "bits", **link}, n)
        ok = sum(c["ok"] for c in net.master.counters)
        replies = sum(fw.counters["replies"] for fw in net.slaves)
        print(f"  bits, {name:<32} {ok:5d} of {6 * n} samples ok; slaves answered {replies}; "
              f"misframed deliveries {net.radio.misframed}, framing errors {net.radio.framing_errors}")


if __name__ == "__main__":
    main()
