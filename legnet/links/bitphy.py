"""The bit-level physical layer of the virtual radio (`[link] phy = "bits"`; SPEC.md sections 1.5, 4.1, 5.3 and 10).

The frame-level radio (radio.py) assumes that every receiver frames every character it hears. This one checks it: each
transmission becomes a line waveform (the transmitter keys up ``keyup_lead_us`` before its first start bit and needs
TX_KEYUP_US, SPEC 1.4, before its carrier is there; then mark until the start bit, the ten bits of every character, and
key-down after the last stop bit); between transmissions the medium is mark, space or noise (``idle``); overlapping
carriers combine with space dominant (an OOK carrier on for space, SPEC 1.5); bit errors flip the bits a receiver sees,
from the same Gilbert-Elliott channel per receiver as the frame model; and every node's receiver is an edge-triggered 8N1
UART sampling mid-bit (protocol/uart.py) that hunts continuously whenever it listens: not while its node transmits, not
for ``rx_settle_us`` after that (SPEC 1.4), and not while its node has switched it off (``deaf_until_ns``, SPEC 5.6).

What a receiver decodes is handed to its node grouped by the transmission that was on air at each character's start
edge (noise characters in silence come one by one), with the first bit where the receiver saw it. On a clean channel with
the SPEC's mark idle and key-up this is exactly what the frame model delivers, so the two give the same stream digest
(tests/test_bitphy.py); with protocol 1.0's preamble, space idle, noise or a late key-up, framing faults appear by
themselves. Cost: a few times the frame model's per cycle; the frame model stays the default.
"""
from __future__ import annotations

import random

from legnet.links.radio import FRAMING_ERROR_BYTE, ChannelParams, Delivery, VirtualRadio
from protocol.coding import CHAR_BITS
from protocol.params import TX_KEYUP_US, ProtocolParams
from protocol.uart import MARK, SPACE, Line, char_levels, line_from_levels, receive

_IDLE_LEVEL = {"mark": MARK, "space": SPACE}
# the ten bits of each byte on air: made by the first bit-level radio, not at import (every run imports this module
# for make_radio; the default frame-level radio never needs it: start-up time)
_CHAR_BITS: tuple[list[int], ...] = ()
KEEP_AIR_NS = 10_000_000  # transmissions kept for line evaluation: three cycles, more than a receiver lags the medium


class _Receiver:
    __slots__ = ("node_id", "node", "channel", "hunt_from", "noise_rng", "noise_t", "noise_level", "noise_changes",
                 "noise_initial")

    def __init__(self, node_id, node, channel, seed):
        self.node_id, self.node, self.channel = node_id, node, channel
        self.hunt_from = 0
        self.noise_rng = random.Random(f"{seed}/noise{node_id}")
        self.noise_t = 0.0  # noise changes generated up to here
        self.noise_level = MARK
        self.noise_changes: list[tuple[int, int]] = []
        self.noise_initial = MARK  # the noise level before noise_changes[0]


class BitLevelRadio(VirtualRadio):
    """VirtualRadio with transmissions as waveforms and every receiver an 8N1 UART. Same node interface."""

    plan_cycles = None  # every bit goes through the UARTs: no batch of ordinary cycles (VirtualRadio.plan_cycles)

    def __init__(self, params: ProtocolParams, channel: ChannelParams = ChannelParams(), seed: int = 0):
        global _CHAR_BITS
        if not _CHAR_BITS:
            _CHAR_BITS = tuple([lv for _, lv in char_levels(b, 0, 1.0)] for b in range(256))
        super().__init__(params, channel, seed)
        self._bit = float(params.bit_ns)
        self._keyup_ns = round(TX_KEYUP_US * 1000)
        self._lead_ns = round(channel.keyup_lead_us * 1000)
        self._settle_ns = round(channel.rx_settle_us * 1000)
        self._idle = channel.idle
        self._air: list = []  # recent AirFrames, in transmit order
        self._rx: dict[int, _Receiver] = {}
        self._errors: dict[tuple[int, int], list[int]] = {}  # (frame order, receiver) -> its bits as that receiver got them
        self._tx_until: dict[int, int] = {}  # node -> end of its latest transmission
        self._heard: dict[int, tuple[list, list]] | None = None  # frame order -> (receivers, faults), for on_frame
        self.framing_errors = 0
        self.misframed = 0  # deliveries whose characters differ from what was sent (count, start or content)

    def attach(self, node_id: int, node) -> None:
        super().attach(node_id, node)
        self._rx[node_id] = _Receiver(node_id, node, self.channels[node_id], self._seed)

    def transmit(self, sender: int, data: bytes, t_start: int, late: bool = False):
        frame = super().transmit(sender, data, t_start, late)
        self._air.append(frame)
        self._tx_until[sender] = max(self._tx_until.get(sender, 0), frame.t_end)
        return frame

    # ------------------------------------------------------------------ the line a receiver sees
    def _carrier_from(self, frame) -> int:
        """When the frame's carrier is up: keying starts keyup_lead before the first bit and takes TX_KEYUP_US."""
        return frame.t_start - self._lead_ns + self._keyup_ns

    def _noise(self, r: _Receiver, until: float) -> None:
        """Extend the receiver's silence noise (level changes about once a bit time, exponential) up to ``until``."""
        rng, bit = r.noise_rng, self._bit
        while r.noise_t < until:
            r.noise_t += rng.expovariate(1.0 / bit)
            r.noise_level ^= 1
            r.noise_changes.append((round(r.noise_t), r.noise_level))

    def _frames_on(self, r: _Receiver, t_from: int, t_until: int) -> list:
        return [f for f in self._air if f.t_end > t_from and self._carrier_from(f) < t_until and f.sender != r.node_id]

    def _line(self, r: _Receiver, t_from: int, t_until: int, frames: list) -> Line:
        """The level at r's UART input over [t_from, t_until], from the frames on air then."""
        idle = _IDLE_LEVEL.get(self._idle)
        if idle is not None and len(frames) == 1:  # one transmitter and a quiet medium: the common case, built directly
            f = frames[0]
            c = self._carrier_from(f)
            bits = self._frame_levels(f, r)
            segments = [(t_from, idle)]
            bit = self._bit
            if c < f.t_start:
                segments.append((c, MARK))  # keyed up early: mark until the start bit (SPEC 5.3)
            elif c > f.t_start:  # keyed up late: the carrier comes up inside a bit, which shows from then on
                segments.append((c, bits[min(int((c - f.t_start) // bit), len(bits) - 1)]))
            segments += [(round(f.t_start + i * bit), lv) for i, lv in enumerate(bits) if f.t_start + i * bit >= c]
            segments.append((f.t_end, idle))
            return line_from_levels(idle, [(max(t, t_from), lv) for t, lv in segments])
        # every instant where some component may change, then the combined level just after it
        points = {t_from}
        for f in frames:
            c = self._carrier_from(f)
            points.add(max(c, t_from))
            points.update(round(f.t_start + i * self._bit) for i in range(len(f.data) * CHAR_BITS))
            points.add(f.t_end)
        noise_at = None
        if idle is None:  # noise
            self._noise(r, t_until)
            old = 0
            while old < len(r.noise_changes) and r.noise_changes[old][0] < t_from - 1_000_000:
                old += 1
            if old:  # forget noise more than 1 ms behind the receiver
                r.noise_initial = r.noise_changes[old - 1][1]
                del r.noise_changes[:old]
            noise = Line(r.noise_initial, r.noise_changes)
            noise_at = noise.level
            points.update(t for t, _ in r.noise_changes if t_from <= t <= t_until)
        levels = {f.order: self._frame_levels(f, r) for f in frames}
        segments = []
        for t in sorted(p for p in points if t_from <= p <= t_until):
            on = [f for f in frames if self._carrier_from(f) <= t < f.t_end]
            if on:
                level = MARK
                for f in on:
                    if t >= f.t_start:
                        i = min(int((t - f.t_start) // self._bit), len(levels[f.order]) - 1)
                        while i + 1 < len(levels[f.order]) and round(f.t_start + (i + 1) * self._bit) <= t:
                            i += 1  # rounding of bit edges to whole ns
                        level &= levels[f.order][i]
            else:
                level = idle if noise_at is None else noise_at(t)
            segments.append((t, level))
        first = segments[0][1] if segments else MARK
        return line_from_levels(first, segments)

    def _frame_levels(self, frame, r: _Receiver) -> list[int]:
        """The frame's bits as receiver r gets them: its bit errors flipped (drawn once per frame and receiver)."""
        key = (frame.order, r.node_id)
        bits = self._errors.get(key)
        if bits is None:
            n_bits = len(frame.data) * CHAR_BITS
            errors = () if self._error_free else r.channel.error_positions(frame.t_start, n_bits)
            self.bit_errors += len(errors)
            bits = []
            for byte in frame.data:
                bits += _CHAR_BITS[byte]
            for pos in errors:
                bits[pos] ^= 1
            self._errors[key] = bits
        return bits

    # ------------------------------------------------------------------ decoding and delivery
    def advance(self, until_ns: int) -> None:
        super().advance(until_ns)  # delivers at every frame end (_deliver below)
        self._decode_all(until_ns)  # and whatever the receivers have framed since (noise in silence)
        horizon = until_ns - KEEP_AIR_NS
        if self._air and self._air[0].t_end < horizon:
            self._air = [f for f in self._air if f.t_end >= horizon]
            self._errors = {k: v for k, v in self._errors.items() if k[0] >= self._air[0].order} if self._air else {}

    def _deliver(self, frame) -> None:
        self._heard = {} if self.on_frame is not None else None
        self._decode_all(frame.t_end)  # its last stop bit was sampled half a bit before its end
        if self._heard is not None:  # the recording's frame channel: one entry per frame, with who framed it how
            heard, faults = self._heard.get(frame.order, ([], []))
            self.on_frame(frame.sender, frame.t_start, frame.t_end, frame.data, heard, faults)
            self._heard = None

    def _decode_all(self, t_until: int) -> None:
        for r in list(self._rx.values()):
            self._decode(r, t_until)

    def _decode(self, r: _Receiver, t_until: int) -> None:
        """Run r's UART up to t_until, blind from each of its own transmissions' key-up to its end plus the settling."""
        t = max(r.hunt_from, r.node.deaf_until_ns)
        node = r.node_id
        if self._tx_until.get(node, -1) + self._settle_ns > t:
            blind = sorted((f.t_start - self._lead_ns, f.t_end + self._settle_ns) for f in self._air
                           if f.sender == node and f.t_end + self._settle_ns > t)
        else:
            blind = []
        for key_up, seeing_again in blind:
            if key_up >= t_until:
                break
            if t < key_up:
                self._decode_span(r, t, key_up)  # a character cut by our own key-up is lost
            t = max(t, seeing_again)
            r.hunt_from = max(r.hunt_from, t)
        if t < t_until:
            self._decode_span(r, t, t_until)

    def _decode_span(self, r: _Receiver, t_from: int, t_until: int) -> None:
        frames = self._frames_on(r, t_from, t_until)
        if not frames and self._idle == "mark":
            r.hunt_from = max(r.hunt_from, t_until - 1)  # a quiet line: nothing to frame (an edge at t_until is next)
            return
        line = self._line(r, t_from, t_until, frames)
        chars, resume = receive(line, t_from, t_until, self._bit)
        r.hunt_from = max(r.hunt_from, round(resume))
        if chars:
            self._hand_over(r, chars, frames)

    def _hand_over(self, r: _Receiver, chars, frames) -> None:
        """Group the characters by the transmission on air at their start edge and give them to the node."""
        groups: list[tuple[object, list]] = []
        for c in chars:
            owner = next((f for f in frames if f.t_start - self._bit <= c.t_edge_ns < f.t_end), None)
            if groups and owner is not None and groups[-1][0] is owner:
                groups[-1][1].append(c)
            else:
                groups.append((owner, [c]))
        for owner, cs in groups:
            if r.node.deaf_until_ns > cs[0].t_edge_ns:
                continue  # switched off meanwhile (SPEC 5.6): a reply to an earlier group turned it off
            data = bytes(c.byte if c.framing_ok else FRAMING_ERROR_BYTE for c in cs)
            self.framing_errors += sum(not c.framing_ok for c in cs)
            t_start = cs[0].t_edge_ns
            t_end = round(cs[-1].t_edge_ns + CHAR_BITS * self._bit)
            if owner is not None and t_start == owner.t_start and len(data) == len(owner.data):
                t_end = owner.t_end  # framed as sent: the frame model's (once-rounded) end
            sent = owner.data if owner is not None else b""
            fault = ""
            if owner is None or data != sent or t_start != owner.t_start:
                fault = "framing" if owner is None or len(data) != len(sent) or t_start != owner.t_start else "bit_errors"
                self.misframed += owner is not None and fault == "framing"
            if owner is not None and owner.overlaps:
                fault = "collision" + ("+" + fault if fault else "")
            if self.on_delivery is not None:
                self.on_delivery(Delivery(owner.sender if owner else -1, r.node_id, t_start, t_end, sent, data, fault))
            if self._heard is not None and owner is not None:
                heard, faults = self._heard.setdefault(owner.order, ([], []))
                heard.append(r.node_id)
                if fault:
                    faults.append((r.node_id, fault, data))
            replies = r.node.deliver(data, t_start, t_end, fault)
            if replies:
                for tx in replies:
                    # characters framed in silence are handed over at the next frame's end or advance(): a reply to
                    # them cannot go out before the medium's time
                    self.transmit(r.node_id, tx.data, max(tx.t_start_ns, self.now_ns))


def make_radio(params: ProtocolParams, channel: ChannelParams, seed: int) -> VirtualRadio:
    """The virtual radio the configuration asks for: frame-level (default) or bit-level (`[link] phy`)."""
    return (BitLevelRadio if channel.phy == "bits" else VirtualRadio)(params, channel, seed)
