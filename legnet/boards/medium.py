"""One emulated radio medium for firmware boards on one emulated time line (docs/hil.md "The radio medium").

Sans-I/O: the lock-step driver (legnet/boards/avr_network.py) feeds it every frame a board sent, stamped with its
first-bit time (``transmit``), and asks it before each step what every receiver hears (``deliveries``). The model is
the Python radio's (legnet/links/radio.py, SPEC 10) at character resolution:

* a frame is characters of CHAR_BITS bits each, character i on air from ``t_start + i * char_ns`` for ``char_ns``;
  its transmitter is keyed from ``keyup_lead_us`` (ChannelParams, SPEC 5.3 TX_KEYUP_US) before the first bit to the
  end of the last stop bit, and hears nothing meanwhile (half duplex, SPEC 1.4);
* a character that overlaps (strictly) the keyed interval of another transmitter is lost at every receiver;
  characters of different transmitters that overlap one another are one garbled stretch, heard as COLLISION_BYTE
  characters (radio.py: OOK carriers add, overlapped bits read as marks; no codeword) from its first start bit, one
  per character time it lasts (``deliveries``);
* bit errors come from one Gilbert-Elliott channel per receiver (radio.GilbertElliottChannel, seeded
  ``f"{seed}/rx{node}"`` as the Python radio seeds it), drawn per character in time order: a hit start or stop bit
  is a framing error (FRAMING_ERROR_BYTE), a hit data bit flips it (radio.apply_bit_errors).

A character is decided as late as its receivers allow: when the driver asks for the deliveries due before a horizon,
every character whose stop-bit vote (9.5 bit times after its first bit, when a USART raises receive-complete) falls
before the horizon is decided with the transmissions known then. A transmission reported after a character it
overlaps was decided is counted in ``late_overlaps`` (that character got through; the other is lost): the driver's
step bounds how often (docs/hil.md).
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from legnet.links.radio import COLLISION_BYTE, ChannelParams, GilbertElliottChannel, apply_bit_errors
from protocol.coding import CHAR_BITS
from protocol.params import ProtocolParams


@dataclass
class _Char:
    sender: int
    t0: int
    byte: int
    frame: int  # index of its transmission
    index: int = 0  # its place in the frame
    delivered: bool = False


@dataclass
class MediumCounters:
    frames: int = 0
    chars: int = 0
    collided_chars: int = 0  # transmitted characters lost to an overlap
    collided_frames: int = 0  # transmissions with at least one lost character
    collisions: int = 0  # pairs of overlapping transmissions
    bit_errors: int = 0  # bits flipped at receivers
    deliveries: int = 0  # character deliveries (one per receiver and character)
    late_overlaps: int = 0  # overlaps found after a character they hit was decided
    deaf_chars: int = 0  # characters a receiver missed because it was keyed itself

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class _Tx:
    sender: int
    key_on: int
    key_off: int
    t_start: int = 0
    data: bytes = b""
    collided: bool = False
    hits: set = field(default_factory=set)  # indices of transmissions it overlapped
    undecided: int = 0  # characters not yet decided
    heard: dict = field(default_factory=dict)  # node -> bytearray: what each receiver got of each character
    bit_errors: set = field(default_factory=set)  # receivers that got a bit error in it


@dataclass(frozen=True)
class FrameReport:
    """One transmission once all its characters are decided (the recording's frame channel, as the Python radio's
    on_frame gives it): who heard it, and for each receiver that got it changed, the fault and what it got."""

    sender: int
    t_start_ns: int
    t_end_ns: int
    sent: bytes
    receivers: tuple
    faults: tuple  # (receiver, "collision" | "bit_errors" | "collision+bit_errors", received bytes)


class RadioMedium:
    """Nodes are small ints (slave addresses; the driver picks one for the master). ``transmit`` then
    ``deliveries(horizon)`` -> [(receiver, first-bit ns, bytes)], runs of consecutive characters merged."""

    def __init__(self, params: ProtocolParams, channel: ChannelParams = ChannelParams(), seed: int = 0,
                 nodes=()):
        self.params = params
        self.channel_params = channel
        bit_ns = float(params.bit_ns)
        self.char_ns = round(CHAR_BITS * bit_ns)
        self.vote_ns = round((CHAR_BITS - 0.5) * bit_ns)
        self.keyup_ns = round(channel.keyup_lead_us * 1000)
        self._bit_ns = bit_ns
        self._seed = seed
        self.nodes: list[int] = []
        self.channels: dict[int, GilbertElliottChannel] = {}
        self._pending: list[_Char] = []
        self._txs: dict[int, _Tx] = {}
        self._n_tx = 0
        self.counters = MediumCounters()
        self.reports: list[FrameReport] | None = None  # a list: a FrameReport per transmission once decided
        for n in nodes:
            self.attach(n)

    def attach(self, node: int) -> None:
        if node in self.channels:
            raise ValueError(f"node {node} already attached")
        self.nodes.append(node)
        self.channels[node] = GilbertElliottChannel(self.channel_params, self._bit_ns,
                                                    random.Random(f"{self._seed}/rx{node}"))

    def transmit(self, sender: int, t_start_ns: int, data: bytes) -> None:
        """A frame ``sender`` sent, first bit at ``t_start_ns``."""
        if sender not in self.channels or not data:
            raise ValueError(f"transmit from unknown node {sender}" if data else "empty frame")
        c = self.counters
        index = self._n_tx
        self._n_tx += 1
        tx = _Tx(sender, t_start_ns - self.keyup_ns, t_start_ns + len(data) * self.char_ns, t_start_ns, bytes(data),
                 undecided=len(data))
        for j, other in self._txs.items():
            if other.sender != sender and other.key_on < tx.key_off and tx.key_on < other.key_off:
                c.collisions += 1
                tx.hits.add(j)
                other.hits.add(index)
        self._txs[index] = tx
        c.frames += 1
        c.chars += len(data)
        for i, b in enumerate(data):
            self._pending.append(_Char(sender, t_start_ns + i * self.char_ns, b, index, i))
        for ch in self._pending:  # characters of others already decided that this one overlaps
            if ch.delivered and ch.sender != sender and ch.t0 < tx.key_off and tx.key_on < ch.t0 + self.char_ns:
                c.late_overlaps += 1

    def _overlapped(self, ch: _Char) -> bool:
        end = ch.t0 + self.char_ns
        for j in self._txs[ch.frame].hits:
            other = self._txs.get(j)
            if other is not None and other.key_on < end and ch.t0 < other.key_off:
                return True
        return False

    def _keyed(self, node: int, t0: int, t1: int) -> bool:
        return any(tx.sender == node and tx.key_on < t1 and t0 < tx.key_off for tx in self._txs.values())

    def _cluster(self, first: _Char) -> list[_Char]:
        """The undecided characters whose on-air intervals overlap ``first``'s, transitively (one garbled stretch of
        the medium)."""
        members, frontier = [first], [first]
        rest = [ch for ch in self._pending if not ch.delivered and ch is not first]
        while frontier:
            a = frontier.pop()
            near = [ch for ch in rest
                    if ch.sender != a.sender and ch.t0 < a.t0 + self.char_ns and a.t0 < ch.t0 + self.char_ns]
            for ch in near:
                rest.remove(ch)
                members.append(ch)
                frontier.append(ch)
        return members

    def deliveries(self, horizon_ns: int) -> list[tuple[int, int, bytes]]:
        """Decide every character whose stop-bit vote is before ``horizon_ns`` (the next step's end): what each
        receiver hears, as (receiver, first-bit ns, bytes) in time order, consecutive characters of one frame joined.
        Characters of different transmitters that overlap reach a receiver as one garbled stretch: COLLISION_BYTE
        characters from the earliest first bit, one for every character time the stretch lasts (a new start bit is
        seen only if more than one bit of it is left after a stop bit)."""
        due = sorted((ch for ch in self._pending if not ch.delivered and ch.t0 + self.vote_ns <= horizon_ns),
                     key=lambda ch: (ch.t0, ch.sender))
        c = self.counters
        runs: dict[int, list] = {}
        out: list[list] = []
        bit = self._bit_ns

        reports = self.reports

        def hear(sender, t0, byte, key, ch=None):
            sent = bytes([byte])
            tx = self._txs[ch.frame] if reports is not None and ch is not None else None
            for node in self.nodes:
                if node == sender:
                    continue
                if self._keyed(node, t0, t0 + self.char_ns):
                    c.deaf_chars += 1
                    continue
                errors = self.channels[node].error_positions(t0, CHAR_BITS)
                heard = sent
                if errors:
                    c.bit_errors += len(errors)
                    heard = apply_bit_errors(sent, errors)
                    if tx is not None:
                        tx.bit_errors.add(node)
                if tx is not None:
                    tx.heard.setdefault(node, bytearray(tx.data))[ch.index] = heard[0]
                c.deliveries += 1
                run = runs.get(node)
                if run is not None and run[3] == key and run[1] + len(run[2]) * self.char_ns == t0:
                    run[2] += heard
                else:
                    run = [node, t0, bytearray(heard), key]
                    runs[node] = run
                    out.append(run)

        for ch in due:
            if ch.delivered:
                continue  # decided with an earlier character's garbled stretch
            if not self._overlapped(ch):
                ch.delivered = True
                hear(ch.sender, ch.t0, ch.byte, ch.frame, ch)
                self._decided(ch)
                continue
            members = self._cluster(ch)
            for m in members:
                m.delivered = True
                c.collided_chars += 1
                tx = self._txs[m.frame]
                if not tx.collided:
                    tx.collided = True
                    c.collided_frames += 1
                if reports is not None:  # the recording: every receiver not keyed meanwhile got this character lost
                    for node in self.nodes:
                        if node != m.sender and not self._keyed(node, m.t0, m.t0 + self.char_ns):
                            tx.heard.setdefault(node, bytearray(tx.data))[m.index] = COLLISION_BYTE
                self._decided(m)
            t0 = min(m.t0 for m in members)
            span = max(m.t0 for m in members) + self.char_ns - t0
            n = max(1, math.ceil((span - bit) / self.char_ns))
            key = ("garbled", t0)
            for k in range(n):
                hear(None, t0 + k * self.char_ns, COLLISION_BYTE, key)
        self._prune(horizon_ns)
        return [(node, t0, bytes(data)) for node, t0, data, _ in out]

    def _decided(self, ch: _Char) -> None:
        tx = self._txs[ch.frame]
        tx.undecided -= 1
        if tx.undecided or self.reports is None:
            return
        receivers = tuple(n for n in self.nodes if n in tx.heard)
        faults = []
        for n in receivers:
            got = bytes(tx.heard[n])
            if got != tx.data or n in tx.bit_errors:
                kind = "collision" if tx.collided else ""
                if n in tx.bit_errors:
                    kind = f"{kind}+bit_errors" if kind else "bit_errors"
                faults.append((n, kind, got))
        self.reports.append(FrameReport(tx.sender, tx.t_start, tx.key_off, tx.data, receivers, tuple(faults)))

    def _prune(self, horizon_ns: int) -> None:
        """Forget what can no longer overlap anything undecided."""
        keep_from = min((ch.t0 for ch in self._pending if not ch.delivered), default=horizon_ns) - 2 * self.char_ns
        self._pending = [ch for ch in self._pending if not ch.delivered or ch.t0 + self.char_ns > keep_from]
        for j in [j for j, tx in self._txs.items() if tx.key_off < keep_from]:
            del self._txs[j]
