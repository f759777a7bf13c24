"""The virtual radio (legnet.links.radio) against SPEC section 10 and the coding clauses it exercises (SPEC 3.1, 3.4, 3.6).

Everything is sans-I/O: frames are put on the medium at integer-ns times chosen here and ``advance(t)`` runs it.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import SlaveFirmware
from legnet.links.base import SlaveRadioNode, VirtualRadioPort
from legnet.links.radio import (
    COLLISION_BYTE,
    FRAMING_ERROR_BYTE,
    ChannelParams,
    Delivery,
    GilbertElliottChannel,
    VirtualRadio,
    apply_bit_errors,
)
from protocol.coding import CHAR_BITS, DATA_CODEWORDS, USED_CODEWORDS, Control, lookup_symbol, undetected_symbol_error_probability
from protocol.frames import SampleStatus, decode_sample, encode_sync
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

P = ProtocolParams()
CHAR = P.airtime_ns(1)  # 200 us at 50 kbaud
assert CHAR == 200_000


class Rec:
    """A recording node: hears everything not excluded by the medium, never answers (unless given replies)."""

    def __init__(self, deaf_until_ns: int = 0):
        self.deaf_until_ns = deaf_until_ns
        self.got: list[tuple[bytes, int, int, str]] = []
        self.replies: list = []

    def deliver(self, data, t_start, t_end, fault):
        self.got.append((data, t_start, t_end, fault))
        out, self.replies = self.replies, []
        return out or None


@dataclass
class Tx:
    t_start_ns: int
    data: bytes


def radio_with(n_nodes=3, params=P, channel=ChannelParams(), seed=0):
    r = VirtualRadio(params, channel, seed)
    nodes = [Rec() for _ in range(n_nodes)]
    for i, n in enumerate(nodes):
        r.attach(i, n)
    return r, nodes


# ---------------------------------------------------------------- SPEC 10 / 3.1: airtime and delivery


@pytest.mark.parametrize("baud", [2_500, 10_000, 20_000, 50_000, 100_000, 1_000_000])
@pytest.mark.parametrize("n_chars", [1, 4, 37])
def test_airtime_and_delivery_at_frame_end(baud, n_chars):
    """SPEC 3.1/10: airtime = chars x 10 / baud; delivered whole at its end, not before, to all but the sender."""
    params = ProtocolParams(baud=baud, cycle_hz=1)
    r, nodes = radio_with(4, params)
    start = 123_456_789
    data = bytes(DATA_CODEWORDS[i % 64] for i in range(n_chars))
    frame = r.transmit(1, data, start)
    end = start + n_chars * CHAR_BITS * 10**9 // baud
    assert (n_chars * CHAR_BITS * 10**9) % baud == 0  # these bauds divide exactly
    assert frame.t_end == end
    r.advance(end - 1)
    assert all(n.got == [] for n in nodes)
    r.advance(end)
    for i, n in enumerate(nodes):
        assert n.got == ([] if i == 1 else [(data, start, end, "")])
    assert r.frames_sent == 1 and r.collisions == 0


@pytest.mark.parametrize("baud", [1_200, 9_600, 115_200])
def test_airtime_rounded_once_for_non_integer_character_times(baud):
    """SPEC 10: a frame of n characters lasts round(n * 10 * 1e9 / baud) ns, the schedule's airtime_ns(n)."""
    params = ProtocolParams(baud=baud, cycle_hz=1)
    r, _ = radio_with(2, params)
    frame = r.transmit(0, bytes(100), 0)
    assert frame.t_end == params.airtime_ns(100) == round(100 * CHAR_BITS * 10**9 / baud)


def test_frames_delivered_in_end_order_and_advance_moves_time():
    """SPEC 10: frames are delivered at their ends, in order of end; advance(t) moves the medium's time to t."""
    r, nodes = radio_with(3)
    r.transmit(0, bytes([0x0F] * 5), 0)  # ends 1000 us
    r.transmit(1, bytes([0x17]), 2_000_000)  # ends 2200 us
    r.advance(1_500_000)
    assert [g[2] for g in nodes[2].got] == [1_000_000]
    assert r.now_ns == 1_500_000
    r.advance(10_000_000)
    assert [g[2] for g in nodes[2].got] == [1_000_000, 2_200_000]
    assert r.now_ns == 10_000_000


def test_replies_returned_by_deliver_go_on_air():
    """SPEC 10: what a node returns from deliver() is transmitted by that node and heard by the others."""
    r, nodes = radio_with(3)
    nodes[1].replies = [Tx(1_000_000, bytes([0x1B])), Tx(1_500_000, bytes([0x1D, 0x1E]))]
    r.transmit(0, bytes([0x0F] * 4), 0)
    r.advance(5_000_000)
    assert nodes[2].got == [
        (bytes([0x0F] * 4), 0, 800_000, ""),
        (bytes([0x1B]), 1_000_000, 1_200_000, ""),
        (bytes([0x1D, 0x1E]), 1_500_000, 1_900_000, ""),
    ]
    assert [g[0] for g in nodes[0].got] == [bytes([0x1B]), bytes([0x1D, 0x1E])]
    assert len(nodes[1].got) == 1  # not its own replies
    assert r.frames_sent == 3


def test_transmit_in_the_past_raises():
    """SPEC 10 (model invariant): a transmission may not start before the medium's current time."""
    r, _ = radio_with(2)
    r.advance(1_000_000)
    with pytest.raises(ValueError):
        r.transmit(0, b"\x0f", 999_999)
    r.transmit(0, b"\x0f", 1_000_000)  # now is fine
    r.advance(5_000_000)  # the frame ended at 1.2 ms; time is now 5 ms
    with pytest.raises(ValueError):
        r.transmit(1, b"\x0f", 4_000_000)
    # a node answering a frame cannot start its reply before that frame ended (delivery time is the frame's end)
    r2, nodes = radio_with(3)
    nodes[1].replies = [Tx(700_000, b"\x17")]
    r2.transmit(0, bytes([0x0F] * 4), 0)  # ends at 800 us
    with pytest.raises(ValueError):
        r2.advance(10_000_000)


# ---------------------------------------------------------------- half duplex and collisions


def test_half_duplex_transmitter_does_not_hear_overlapping_frame():
    """SPEC 10: a node transmitting while a frame is on air does not receive that frame (nor its own)."""
    r, nodes = radio_with(4)
    a = bytes([0x0F] * 10)  # 0 .. 2 ms
    b = bytes([0x17])  # 1.9 .. 2.1 ms, overlaps a's last character
    r.transmit(0, a, 0)
    r.transmit(1, b, 1_900_000)
    r.advance(10_000_000)
    assert [g[0] for g in nodes[0].got] == []  # 0 hears neither its own a nor b (it was on air during b)
    assert [g[0] for g in nodes[1].got] == []  # 1 was transmitting during a; b is its own
    for n in nodes[2:]:
        assert len(n.got) == 2 and all(g[3] == "collision" for g in n.got)


def test_collision_overlapping_characters_become_0xff():
    """SPEC 10: overlapping characters arrive as 0xff (a code violation) at third parties, the rest intact."""
    r, nodes = radio_with(3)
    a = bytes([0x0F, 0x17, 0x1B, 0x1D])  # 0 .. 800 us
    b = bytes([0x27, 0x2B, 0x2D, 0x2E])  # 500 .. 1300 us: overlap 500 .. 800 us
    r.transmit(0, a, 0)
    r.transmit(1, b, 500_000)
    r.advance(2_000_000)
    got = {g[1]: g for g in nodes[2].got}
    assert got[0] == (bytes([0x0F, 0x17, 0xFF, 0xFF]), 0, 800_000, "collision")  # a's chars 2, 3 overlap b
    assert got[500_000] == (bytes([0xFF, 0xFF, 0x2D, 0x2E]), 500_000, 1_300_000, "collision")  # b's 0, 1 overlap a
    assert r.collisions == 1
    assert lookup_symbol(COLLISION_BYTE) is None


def test_collision_partial_character_overlap_and_containment():
    """SPEC 10: a character touched by any overlap is hit; a frame inside another hits only the covered characters."""
    r, nodes = radio_with(3)
    a = bytes([0x0F] * 6)  # 0 .. 1200 us
    b = bytes([0x17, 0x1B])  # 450 .. 850 us: touches a's characters 2, 3, 4
    r.transmit(0, a, 0)
    r.transmit(1, b, 450_000)
    r.advance(2_000_000)
    got = {g[1]: g[0] for g in nodes[2].got}
    assert got[0] == bytes([0x0F, 0x0F, 0xFF, 0xFF, 0xFF, 0x0F])
    assert got[450_000] == bytes([0xFF, 0xFF])
    assert nodes[0].got == [] and nodes[1].got == []  # half duplex: neither transmitter hears the other


def test_three_way_collision_counts_pairs():
    """SPEC 10: every overlapping pair is a collision; each frame loses the characters any other one overlapped."""
    r, nodes = radio_with(4)
    r.transmit(0, bytes([0x0F] * 4), 0)  # 0 .. 800
    r.transmit(1, bytes([0x17] * 2), 100_000)  # 100 .. 500: overlaps 0
    r.transmit(2, bytes([0x1B] * 2), 700_000)  # 700 .. 1100: overlaps 0, not 1
    r.advance(5_000_000)
    assert r.collisions == 2
    got = {g[1]: g[0] for g in nodes[3].got}
    assert got[0] == bytes([0xFF, 0xFF, 0xFF, 0xFF])
    assert got[100_000] == bytes([0xFF, 0xFF])
    assert got[700_000] == bytes([0xFF, 0x1B])
    # node 1 transmitted during frame 0 only: it hears frame 2 (no overlap with its own), not frame 0
    assert [g[1] for g in nodes[1].got] == [700_000]
    assert [g[1] for g in nodes[2].got] == [100_000]


def test_back_to_back_frames_do_not_collide():
    """SPEC 10: a frame starting exactly when another ends does not overlap it; the first sender hears the second."""
    r, nodes = radio_with(3)
    r.transmit(0, bytes([0x0F] * 4), 0)
    r.transmit(1, bytes([0x17] * 2), 800_000)
    r.advance(5_000_000)
    assert r.collisions == 0
    assert nodes[2].got == [(bytes([0x0F] * 4), 0, 800_000, ""), (bytes([0x17] * 2), 800_000, 1_200_000, "")]
    assert nodes[0].got == [(bytes([0x17] * 2), 800_000, 1_200_000, "")]
    assert nodes[1].got == [(bytes([0x0F] * 4), 0, 800_000, "")]


# ---------------------------------------------------------------- deaf_until_ns and on_delivery


def test_deaf_until_blocks_frames_starting_before_it():
    """SPEC 5.6/10: frames starting before a node's deaf_until_ns are not delivered to it; at or after it they are."""
    r = VirtualRadio(P)
    deaf, awake = Rec(deaf_until_ns=1_000_000), Rec()
    r.attach(1, deaf)
    r.attach(2, awake)
    r.transmit(0, bytes([0x0F] * 10), 0)  # starts before, ends after deaf_until: not heard
    r.transmit(3, bytes([0x17]), 2_000_000)  # starts after deaf_until: heard
    r.advance(3_000_000)
    r.transmit(3, bytes([0x1B]), 3_000_000)
    deaf.deaf_until_ns = 3_000_000  # exactly at the start: heard
    r.advance(10_000_000)
    assert [g[1] for g in deaf.got] == [2_000_000, 3_000_000]
    assert [g[1] for g in awake.got] == [0, 2_000_000, 3_000_000]


def test_on_delivery_reports_each_receiver():
    """SPEC 10: on_delivery gets one Delivery per receiver with the sent and received bytes and the fault."""
    r, nodes = radio_with(4)
    log: list[Delivery] = []
    r.on_delivery = log.append
    a, b = bytes([0x0F, 0x17]), bytes([0x1B, 0x1D])
    r.transmit(0, a, 0)  # 0 .. 400
    r.transmit(1, b, 200_000)  # 200 .. 600: overlaps a's character 1
    r.transmit(2, a, 1_000_000)  # clean
    r.advance(5_000_000)
    by = {(d.sender, d.receiver): d for d in log}
    assert set(by) == {(0, 2), (0, 3), (1, 2), (1, 3), (2, 0), (2, 1), (2, 3)}
    assert by[(0, 3)] == Delivery(0, 3, 0, 400_000, a, bytes([0x0F, 0xFF]), "collision")
    assert by[(1, 2)] == Delivery(1, 2, 200_000, 600_000, b, bytes([0xFF, 0x1D]), "collision")
    assert by[(2, 0)] == Delivery(2, 0, 1_000_000, 1_400_000, a, a, "")
    # what the nodes got is what on_delivery said they got
    for d in log:
        assert (d.received, d.t_start_ns, d.t_end_ns, d.fault) in nodes[d.receiver].got


def test_on_delivery_marks_bit_errors():
    """SPEC 10: a delivery with bit errors is marked bit_errors (collision+bit_errors when both), sent kept intact."""
    r, _ = radio_with(3, channel=ChannelParams(ber=0.05), seed=3)
    log: list[Delivery] = []
    r.on_delivery = log.append
    t = 0
    for i in range(200):
        r.transmit(0, bytes([DATA_CODEWORDS[i % 64]] * 4), t)
        if i % 2:
            r.transmit(1, bytes([DATA_CODEWORDS[5]]), t + 100_000)
        t += 2_000_000
        r.advance(t)
    faults = {d.fault for d in log}
    assert faults == {"", "bit_errors", "collision", "collision+bit_errors"}
    for d in log:
        if d.fault in ("", "collision"):
            assert (d.received == d.sent) == (d.fault == "")
        if d.sender == 0:
            assert d.sent == bytes([d.sent[0]] * 4)


# ---------------------------------------------------------------- bit errors (SPEC 3.4, 10)


def test_apply_bit_errors_each_position():
    """SPEC 3.1/3.4/10: bit 0 (start) and 9 (stop) of a character give a framing error (0x00); bits 1..8 flip data
    bit 0..7 of that character and nothing else."""
    data = bytes([0x0F, 0x5A, 0xD8])
    assert apply_bit_errors(data, []) == data
    for ci in range(3):
        for bi in range(CHAR_BITS):
            out = apply_bit_errors(data, [ci * CHAR_BITS + bi])
            expected = bytearray(data)
            expected[ci] = FRAMING_ERROR_BYTE if bi in (0, 9) else data[ci] ^ (1 << (bi - 1))
            assert out == bytes(expected), (ci, bi)
    assert FRAMING_ERROR_BYTE not in USED_CODEWORDS


@settings(deadline=None)
@given(data=st.binary(min_size=1, max_size=12), seed=st.integers(0, 2**32))
def test_apply_bit_errors_property(data, seed):
    """SPEC 3.4/10: any set of error positions: a character with a start/stop hit is 0x00, else its data bits are
    XORed with exactly the hit bits; untouched characters are unchanged."""
    rng = random.Random(seed)
    n_bits = len(data) * CHAR_BITS
    positions = rng.sample(range(n_bits), rng.randint(0, min(n_bits, 15)))
    out = apply_bit_errors(data, positions)
    assert len(out) == len(data)
    for ci, byte in enumerate(data):
        hits = [p % CHAR_BITS for p in positions if p // CHAR_BITS == ci]
        if 0 in hits or 9 in hits:
            assert out[ci] == FRAMING_ERROR_BYTE
        else:
            mask = sum(1 << (b - 1) for b in hits)
            assert out[ci] == byte ^ mask


def test_bit_error_count_binomial():
    """SPEC 10: at BER p the radio's bit errors over 2e6 received bits are within 5 sigma of n p, and the delivered
    characters show them: corrupted characters and framing errors (start/stop hits) at their binomial rates."""
    p = 1e-3
    r = VirtualRadio(P, ChannelParams(ber=p), seed=11)
    sink = Rec()
    r.attach(1, sink)
    frame = bytes(DATA_CODEWORDS[i % 64] for i in range(250))
    n_frames = 800
    t = 0
    for _ in range(n_frames):
        f = r.transmit(0, frame, t)
        t = f.t_end + CHAR
        r.advance(t)
    n_bits = n_frames * len(frame) * CHAR_BITS
    assert n_bits == 2_000_000

    def within_5_sigma(observed, n, q):
        return abs(observed - n * q) <= 5 * math.sqrt(n * q * (1 - q))

    assert within_5_sigma(r.bit_errors, n_bits, p), r.bit_errors
    n_chars = n_frames * len(frame)
    changed = sum(a != b for got, *_ in sink.got for a, b in zip(got, frame))
    framing = sum(b == FRAMING_ERROR_BYTE for got, *_ in sink.got for b in got)
    assert within_5_sigma(changed, n_chars, 1 - (1 - p) ** CHAR_BITS), changed
    assert within_5_sigma(framing, n_chars, 1 - (1 - p) ** 2), framing
    assert sum(g[3] == "bit_errors" for g in sink.got) == sum(g[0] != frame for g in sink.got)


def test_symbol_level_undetected_error_rate_matches_formula():
    """SPEC 3.6: at BER 1e-2, the fraction of single data-symbol frames received as a *different valid data symbol*
    matches undetected_symbol_error_probability()["to_data"] within 4 sigma; likewise to_control."""
    ber = 1e-2
    expected = undetected_symbol_error_probability(ber)
    r = VirtualRadio(P, ChannelParams(ber=ber), seed=5)
    receivers = [Rec() for _ in range(3)]
    for i, n in enumerate(receivers):
        r.attach(i + 1, n)
    n_frames = 100_000
    t = 0
    for i in range(n_frames):
        r.transmit(0, bytes([DATA_CODEWORDS[i % 64]]), t)  # every data value equally often (the formula's average)
        t += CHAR
        r.advance(t)
    to_data = to_control = 0
    for n in receivers:
        assert len(n.got) == n_frames
        for i, (data, *_rest) in enumerate(n.got):
            sym = lookup_symbol(data[0])
            if isinstance(sym, Control):
                to_control += 1
            elif sym is not None and sym != i % 64:
                to_data += 1
    total = n_frames * len(receivers)
    for observed, q in ((to_data, expected["to_data"]), (to_control, expected["to_control"])):
        assert abs(observed - total * q) <= 4 * math.sqrt(total * q * (1 - q)), (observed, total * q)


# ---------------------------------------------------------------- Gilbert-Elliott bursts


@pytest.mark.parametrize(
    "frame_chars, gap_chars, total_bits",
    [(500, 0, 1_000_000), (500, 250, 1_000_000), (1, 100, 200_000)],
    ids=["continuous", "gaps", "sparse-1-char"],
)
def test_gilbert_elliott_long_run_error_rate(frame_chars, gap_chars, total_bits):
    """SPEC 10: with ber = 0 the long-run error rate is burst_ber * mean_bad / (mean_good + mean_bad), whether the
    receiver hears the medium continuously, in long frames with gaps, or in short frames far apart (20 ms, many
    sojourns): the states evolve in time, not in received bits."""
    cp = ChannelParams(ber=0.0, burst_ber=0.1, mean_good_ms=5.0, mean_bad_ms=0.5)
    r = VirtualRadio(P, cp, seed=2)
    r.attach(1, Rec())
    frame = bytes([0x0F] * frame_chars)
    t = bits = 0
    while bits < total_bits:  # continuous: 20 s on air, about 3600 bursts; sparse: 20000 frames 20 ms apart
        f = r.transmit(0, frame, t)
        r.advance(f.t_end)
        bits += len(frame) * CHAR_BITS
        t = f.t_end + gap_chars * CHAR
    expected = 0.1 * 0.5 / 5.5
    assert abs(r.bit_errors / bits - expected) < 0.15 * expected, r.bit_errors / bits


def test_gilbert_elliott_good_state_ber_adds():
    """SPEC 10: the good state has its own BER: long-run rate = ber * good share + burst_ber * bad share."""
    ch = GilbertElliottChannel(ChannelParams(ber=1e-3, burst_ber=0.05, mean_good_ms=4.0, mean_bad_ms=1.0), 20_000.0,
                               random.Random(4))
    n = 0
    for i in range(1000):  # 1000 frames of 1000 bits back to back: 20 s
        n += len(ch.error_positions(i * 20_000_000, 1000))
    expected = 1e-3 * 0.8 + 0.05 * 0.2
    assert abs(n / 1e6 - expected) < 0.15 * expected


def _error_times(channel_params, seed, n_frames=1000, bits=1000, bit_ns=20_000):
    ch = GilbertElliottChannel(channel_params, float(bit_ns), random.Random(seed))
    times = []
    for i in range(n_frames):
        t = i * bits * bit_ns
        positions = ch.error_positions(t, bits)
        assert positions == sorted(positions) and all(0 <= p < bits for p in positions)
        times += [t + p * bit_ns for p in positions]
    return times


def _close_fraction(times, within_ns=1_000_000):
    return sum(b - a <= within_ns for a, b in zip(times, times[1:])) / (len(times) - 1)


def test_gilbert_elliott_errors_come_in_bursts():
    """SPEC 10: bursty errors cluster: most errors follow another within 1 ms, unlike independent errors at the same
    average rate."""
    bursty = _error_times(ChannelParams(ber=0.0, burst_ber=0.1, mean_good_ms=20.0, mean_bad_ms=2.0), seed=1)
    rate = 0.1 * 2 / 22
    flat = _error_times(ChannelParams(ber=rate), seed=1)
    assert abs(len(bursty) / 1e6 - rate) < 0.2 * rate
    assert abs(len(flat) / 1e6 - rate) < 0.1 * rate
    assert _close_fraction(bursty) > 0.8
    assert _close_fraction(flat) < 0.5  # 1 - exp(-0.45) = 0.36 for independent errors
    # and the bad state's error rate inside a burst is burst_ber: median spacing about 1 / burst_ber bits
    gaps = sorted(b - a for a, b in zip(bursty, bursty[1:]))
    median_bits = gaps[len(gaps) // 2] / 20_000
    assert 3 <= median_bits <= 15


def _clusters(times, split_ns):
    """Runs of errors separated by more than split_ns: (first, last) times."""
    out = [[times[0], times[0]]]
    for t in times[1:]:
        if t - out[-1][1] > split_ns:
            out.append([t, t])
        else:
            out[-1][1] = t
    return out


def _mean_cv(xs):
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    return m, sd / m


def test_gilbert_elliott_sojourn_times_are_exponential_in_time():
    """SPEC 10: good and bad states last exponential times with the configured means, measured in time (also inside
    one long frame). At burst_ber = 0.5 the error clusters trace the bad periods closely."""
    cp = ChannelParams(ber=0.0, burst_ber=0.5, mean_good_ms=20.0, mean_bad_ms=2.0)
    times = _error_times(cp, seed=3, n_frames=1100, bits=1000)  # 22 s of continuous 20 ms frames
    clusters = _clusters(times, split_ns=500_000)
    assert len(clusters) > 700
    bad_mean, bad_cv = _mean_cv([b - a for a, b in clusters])
    good_mean, good_cv = _mean_cv([c[0] - p[1] for p, c in zip(clusters, clusters[1:])])
    assert abs(bad_mean - 2e6) < 0.15 * 2e6, bad_mean
    assert abs(good_mean - 20e6) < 0.15 * 20e6, good_mean
    assert 0.75 < bad_cv < 1.25 and 0.75 < good_cv < 1.25, (bad_cv, good_cv)  # exponential: CV = 1


def test_gilbert_elliott_disabled_when_mean_good_zero():
    """SPEC 10 / ChannelParams: mean_good_ms = 0 disables bursts: only the good-state BER applies."""
    r = VirtualRadio(P, ChannelParams(ber=0.0, burst_ber=0.5, mean_good_ms=0.0), seed=1)
    sink = Rec()
    r.attach(1, sink)
    for i in range(100):
        r.transmit(0, bytes([0x0F] * 50), i * 20_000_000)
        r.advance(i * 20_000_000 + 10_000_000)
    assert r.bit_errors == 0 and all(g[3] == "" for g in sink.got)


# ---------------------------------------------------------------- determinism


def _scenario(seed, receivers=(1, 2), channel=ChannelParams(ber=2e-3, burst_ber=0.1, mean_good_ms=3, mean_bad_ms=0.5)):
    r = VirtualRadio(P, channel, seed)
    for i in receivers:
        r.attach(i, Rec())
    log = []
    r.on_delivery = log.append
    t = 0
    for i in range(400):
        r.transmit(0, bytes(DATA_CODEWORDS[(i + j) % 64] for j in range(8)), t)
        if i % 7 == 0:
            r.transmit(9, bytes([0x0F]), t + 500_000)  # a collision now and then
        t += 3_000_000
        r.advance(t)
    return log


def test_same_seed_same_deliveries():
    """SPEC 10: every random decision comes from the run's seed: the same seed replays identically."""
    a, b = _scenario(7), _scenario(7)
    assert a == b
    assert any(d.fault.endswith("bit_errors") for d in a)  # the scenario does exercise errors


def test_different_seed_different_errors():
    """SPEC 10: another seed draws other error positions."""
    a, b = _scenario(7), _scenario(8)
    assert [d.received for d in a] != [d.received for d in b]
    assert [(d.sender, d.receiver, d.t_start_ns, d.sent) for d in a] == [(d.sender, d.receiver, d.t_start_ns, d.sent)
                                                                         for d in b]


def test_receivers_have_independent_streams():
    """SPEC 10: a channel per receiver: receivers see different errors, and one receiver's stream does not depend
    on which other receivers are attached."""
    both = _scenario(7, receivers=(2, 1))  # node 1 attached second here, first or alone below
    r1 = [d.received for d in both if d.receiver == 1]
    r2 = [d.received for d in both if d.receiver == 2]
    assert r1 != r2
    assert r1 == [d.received for d in _scenario(7, receivers=(1,))]
    assert r1 == [d.received for d in _scenario(7, receivers=(1, 2)) if d.receiver == 1]
    assert r2 == [d.received for d in _scenario(7, receivers=(2,))]


# ---------------------------------------------------------------- slaves on the radio (SPEC 5.6, 10)


class SpyFirmware:
    """Wraps a SlaveFirmware to record what reached its receiver."""

    def __init__(self, fw):
        self.fw = fw
        self.heard: list[tuple[bytes, int]] = []

    def receive(self, data, t_end_ns):
        self.heard.append((data, t_end_ns))
        return self.fw.receive(data, t_end_ns)

    @property
    def deaf_until_ns(self):
        return self.fw.deaf_until_ns


def test_slaves_on_radio_answer_in_slots_and_never_hear_each_other():
    """SPEC 5.3/5.6/10: six slaves on the radio answer in their slots without collisions; each slave hears only the
    sync frames (its receiver is off while the others reply)."""
    sch = CycleSchedule(P)
    r = VirtualRadio(P, ChannelParams(), seed=0)
    master = VirtualRadioPort(r)
    spies = []
    for a in range(P.n_slaves):
        adc = AdcModel(AdcParams(noise_ue_rms=0), P.sample_bits, random.Random(a))

        class Strain:
            def __init__(self, ue):
                self.ue = ue

            def strain_ue(self, t_ns):
                return self.ue

        fw = SlaveFirmware(a, P, Strain(24.0 * a), adc)
        spy = SpyFirmware(fw)
        spies.append(spy)
        r.attach(a, SlaveRadioNode(spy))
    T0 = 30_000_000  # after the lead-in (the medium's time starts at 0)
    from protocol.identity import LOCK_SYNCS

    for k in range(1 - LOCK_SYNCS, 20):  # cycles before 0: the lead-in the slaves lock on, unanswered (SPEC 5.9, 8.1)
        T = T0 + P.cycle_start_ns(k)
        master.send(encode_sync(k, None), T)
        frames = master.receive(T + sch.collect_ns)
        if k < 0:
            assert frames == []
            continue
        assert len(frames) == P.n_slaves
        for a, f in enumerate(sorted(frames, key=lambda f: f.t_start_ns)):
            assert f.fault == ""
            assert f.t_start_ns - T == sch.slots[a].start_ns
            assert decode_sample(f.data) == (SampleStatus.OK, 4 + a)
    assert r.collisions == 0
    for spy in spies:
        assert len(spy.heard) == 20 + LOCK_SYNCS - 1 and all(len(d) == P.sync_chars and d[1] == int(Control.SYNC) for d, _ in spy.heard)
