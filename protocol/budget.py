"""Timing budget of the protocol: computed from the protocol's own definitions (params, schedule, coding), never from
numbers typed in twice. `legnet budget` prints it; SPEC.md section 5.8 quotes it (a test keeps the two in step).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from .coding import CHAR_BITS, DATA_BITS_PER_SYMBOL, undetected_symbol_error_probability
from .params import TX_KEYUP_US, ProtocolParams
from .schedule import CycleSchedule

# Host timer jitter default: background.md#timing, "timerfd set 300 us early, then spin": p99 20 us on these machines.
DEFAULT_TIMER_JITTER_US = 20.0
# USB-serial latency default for a HIL link: FTDI latency timer at 1 ms plus a 1 ms USB frame (background.md#timing).
DEFAULT_USB_LATENCY_US = 2000.0
DEFAULT_REQUIRED_MARGIN = 0.25  # a configuration passes only with at least 25 % of the cycle free (room for what the budget does not model)


@dataclass(frozen=True)
class FrameBudget:
    name: str
    chars: int
    start_ns: int  # nominal first bit, from the cycle start T_k
    end_ns: int
    guard_after_ns: int
    preamble_bits: int
    framing_bits: int  # start and stop bits
    coding_bits: int  # the 4-of-8 code: 8 data bits carry 6
    control_bits: int  # control symbols that carry no payload (SYNC)
    payload_bits: int

    @property
    def bits_on_air(self) -> int:
        return self.chars * CHAR_BITS


def frames(params: ProtocolParams) -> list[FrameBudget]:
    """Every frame of one cycle with its bit breakdown and nominal times (SPEC 5.8)."""
    s = CycleSchedule(params)
    pre = params.preamble_chars
    # sync frame: PRE (training), SYNC (a control symbol: its stop bit is the sampling instant), SEQ and MGMT (6 bits each)
    out = [
        FrameBudget("sync", params.sync_chars, 0, s.sync_end_ns, s.slots[0].start_ns - s.sync_end_ns,
                    pre * CHAR_BITS, 2 * 3, 2 * 2, 8, 2 * DATA_BITS_PER_SYMBOL)
    ]
    n = params.reply_symbols
    for w in s.slots:
        chars = n if w.index < params.n_slaves else 1
        name = f"slot {w.index}" if w.index < params.n_slaves else "mgmt"
        payload = params.sample_bits if w.index < params.n_slaves else DATA_BITS_PER_SYMBOL
        out.append(FrameBudget(name, chars, w.start_ns, w.end_ns, s.guard_ns, 0, 2 * chars,
                               chars * CHAR_BITS - 2 * chars - payload, 0, payload))
    return out


def _alternative_used_ns(params: ProtocolParams, scheme: str) -> int:
    """Cycle time used by the alternatives background.md#radio weighs, with the same bit time, guards and turnaround."""
    s = CycleSchedule(params)
    char, guard, turn = s.char_ns, s.guard_ns, s.turnaround_ns
    n, reply = params.n_slaves, params.reply_symbols
    if scheme == "this protocol":
        return s.used_ns
    if scheme == "per-slave polling":
        # the master polls each slave in turn (one character) and waits for its reply: two turnarounds per slave,
        # no common sampling instant at all; management would need a poll of its own
        return n * (char + turn + reply * char + guard) + char + turn + char + guard
    if scheme == "Manchester coding":
        # the same frames with every bit sent as two chips: twice the airtime, guards unchanged
        return s.used_ns + (s.used_ns - turn - (n + 1) * guard)
    if scheme == "preamble on every frame":
        # each reply carries its own training preamble and start symbol, as the radio vendor's reference packet does
        extra = (params.preamble_chars + 1) * char
        return s.used_ns + (n + 1) * extra
    raise ValueError(scheme)


ALTERNATIVES = ("this protocol", "per-slave polling", "Manchester coding", "preamble on every frame")


def _closes(params: ProtocolParams, margin: float) -> bool:
    s = CycleSchedule(params)
    return s.used_ns <= (1.0 - margin) * s.period_ns


def max_rate_hz(params: ProtocolParams, margin: float = 0.0, used_ns: int | None = None) -> float:
    used = CycleSchedule(params).used_ns if used_ns is None else used_ns
    return (1.0 - margin) * 1e9 / used


def max_slaves(params: ProtocolParams, margin: float = 0.0) -> int:
    best = 0
    for n in range(1, 16):
        if _closes(replace(params, n_slaves=n), margin):
            best = n
    return best


def min_baud(params: ProtocolParams, margin: float = 0.0) -> int | None:
    """Lowest baud rate (in the allowed range) at which the cycle still closes with the margin."""
    lo, hi = ProtocolParams.RANGES["baud"]
    if not _closes(replace(params, baud=hi), margin):
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _closes(replace(params, baud=mid), margin):
            hi = mid
        else:
            lo = mid
    return hi


def analyse(
    params: ProtocolParams,
    *,
    ber: float = 0.0,
    drift_ppm: float = 0.0,
    timer_jitter_us: float = DEFAULT_TIMER_JITTER_US,
    usb_latency_us: float = DEFAULT_USB_LATENCY_US,
    required_margin: float = DEFAULT_REQUIRED_MARGIN,
    mgmt_retries: int = 2,
) -> dict:
    """The whole budget as plain data (the JSON of `legnet budget`)."""
    s = CycleSchedule(params)
    fr = frames(params)
    period = s.period_ns
    on_air = sum(f.bits_on_air for f in fr)
    sample_payload = params.n_slaves * params.sample_bits
    bit_ns = float(params.bit_ns)
    samples_per_s = params.n_slaves * params.cycle_hz
    p = undetected_symbol_error_probability(ber)["to_data"] if ber > 0 else 0.0
    p_sample = 1.0 - (1.0 - p) ** params.reply_symbols  # one chance per symbol of the reply (SPEC 3.6)
    tol_ppm = s.tolerated_drift_ppm
    latch = s.latch_offset_ns
    per_slave = []
    for w in s.slots[: params.n_slaves]:
        offset = w.start_ns - latch
        drift_shift = offset * drift_ppm * 1e-6
        per_slave.append({
            "slot": w.index,
            "window_ns": [w.accept_from_ns, w.accept_until_ns],
            "nominal_start_ns": w.start_ns,
            "worst_start_ns": w.start_ns + abs(drift_shift) + params.reply_jitter_us * 1000,
            "sample_age_ns": w.end_ns - latch,  # sampling instant -> reply complete at the master
            "worst_sample_age_ns": w.accept_until_ns + (w.end_ns - w.start_ns) - latch,
            "margin_ns": s.guard_ns / 2 - abs(drift_shift) - params.reply_jitter_us * 1000,
        })
    record_age_ns = s.collect_ns - latch
    checks = [
        ("cycle closes", s.used_ns <= period, f"used {s.used_ns / 1e3:.1f} us of {period / 1e3:.1f} us"),
        (f"slack >= {100 * required_margin:.0f} %", s.slack_ns >= required_margin * period,
         f"slack {100 * s.slack_ns / period:.1f} %"),
        ("slave drift within tolerance", abs(drift_ppm) <= tol_ppm, f"{drift_ppm:g} ppm of +-{tol_ppm:.0f} ppm"),
        ("host timer jitter within slack", timer_jitter_us * 1000 <= s.slack_ns,
         f"jitter {timer_jitter_us:g} us, slack {s.slack_ns / 1e3:.1f} us"),
        # SPEC 5.3: a slave keys up t_keyup before its slot, inside the guard after the previous reply (jittered both ways)
        # and, for slot 0, inside the turnaround
        ("slave key-up fits the guard", TX_KEYUP_US + 2 * params.reply_jitter_us <= params.slot_guard_us
         and TX_KEYUP_US <= params.turnaround_us,
         f"key-up {TX_KEYUP_US:g} us + 2 x jitter {params.reply_jitter_us:g} us in a {params.slot_guard_us:g} us guard, "
         f"turnaround {params.turnaround_us:g} us"),
    ]
    failed = [c for c in checks if not c[1]]
    shares = {"sync frame": fr[0].end_ns - fr[0].start_ns, "turnaround": s.turnaround_ns,
              "sample replies": sum(f.end_ns - f.start_ns for f in fr[1:-1]), "guards": (params.n_slaves + 1) * s.guard_ns,
              "management slot": fr[-1].end_ns - fr[-1].start_ns}
    bottleneck = None
    if failed:
        name = failed[0][0]
        if name in ("cycle closes", f"slack >= {100 * required_margin:.0f} %"):
            biggest = max(shares, key=shares.get)
            bottleneck = f"{biggest} ({100 * shares[biggest] / period:.1f} % of the cycle)"
        elif name == "slave drift within tolerance":
            bottleneck = f"slot guard: {s.guard_ns / 1e3:g} us tolerates +-{tol_ppm:.0f} ppm"
        elif name == "slave key-up fits the guard":
            bottleneck = f"slot guard {s.guard_ns / 1e3:g} us / turnaround {s.turnaround_ns / 1e3:g} us against the {TX_KEYUP_US:g} us key-up"
        else:
            bottleneck = "cycle slack against host timer jitter"
    alternatives = []
    for scheme in ALTERNATIVES:
        used = _alternative_used_ns(params, scheme)
        alternatives.append({"scheme": scheme, "used_ns": used, "utilisation": used / period, "closes": used <= period,
                             "max_rate_hz": 1e9 / used})
    return {
        "params": {k: getattr(params, k) for k in ProtocolParams.RANGES},
        "bit_ns": bit_ns,
        "period_ns": period,
        "frames": [
            {"name": f.name, "chars": f.chars, "bits_on_air": f.bits_on_air, "preamble_bits": f.preamble_bits,
             "framing_bits": f.framing_bits, "coding_bits": f.coding_bits, "control_bits": f.control_bits,
             "payload_bits": f.payload_bits,
             "start_ns": f.start_ns, "end_ns": f.end_ns, "guard_after_ns": f.guard_after_ns}
            for f in fr
        ],
        "latch_offset_ns": latch,
        "used_ns": s.used_ns,
        "used_bit_times": s.used_ns / bit_ns,
        "slack_ns": s.slack_ns,
        "slack_fraction": s.slack_ns / period,
        "utilisation": s.used_ns / period,
        "airtime_utilisation": on_air * bit_ns / period,
        "payload_efficiency": sample_payload / on_air,
        "slack_per_slot_ns": s.guard_ns,
        "per_slave": per_slave,
        "record_age_ns": record_age_ns,
        "margins": {
            "drift_tolerated_ppm": tol_ppm,
            "drift_ppm": drift_ppm,
            "timer_jitter_us": timer_jitter_us,
            "timer_jitter_tolerated_us": s.slack_ns / 1e3,
            "usb_latency_us": usb_latency_us,
            # a PC that times slots itself through USB serial must answer within half a guard: it cannot (background.md#timing)
            "usb_latency_tolerated_us": s.guard_ns / 2e3,
            "pc_side_slot_timing_possible": usb_latency_us <= s.guard_ns / 2e3,
            "sync_lateness_tolerated_us": s.slack_ns / 1e3,
            "sample_retries": 0,
            "mgmt_retries": mgmt_retries,
            "tx_keyup_us": TX_KEYUP_US,
            # SPEC 1.3: the leading IDLE, 4 request symbols, 7 response symbols: 12 cycles
            "mgmt_read_ms": (1 + 4 + 7) * period / 1e6,
            "mgmt_read_worst_ms": (mgmt_retries + 1) * (4 + 7 + 1) * period / 1e6,
        },
        "ber": ber,
        "p_undetected_per_sample": p_sample,
        "undetected_per_hour": p_sample * samples_per_s * 3600,
        # background.md#radio: model BER as a parameter between 1e-5 and 1e-3; the figures over that range
        "undetected_by_ber": [
            {"ber": x, "per_sample": (q := 1.0 - (1.0 - undetected_symbol_error_probability(x)["to_data"]) ** params.reply_symbols),
             "per_hour": q * samples_per_s * 3600}
            for x in (1e-5, 1e-4, 1e-3)
        ],
        "checks": [{"check": c[0], "ok": c[1], "detail": c[2]} for c in checks],
        "verdict": "pass" if not failed else "fail",
        "bottleneck": bottleneck,
        "required_margin": required_margin,
        "limits": {
            "max_rate_hz": max_rate_hz(params, required_margin),
            "max_rate_hz_no_margin": max_rate_hz(params),
            "max_slaves": max_slaves(params, required_margin),
            "min_baud": min_baud(params, required_margin),
        },
        "alternatives": alternatives,
    }


def _fmt_us(ns: float) -> str:
    return f"{ns / 1e3:8.1f}"


def render(b: dict) -> str:
    """The readable table of `legnet budget`."""
    p = b["params"]
    lines = [
        f"LegNet cycle budget: {p['n_slaves']} slaves, {p['cycle_hz']:g} Hz, {p['baud']} baud, {p['sample_bits']}-bit samples "
        f"(bit {b['bit_ns'] / 1e3:g} us, cycle {b['period_ns'] / 1e3:.1f} us = {b['period_ns'] / b['bit_ns']:.2f} bit times)",
        "",
        "frame        chars  bits  preamble framing coding control payload   start us    end us  guard us",
    ]
    for f in b["frames"]:
        lines.append(
            f"{f['name']:<12} {f['chars']:>5} {f['bits_on_air']:>5} {f['preamble_bits']:>9} {f['framing_bits']:>7} "
            f"{f['coding_bits']:>6} {f['control_bits']:>7} {f['payload_bits']:>7} {_fmt_us(f['start_ns'])}  {_fmt_us(f['end_ns'])}  {_fmt_us(f['guard_after_ns'])}"
        )
    lines += [
        "",
        f"used {b['used_ns'] / 1e3:.1f} us ({b['used_bit_times']:.2f} bit times, {100 * b['utilisation']:.1f} %), "
        f"slack {b['slack_ns'] / 1e3:.1f} us ({100 * b['slack_fraction']:.1f} %), on air {100 * b['airtime_utilisation']:.1f} %, "
        f"payload efficiency {100 * b['payload_efficiency']:.1f} %",
        f"sampling instant T+{b['latch_offset_ns'] / 1e3:.0f} us; record published {b['record_age_ns'] / 1e3:.0f} us after it",
        "",
        "slot  window us (from T)     sample age us  worst age us  margin us",
    ]
    for s in b["per_slave"]:
        lines.append(
            f"{s['slot']:>4}  {s['window_ns'][0] / 1e3:7.1f} .. {s['window_ns'][1] / 1e3:7.1f}  {s['sample_age_ns'] / 1e3:13.1f}"
            f"  {s['worst_sample_age_ns'] / 1e3:12.1f}  {s['margin_ns'] / 1e3:9.1f}"
        )
    m = b["margins"]
    lines += [
        "",
        f"drift: +-{m['drift_tolerated_ppm']:.0f} ppm tolerated (asked {m['drift_ppm']:g} ppm)",
        f"host timer jitter: {m['timer_jitter_us']:g} us against {m['timer_jitter_tolerated_us']:.1f} us of slack",
        f"USB-serial latency {m['usb_latency_us']:g} us vs {m['usb_latency_tolerated_us']:g} us a PC-timed slot allows: "
        + ("PC-side slot timing possible" if m["pc_side_slot_timing_possible"] else "slot timing must live in the bench board"),
        f"retries: samples none; management {m['mgmt_retries']} (a read takes {m['mgmt_read_ms']:.1f} ms, at worst {m['mgmt_read_worst_ms']:.1f} ms)",
        f"BER {b['ber']:g}: P(corrupted sample accepted) {b['p_undetected_per_sample']:.3g} per sample, "
        f"{b['undetected_per_hour']:.3g} per hour; at "
        + ", ".join(f"{u['ber']:g}: {u['per_sample']:.3g} ({u['per_hour']:.3g}/h)" for u in b["undetected_by_ber"]),
        "",
    ]
    for c in b["checks"]:
        lines.append(f"  [{'ok' if c['ok'] else 'FAIL'}] {c['check']}: {c['detail']}")
    lines.append(f"verdict: {b['verdict'].upper()}" + (f" - bottleneck: {b['bottleneck']}" if b["bottleneck"] else ""))
    lim = b["limits"]
    lines += [
        "",
        f"limits at {100 * b['required_margin']:.0f} % margin: max rate {lim['max_rate_hz']:.0f} Hz "
        f"({lim['max_rate_hz_no_margin']:.0f} Hz with none), max slaves {lim['max_slaves']}, min baud {lim['min_baud']}",
        "",
        "scheme                      used us  of cycle  closes  max rate",
    ]
    for a in b["alternatives"]:
        lines.append(f"{a['scheme']:<26} {a['used_ns'] / 1e3:8.1f}  {100 * a['utilisation']:7.1f} %  {'yes' if a['closes'] else 'no':>6}  "
                     f"{a['max_rate_hz']:6.0f} Hz")
    return "\n".join(lines)
