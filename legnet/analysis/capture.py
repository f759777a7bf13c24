"""A slave board's slot timing at the bit level, from a logic-analyzer capture (VCD, or sigrok's CSV export).

Three digital channels: the slave's RXD (the master's characters as the slave receives them), its TXD and its
transmitter key. Characters are decoded from the edges as a UART does (8N1 at the protocol's baud rate, each bit read
at its middle); a sync frame's sampling instant is the end of its SYNC character's stop bit (SPEC 5.2); every frame the
slave sends is placed against the slots of the last sampling instant before it (SPEC 5.3): its first start bit's offset
from its slot's nominal start must be within guard/2 - reply_jitter (the budget of SPEC 5.3 and 5.5), the key must
rise at least t_keyup (12 us) before that start bit, drop after the frame's last stop bit, and be up no longer than
a slot.

Formats (docs/cli.md, "legnet timing"):
- VCD (IEEE 1364 value change dump): 1-bit wires, ``$timescale``, scalar changes ``0X``/``1X`` and ``b0 X``;
  a signal is named by its scopes and its name, ``board0.txd``.
- sigrok CSV (``sigrok-cli ... -O csv``, optionally ``-O csv:time=true``): comment lines start with ``;`` (one may say
  ``Samplerate: 1 MHz``), then a header row of channel names, then one row of 0/1 values per sample; a first column
  named like ``Time`` holds seconds, else rows are samples at the samplerate (``--samplerate`` overrides it).
"""
from __future__ import annotations

import csv
import re
from dataclasses import dataclass

from protocol.coding import Control
from protocol.params import TX_KEYUP_US, ProtocolParams
from protocol.schedule import CycleSchedule


class CaptureError(ValueError):
    """The capture cannot be read or lacks what the analysis needs; the message says which and why."""


@dataclass
class Signal:
    name: str
    initial: int
    edges: list[tuple[int, int]]  # (time ns, new value), in time order

    def value_at(self, t: int) -> int:
        v = self.initial
        for te, ve in self.edges:
            if te > t:
                break
            v = ve
        return v


_UNITS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0, "ps": 1e-3, "fs": 1e-6}


def _refuse_binary(path: str, text: str) -> None:
    """A capture is text: a NUL in it means a binary file (an ELF, a .sr archive), not a capture."""
    if "\x00" in text[:65536]:
        raise CaptureError(f"{path}: a binary file, not a capture (a VCD or a sigrok CSV export is text)")


def read_vcd(path: str) -> dict[str, Signal]:
    """Every 1-bit signal of a VCD file, by its dotted scope path."""
    try:
        text = open(path, encoding="ascii", errors="replace").read()
    except OSError as exc:
        raise CaptureError(f"{path}: {exc.strerror}") from None
    _refuse_binary(path, text)
    try:
        return _parse_vcd(path, text.split())
    except (ValueError, IndexError) as exc:
        if isinstance(exc, CaptureError):
            raise
        raise CaptureError(f"{path}: not a value change dump (a $timescale, $scope or $var without its $end)") from None


def _parse_vcd(path: str, tokens: list[str]) -> dict[str, Signal]:
    scale = None
    scopes: list[str] = []
    ids: dict[str, list[str]] = {}
    i = 0
    n = len(tokens)
    while i < n and tokens[i] != "$enddefinitions":
        tok = tokens[i]
        if tok == "$timescale":
            j = tokens.index("$end", i)
            spec = "".join(tokens[i + 1 : j])
            m = re.fullmatch(r"(1|10|100)(s|ms|us|ns|ps|fs)", spec)
            if not m:
                raise CaptureError(f"{path}: timescale {spec!r} is not 1, 10 or 100 s/ms/us/ns/ps/fs")
            scale = int(m.group(1)) * _UNITS[m.group(2)]
            i = j
        elif tok == "$scope":
            scopes.append(tokens[i + 2])
            i = tokens.index("$end", i)
        elif tok == "$upscope":
            scopes.pop() if scopes else None
            i = tokens.index("$end", i)
        elif tok == "$var":
            j = tokens.index("$end", i)
            width, code, name = tokens[i + 2], tokens[i + 3], tokens[i + 4]
            if width == "1":
                ids.setdefault(code, []).append(".".join(scopes + [name]))
            i = j
        i += 1
    if i >= n:
        raise CaptureError(f"{path}: not a value change dump (no $enddefinitions)")
    if scale is None:
        scale = 1.0  # the standard leaves it to the tool; 1 ns is the common default
    values: dict[str, int] = {}
    edges: dict[str, list[tuple[int, int]]] = {code: [] for code in ids}
    initial: dict[str, int] = {}
    t = 0
    i += 2
    while i < n:
        tok = tokens[i]
        c = tok[0]
        if c == "#":
            try:
                t_new = round(int(tok[1:]) * scale)
            except (ValueError, OverflowError):
                raise CaptureError(f"{path}: bad time {tok[:40]!r}") from None
            if t_new < t:
                raise CaptureError(f"{path}: time {tok[:40]!r} goes back (a VCD's times only increase)")
            t = t_new
        elif c in "01xXzZ" and len(tok) > 1:
            _change(tok[1:], c, t, values, edges, initial)
        elif c in "bB" and i + 1 < n:
            _change(tokens[i + 1], tok[-1], t, values, edges, initial)
            i += 1
        i += 1
    out = {}
    for code, names in ids.items():
        for name in names:
            out[name] = Signal(name, initial.get(code, 1), edges[code])
    return out


def _change(code, c, t, values, edges, initial):
    if code not in edges:
        return
    v = 1 if c == "1" else 0
    if code not in values:
        initial[code] = v
        values[code] = v
        return
    if values[code] != v:
        values[code] = v
        edges[code].append((t, v))


def read_sigrok_csv(path: str, samplerate_hz: float | None = None) -> dict[str, Signal]:
    """Every channel of a sigrok CSV export."""
    rate = samplerate_hz
    header = None
    rows = []
    try:
        with open(path, newline="", encoding="ascii", errors="replace") as f:
            _refuse_binary(path, f.read(65536))
            f.seek(0)
            for line in f:
                if line.startswith(";"):
                    m = re.search(r"Samplerate:\s*([\d.]+)\s*([kMG]?)Hz", line)
                    if m and rate is None:
                        rate = float(m.group(1)) * {"": 1, "k": 1e3, "M": 1e6, "G": 1e9}[m.group(2)]
                    continue
                if not line.strip():
                    continue
                row = next(csv.reader([line]))
                if header is None:
                    header = [h.strip() for h in row]
                    continue
                rows.append(row)
    except OSError as exc:
        raise CaptureError(f"{path}: {exc.strerror}") from None
    if header is None or not rows:
        raise CaptureError(f"{path}: no header row and samples (a sigrok CSV export)")
    timed = bool(re.match(r"time", header[0], re.I))
    if not timed and not rate:
        raise CaptureError(f"{path}: no Samplerate comment and no time column: give --samplerate HZ")
    names = header[1:] if timed else header
    signals = {name: Signal(name, 1, []) for name in names}
    last: dict[str, int] = {}
    t_last = None
    for k, row in enumerate(rows):
        try:
            t = round(float(row[0]) * 1e9) if timed else round(k * 1e9 / rate)
            vals = [int(float(x)) for x in (row[1:] if timed else row)]
        except (ValueError, IndexError, OverflowError):  # 'nan', 'inf' and 1e400 are no sample either
            raise CaptureError(f"{path}: row {k + 1}: not numbers: {','.join(row)[:60]!r}") from None
        if t_last is not None and t < t_last:
            raise CaptureError(f"{path}: row {k + 1}: time {row[0]!r} goes back (rows are samples in time order)")
        t_last = t
        if len(vals) != len(names):
            raise CaptureError(f"{path}: row {k + 1} has {len(vals)} values for {len(names)} channels")
        for name, v in zip(names, vals):
            v = 1 if v else 0
            if name not in last:
                signals[name].initial = v
            elif last[name] != v:
                signals[name].edges.append((t, v))
            last[name] = v
    return signals


def read_capture(path: str, samplerate_hz: float | None = None) -> dict[str, Signal]:
    if path.lower().endswith(".vcd"):
        return read_vcd(path)
    if path.lower().endswith(".csv"):
        return read_sigrok_csv(path, samplerate_hz)
    raise CaptureError(f"{path}: a capture is a .vcd or a sigrok .csv export")


def pick(signals: dict[str, Signal], want: str, scope: str | None) -> Signal:
    """The signal named ``want`` (whole name, or last part, within ``scope`` if given); one, or a CaptureError."""
    if want in signals:
        return signals[want]
    cands = [s for name, s in signals.items() if name.split(".")[-1] == want
             and (scope is None or name.split(".")[:-1][-1:] == [scope] or name.startswith(scope + "."))]
    if not cands:
        raise CaptureError(f"no channel {want!r}{f' in scope {scope!r}' if scope else ''} (channels: "
                           f"{', '.join(sorted(signals)[:12])})")
    if len(cands) > 1:
        raise CaptureError(f"channel {want!r} is in several scopes ({', '.join(s.name for s in cands[:6])}): give --scope")
    return cands[0]


def decode_uart(sig: Signal, bit_ns: float) -> list[tuple[int, int, bool]]:
    """(start-bit edge ns, byte, framing ok) for every character on a line idling at mark."""
    out = []
    edges = sig.edges
    k = 0
    busy_until = -1
    while k < len(edges):
        t, v = edges[k]
        if v != 0 or t < busy_until:
            k += 1
            continue
        byte = 0
        for bit in range(8):
            if sig_value(edges, k, t + round((1.5 + bit) * bit_ns), sig.initial):
                byte |= 1 << bit
        stop = sig_value(edges, k, t + round(9.5 * bit_ns), sig.initial)
        out.append((t, byte, bool(stop)))
        busy_until = t + round(9.5 * bit_ns)
        k += 1
    return out


def sig_value(edges, k_from: int, t: int, initial: int) -> int:
    """The line's value at t, searching on from edge k_from (which is at or before t)."""
    v = edges[k_from][1] if k_from < len(edges) else initial
    for te, ve in edges[k_from:]:
        if te > t:
            break
        v = ve
    return v


def analyse_capture(signals: dict[str, Signal], params: ProtocolParams, rxd: str = "rxd", txd: str = "txd",
                    key: str | None = "key", scope: str | None = None) -> dict:
    """The capture's slot timing against the budget: per reply its slot and offset, the key's lead, tail and hold."""
    sched = CycleSchedule(params)
    bit_ns = 1e9 / params.baud
    char_ns = sched.char_ns
    rx = decode_uart(pick(signals, rxd, scope), bit_ns)
    tx = decode_uart(pick(signals, txd, scope), bit_ns)
    key_sig = pick(signals, key, scope) if key else None
    sync = int(Control.SYNC)
    # sampling instants: a SYNC whose next two characters follow within 1.5 characters each (SPEC 5.2, 5.7); a SYNC
    # right after a SYNC restarts the frame (SPEC 4.2)
    latches = []
    for i, (t, b, ok) in enumerate(rx):
        if b != sync or not ok:
            continue
        if i + 1 < len(rx) and rx[i + 1][1] == sync and rx[i + 1][0] - t <= 1.5 * char_ns:
            continue
        nxt = rx[i + 1 : i + 3]
        if len(nxt) == 2 and nxt[0][0] - t <= 1.5 * char_ns and nxt[1][0] - nxt[0][0] <= 1.5 * char_ns:
            latches.append(t + round(10 * bit_ns))
    if not latches:
        raise CaptureError(f"no complete sync frame on {rxd!r} ({len(rx)} characters decoded)")
    # frames on TXD: characters back to back (each starting within a bit of the previous stop bit's end)
    frames = []
    for t, b, ok in tx:
        if frames and t - (frames[-1]["start"] + len(frames[-1]["bytes"]) * char_ns) < bit_ns:
            frames[-1]["bytes"].append(b)
            frames[-1]["ok"] &= ok
        else:
            frames.append({"start": t, "bytes": [b], "ok": ok})
    budget_ns = sched.guard_ns / 2 - params.reply_jitter_us * 1000
    delays = [w.start_ns - sched.latch_offset_ns for w in sched.slots]
    slot_pitch = (sched.slots[1].start_ns - sched.slots[0].start_ns) / 1e3 if len(sched.slots) > 1 else 0.0
    replies = []
    import bisect

    for f in frames:
        j = bisect.bisect_right(latches, f["start"]) - 1
        r = {"start_ns": f["start"], "bytes": bytes(f["bytes"]).hex(), "framing_ok": f["ok"]}
        if j < 0 or f["start"] - latches[j] > sched.period_ns:
            r.update(slot=None, offset_us=None)
        else:
            d = f["start"] - latches[j]
            slot = min(range(len(delays)), key=lambda s: abs(d - delays[s]))
            r.update(slot=slot, offset_us=(d - delays[slot]) / 1e3)
        end = f["start"] + len(f["bytes"]) * char_ns
        if key_sig is not None:
            rise = max((te for te, ve in key_sig.edges if ve == 1 and te <= f["start"]), default=None)
            up = key_sig.value_at(f["start"]) == 1
            fall = min((te for te, ve in key_sig.edges if ve == 0 and te > (rise if rise is not None else -1)), default=None)
            r["keyed"] = up and rise is not None
            r["key_lead_us"] = (f["start"] - rise) / 1e3 if rise is not None and up else None
            r["key_tail_us"] = (fall - end) / 1e3 if fall is not None and up else None
            r["key_hold_us"] = (fall - rise) / 1e3 if fall is not None and rise is not None and up else None
        replies.append(r)
    offsets = [r["offset_us"] for r in replies if r["offset_us"] is not None]
    problems = []
    for r in replies:
        at = f"reply at {r['start_ns'] / 1e6:.6f} ms"
        if r["slot"] is None:
            problems.append(f"{at}: no sync frame in the cycle before it")
        elif abs(r["offset_us"]) * 1000 > budget_ns:
            problems.append(f"{at}: {r['offset_us']:+.2f} us off slot {r['slot']} (budget +-{budget_ns / 1e3:g} us)")
        if not r["framing_ok"]:
            problems.append(f"{at}: a character's stop bit is missing")
        if key_sig is not None:
            if not r["keyed"]:
                problems.append(f"{at}: sent with the key down")
            else:
                if r["key_lead_us"] < TX_KEYUP_US:
                    problems.append(f"{at}: keyed only {r['key_lead_us']:.2f} us ahead (t_keyup {TX_KEYUP_US:g} us)")
                if r["key_tail_us"] is None or r["key_tail_us"] < 0:
                    problems.append(f"{at}: the key dropped before the last stop bit")
                elif r["key_hold_us"] > slot_pitch:
                    problems.append(f"{at}: the key was up {r['key_hold_us']:.1f} us, more than a slot ({slot_pitch:g} us)")

    def span(xs):
        xs = [x for x in xs if x is not None]
        return {"min": min(xs), "max": max(xs)} if xs else None

    return {
        "sync_frames": len(latches),
        "replies": len(replies),
        "offset_us": span(offsets),
        "budget_us": budget_ns / 1e3,
        "outside_budget": sum(abs(o) * 1000 > budget_ns for o in offsets),
        "key_lead_us": span([r.get("key_lead_us") for r in replies]) if key_sig is not None else None,
        "key_tail_us": span([r.get("key_tail_us") for r in replies]) if key_sig is not None else None,
        "key_hold_us": span([r.get("key_hold_us") for r in replies]) if key_sig is not None else None,
        "per_slot": {str(s): span([r["offset_us"] for r in replies if r["slot"] == s])
                     for s in sorted({r["slot"] for r in replies if r["slot"] is not None})},
        "problems": problems[:50],
        "n_problems": len(problems),
        "verdict": "pass" if not problems and replies else "fail",
    }


def render_capture(a: dict) -> str:
    def rng(x, unit="us"):
        return "-" if not x else f"{x['min']:+.2f} .. {x['max']:+.2f} {unit}"

    lines = [f"{a['sync_frames']} sync frames, {a['replies']} replies; offsets from their slots {rng(a['offset_us'])} "
             f"(budget +-{a['budget_us']:g} us, {a['outside_budget']} outside)"]
    for s, x in a["per_slot"].items():
        lines.append(f"  slot {s}: {rng(x)}")
    if a["key_lead_us"] is not None:
        lines.append(f"key: lead {rng(a['key_lead_us'])}, after the last stop bit {rng(a['key_tail_us'])}, "
                     f"up {rng(a['key_hold_us'])}")
    lines += [f"  {p}" for p in a["problems"][:20]]
    if a["n_problems"] > 20:
        lines.append(f"  ... {a['n_problems'] - 20} more")
    lines.append(f"verdict: {a['verdict']}")
    return "\n".join(lines)
