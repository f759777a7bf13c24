"""The edges of what SPEC.md states, one test per edge (issue 9, "the test suite itself").

Each test here kills mutants that survived the rest of the suite (tools/mutation.sh lists them): a comparison moved by
one, a constant changed, a check dropped. Each asserts what the SPEC clause says, computed here from the clause, not
from the code under test.
"""
from __future__ import annotations

import random
from dataclasses import replace

import pytest

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import SlaveFirmware
from protocol.budget import analyse, max_rate_hz, max_slaves, min_baud
from protocol.coding import DATA_CODEWORDS, PREAMBLE_BYTE, Control, encode_data
from protocol.errors import ProtocolError
from protocol.frames import SampleStatus, decode_sample, decode_sync, encode_sample, encode_sync
from protocol.mgmt import Request, Response, Status, Op, parse_request, parse_response
from protocol.params import MAX_SLAVES, ProtocolParams
from protocol.schedule import CycleSchedule

DEFAULT = ProtocolParams()
SCH = CycleSchedule(DEFAULT)
SYNC, IDLE = int(Control.SYNC), int(Control.IDLE)
NOT_SYNC_CONTROLS = [c for c in Control if c is not Control.SYNC]
T0 = 1_000_000_000


def _slave(address=0, params=DEFAULT):
    adc = AdcModel(AdcParams(noise_ue_rms=0), params.sample_bits, random.Random(0))

    class Zero:
        def strain_ue(self, t_ns):
            return 0.0

    return SlaveFirmware(address, params, Zero(), adc)


def _locked(slave, next_seq=3, t0=T0):
    """Lock the slave on its network (SPEC 5.9) with the syncs of the two cycles before t0, so that a sync at t0 with
    SEQ next_seq is its network's next one."""
    p, sch = slave.params, CycleSchedule(slave.params)
    for back in (2, 1):
        frame = encode_sync(next_seq - back, None, p.preamble_chars, p.network_id)
        assert slave.receive(frame, t0 - p.cycle_start_ns(back) + sch.sync_end_ns) == []
    return slave


# ---------------------------------------------------------------- SPEC 4.1, 4.3, 6.1: the sync frame's positions


@pytest.mark.parametrize("control", NOT_SYNC_CONTROLS, ids=lambda c: c.name)
def test_only_sync_in_the_sync_position(control):
    """SPEC 4.1: a slave treats a sync frame as present only when it receives SYNC; no other control word is SYNC."""
    frame = bytearray(encode_sync(5, None))
    frame[1] = int(control)
    with pytest.raises(ProtocolError) as exc:
        decode_sync(bytes(frame))
    assert exc.value.clause == "4.1"
    frame[1] = encode_data(5)  # a data word is not SYNC either
    with pytest.raises(ProtocolError, match="not SYNC"):
        decode_sync(bytes(frame))


@pytest.mark.parametrize("control", list(Control), ids=lambda c: c.name)
def test_seq_is_a_data_symbol_never_a_control_word(control):
    """SPEC 4.3: SEQ is a data symbol (the cycle index mod 64); a control word there is not a SEQ."""
    frame = bytearray(encode_sync(5, None))
    frame[2] = int(control)
    with pytest.raises(ProtocolError) as exc:
        decode_sync(bytes(frame))
    assert exc.value.clause == "4.3"


@pytest.mark.parametrize("control", NOT_SYNC_CONTROLS[1:] + [Control.SYNC], ids=lambda c: c.name)
def test_mgmt_is_a_data_symbol_or_idle(control):
    """SPEC 4.4/6.1: MGMT is one request symbol or IDLE; any other control word or a non-codeword is an error."""
    assert decode_sync(encode_sync(5, None)).mgmt is None
    frame = bytearray(encode_sync(5, None))
    frame[3] = int(control)
    with pytest.raises(ProtocolError) as exc:
        decode_sync(bytes(frame))
    assert exc.value.clause == "6.1"
    frame[3] = 0x00  # not a codeword
    with pytest.raises(ProtocolError):
        decode_sync(bytes(frame))


def test_sync_frame_length_counts_the_preamble():
    """SPEC 4.1: PRE * preamble_chars, SYNC, SEQ, MGMT: one character more or less is not a sync frame."""
    for pre in (0, 1, 3):
        frame = encode_sync(7, 9, pre)
        assert decode_sync(frame, pre).seq == 7
        for bad in (frame[:-1], frame + bytes([IDLE]), bytes([PREAMBLE_BYTE]) + frame):
            with pytest.raises(ProtocolError) as exc:
                decode_sync(bad, pre)
            assert exc.value.clause == "4.1"


# ---------------------------------------------------------------- SPEC 7.1: sample values


@pytest.mark.parametrize("bits", range(1, 13))
def test_sample_value_two_to_the_bits_is_too_wide(bits):
    """SPEC 7.1/7.4: a reply carries 0 .. 2^sample_bits - 1; 2^bits itself is a value wider than sample_bits."""
    top = (1 << bits) - 1
    assert decode_sample(encode_sample(top, SampleStatus.OK, bits), bits) == (SampleStatus.OK, top)
    with pytest.raises(ProtocolError) as exc:
        encode_sample(top + 1, SampleStatus.OK, bits)
    assert exc.value.clause == "7.1"
    n = -(-bits // 6)
    if top + 1 < 1 << (6 * n):  # representable in the reply's symbols: the decoder must still refuse it
        wide = bytes(encode_data(((top + 1) >> (6 * (n - 1 - i))) & 63) for i in range(n))
        with pytest.raises(ProtocolError) as exc:
            decode_sample(wide, bits)
        assert exc.value.clause == "7.1"
    with pytest.raises(ProtocolError):
        encode_sample(-1, SampleStatus.OK, bits)


def test_second_symbol_of_a_reply_must_be_a_data_symbol():
    """SPEC 7.1/7.3: in a multi-symbol value reply every symbol is a data symbol; a control word after a value is CORRUPT."""
    for c in Control:
        with pytest.raises(ProtocolError) as exc:
            decode_sample(bytes([encode_data(1), int(c)]), 12)
        assert exc.value.clause == "7.1"
    with pytest.raises(ProtocolError):
        decode_sample(bytes([encode_data(1), 0x00]), 12)


STATUS_OF = {Control.SAT_LOW: SampleStatus.SAT_LOW, Control.SAT_HIGH: SampleStatus.SAT_HIGH,
             Control.ADC_FAULT: SampleStatus.ADC_FAULT, Control.NOT_CALIBRATED: SampleStatus.NOT_CALIBRATED}


@pytest.mark.parametrize("status", list(STATUS_OF), ids=lambda c: c.name)
def test_status_first_then_only_idle(status):
    """SPEC 7.3: a status symbol comes first and the remaining characters MUST be IDLE (each of them)."""
    good = bytes([int(status), IDLE, IDLE])
    assert decode_sample(good[:2], 12)[1] is None
    for bits in (7, 12):
        assert decode_sample(good[: -(-bits // 6)], bits)[0] is STATUS_OF[status]
    for pad in [encode_data(0), int(Control.SYNC), int(status), 0x00]:
        with pytest.raises(ProtocolError) as exc:
            decode_sample(bytes([int(status), pad]), 12)
        assert exc.value.clause == "7.3"


def test_sync_and_idle_are_not_sample_statuses():
    """SPEC 7.2: only SAT_LOW, SAT_HIGH, ADC_FAULT and NOT_CALIBRATED stand in for a value."""
    for c in (Control.SYNC, Control.IDLE):
        with pytest.raises(ProtocolError) as exc:
            decode_sample(bytes([int(c)]))
        assert exc.value.clause == "7.2"
    with pytest.raises(ProtocolError):
        encode_sample(None, SampleStatus.CORRUPT)
    with pytest.raises(ProtocolError):
        encode_sample(None, SampleStatus.OK)


# ---------------------------------------------------------------- SPEC 6.5: management messages


def _flip_each_bit(symbols):
    for i in range(len(symbols)):
        for bit in range(6):
            bad = list(symbols)
            bad[i] ^= 1 << bit
            yield bad


def test_a_response_with_a_bad_crc_is_refused():
    """SPEC 6.5: a message whose CRC fails is discarded; every single-bit error in a response is caught."""
    good = Response(3, Status.OK, 0x10, 0xBEEF).symbols()
    assert parse_response(good).value == 0xBEEF
    for bad in _flip_each_bit(good):
        with pytest.raises(ProtocolError) as exc:
            parse_response(bad)
        assert exc.value.clause in ("6.5",)


def test_a_request_with_a_bad_crc_is_refused():
    """SPEC 6.5: the same for requests, READ and WRITE (the op bits included: a flipped op changes the length)."""
    for req in (Request(2, Op.READ, 7), Request(14, Op.WRITE, 0x1F, 0x1234)):
        good = req.symbols()
        assert parse_request(good) == req
        for bad in _flip_each_bit(good):
            with pytest.raises(ProtocolError):
                parse_request(bad)


def test_value_high_symbol_limit_is_15():
    """SPEC 6.5: registers are 16 bits carried in 18; V_HI <= 15, a larger V_HI fails the message (with a good CRC)."""
    from protocol.mgmt import crc12

    def with_crc(body):
        c = crc12(body)
        return body + [c >> 6, c & 63]

    assert parse_response(with_crc([3 << 2, 5, 15, 63, 63])).value == 0xFFFF
    assert parse_request(with_crc([3 << 2 | 1, 5, 15, 63, 63])).value == 0xFFFF
    for v_hi in (16, 63):
        with pytest.raises(ProtocolError, match="wider than 16 bits"):
            parse_response(with_crc([3 << 2, 5, v_hi, 0, 0]))
        with pytest.raises(ProtocolError, match="wider than 16 bits"):
            parse_request(with_crc([3 << 2 | 1, 5, v_hi, 0, 0]))
    with pytest.raises(ProtocolError):
        Response(3, Status.OK, 5, 0x10000).symbols()
    with pytest.raises(ProtocolError):
        Request(3, Op.WRITE, 5, -1).symbols()


def test_message_lengths_follow_the_op():
    """SPEC 6.5/6.6: READ 4 symbols, WRITE 7, reserved ops the READ length; response 7; any other length fails."""
    from protocol.mgmt import crc12, request_length

    assert [request_length(op) for op in range(4)] == [4, 7, 4, 4]
    assert [request_length(5 << 2 | op) for op in range(4)] == [4, 7, 4, 4]  # the address bits do not matter
    for op in (2, 3):
        body = [5 << 2 | op, 1]
        c = crc12(body)
        assert parse_request(body + [c >> 6, c & 63]).op == op
    good = Response(3, Status.OK, 1, 2).symbols()
    for bad in (good[:-1], good + [0]):
        with pytest.raises(ProtocolError):
            parse_response(bad)
    with pytest.raises(ProtocolError):
        parse_request(Request(1, Op.READ, 1).symbols()[:3])
    with pytest.raises(ProtocolError):
        Request(16, Op.READ, 1).symbols()
    with pytest.raises(ProtocolError):
        Request(1, 4, 1).symbols()
    with pytest.raises(ProtocolError):
        Request(1, Op.READ, 64).symbols()


# ---------------------------------------------------------------- SPEC 5.7: the 1.5-character gap


def _frame_in_parts(slave, gap_ns):
    """PRE SYNC, then SEQ ending 1 char + gap after SYNC's end, then MGMT 1 char + gap after SEQ's end."""
    c = SCH.char_ns
    t_sync_end = T0 + 2 * c
    assert slave.receive(bytes([PREAMBLE_BYTE, SYNC]), t_sync_end) == []
    t_seq_end = t_sync_end + c + gap_ns
    assert slave.receive(bytes([encode_data(3)]), t_seq_end) == []
    return slave.receive(bytes([IDLE]), t_seq_end + c + gap_ns)


def test_gap_limit_is_one_and_a_half_characters():
    """SPEC 5.7: SEQ and MGMT must each come within 1.5 character times of the previous character; one that comes later
    (here 0.75 characters of silence: 1.75 character times end to end) truncates the frame: no reply. Exactly 1.5 is
    still within."""
    c = SCH.char_ns
    out = _frame_in_parts(_locked(_slave(1)), c // 2)  # exactly 1.5 character times end to end
    assert len(out) == 1 and out[0].t_start_ns == T0 + SCH.slots[1].start_ns
    assert _frame_in_parts(_locked(_slave(1)), c // 2 + 1) == []
    assert _frame_in_parts(_locked(_slave(1)), 3 * c // 4) == []


def test_gap_limit_scales_with_the_character_time():
    """SPEC 5.7: the limit is in character times, so at another baud it moves with the character."""
    params = ProtocolParams(baud=25_000)
    sch = CycleSchedule(params)
    c = sch.char_ns
    for gap, answered in ((c // 2, True), (c // 2 + 1, False)):
        s = _locked(_slave(0, params))
        assert s.receive(bytes([PREAMBLE_BYTE, SYNC]), T0 + 2 * c) == []
        assert s.receive(bytes([encode_data(3)]), T0 + 3 * c + gap) == []
        assert bool(s.receive(bytes([IDLE]), T0 + 4 * c + 2 * gap)) is answered, gap


# ---------------------------------------------------------------- SPEC 5.8 and the budget (docs/cli.md `legnet budget`)


def test_default_required_margin_is_a_quarter_of_the_cycle():
    """docs/cli.md: the verdict is against --margin, default 0.25: a cycle with 22 % free passes at 20 % but fails by
    default, naming the slack check."""
    p = ProtocolParams(cycle_hz=315)  # 2470 us of 3174.6 us: 22.2 % free
    s = CycleSchedule(p)
    assert 0.20 < s.slack_ns / s.period_ns < 0.25
    b = analyse(p)
    assert b["required_margin"] == 0.25
    assert b["verdict"] == "fail"
    failed = [c["check"] for c in b["checks"] if not c["ok"]]
    assert failed == ["slack >= 25 %"]
    assert analyse(p, required_margin=0.20)["verdict"] == "pass"
    assert b["limits"]["max_rate_hz"] == pytest.approx(0.75e9 / s.used_ns)


def test_closes_boundary_slack_exactly_zero():
    """SPEC 5.8/8.1: a cycle closes when its used time fits the period; 90 us of turnaround makes the default cycle use
    exactly 2500 us, a 400 Hz period: it closes, with nothing to spare."""
    p = ProtocolParams(cycle_hz=400, turnaround_us=90)
    s = CycleSchedule(p)
    assert s.used_ns == 2_500_000 and s.slack_ns == 0
    assert s.closes
    assert not CycleSchedule(replace(p, turnaround_us=90.001)).closes
    b = analyse(p, required_margin=0.0, timer_jitter_us=0.0)
    assert b["verdict"] == "pass", b["checks"]
    assert {c["check"]: c["ok"] for c in b["checks"]}["cycle closes"]
    assert {a["scheme"]: a["closes"] for a in b["alternatives"]}["this protocol"]
    assert max_slaves(p) == 6  # six fit exactly, seven do not
    assert max_rate_hz(p) == pytest.approx(400.0)
    assert min_baud(p) == 50_000  # one baud less and the cycle no longer fits


def test_max_slaves_reaches_the_address_space():
    """SPEC 2/6.2: n_slaves is 1-15 (15 addresses, 15 is broadcast); when everything fits, the limit is 15, not 14."""
    assert MAX_SLAVES == 15
    assert max_slaves(ProtocolParams(cycle_hz=10)) == 15
    assert max_slaves(ProtocolParams(cycle_hz=10), 0.25) == 15
    assert max_slaves(ProtocolParams()) == 9  # each slave adds 230 us: 9 use 3160 us of 3333, 10 would use 3390
    assert max_slaves(ProtocolParams(), 0.25) == 6
    assert max_slaves(ProtocolParams(cycle_hz=5000)) == 0
    ProtocolParams(n_slaves=15)
    with pytest.raises(ValueError):
        ProtocolParams(n_slaves=16)
    with pytest.raises(ValueError):
        ProtocolParams(n_slaves=0)
