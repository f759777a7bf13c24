"""The edges of what SPEC.md states, one test per edge ("the test suite itself").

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
from protocol.coding import PREAMBLE_BYTE, Control, encode_data
from protocol.errors import ProtocolError
from protocol.frames import SampleStatus, decode_sample, decode_sync, encode_sample, encode_sync
from protocol.identity import LOCK_SYNCS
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
    """Lock the slave on its network (SPEC 5.9) with the syncs of the LOCK_SYNCS - 1 cycles before t0, so that a
    sync at t0 with SEQ next_seq is its network's next one."""
    p, sch = slave.params, CycleSchedule(slave.params)
    for back in range(LOCK_SYNCS - 1, 0, -1):
        frame = encode_sync(next_seq - back, None, p.preamble_chars, p.network_id)
        assert slave.receive(frame, t0 - p.cycle_start_ns(back) + sch.sync_end_ns) == []
    return slave


# ---------------------------------------------------------------- SPEC 4.1, 4.3, 6.1: the sync frame's positions


def _sync_error(position: int, byte: int) -> ProtocolError:
    """What decode_sync raises for cycle 5's sync frame with ``byte`` at ``position`` (1 SYNC, 2 SEQ, 3 MGMT)."""
    frame = bytearray(encode_sync(5, None))
    frame[position] = byte
    with pytest.raises(ProtocolError) as exc:
        decode_sync(bytes(frame))
    return exc.value


@pytest.mark.parametrize("control", NOT_SYNC_CONTROLS, ids=lambda c: c.name)
def test_only_sync_in_the_sync_position(control):
    """SPEC 4.1: a slave treats a sync frame as present only when it receives SYNC; no other control word is SYNC."""
    assert _sync_error(1, int(control)).clause == "4.1"
    assert "not SYNC" in str(_sync_error(1, encode_data(5)))  # a data word is not SYNC either


@pytest.mark.parametrize("control", list(Control), ids=lambda c: c.name)
def test_seq_is_a_data_symbol_never_a_control_word(control):
    """SPEC 4.3: SEQ is a data symbol (the cycle index mod 64); a control word there is not a SEQ."""
    assert _sync_error(2, int(control)).clause == "4.3"


@pytest.mark.parametrize("control", NOT_SYNC_CONTROLS[1:] + [Control.SYNC], ids=lambda c: c.name)
def test_mgmt_is_a_data_symbol_or_idle(control):
    """SPEC 4.4/6.1: MGMT is one request symbol or IDLE; any other control word or a non-codeword is an error."""
    assert decode_sync(encode_sync(5, None)).mgmt is None
    assert _sync_error(3, int(control)).clause == "6.1"
    _sync_error(3, 0x00)  # not a codeword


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


# ---------------------------------------------------------------- SPEC 9.1: every decoder error names its clause


def _crc(body):
    from protocol.mgmt import crc12

    c = crc12(body)
    return body + [c >> 6, c & 63]


def _bad_inputs():
    """(call, clause the SPEC says it violates) for each way a frame or message can be malformed."""
    from protocol.coding import decode_symbol, lookup_symbol
    from protocol.frames import decode_mgmt_reply

    sync = encode_sync(5, None)
    yield lambda: decode_symbol(0x00), "3.4"
    yield lambda: encode_data(64), "3.2"
    yield lambda: encode_data(-1), "3.2"
    yield lambda: decode_sync(sync[:-1]), "4.1"
    yield lambda: decode_sync(bytes([PREAMBLE_BYTE, IDLE]) + sync[2:]), "4.1"
    yield lambda: decode_sync(sync[:2] + bytes([IDLE]) + sync[3:]), "4.3"
    yield lambda: decode_sync(sync[:3] + bytes([SYNC])), "6.1"
    yield lambda: decode_sample(b""), "7.1"
    yield lambda: decode_sample(bytes([0x00])), "3.4"
    yield lambda: decode_sample(bytes([IDLE])), "7.2"
    yield lambda: decode_sample(bytes([int(Control.SAT_LOW), encode_data(1)]), 12), "7.3"
    yield lambda: decode_sample(bytes([encode_data(1), IDLE]), 12), "7.1"
    yield lambda: decode_sample(bytes([encode_data(63), encode_data(63)]), 8), "7.1"
    yield lambda: encode_sample(64, SampleStatus.OK), "7.1"
    yield lambda: encode_sample(None, SampleStatus.LATE), "7.2"
    yield lambda: decode_mgmt_reply(b""), "6.4"
    yield lambda: decode_mgmt_reply(bytes([SYNC])), "6.4"
    yield lambda: parse_request([1, 2, 3]), "6.5"
    yield lambda: parse_request(Request(1, Op.READ, 2).symbols()[:-1] + [0]), "6.5"
    yield lambda: parse_request(_crc([1 << 2 | 1, 2, 16, 0, 0])), "6.5"
    yield lambda: parse_response([1, 2, 3]), "6.4"
    yield lambda: parse_response(Response(1, Status.OK, 2, 3).symbols()[:-1] + [0]), "6.5"
    yield lambda: parse_response(_crc([1 << 2, 2, 16, 0, 0])), "6.5"
    yield lambda: Request(16, Op.READ, 1).symbols(), "6.2"
    yield lambda: Request(1, 4, 1).symbols(), "6.5"
    yield lambda: Request(1, Op.READ, 64).symbols(), "6.5"
    yield lambda: Request(1, Op.WRITE, 1, 0x10000).symbols(), "6.5"
    yield lambda: lookup_symbol(256), "3.4"
    yield lambda: lookup_symbol(-1), "3.4"


@pytest.mark.parametrize("call,clause", list(_bad_inputs()))
def test_each_error_names_its_clause_and_the_problem(call, clause):
    """SPEC 9.1: decoders raise ProtocolError and nothing else; the error names the clause it violates, and its
    message says what was wrong (one clear line)."""
    with pytest.raises(ProtocolError) as exc:
        call()
    assert exc.value.clause == clause
    message = str(exc.value)
    assert message.endswith(f" (SPEC {clause})")
    text = message[: -len(f" (SPEC {clause})")]
    assert len(text) > 8 and text != "None" and "\n" not in text


def test_protocol_error_format():
    """SPEC 9.1: the clause is carried both as an attribute and in the message."""
    assert str(ProtocolError("bad thing", "4.1")) == "bad thing (SPEC 4.1)"
    assert str(ProtocolError("bad thing")) == "bad thing"
    assert ProtocolError("bad thing").clause == ""
    assert isinstance(ProtocolError("x", "1.1"), ValueError)


# ---------------------------------------------------------------- SPEC 3.5, 3.6: run length, disparity, error figures


def test_run_length_and_disparity_definitions():
    """SPEC 3.5: the longest run of equal bits and the running disparity (+1 per one, -1 per zero) over bits on air,
    computed afresh (code_properties is cached)."""
    from protocol.coding import _disparity_extremes, _max_run, air_bits, code_properties

    assert _max_run([1]) == 1
    assert _max_run([0, 0, 1, 1, 1, 0]) == 3
    assert _max_run([1, 0, 1, 0]) == 1
    assert _max_run([0, 1, 1, 0, 0, 0, 0, 1]) == 4
    assert _disparity_extremes([1, 1, 0, 0, 0, 0]) == (-2, 2)
    assert _disparity_extremes([0, 0, 0]) == (-3, 0)
    assert _disparity_extremes([1]) == (0, 1)
    assert _max_run(air_bits(int(Control.NOT_CALIBRATED))) == 5  # 0 0000 1111 1: the one word with a run of 5
    assert code_properties.__wrapped__() == {"max_run_data_bits": 4, "max_disparity_data": 4, "max_run_all_bits": 5,
                                             "max_disparity_all": 5}


def test_undetected_error_figures_edges():
    """SPEC 3.6: 1.125 of the 16 one-for-one swaps of a data word land on a control symbol; p = 0 gives no errors;
    the formula is defined for bit error rates 0..0.5."""
    from protocol.coding import undetected_symbol_error_probability as p_wrong

    assert p_wrong(0.0) == {"to_data": 0.0, "to_control": 0.0}
    p = 1e-6
    assert p_wrong(p)["to_control"] == pytest.approx(1.125 * p**2, rel=1e-3)
    assert p_wrong(0.5)["to_data"] > 0
    for bad in (-1e-9, 0.5000001, 1.0):
        with pytest.raises(ValueError):
            p_wrong(bad)


def test_default_sample_width_is_six_bits():
    """SPEC 2: sample_bits defaults to 6: one character per reply, values 0..63."""
    assert len(encode_sample(63, SampleStatus.OK)) == 1
    with pytest.raises(ProtocolError):
        encode_sample(64, SampleStatus.OK)
    assert decode_sample(encode_sample(63, SampleStatus.OK)) == (SampleStatus.OK, 63)


def test_request_length_must_match_its_op():
    """SPEC 6.5: a READ is exactly 4 symbols; 5 symbols with a CRC that checks over 3 are not a READ."""
    with pytest.raises(ProtocolError):
        parse_request(_crc([1 << 2, 2, 3]))
    with pytest.raises(ProtocolError):
        parse_request(_crc([1 << 2 | 1, 2, 3, 4]))  # a WRITE of 6 symbols


def test_assembler_counts_every_abort():
    """SPEC 6.3/6.7: each aborted or failed request adds one to MGMT_ERRORS (not just the first)."""
    from protocol.mgmt import RequestAssembler

    req = Request(2, Op.READ, 1).symbols()
    a = RequestAssembler()
    for n in range(1, 4):
        a.feed(None)
        a.feed(req[0])
        a.feed(None)  # IDLE inside the request
        assert a.errors == 2 * n - 1
        a.feed(req[0])
        a.feed(RequestAssembler.LOST)  # a corrupted symbol inside it
        assert a.errors == 2 * n
    a.feed(None)
    assert [a.feed(s) for s in req[:-1] + [req[-1] ^ 1]] == [None] * 4  # bad CRC: failed, counted
    assert a.errors == 7


# ---------------------------------------------------------------- SPEC 2: parameter validation


def test_parameters_of_the_wrong_type_are_refused_naming_the_field():
    """SPEC 2/2.1: every parameter has a type and a range; a string where a number belongs is an error naming it."""
    with pytest.raises(ValueError, match=r"protocol\.baud.*an integer"):
        ProtocolParams(baud="50000")
    with pytest.raises(ValueError, match=r"protocol\.cycle_hz.*a number"):
        ProtocolParams(cycle_hz="300")
    with pytest.raises(ValueError, match=r"protocol\.n_slaves.*an integer"):
        ProtocolParams(n_slaves=2.5)
    with pytest.raises(ValueError, match=r"protocol\.cycle_hz"):
        ProtocolParams(cycle_hz=float("nan"))


def test_reply_jitter_may_be_half_the_guard():
    """SPEC 2: reply_jitter_us is 0 .. slot_guard/2, inclusive."""
    assert ProtocolParams(slot_guard_us=30, reply_jitter_us=15).reply_jitter_us == 15
    with pytest.raises(ValueError, match="reply_jitter_us"):
        ProtocolParams(slot_guard_us=30, reply_jitter_us=15.001)


# ---------------------------------------------------------------- SPEC 5.4, 8.3: windows and records


def test_window_edges_are_inside():
    """SPEC 5.4: a reply whose first bit is within S_i +- guard/2 is in slot i, both edges included."""
    for w in SCH.slots:
        assert SCH.slot_for_start(w.accept_from_ns) == w.index
        assert SCH.slot_for_start(w.accept_until_ns) == w.index
        assert SCH.slot_for_start(w.start_ns) == w.index
        assert SCH.slot_for_start(w.accept_from_ns - 1) is None
        assert SCH.slot_for_start(w.accept_until_ns + 1) is None


def test_record_canonical_bytes_carry_the_values():
    """SPEC 8.3: a value is present only for OK; the digest's bytes carry it (and a marker for none)."""
    import struct

    from protocol.records import CycleRecord

    rec = CycleRecord(7, 123, (SampleStatus.OK, SampleStatus.MISSING), (14, None), (0.5,) * 6, 9)
    raw = rec.canonical_bytes()
    assert struct.unpack_from("<qqq2B2H", raw) == (7, 123, 9, 0, 5, 14, 0xFFFF)
    assert rec.valid(0) and not rec.valid(1)


# ---------------------------------------------------------------- the slave firmware model (SPEC 4-7, 9)


class _Cycles:
    """Sync frames on the absolute grid (SPEC 5.1) into one slave, after the master's LOCK_SYNCS - 1 lead-in syncs
    that lock it (SPEC 8.1, 5.9); ``skip`` leaves a cycle without a sync."""

    def __init__(self, slave, params=DEFAULT):
        self.s, self.p, self.sch, self.k = slave, params, CycleSchedule(params), 0
        for k in range(1 - LOCK_SYNCS, 0):
            assert slave.receive(encode_sync(k % 64, None, params.preamble_chars, params.network_id),
                                 self.T(k) + self.sch.sync_end_ns) == []

    def T(self, k):
        return T0 + self.p.cycle_start_ns(k)

    def cycle(self, mgmt=None, *, skip=False, frame=None):
        k, self.k = self.k, self.k + 1
        if skip:
            return []
        data = frame if frame is not None else encode_sync(k % 64, mgmt, self.p.preamble_chars, self.p.network_id)
        return self.s.receive(data, self.T(k) + self.sch.sync_end_ns)


def _fw(address=0, params=DEFAULT, strain=240.0, **kw):
    adc = AdcModel(AdcParams(noise_ue_rms=0), params.sample_bits, random.Random(0))

    class Const:
        def strain_ue(self, t_ns):
            return strain

    return SlaveFirmware(address, params, Const(), adc, **kw)


def test_slave_addresses_are_0_to_14():
    """SPEC 6.2: unit addresses are 0-14; 15 is broadcast and no slave has it."""
    _fw(14)
    for bad in (15, -1):
        with pytest.raises(ValueError):
            _fw(bad)


def test_slot_beyond_the_sample_slots_sends_no_sample():
    """SPEC 6.8/5.3: SLOT = address at power-up; a unit whose slot is not one of the n_slaves sample slots (6 is the
    management slot with six slaves) sends no sample reply, and still answers management."""
    for address in (6, 7, 14):
        s = _fw(address)
        c = _Cycles(s)
        for _ in range(3):
            assert [tx for tx in c.cycle() if tx.kind == "sample"] == []
        for sym in Request(address, Op.READ, 0x01).symbols():
            c.cycle(sym)
        replies = [tx for _ in range(8) for tx in c.cycle() if tx.kind == "mgmt"]
        assert len(replies) == 7


def test_slot_0_and_gain_1_are_allowed_writes():
    """SPEC 6.7: SLOT 0..n_slaves-1 and ADC_GAIN 1-65535 are accepted; SLOT n_slaves and gain 0 are BAD_COMMAND."""
    from protocol.mgmt import Reg

    s = _fw(3)
    assert s.write_register(Reg.SLOT, 0) == (Status.OK, 0)
    assert s.write_register(Reg.SLOT, 5) == (Status.OK, 5)
    assert s.write_register(Reg.SLOT, 6)[0] is Status.BAD_COMMAND
    assert s.write_register(Reg.ADC_GAIN, 1) == (Status.OK, 1)
    assert s.write_register(Reg.ADC_GAIN, 0)[0] is Status.BAD_COMMAND
    assert s.read_register(Reg.ADC_GAIN) == (Status.OK, 1)


def test_counters_count_from_zero():
    """SPEC 6.7 (the model's counters behind SYNCS_MISSED and friends): syncs, replies and requests from 0, one each."""
    s = _fw(1)
    c = _Cycles(s)
    c.cycle(None)
    for sym in Request(1, Op.READ, 0x02).symbols():
        c.cycle(sym)
    for _ in range(9):
        c.cycle()
    # the LOCK_SYNCS - 1 lead-in syncs lock, unanswered (5.9)
    assert s.counters["syncs"] == 14 + LOCK_SYNCS - 1 and s.counters["replies"] == 14
    assert s.counters["mgmt_requests"] == 1 and s.counters["syncs_missed"] == 0
    assert s.latch_log.maxlen is not None and len(s.latch_log) <= s.latch_log.maxlen  # bounded (long runs)


def test_missed_last_response_symbol_is_skipped_without_harm():
    """SPEC 6.4: a response symbol is tied to its cycle; missing the sync of the last one skips it, nothing is sent
    late, and samples go on."""
    s = _fw(2)
    c = _Cycles(s)
    c.cycle(None)
    for sym in Request(2, Op.READ, 0x01).symbols():
        c.cycle(sym)
    mgmt = []
    for j in range(10):
        out = c.cycle(skip=(j == 6))
        mgmt += [j for tx in out if tx.kind == "mgmt"]
        assert j == 6 or len([tx for tx in out if tx.kind == "sample"]) == 1
    assert mgmt == [0, 1, 2, 3, 4, 5]


def test_truncated_frame_aborts_a_request_until_the_next_idle():
    """SPEC 6.3/5.7: a truncated sync frame inside a request aborts it (MGMT_ERRORS), and the slave then waits for an
    IDLE before it takes a new header: a request that follows at once is ignored, one after an IDLE is answered."""
    s = _fw(0)
    c = _Cycles(s)
    char = SCH.char_ns
    req = Request(0, Op.READ, 0x01).symbols()
    c.cycle(None)
    c.cycle(req[0])
    k, c.k = c.k, c.k + 1  # PRE SYNC SEQ, then silence: truncated
    assert s.receive(encode_sync(k % 64, req[1])[:3], c.T(k) + 3 * char) == []
    for sym in req:  # no IDLE before it
        c.cycle(sym)
    assert s.assembler.errors == 1
    assert all(tx.kind == "sample" for _ in range(9) for tx in c.cycle())  # the second request was not taken
    for sym in req:  # after those IDLEs: answered
        c.cycle(sym)
    assert len([tx for _ in range(8) for tx in c.cycle() if tx.kind == "mgmt"]) == 7


def test_a_reply_never_starts_before_the_sync_frame_has_ended():
    """SPEC 1.4/5.3 (half duplex): with no turnaround and a fast clock the slot time falls inside the sync frame's last
    character; the firmware sends when the frame has ended, not earlier."""
    p = ProtocolParams(turnaround_us=0, slot_guard_us=30)
    s = _fw(0, p, clock_ppm=2000)
    c = _Cycles(s, p)
    for _ in range(3):
        k = c.k
        out = c.cycle()
        end = c.T(k) + c.sch.sync_end_ns
        assert len(out) == 1 and out[0].t_start_ns == end


def test_transmissions_come_in_time_order():
    """The sans-I/O contract (firmware_sim/slave.py): what to send, in the order it goes on air; while a response is
    due a cycle has a sample (early) and a management symbol (late)."""
    s = _fw(1)
    c = _Cycles(s)
    c.cycle(None)
    for sym in Request(1, Op.READ, 0x01).symbols():
        c.cycle(sym)
    out = c.cycle()
    assert [tx.kind for tx in out] == ["sample", "mgmt"]
    assert out[0].t_start_ns < out[1].t_start_ns


def test_control_word_as_seq_is_flywheeled_in_test_pattern():
    """SPEC 4.3/5.7: SYNC followed by any two characters is a sync frame; a control word in the SEQ position is not a
    SEQ, and the reference firmware infers it from the last one (the test pattern shows which SEQ it used, 7.5). SYNC
    itself there restarts the frame (4.2), so it is left out."""
    from protocol.mgmt import Mode, Reg

    for control in NOT_SYNC_CONTROLS:
        s = _fw(4)
        s.write_register(Reg.MODE, int(Mode.TEST_PATTERN))
        c = _Cycles(s)
        c.cycle()
        c.cycle()
        k = c.k
        (tx,) = c.cycle(frame=bytes([PREAMBLE_BYTE, SYNC, int(control), IDLE]))
        assert decode_sample(tx.data) == (SampleStatus.OK, (5 * k + 13 * 4 + 7) % 64), control.name


def test_test_pattern_uses_the_sample_width_and_sticks_from_power_up():
    """SPEC 7.5: value = (5 SEQ + 13 address + 7) mod 2^sample_bits, in replies of the sample width; a stuck output
    register (fault) freezes it even when the slave never ran in RUN mode."""
    from firmware_sim.slave import SlaveFaults
    from protocol.mgmt import Mode, Reg

    for bits in (8, 12):
        p = ProtocolParams(sample_bits=bits)
        s = _fw(5, p)
        s.write_register(Reg.MODE, int(Mode.TEST_PATTERN))
        c = _Cycles(s, p)
        for k in range(70):
            (tx,) = c.cycle()
            assert decode_sample(tx.data, bits) == (SampleStatus.OK, (5 * (k % 64) + 13 * 5 + 7) % (1 << bits))
    s = _fw(2, faults=SlaveFaults(stuck_sample=True))
    s.write_register(Reg.MODE, int(Mode.TEST_PATTERN))
    c = _Cycles(s)
    values = {decode_sample(c.cycle()[0].data) for _ in range(10)}
    assert values == {(SampleStatus.OK, (13 * 2 + 7) % 64)}


def test_faulty_slaves_are_deterministic_and_corrupt_one_bit():
    """Fault injection: a slave's faults draw from a generator seeded by its address (same address, same
    faults: seeded runs repeat), and corrupt_p flips exactly one bit of the reply."""
    from firmware_sim.slave import SlaveFaults

    runs = []
    for _ in range(2):
        s = _fw(4, faults=SlaveFaults(drop_p=0.3, corrupt_p=0.3))
        c = _Cycles(s)
        runs.append([tuple(tx.data for tx in c.cycle()) for _ in range(60)])
    assert runs[0] == runs[1]
    (clean,) = [tx.data for tx in _Cycles(_fw(4)).cycle()]  # the same slave without faults
    sent = [r[0] for r in runs[0] if r]
    assert 0 < len(sent) < 60
    flipped = [d for d in sent if d != clean]
    assert flipped and all(bin(d[0] ^ clean[0]).count("1") == 1 for d in flipped)


def test_whole_frame_burst_reads_mgmt_at_any_preamble_length():
    """SPEC 4.1-4.2: PRE * preamble_chars, SYNC, SEQ, MGMT: a request carried in whole-frame bursts is read from the
    MGMT position whatever the preamble length (0, 1, 2)."""
    for pre in (0, 1, 2):
        p = ProtocolParams(preamble_chars=pre)
        s = _fw(3, p)
        c = _Cycles(s, p)
        c.cycle(None)
        for sym in Request(3, Op.READ, 0x01).symbols():
            c.cycle(sym)
        syms = [tx.data for _ in range(8) for tx in c.cycle() if tx.kind == "mgmt"]
        from protocol.frames import decode_mgmt_reply

        assert parse_response([decode_mgmt_reply(d) for d in syms]).value == 0x4C01, pre


# ---------------------------------------------------------------- SPEC 4.5, 6.5: network identity


def _spec_whitening(network_id):
    """SPEC 4.5's pseudo-code, typed in from the clause."""
    w = list(range(64))
    if network_id == 0:
        return w
    x = 0xACE1 ^ network_id
    for i in range(63, 0, -1):
        x ^= (x << 7) & 0xFFFF
        x ^= x >> 9
        x ^= (x << 8) & 0xFFFF
        j = x % (i + 1)
        w[i], w[j] = w[j], w[i]
    return w


@pytest.mark.parametrize("network_id", [0, 1, 2, 7, 0x5A5, 4095])
def test_seq_whitening_is_the_spec_shuffle(network_id):
    """SPEC 4.5: W is the identity for network 0, else the Fisher-Yates shuffle driven by xorshift16 from
    0xACE1 ^ network_id; the slave reads W^-1; the CRC starts from network_id (6.5); ids outside 0-4095 are refused."""
    from protocol.identity import crc_init, seq_dewhitening, seq_whitening

    w = _spec_whitening(network_id)
    assert list(seq_whitening.__wrapped__(network_id)) == w
    assert sorted(w) == list(range(64))
    back = seq_dewhitening.__wrapped__(network_id)
    assert all(back[w[s]] == s for s in range(64))
    assert crc_init(network_id) == network_id
    frame = encode_sync(5, None, 1, network_id)
    assert frame[2] == encode_data(w[5])
    assert decode_sync(frame, 1, network_id).seq == 5


def test_network_ids_outside_12_bits_are_refused():
    """SPEC 2/4.5: network_id is 0-4095."""
    from protocol.identity import crc_init, seq_whitening

    for bad in (-1, 4096, True, 1.0):
        with pytest.raises(ValueError):
            seq_whitening.__wrapped__(bad)
        with pytest.raises(ValueError):
            crc_init(bad)
