"""Measured timing of a recording against the budget of its own configuration (`legnet timing`).

Each frame is placed in its cycle (the latest sync that started at or before it); a sync frame must start within the
cycle's slack of its deadline, and a slave's frame must start inside its slot's window (or the management slot's). Every
frame outside its window is listed as a violation with how far out it was.
"""
from __future__ import annotations

import bisect
from collections import Counter

import numpy as np

from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule


def protocol_params(config: dict) -> ProtocolParams:
    return ProtocolParams(**config.get("protocol", {}))


def analyse_timing(config: dict, frames: list[dict], cycles: list[dict], starts: dict | None = None) -> dict:
    """Timing report. If ``starts`` is a dict, it is filled with every slave frame's start from its sync, per slot."""
    params = protocol_params(config)
    s = CycleSchedule(params)
    # power-up slot = address (SPEC 6.8); a recording does not follow SLOT writes
    slot_of = {str(i): i for i in range(params.n_slaves)}
    windows = {w.index: w for w in s.slots}
    mgmt = s.mgmt_slot
    syncs = sorted(f["t_start_ns"] for f in frames if f["sender"] == "master")
    lateness = np.array([c.get("lateness_ns", 0) for c in cycles], dtype=np.int64)
    violations = []
    offsets: dict[str, list[int]] = {}
    margins: dict[str, list[int]] = {}
    faults = Counter()
    # the cycle grid: deadlines from the first sync's cycle
    for f in frames:
        for flt in f.get("faults", []):
            faults[flt["fault"]] += 1
        if f["sender"] == "master":
            continue
        i = bisect.bisect_right(syncs, f["t_start_ns"]) - 1
        if i < 0:
            violations.append({"frame_start_ns": f["t_start_ns"], "sender": f["sender"], "why": "before the first sync"})
            continue
        off = f["t_start_ns"] - syncs[i]
        slot = slot_of.get(f["sender"])
        if slot is None and f["sender"] == "slave":  # a link that does not name the sender: the nearest slot
            slot = min(range(params.n_slaves), key=lambda i: abs(off - windows[i].start_ns))
        own = windows.get(slot) if slot is not None and slot < params.n_slaves else None
        # a slave uses its own slot and the management slot: take the nearer of the two
        use_mgmt = own is None or abs(off - mgmt.start_ns) < abs(off - own.start_ns)
        w = mgmt if use_mgmt else own
        key = "mgmt" if use_mgmt else f"slot {slot}"
        inside = w.accept_from_ns <= off <= w.accept_until_ns
        offsets.setdefault(key, []).append(off - w.start_ns)
        if starts is not None:
            starts.setdefault(key, []).append(off)
        margins.setdefault(key, []).append(min(off - w.accept_from_ns, w.accept_until_ns - off))
        if not inside:
            violations.append({
                "frame_start_ns": f["t_start_ns"], "sender": f["sender"], "slot": key,
                "offset_ns": off - w.start_ns,
                "why": f"starts {off - w.start_ns:+d} ns from its slot's nominal start; window is +-{s.guard_ns // 2} ns",
            })
        if f["t_end_ns"] - f["t_start_ns"] != params.airtime_ns(len(f["data"]) // 2):
            violations.append({"frame_start_ns": f["t_start_ns"], "sender": f["sender"], "why": "airtime differs from its length"})
    # sync frames: on the absolute grid, within the slack of their deadline
    late_syncs = [c for c in cycles if c.get("lateness_ns", 0) > s.slack_ns]
    for c in late_syncs:
        violations.append({"cycle": c["cycle"], "sender": "master", "why": f"sync {c['lateness_ns']} ns late, slack {s.slack_ns:.0f} ns (overrun)"})
    for a, b in zip(syncs, syncs[1:]):
        if b - a < s.used_ns:
            violations.append({"frame_start_ns": b, "sender": "master", "why": f"sync {b - a} ns after the previous one, cycle needs {s.used_ns} ns"})
    per_slot = {}
    for key in sorted(offsets, key=lambda k: (k == "mgmt", k)):
        o = np.array(offsets[key])
        m = np.array(margins[key])
        per_slot[key] = {
            "frames": int(o.size),
            "offset_ns": {"min": int(o.min()), "median": float(np.median(o)), "max": int(o.max())},
            "margin_ns": {"min": int(m.min()), "median": float(np.median(m))},
        }
    hist_edges = [0, 1_000, 10_000, 50_000, 100_000, 500_000, 1_000_000, 10_000_000, 10**12]
    hist = np.histogram(lateness, bins=hist_edges)[0].tolist() if lateness.size else [0] * (len(hist_edges) - 1)
    return {
        "frames": len(frames),
        "cycles": len(cycles),
        "sync_frames": len(syncs),
        "per_slot": per_slot,
        "lateness_us": {
            "p50": float(np.percentile(lateness, 50)) / 1e3 if lateness.size else 0.0,
            "p99": float(np.percentile(lateness, 99)) / 1e3 if lateness.size else 0.0,
            "max": float(lateness.max()) / 1e3 if lateness.size else 0.0,
            "histogram_us": {"edges": [e / 1e3 for e in hist_edges], "counts": hist},
        },
        "link_faults": dict(faults),
        "budget": {"window_half_ns": s.guard_ns // 2, "slack_ns": s.slack_ns, "used_ns": s.used_ns},
        "violations": violations,
        "violation_count": len(violations),
        "verdict": "pass" if not violations else "fail",
    }


def render_timing(t: dict) -> str:
    lines = [f"{t['frames']} frames, {t['cycles']} cycles, {t['sync_frames']} syncs",
             "", "slot     frames   offset from nominal us (min / median / max)   margin us (min / median)"]
    for k, v in t["per_slot"].items():
        o, m = v["offset_ns"], v["margin_ns"]
        lines.append(f"{k:<8} {v['frames']:>6}   {o['min'] / 1e3:8.3f} / {o['median'] / 1e3:8.3f} / {o['max'] / 1e3:8.3f}"
                     f"            {m['min'] / 1e3:7.3f} / {m['median'] / 1e3:7.3f}")
    lat = t["lateness_us"]
    lines += ["", f"cycle-start lateness: p50 {lat['p50']:.1f} us, p99 {lat['p99']:.1f} us, max {lat['max']:.1f} us"]
    edges, counts = lat["histogram_us"]["edges"], lat["histogram_us"]["counts"]
    for lo, hi, n in zip(edges, edges[1:], counts):
        if n:
            lines.append(f"  {lo:>9g} .. {hi:<9g} us: {n}")
    if t["link_faults"]:
        lines.append("link faults applied: " + ", ".join(f"{k} {v}" for k, v in sorted(t["link_faults"].items())))
    lines.append("")
    if t["violations"]:
        lines.append(f"{t['violation_count']} frames outside their budgeted window:")
        for v in t["violations"][:50]:
            lines.append("  " + ", ".join(f"{k}={v[k]}" for k in v))
        if t["violation_count"] > 50:
            lines.append(f"  ... and {t['violation_count'] - 50} more")
    else:
        lines.append("every frame inside its budgeted window")
    lines.append(f"verdict: {t['verdict'].upper()}")
    return "\n".join(lines)
