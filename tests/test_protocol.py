"""The pure protocol layer: line code, frames, management messages, schedule (SPEC sections 3-7)."""
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.coding import (
    CHAR_BITS,
    DATA_CODEWORDS,
    PREAMBLE_BYTE,
    USED_CODEWORDS,
    Control,
    air_bits,
    code_properties,
    decode_symbol,
    encode_data,
    undetected_symbol_error_probability,
)
from protocol.errors import ProtocolError
from protocol.frames import (
    SampleStatus,
    decode_mgmt_reply,
    decode_sample,
    decode_sync,
    encode_mgmt_reply,
    encode_sample,
    encode_sync,
    pattern_mode_value,
)
from protocol.mgmt import BROADCAST, Op, Request, RequestAssembler, Response, Status, crc12, parse_request, parse_response
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

SPEC = (Path(__file__).parent.parent / "protocol" / "SPEC.md").read_text()


# ---------------------------------------------------------------- SPEC 3: line code


def test_code_is_the_70_weight4_words_split_64_plus_6():
    """SPEC 3.2-3.3: 64 data + 6 control symbols, all weight 4, all distinct; PRE (1.1) is the codeword 0xf0."""
    assert len(set(USED_CODEWORDS)) == 70
    assert all(bin(w).count("1") == 4 for w in USED_CODEWORDS)
    assert len(DATA_CODEWORDS) == 64 and list(DATA_CODEWORDS) == sorted(DATA_CODEWORDS)
    assert PREAMBLE_BYTE in USED_CODEWORDS
    # SPEC 4.1: 0 0000 1111 1 on air, its only falling edge its own start bit
    assert air_bits(PREAMBLE_BYTE) == [0] * 5 + [1] * 5


def test_spec_lists_the_codewords_the_code_uses():
    """SPEC 3.2/3.3 tables are the code's tables."""
    block = re.search(r"```\n([0-9a-f \n]+)```", SPEC).group(1).split()
    assert [int(x, 16) for x in block] == list(DATA_CODEWORDS)
    for c in Control:
        assert re.search(rf"\| {c.name} \| 0x{int(c):02x} \|", SPEC), c.name


def test_dc_balance_bounds():
    """SPEC 3.5: every character is balanced; run and disparity bounds as stated."""
    for w in USED_CODEWORDS:
        assert sum(air_bits(w)) == CHAR_BITS // 2
    props = code_properties()
    assert props == {"max_run_data_bits": 4, "max_disparity_data": 4, "max_run_all_bits": 5, "max_disparity_all": 5}


@given(st.integers(0, 63))
def test_data_symbol_round_trip(v):
    assert decode_symbol(encode_data(v)) == v


@given(st.integers(0, 255), st.integers(1, 255))
def test_every_weight_changing_error_is_detected(byte, error):
    """SPEC 3.4: a codeword hit by an error that changes its weight (every odd-weight pattern) is never a codeword."""
    if byte not in USED_CODEWORDS:
        return
    received = byte ^ error
    if bin(received).count("1") != 4:
        with pytest.raises(ProtocolError):
            decode_symbol(received)
    if bin(error).count("1") % 2:
        with pytest.raises(ProtocolError):
            decode_symbol(received)


def test_undetected_probability_formula():
    """SPEC 3.6: the exact probability and its small-p form 14.875 p^2, and the table in SPEC."""
    for p in (1e-6, 1e-5):
        assert undetected_symbol_error_probability(p)["to_data"] == pytest.approx(14.875 * p**2, rel=1e-3)
    # brute force at a large p, independently: enumerate all 2^10 patterns over the whole character
    p = 0.05
    total = 0.0
    data = set(DATA_CODEWORDS)
    for w in DATA_CODEWORDS:
        for e in range(1, 1 << CHAR_BITS):
            if e & 1 or e & (1 << 9):  # start or stop bit hit: framing error
                continue
            r = w ^ ((e >> 1) & 0xFF)
            if r in data and r != w:
                k = bin(e).count("1")
                total += p**k * (1 - p) ** (CHAR_BITS - k)
    assert undetected_symbol_error_probability(p)["to_data"] == pytest.approx(total / 64, rel=1e-12)
    for ber, per_sample in (("1e-5", "1.487e-9"), ("1e-4", "1.486e-7"), ("1e-3", "1.476e-5"), ("1e-2", "1.373e-3")):
        row = re.search(rf"\| {ber} \| ([0-9.e-]+) \|", SPEC).group(1)
        assert row == per_sample
        assert float(row) == pytest.approx(undetected_symbol_error_probability(float(ber))["to_data"], rel=1e-3)



def test_undetected_probability_is_the_full_enumeration_bit_for_bit():
    """The sums add only the error patterns that give another codeword, in the order of the full enumeration of all 2^8
    patterns per data codeword: the same floats exactly (the run summary's expected figure keeps its digits)."""
    controls = {int(c) for c in Control}
    data = set(DATA_CODEWORDS)
    for ber in (0.0, -0.0, 0, 5e-324, 1e-9, 1e-6, 1e-4, 1e-3, 0.037, 0.25, 0.5):
        q = 1.0 - ber
        to_data = to_control = 0.0
        for w in DATA_CODEWORDS:
            for e in range(1, 256):
                k = bin(e).count("1")
                if k % 2:
                    continue
                p = ber**k * q ** (CHAR_BITS - k)
                if (w ^ e) in data:
                    to_data += p
                elif (w ^ e) in controls:
                    to_control += p
        assert undetected_symbol_error_probability(ber) == {"to_data": to_data / 64, "to_control": to_control / 64}

# ---------------------------------------------------------------- SPEC 4, 7: frames


@given(st.integers(0, 63), st.one_of(st.none(), st.integers(0, 63)), st.integers(0, 8))
def test_sync_round_trip(seq, mgmt, pre):
    data = encode_sync(seq, mgmt, pre)
    assert len(data) == pre + 3
    assert decode_sync(data, pre).seq == seq and decode_sync(data, pre).mgmt == mgmt


@given(st.integers(1, 12), st.data())
def test_sample_round_trip(bits, data):
    value = data.draw(st.integers(0, (1 << bits) - 1))
    assert decode_sample(encode_sample(value, SampleStatus.OK, bits), bits) == (SampleStatus.OK, value)
    for status in (SampleStatus.SAT_LOW, SampleStatus.SAT_HIGH, SampleStatus.ADC_FAULT, SampleStatus.NOT_CALIBRATED):
        assert decode_sample(encode_sample(None, status, bits), bits) == (status, None)


@given(st.binary(max_size=12), st.integers(1, 12))
def test_decoders_raise_only_protocol_error(data, bits):
    """SPEC 9.1: arbitrary bytes either decode or raise ProtocolError, never anything else."""
    for decode in (lambda: decode_sample(data, bits), lambda: decode_sync(data), lambda: decode_mgmt_reply(data)):
        try:
            decode()
        except ProtocolError as exc:
            assert exc.clause  # every error names its clause


def test_sample_encoder_rejects_out_of_range():
    """SPEC 7.1, 7.2."""
    with pytest.raises(ProtocolError):
        encode_sample(64, SampleStatus.OK, 6)
    with pytest.raises(ProtocolError):
        encode_sample(None, SampleStatus.MISSING, 6)
    with pytest.raises(ProtocolError):  # 8-bit sample in 2 symbols: 12 bits carried, 8 allowed
        decode_sample(bytes([encode_data(63), encode_data(63)]), 8)
    with pytest.raises(ProtocolError):  # SPEC 7.3 padding
        decode_sample(bytes([int(Control.SAT_LOW), encode_data(0)]), 12)


def test_mgmt_reply_symbol():
    """SPEC 6.4."""
    assert decode_mgmt_reply(encode_mgmt_reply(None)) is None
    assert decode_mgmt_reply(encode_mgmt_reply(42)) == 42
    with pytest.raises(ProtocolError):
        decode_mgmt_reply(bytes([int(Control.SYNC)]))


def test_test_pattern_checks_simultaneous_latching():
    """SPEC 7.5: six slaves on one sync share value - 13*address; one slave a cycle off does not."""
    for seq in range(64):
        base = {(pattern_mode_value(seq, a) - 13 * a) % 64 for a in range(6)}
        assert len(base) == 1
        assert (pattern_mode_value((seq + 1) % 64, 3) - 39) % 64 not in base
    assert len({pattern_mode_value(s, 0) for s in range(64)}) == 64


# ---------------------------------------------------------------- SPEC 6: management


@given(st.integers(0, 15), st.integers(0, 63), st.integers(0, 0xFFFF), st.sampled_from([Op.READ, Op.WRITE]))
def test_request_round_trip(addr, reg, value, op):
    req = Request(addr, op, reg, value if op == Op.WRITE else 0)
    assert parse_request(req.symbols()) == req


@given(st.integers(0, 14), st.sampled_from(list(Status)), st.integers(0, 63), st.integers(0, 0xFFFF))
def test_response_round_trip(addr, status, reg, value):
    r = Response(addr, status, reg, value)
    assert parse_response(r.symbols()) == r


@settings(max_examples=300)
@given(st.integers(0, 14), st.integers(0, 63), st.integers(0, 0xFFFF), st.integers(0, 41), st.integers(1, 4095))
def test_crc12_catches_every_burst_up_to_12_bits(addr, reg, value, start, burst):
    """SPEC 6.5: any error burst of length <= 12 bits in the message bits is detected."""
    symbols = Request(addr, Op.WRITE, reg, value).symbols()
    bits = [(s >> (5 - i)) & 1 for s in symbols for i in range(6)]
    pattern = [(burst >> (11 - i)) & 1 for i in range(12)]
    for i, b in enumerate(pattern):
        if start + i < len(bits):
            bits[start + i] ^= b
    corrupted = [int("".join(map(str, bits[i : i + 6])), 2) for i in range(0, len(bits), 6)]
    if corrupted == symbols:
        return
    with pytest.raises(ProtocolError):
        parse_request(corrupted)


def test_crc12_known_value():
    """CRC-12 0x80F, init 0: independent bitwise computation over the 6-bit symbols."""
    msg = [1, 2, 3]
    reg = 0
    for bit in "".join(f"{s:06b}" for s in msg) + "0" * 12:  # long division of M(x) * x^12
        reg = (reg << 1) | int(bit)
        if reg & 0x1000:
            reg ^= 0x180F
    assert crc12(msg) == reg


def test_assembler_framing():
    """SPEC 6.3: start only after IDLE; abort on IDLE, LOST; resync at the next IDLE."""
    req = Request(2, Op.READ, 1)
    a = RequestAssembler()
    for s in req.symbols():  # power-up: no IDLE yet
        assert a.feed(s) is None
    out = [a.feed(None)] + [a.feed(s) for s in req.symbols()]
    assert out[-1] == req and not any(out[:-1])
    a.feed(None)
    a.feed(req.symbols()[0])
    a.feed(RequestAssembler.LOST)  # corrupted symbol mid-message
    errors = a.errors
    assert all(a.feed(s) is None for s in req.symbols())  # ignored until an IDLE
    assert errors == 1
    a.feed(None)
    assert [a.feed(s) for s in req.symbols()][-1] == req
    a.feed(None)
    a.feed(req.symbols()[0])
    a.feed(None)  # IDLE inside a message: truncated
    assert a.errors == 2
    assert Request(BROADCAST, Op.WRITE, 2, 1).symbols()[0] >> 2 == 15


# ---------------------------------------------------------------- SPEC 5: schedule


def test_default_schedule_matches_spec_table():
    """SPEC 5.8: the default cycle closes at 300 Hz with at least 25 % free; the numbers in SPEC are the code's."""
    s = CycleSchedule(ProtocolParams())
    assert s.sync_end_ns == 800_000 and s.latch_offset_ns == 400_000
    assert s.slots[0].start_ns == 860_000
    assert s.slots[5].guard_end_ns == 2_240_000
    assert s.used_ns == 2_470_000
    assert s.slack_ns / s.period_ns == pytest.approx(0.259, abs=5e-4)
    assert s.slack_ns / s.period_ns >= 0.25
    assert "| **used** | 11 | 123.5 | 2470 |" in SPEC
    assert "**25.9 % of the cycle**" in SPEC
    assert s.tolerated_drift_ppm == pytest.approx(5434.8, abs=0.1)
    assert "+-5434 ppm" in SPEC
    assert s.collect_ns == 2_455_000


@given(
    st.integers(9600, 500_000), st.floats(10, 1000), st.integers(1, 15), st.integers(1, 12),
    st.integers(0, 4), st.floats(0, 500), st.floats(2, 500),
)
def test_schedule_windows_never_overlap(baud, rate, n, bits, pre, turn, guard):
    """SPEC 5.3-5.4: windows are disjoint and ordered, every window after the sync frame."""
    p = ProtocolParams(baud=baud, cycle_hz=rate, n_slaves=n, sample_bits=bits, preamble_chars=pre,
                       turnaround_us=turn, slot_guard_us=guard, reply_jitter_us=guard / 4)
    s = CycleSchedule(p)
    assert len(s.slots) == n + 1
    assert s.slots[0].accept_from_ns >= s.sync_end_ns - s.guard_ns // 2
    for a, b in zip(s.slots, s.slots[1:]):
        assert a.accept_until_ns < b.accept_from_ns
        assert a.end_ns <= b.start_ns
    assert s.latch_offset_ns < s.sync_end_ns
    assert s.closes == (s.used_ns <= s.period_ns)


@pytest.mark.parametrize(
    "field,value", [("baud", 100), ("cycle_hz", 0), ("n_slaves", 16), ("sample_bits", 13), ("slot_guard_us", -1),
                    ("n_slaves", 2.5), ("baud", True), ("reply_jitter_us", 20.0)]
)
def test_params_reject_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"protocol.{field}"):
        ProtocolParams(**{field: value})


def test_cycle_grid_is_absolute():
    """SPEC 5.1: T_k = k * 1e9 / rate exactly (floor), no drift after many cycles."""
    p = ProtocolParams()
    assert p.cycle_start_ns(3) == 10_000_000
    assert p.cycle_start_ns(300 * 3600) == 3600 * 10**9
    assert p.cycle_start_ns(1) == 3_333_333


@pytest.mark.parametrize("value", [-1, -128, -256, 256, 1000, 1 << 40])
def test_symbol_decoders_reject_ints_that_are_not_bytes(value):
    """-256..-1 used to decode by negative indexing and > 255 raised IndexError."""
    from protocol.coding import decode_symbol, lookup_symbol

    for decoder in (decode_symbol, lookup_symbol):
        with pytest.raises(ProtocolError):
            decoder(value)


@pytest.mark.parametrize("baud", [1200, 50_000, 115_200, 999_983])
def test_airtime_is_the_exact_8n1_time_rounded_once_for_every_frame_length(baud):
    """airtime_ns remembers what it computed (every real-time frame asks): each length, asked twice and beyond the
    remembered ones, is still round(n * 10 bits * 1e9 / baud) exactly."""
    from fractions import Fraction

    p = ProtocolParams(baud=baud)
    for _ in range(2):
        for n in range(300):
            assert p.airtime_ns(n) == round(Fraction(n * CHAR_BITS * 10**9, baud)), n
    assert ProtocolParams(baud=baud) == p  # the remembered table is no field: equality and hashing are the fields'
    assert hash(ProtocolParams(baud=baud)) == hash(p)
