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
    """Timing report over whole lists (StreamingTiming below, every sync known before any reply is placed, every
    violation listed). If ``starts`` is a dict, it is filled with every slave frame's start from its sync, per slot
    (a Counter each: start -> frames)."""
    st = StreamingTiming(config, keep_syncs=None, max_violations=None, starts=starts)
    masters = [f for f in frames if f["sender"] == "master"]
    for f in sorted(masters, key=lambda f: f["t_start_ns"]):
        st.frame(f)
    for f in frames:
        if f["sender"] != "master":
            st.frame(f)
    for c in cycles:
        st.cycle(c)
    return st.result()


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


MAX_VIOLATIONS_KEPT = 1000  # StreamingTiming lists the first ones; violation_count counts every one


def _percentile(counts: Counter, p: float) -> float:
    """numpy.percentile (linear) over the values a Counter holds, each as many times as counted."""
    n = sum(counts.values())
    rank = (n - 1) * p / 100.0
    lo_i, frac = int(rank), rank - int(rank)
    acc, lo_v, hi_v = 0, None, None
    for v in sorted(counts):
        acc += counts[v]
        if lo_v is None and acc > lo_i:
            lo_v = v
        if acc > lo_i + (1 if frac > 0 else 0):
            hi_v = v
            break
    hi_v = lo_v if hi_v is None else hi_v
    return lo_v + (hi_v - lo_v) * frac


class StreamingTiming:
    """analyse_timing fed one message at a time, in file order (`legnet timing` on a long recording): memory grows
    with the spread of the offsets and lateness values (counted per distinct nanosecond value), not with the file.
    The same report, the violation list cut to its first MAX_VIOLATIONS_KEPT (violation_count counts all). A
    recording's frames are in order of their last bit (docs/recording.md), so every reply comes after its sync."""

    def __init__(self, config: dict, keep_syncs: int | None = 64, max_violations: int | None = MAX_VIOLATIONS_KEPT,
                 starts: dict | None = None):
        self.keep_syncs, self.max_violations, self.starts = keep_syncs, max_violations, starts
        self.params = params = protocol_params(config)
        self.s = CycleSchedule(params)
        self.slot_of = {str(i): i for i in range(params.n_slaves)}
        self.windows = {w.index: w for w in self.s.slots}
        self.recent: list[int] = []  # the latest sync starts, sorted (a reply belongs to the latest at or before it)
        self.n_frames = self.n_cycles = self.n_syncs = 0
        self.offsets: dict[str, Counter] = {}
        self.margins: dict[str, Counter] = {}
        self.lateness = Counter()
        self.faults = Counter()
        self.violations: list[dict] = []
        self.violation_count = 0

    def _violate(self, v: dict) -> None:
        self.violation_count += 1
        if self.max_violations is None or len(self.violations) < self.max_violations:
            self.violations.append(v)

    def frame(self, f: dict) -> None:
        s, params = self.s, self.params
        self.n_frames += 1
        for flt in f.get("faults", []):
            self.faults[flt["fault"]] += 1
        if f["sender"] == "master":
            t = f["t_start_ns"]
            i = bisect.bisect_right(self.recent, t)
            if i > 0 and t - self.recent[i - 1] < s.used_ns:
                self._violate({"frame_start_ns": t, "sender": "master",
                               "why": f"sync {t - self.recent[i - 1]} ns after the previous one, cycle needs {s.used_ns} ns"})
            self.recent.insert(i, t)
            if self.keep_syncs is not None:
                del self.recent[:-self.keep_syncs]
            self.n_syncs += 1
            return
        i = bisect.bisect_right(self.recent, f["t_start_ns"]) - 1
        if i < 0:
            self._violate({"frame_start_ns": f["t_start_ns"], "sender": f["sender"], "why": "before the first sync"})
            return
        off = f["t_start_ns"] - self.recent[i]
        windows, mgmt = self.windows, s.mgmt_slot
        slot = self.slot_of.get(f["sender"])
        if slot is None and f["sender"] == "slave":
            slot = min(range(params.n_slaves), key=lambda i: abs(off - windows[i].start_ns))
        own = windows.get(slot) if slot is not None and slot < params.n_slaves else None
        use_mgmt = own is None or abs(off - mgmt.start_ns) < abs(off - own.start_ns)
        w = mgmt if use_mgmt else own
        key = "mgmt" if use_mgmt else f"slot {slot}"
        self.offsets.setdefault(key, Counter())[off - w.start_ns] += 1
        if self.starts is not None:
            # what the plot draws, counted per distinct value as the offsets are (not a number per frame)
            self.starts.setdefault(key, Counter())[off] += 1
        self.margins.setdefault(key, Counter())[min(off - w.accept_from_ns, w.accept_until_ns - off)] += 1
        if not w.accept_from_ns <= off <= w.accept_until_ns:
            self._violate({"frame_start_ns": f["t_start_ns"], "sender": f["sender"], "slot": key,
                           "offset_ns": off - w.start_ns,
                           "why": f"starts {off - w.start_ns:+d} ns from its slot's nominal start; window is +-{s.guard_ns // 2} ns"})
        if f["t_end_ns"] - f["t_start_ns"] != params.airtime_ns(len(f["data"]) // 2):
            self._violate({"frame_start_ns": f["t_start_ns"], "sender": f["sender"], "why": "airtime differs from its length"})

    def cycle(self, c: dict) -> None:
        self.n_cycles += 1
        late = c.get("lateness_ns", 0)
        self.lateness[late] += 1
        if late > self.s.slack_ns:
            self._violate({"cycle": c["cycle"], "sender": "master",
                           "why": f"sync {late} ns late, slack {self.s.slack_ns:.0f} ns (overrun)"})

    def result(self) -> dict:
        s = self.s
        per_slot = {}
        for key in sorted(self.offsets, key=lambda k: (k == "mgmt", k)):
            o, m = self.offsets[key], self.margins[key]
            per_slot[key] = {
                "frames": int(sum(o.values())),
                "offset_ns": {"min": int(min(o)), "median": float(_percentile(o, 50)), "max": int(max(o))},
                "margin_ns": {"min": int(min(m)), "median": float(_percentile(m, 50))},
            }
        hist_edges = [0, 1_000, 10_000, 50_000, 100_000, 500_000, 1_000_000, 10_000_000, 10**12]
        lat = self.lateness
        if lat:
            values = np.array(list(lat), dtype=np.int64)
            hist = np.histogram(values, bins=hist_edges, weights=np.array(list(lat.values())))[0].astype(int).tolist()
        else:
            hist = [0] * (len(hist_edges) - 1)
        return {
            "frames": self.n_frames,
            "cycles": self.n_cycles,
            "sync_frames": self.n_syncs,
            "per_slot": per_slot,
            "lateness_us": {
                "p50": float(_percentile(lat, 50)) / 1e3 if lat else 0.0,
                "p99": float(_percentile(lat, 99)) / 1e3 if lat else 0.0,
                "max": float(max(lat)) / 1e3 if lat else 0.0,
                "histogram_us": {"edges": [e / 1e3 for e in hist_edges], "counts": hist},
            },
            "link_faults": dict(self.faults),
            "budget": {"window_half_ns": s.guard_ns // 2, "slack_ns": s.slack_ns, "used_ns": s.used_ns},
            "violations": self.violations,
            "violation_count": self.violation_count,
            "verdict": "pass" if not self.violation_count else "fail",
        }
