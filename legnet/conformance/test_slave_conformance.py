"""Slave conformance tests. Each cites the SPEC.md clause it checks; run with ``pytest --legnet-target URL --pyargs
legnet.conformance`` or ``legnet conformance URL``. Tests leave the target as they found it (MODE = RUN)."""
from __future__ import annotations

import pytest

from protocol.coding import PREAMBLE_BYTE, Control, encode_data
from protocol.frames import SampleStatus, pattern_mode_value
from protocol.mgmt import BROADCAST, PROTOCOL_VERSION, Mode, Op, Reg, Request, Status

N_CYCLES = 150
VALID = (SampleStatus.OK, SampleStatus.SAT_LOW, SampleStatus.SAT_HIGH, SampleStatus.ADC_FAULT, SampleStatus.NOT_CALIBRATED)


def _answered(t, results):
    """Per slave: how many of the results carried a valid reply from it, not counting cycles where this host itself
    left the cycle grid (a stall of the tester, not a fault of the target)."""
    return {a: sum(r.sample(a, t.params.sample_bits)[0] in VALID or r.off_grid for r in results) for a in t.ids}


def _broadcast_mode(t, mode, attempts: int = 5) -> bool:
    """Broadcast MODE (never answered, SPEC 6.2), then read it back from every slave; repeat if one missed it."""
    for _ in range(attempts):
        t.request(Request(BROADCAST, Op.WRITE, Reg.MODE, mode))
        modes = [t.request(Request(a, Op.READ, Reg.MODE))[0] for a in t.ids]
        if all(m is not None and m.value == mode for m in modes):
            return True
    return False


def _restore_run_mode(t):
    _broadcast_mode(t, Mode.RUN)
    t.cycles(2)


@pytest.mark.legnet_clause("7.1")
def test_every_sync_is_answered_with_a_valid_reply(legnet_target, clause):
    """SPEC 7.1, 3.4: every slave answers every sync with a valid sample reply (a codeword of its slot's length)."""
    t = legnet_target
    results = t.cycles(N_CYCLES)
    answered = _answered(t, results)
    clause("7.1", detail=f"answered {answered} of {N_CYCLES}")
    bad = {a: n for a, n in answered.items() if n < N_CYCLES}
    assert not bad, f"SPEC 7.1: slaves missed or sent invalid replies to syncs: {bad} of {N_CYCLES}"


@pytest.mark.legnet_clause("5.4")
def test_replies_start_inside_their_slot_window(legnet_target, clause):
    """SPEC 5.3-5.4: each reply's first bit within +-guard/2 of its slot's nominal start; the margin is measured."""
    t = legnet_target
    results = t.cycles(N_CYCLES)
    half_us = t.schedule.guard_ns / 2e3
    worst = {}
    for r in results:
        for slot, rs in r.replies.items():
            for rep in rs:
                worst[slot] = max(worst.get(slot, 0), abs(rep.offset_ns))
    missing = [a for a in t.ids if a not in worst]
    assert not missing, f"SPEC 5.4: no reply inside any window from slots {missing}"
    margin = half_us - max(worst.values()) / 1e3
    strict = all(rep.in_window for r in results for rs in r.replies.values() for rep in rs)
    stray = sum(len(r.stray) for r in results)
    clause("5.4", margin_us=margin, marginal=(margin < 0.2 * half_us) or not strict,
           detail=f"worst offset per slot (us): {({s: round(v / 1e3, 2) for s, v in sorted(worst.items())})}, stray {stray}")
    assert stray == 0, f"SPEC 5.4: {stray} replies outside every slot window"
    # a link that keeps the radio's timing (virtual, timed frames) must see every reply inside the strict window
    assert strict or t.allowance_ns > 0, f"SPEC 5.4: a reply started {-margin:.1f} us outside its +-{half_us:g} us window"


@pytest.mark.legnet_clause("7.5")
def test_simultaneous_latching_via_test_pattern(legnet_target, clause):
    """SPEC 7.5, 5.2, 6.2: after a broadcast MODE=TEST_PATTERN every slave sends the pattern of the sync it latched."""
    t = legnet_target
    try:
        assert _broadcast_mode(t, Mode.TEST_PATTERN), "SPEC 6.2: a broadcast MODE write did not reach every slave"
        results = t.cycles(80)
        wrong = {}
        for r in results:
            if r.off_grid:  # this host stalled: the cycle tests the tester, not the target
                continue
            for a in t.ids:
                status, value = r.sample(a, t.params.sample_bits)
                if status is not SampleStatus.OK or value != pattern_mode_value(r.seq, a, t.params.sample_bits):
                    wrong[a] = wrong.get(a, 0) + 1
        clause("7.5", detail=f"cycles with a wrong pattern per slave: {wrong}")
        assert not wrong, f"SPEC 7.5: test-pattern values wrong (not latched at this sync, or stuck): {wrong} of 80"
    finally:
        _restore_run_mode(t)


@pytest.mark.legnet_clause("6.7")
def test_identity_registers(legnet_target, clause):
    """SPEC 6.7: PROTOCOL_VERSION reads 0x0101 (protocol 1.1) and FIRMWARE_ID reads, from every slave; both are read-only."""
    t = legnet_target
    for a in t.ids:
        resp, _ = t.request(Request(a, Op.READ, Reg.PROTOCOL_VERSION))
        assert resp is not None, f"SPEC 6.4: slave {a} did not answer a READ of PROTOCOL_VERSION"
        assert (resp.address, resp.status, resp.value) == (a, Status.OK, PROTOCOL_VERSION[0] << 8 | PROTOCOL_VERSION[1])
    resp, _ = t.request(Request(t.ids[0], Op.READ, Reg.FIRMWARE_ID))
    assert resp is not None and resp.status is Status.OK, "SPEC 6.7: FIRMWARE_ID not readable"
    resp, _ = t.request(Request(t.ids[0], Op.WRITE, Reg.FIRMWARE_ID, 0x1234))
    assert resp is not None and resp.status is Status.READ_ONLY, "SPEC 6.7: FIRMWARE_ID accepted a write"
    clause("6.7")


@pytest.mark.legnet_clause("6.7")
def test_registers_read_back_as_written(legnet_target, clause):
    """SPEC 6.7: CAL_n, ADC_GAIN read back what was written; a write takes effect and is restored."""
    t = legnet_target
    a = t.ids[-1]
    for reg, value in ((Reg.CAL_0 + 3, 0xBEEF), (Reg.CAL_0 + 15, 0x0001)):
        w, _ = t.request(Request(a, Op.WRITE, reg, value))
        assert w is not None and (w.status, w.value) == (Status.OK, value), f"SPEC 6.7: write of reg 0x{reg:02x} -> {w}"
        r, _ = t.request(Request(a, Op.READ, reg))
        assert r is not None and r.value == value, f"SPEC 6.7: reg 0x{reg:02x} read back {r}, wrote {value:#x}"
    old, _ = t.request(Request(a, Op.READ, Reg.ADC_GAIN))
    assert old is not None
    w, _ = t.request(Request(a, Op.WRITE, Reg.ADC_GAIN, 8192))
    assert w is not None and w.value == 8192, "SPEC 6.7: ADC_GAIN write"
    t.request(Request(a, Op.WRITE, Reg.ADC_GAIN, old.value))
    clause("6.7")


@pytest.mark.legnet_clause("6.6")
def test_out_of_range_commands_are_refused(legnet_target, clause):
    """SPEC 6.5-6.7: a bad register is BAD_REGISTER, a bad value or a reserved op BAD_COMMAND, nothing changes."""
    t = legnet_target
    a = t.ids[0]
    r, _ = t.request(Request(a, Op.READ, 0x3F))
    assert r is not None and r.status is Status.BAD_REGISTER, f"SPEC 6.7: READ of register 0x3f answered {r}"
    r, _ = t.request(Request(a, Op.WRITE, Reg.MODE, 7))
    assert r is not None and r.status is Status.BAD_COMMAND, f"SPEC 6.7: MODE=7 answered {r}"
    r, _ = t.request(Request(a, 2, Reg.MODE))
    assert r is not None and r.status is Status.BAD_COMMAND, f"SPEC 6.6: reserved op answered {r}"
    res = t.cycles(5)
    assert all(n == 5 for n in _answered(t, res).values()), "SPEC 9.2: samples stopped after refused commands"
    clause("6.6")


@pytest.mark.legnet_clause("7.6")
def test_idle_and_run_modes(legnet_target, clause):
    """SPEC 7.6, 6.7: MODE=IDLE stops a slave's sample replies while it still answers management; RUN resumes them."""
    t = legnet_target
    a = t.ids[0]
    w, _ = t.request(Request(a, Op.WRITE, Reg.MODE, Mode.IDLE))
    assert w is not None and w.status is Status.OK, f"SPEC 6.7: MODE=IDLE write answered {w}"
    try:
        res = t.cycles(10)
        replied = sum(r.sample(a, t.params.sample_bits)[0] in VALID for r in res)
        assert replied == 0, "SPEC 7.6: a slave in IDLE still sent sample replies"
        r, _ = t.request(Request(a, Op.READ, Reg.MODE))
        assert r is not None and r.value == Mode.IDLE, "SPEC 7.6: management not answered in IDLE"
    finally:
        t.request(Request(a, Op.WRITE, Reg.MODE, Mode.RUN))
    res = t.cycles(10)
    assert _answered(t, res)[a] == 10, "SPEC 6.7: RUN did not resume sample replies"
    clause("7.6")


@pytest.mark.legnet_clause("6.2")
def test_commands_for_other_slaves_are_ignored(legnet_target, clause):
    """SPEC 6.2, 9.2: a request for an address no slave has gets no answer, and every slave keeps answering."""
    t = legnet_target
    absent = next(x for x in range(15) if x not in t.ids)
    r, results = t.request(Request(absent, Op.WRITE, Reg.CAL_0, 0x5555))
    assert r is None, f"SPEC 6.2: a request for address {absent} was answered"
    assert all(n == len(results) for n in _answered(t, results).values()), "SPEC 9.2: samples lost meanwhile"
    clause("6.2")


@pytest.mark.legnet_clause("9.2")
def test_garbage_bytes_do_not_stop_the_slaves(legnet_target, clause):
    """SPEC 9.2: non-codewords, stray data symbols and control symbols outside a sync frame are ignored."""
    t = legnet_target
    junk = [bytes([0x00, 0xFF, 0x13, int(Control.IDLE), encode_data(5), 0x81, PREAMBLE_BYTE])]
    results = [t.cycle(None, raw=junk) for _ in range(30)]
    t.collect_late()  # replies a target delivers late are filed under their own cycles
    answered = _answered(t, results)
    clause("9.2", detail=f"answered {answered} of 30 with garbage before every sync")
    assert all(n == 30 for n in answered.values()), f"SPEC 9.2: garbage stopped replies: {answered}"


@pytest.mark.legnet_clause("5.7")
def test_truncated_and_corrupted_sync_frames_get_no_reply(legnet_target, clause):
    """SPEC 5.7, 3.4: a sync frame cut after SYNC, or with SYNC corrupted, is not answered; the next one is."""
    t = legnet_target
    pre = bytes([PREAMBLE_BYTE] * t.params.preamble_chars)
    cut = t.cycle(frame=pre + bytes([int(Control.SYNC)]))
    bad = t.cycle(frame=pre + bytes([int(Control.SYNC) ^ 0x01, encode_data(1), int(Control.IDLE)]))
    after = t.cycles(3)
    assert not any(cut.replies.get(a) for a in t.ids), "SPEC 5.7: a truncated sync frame was answered"
    assert not any(bad.replies.get(a) for a in t.ids), "SPEC 3.4: a sync frame with a corrupted SYNC was answered"
    assert all(n == 3 for n in _answered(t, after).values()), "SPEC 9.3: no recovery after a bad sync frame"
    clause("5.7")


@pytest.mark.legnet_clause("9.3")
def test_recovery_after_missed_syncs(legnet_target, clause):
    """SPEC 9.3: after several cycles without a sync, slaves answer the next good sync and count the misses."""
    t = legnet_target
    a = t.ids[0]
    before, _ = t.request(Request(a, Op.READ, Reg.SYNCS_MISSED))
    silent = [t.cycle(frame=None) for _ in range(5)]
    back = t.cycles(3)
    assert all(not r.replies for r in silent), "SPEC 5.7: a slave transmitted without a sync"
    assert all(n == 3 for n in _answered(t, back).values()), "SPEC 9.3: no answer after missed syncs"
    after, _ = t.request(Request(a, Op.READ, Reg.SYNCS_MISSED))
    assert before is not None and after is not None, "SPEC 6.4: SYNCS_MISSED not readable"
    assert (after.value - before.value) % 65536 >= 5, f"SPEC 6.7: SYNCS_MISSED went {before.value} -> {after.value}"
    clause("9.3")


@pytest.mark.legnet_clause("6.3")
def test_a_corrupted_request_is_dropped_and_the_next_works(legnet_target, clause):
    """SPEC 6.3, 6.5: a request with a bad CRC is not acted on or answered; a well-framed one after it is."""
    t = legnet_target
    a = t.ids[0]
    symbols = Request(a, Op.WRITE, Reg.CAL_0 + 7, 0x0F0F).symbols(t.params.network_id)
    symbols[-1] ^= 1
    t.cycle(None)
    for s in symbols:
        t.cycle(s)
    answers = [t.cycle(None) for _ in range(7)]
    t.collect_late()
    assert not any(r.replies.get(t.params.n_slaves) for r in answers), "SPEC 6.5: a request with a bad CRC was answered"
    r, _ = t.request(Request(a, Op.READ, Reg.CAL_0 + 7))
    assert r is not None, "SPEC 6.4: no answer to a well-framed READ after a request with a bad CRC"
    assert r.value != 0x0F0F, "SPEC 6.5: a request with a bad CRC was acted on"
    clause("6.3")
