"""The sans-I/O slave state machine (firmware_sim.slave.SlaveFirmware) against SPEC sections 4-7 and 9.

Every test drives a slave with sync frames at integer-ns times on the absolute cycle grid (SPEC 5.1) and checks the
Transmissions it returns against protocol.schedule.CycleSchedule. No wall clock, no radio.
"""
from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import LOCK_SYNCS, SlaveFaults, SlaveFirmware, Transmission
from protocol.coding import DATA_CODEWORDS, PREAMBLE_BYTE, USED_CODEWORDS, Control, encode_data, lookup_symbol
from protocol.frames import SampleStatus, decode_mgmt_reply, decode_sample, encode_sync
from protocol.mgmt import (
    BROADCAST,
    RESPONSE_LENGTH,
    Mode,
    Op,
    Reg,
    Request,
    Response,
    Status,
    crc12,
    parse_response,
)
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

DEFAULT = ProtocolParams()
SCH = CycleSchedule(DEFAULT)
T0 = 1_000_000_000  # cycle 0 starts 1 s into link time (arbitrary, not 0, so offsets are not accidentally absolute)
SYNC = int(Control.SYNC)
IDLE = int(Control.IDLE)
NON_CODEWORDS = tuple(b for b in range(256) if b not in USED_CODEWORDS)
STRAIN_UE = 240.0  # 240 ue * 64 counts / 1536 ue = 10 counts, + 4 counts factory offset = 14 (AdcParams defaults)


class Const:
    """A strain source: any object with strain_ue(t_ns)."""

    def __init__(self, value: float):
        self.value = value

    def strain_ue(self, t_ns: int) -> float:
        return self.value


class Ramp:
    """A strain that changes every call-time: value = slope * t (for stuck-sample checks)."""

    def __init__(self, ue_per_ms: float, t0_ns: int):
        self.k, self.t0 = ue_per_ms, t0_ns

    def strain_ue(self, t_ns: int) -> float:
        return self.k * (t_ns - self.t0) / 1e6


def pattern(seq: int, address: int, bits: int = 6) -> int:
    """SPEC 7.5, computed here from the clause, not from the code under test."""
    return (5 * seq + 13 * address + 7) % (1 << bits)


def make_slave(address=0, strain=STRAIN_UE, params=DEFAULT, *, clock_ppm=0.0, calibrated=True, faults=None):
    source = strain if hasattr(strain, "strain_ue") else Const(strain)
    adc = AdcModel(AdcParams(noise_ue_rms=0), params.sample_bits, random.Random(0))
    return SlaveFirmware(address, params, source, adc, clock_ppm=clock_ppm, calibrated=calibrated, faults=faults)


def adc_value(strain_ue, params=DEFAULT, gain=4096, offset_q4=None):
    """What the noiseless ADC model gives for this strain (a separate AdcModel instance)."""
    adc = AdcModel(AdcParams(noise_ue_rms=0), params.sample_bits, random.Random(1))
    off = round(AdcParams().zero_offset_fraction * (1 << params.sample_bits) * 16) if offset_q4 is None else offset_q4
    return adc.convert(strain_ue, gain, off)


class Bench:
    """Feeds one slave (or several, in lock step) with the sync frames of consecutive cycles."""

    def __init__(self, *slaves, params=DEFAULT, lock=True):
        self.slaves = slaves
        self.params = params
        self.sch = CycleSchedule(params)
        self.k = 0
        self.log: dict[int, list[list[Transmission]]] = {}  # cycle -> per slave tx list
        if lock:  # SPEC 5.9: the slaves lock on the network in the cycles before cycle 0, unanswered
            for k in range(1 - LOCK_SYNCS, 0):
                frame = encode_sync(k, None, params.preamble_chars, params.network_id)
                assert all(s.receive(frame, self.T(k) + self.sch.sync_end_ns) == [] for s in slaves)

    @property
    def slave(self):
        return self.slaves[0]

    def T(self, k: int) -> int:
        return T0 + self.params.cycle_start_ns(k)

    def cycle(self, mgmt=None, *, raw: bytes | None = None, skip: bool = False, seq: int | None = None):
        """Run one cycle: send its sync frame (or the raw bytes, ending at the nominal sync end), or nothing if skip."""
        k = self.k
        self.k += 1
        if skip:
            out = [[] for _ in self.slaves]
        else:
            frame = raw if raw is not None else encode_sync(k if seq is None else seq, mgmt, self.params.preamble_chars,
                                                            self.params.network_id)
            out = [s.receive(frame, self.T(k) + self.sch.sync_end_ns) for s in self.slaves]
        self.log[k] = out
        return out[0]

    def idle(self, n=1):
        for _ in range(n):
            self.cycle(None)

    def send_request(self, symbols, *, idle_before=1):
        """IDLE cycle(s), then one request symbol per cycle. Returns the cycle that carried the last symbol."""
        self.idle(idle_before)
        for s in symbols:
            self.cycle(s)
        return self.k - 1

    def mgmt_symbols(self, since: int, slave: int = 0):
        """(cycle, symbol) of every management reply of slave since cycle `since`, checking each is in the mgmt slot."""
        out = []
        for k in sorted(self.log):
            if k < since:
                continue
            for tx in self.log[k][slave]:
                if tx.kind == "mgmt":
                    if self.slaves[slave].clock_ppm == 0:  # SPEC 6.1/5.3: exactly in the management slot
                        assert tx.t_start_ns == self.T(k) + self.sch.mgmt_slot.start_ns
                    out.append((k, decode_mgmt_reply(tx.data)))
        return out

    def transact(self, request: Request, *, tail: int = RESPONSE_LENGTH + 2, slave: int = 0):
        """Send a request, run `tail` IDLE cycles, return (last request cycle, [(cycle, symbol)])."""
        last = self.send_request(request.symbols())
        self.idle(tail)
        return last, self.mgmt_symbols(last, slave)

    def response(self, request: Request, slave: int = 0):
        """A whole transaction; checks SPEC 6.4 timing and returns the parsed Response."""
        last, syms = self.transact(request, slave=slave)
        assert [k for k, _ in syms] == list(range(last + 1, last + 1 + RESPONSE_LENGTH)), "SPEC 6.4 timing"
        assert all(s is not None for _, s in syms)
        return parse_response([s for _, s in syms])

    def samples(self, k: int, slave: int = 0):
        return [tx for tx in self.log[k][slave] if tx.kind == "sample"]


def sample_of(txs):
    """The one sample reply of a cycle, decoded."""
    samples = [tx for tx in txs if tx.kind == "sample"]
    assert len(samples) == 1, txs
    return samples[0], decode_sample(samples[0].data)


# ---------------------------------------------------------------- SPEC 5.2, 5.3, 7.1: reply time and content


@pytest.mark.parametrize("address", range(DEFAULT.n_slaves))
def test_reply_time_and_value_per_slot(address):
    """SPEC 5.2/5.3/7.1: latch at T + latch_offset; slot i's reply starts exactly at T + S_i; value is the ADC's."""
    b = Bench(make_slave(address))
    expected = adc_value(STRAIN_UE)
    assert expected == (SampleStatus.OK, 14)  # the model's map, worked by hand (see STRAIN_UE)
    for _ in range(5):
        k = b.k
        txs = b.cycle()
        tx, decoded = sample_of(txs)
        assert txs == [tx]  # nothing but the sample reply
        assert tx.t_start_ns == b.T(k) + SCH.slots[address].start_ns
        assert decoded == expected
        assert b.slave.latch_log[-1] == (b.T(k) + SCH.latch_offset_ns, SampleStatus.OK, 14)


@pytest.mark.parametrize(
    "params",
    [
        ProtocolParams(preamble_chars=0),
        ProtocolParams(preamble_chars=3),
        ProtocolParams(baud=100_000, turnaround_us=20, slot_guard_us=20),
        ProtocolParams(sample_bits=12, cycle_hz=200),
        ProtocolParams(n_slaves=3, sample_bits=4),
    ],
    ids=["pre0", "pre3", "100kbaud", "12bit", "3slaves-4bit"],
)
def test_reply_time_and_value_other_parameters(params):
    """SPEC 2.1/5.2/5.3/7.1: the slot timing and the reply length and value follow the parameters."""
    sch = CycleSchedule(params)
    strain = 300.0
    status, value = adc_value(strain, params)
    assert status is SampleStatus.OK
    for address in range(params.n_slaves):
        b = Bench(make_slave(address, strain, params), params=params)
        for _ in range(3):
            k = b.k
            tx, = b.cycle()
            assert tx.t_start_ns == b.T(k) + sch.slots[address].start_ns
            assert len(tx.data) == params.reply_symbols
            assert decode_sample(tx.data, params.sample_bits) == (SampleStatus.OK, value)
            assert b.slave.latch_log[-1][0] == b.T(k) + sch.latch_offset_ns


def test_reply_value_follows_strain_changes_latched_at_the_sync():
    """SPEC 5.2/7.1: the value is the strain at the sampling instant (latch time), one conversion per cycle."""
    seen = []

    class Recording:
        def strain_ue(self, t_ns):
            seen.append(t_ns)
            return 24.0 * (len(seen) % 50)  # 1 count per cycle

    b = Bench(make_slave(1, Recording()))
    for i in range(1, 8):
        k = b.k
        _, decoded = sample_of(b.cycle())
        assert decoded == (SampleStatus.OK, 4 + (i % 50))
        assert seen[-1] == b.T(k) + SCH.latch_offset_ns
    assert len(seen) == 7


# ---------------------------------------------------------------- SPEC 5.5: clock drift


@pytest.mark.parametrize("ppm", [100.0, -100.0, 2000.0, -2000.0, 5000.0, -5000.0])
def test_drift_moves_reply_by_offset_times_d_over_1_plus_d(ppm):
    """SPEC 5.2/5.5: a slave timing from its latch with a clock fast by d answers (S_i - latch) * d/(1+d) early."""
    d = ppm * 1e-6
    for address in (0, 3, 5):
        b = Bench(make_slave(address, clock_ppm=ppm))
        k = b.k
        tx, _ = sample_of(b.cycle())
        offset = SCH.slots[address].start_ns - SCH.latch_offset_ns
        nominal = b.T(k) + SCH.slots[address].start_ns
        expected = nominal - offset * d / (1 + d)
        assert abs(tx.t_start_ns - expected) <= 1
        assert (tx.t_start_ns < nominal) == (ppm > 0)  # a fast clock answers early, a slow one late
        assert b.slave.latch_log[-1][0] == b.T(k) + SCH.latch_offset_ns  # the latch itself is the received SYNC


def _drifted_transaction(ppm):
    """A READ transaction with a drifted slave per address; returns {address: [(tx, offset from its cycle start)]}."""
    out = {}
    for address in range(DEFAULT.n_slaves):
        b = Bench(make_slave(address, clock_ppm=ppm))
        b.transact(Request(address, Op.READ, Reg.FIRMWARE_ID))
        out[address] = [(tx, tx.t_start_ns - b.T(k)) for k in b.log for tx in b.log[k][0]]
    return out


@pytest.mark.parametrize("sign", [1, -1])
def test_drift_within_tolerance_keeps_every_reply_in_its_window(sign):
    """SPEC 5.4/5.5: at +-tolerated_drift_ppm every reply, the management slot included, lands in its own window."""
    ppm = sign * SCH.tolerated_drift_ppm
    assert 5400 < abs(ppm) < 5500  # SPEC 5.5: +-5434 ppm with the defaults
    n_mgmt = 0
    for address, txs in _drifted_transaction(ppm).items():
        for tx, offset in txs:
            want = address if tx.kind == "sample" else DEFAULT.n_slaves
            n_mgmt += tx.kind == "mgmt"
            assert SCH.slot_for_start(offset) == want, (address, tx.kind, offset)
    assert n_mgmt == DEFAULT.n_slaves * RESPONSE_LENGTH


@pytest.mark.parametrize("sign", [1, -1])
def test_drift_far_beyond_tolerance_pushes_the_last_slots_out(sign):
    """SPEC 5.5: at 3x the tolerated drift the late slots (5 and management) leave their windows; slot 0 stays."""
    ppm = 3 * sign * SCH.tolerated_drift_ppm
    result = _drifted_transaction(ppm)
    by_slot = {}
    for address, txs in result.items():
        for tx, offset in txs:
            slot = address if tx.kind == "sample" else DEFAULT.n_slaves
            by_slot.setdefault(slot, set()).add(SCH.slot_for_start(offset) == slot)
    assert by_slot[0] == {True}
    assert by_slot[DEFAULT.n_slaves - 1] == {False}
    assert by_slot[DEFAULT.n_slaves] == {False}


def test_deaf_until_is_end_of_management_window_scaled_by_drift():
    """SPEC 5.6: the receiver may be off from the end of a complete sync frame to the end of the management window."""
    for ppm in (0.0, 3000.0, -3000.0):
        s = make_slave(2, clock_ppm=ppm)
        b = Bench(s)
        for _ in range(3):
            k = b.k
            b.cycle()
            latch = b.T(k) + SCH.latch_offset_ns
            expected = latch + (SCH.collect_ns - SCH.latch_offset_ns) / (1 + ppm * 1e-6)
            assert abs(s.deaf_until_ns - expected) <= 1
            assert s.deaf_until_ns < b.T(k + 1)  # awake for the next cycle's sync
        if ppm == 0:
            assert s.deaf_until_ns == b.T(b.k - 1) + SCH.collect_ns


# ---------------------------------------------------------------- SPEC 5.7, 9.3: missed and truncated syncs


def test_missed_sync_no_reply_counted_next_answered():
    """SPEC 5.7/9.3: no sync -> no reply that cycle; SYNCS_MISSED counts it; the next good sync is answered normally."""
    s = make_slave(3)
    b = Bench(s)
    b.idle(3)
    assert s.read_register(Reg.SYNCS_MISSED) == (Status.OK, 0)
    assert b.cycle(skip=True) == []
    k = b.k
    tx, decoded = sample_of(b.cycle())
    assert tx.t_start_ns == b.T(k) + SCH.slots[3].start_ns and decoded == (SampleStatus.OK, 14)
    assert s.read_register(Reg.SYNCS_MISSED) == (Status.OK, 1)
    for _ in range(3):
        b.cycle(skip=True)
    for _ in range(2):
        k = b.k
        tx, decoded = sample_of(b.cycle())
        assert tx.t_start_ns == b.T(k) + SCH.slots[3].start_ns and decoded == (SampleStatus.OK, 14)
    assert s.read_register(Reg.SYNCS_MISSED) == (Status.OK, 4)
    assert s.counters["replies"] == 6


def test_truncated_sync_frame_gets_no_reply():
    """SPEC 5.7: PRE SYNC SEQ then silence > 1.5 chars -> no reply; the next full frame is answered normally."""
    s = make_slave(4)
    b = Bench(s)
    b.idle(2)
    c = SCH.char_ns
    k = b.k
    b.k += 1
    truncated = encode_sync(k, None)[:-1]  # PRE SYNC SEQ
    assert s.receive(truncated, b.T(k) + 3 * c) == []
    # the MGMT character never comes; the next cycle's sync frame arrives a full cycle later
    k = b.k
    tx, decoded = sample_of(b.cycle())
    assert tx.t_start_ns == b.T(k) + SCH.slots[4].start_ns and decoded == (SampleStatus.OK, 14)


@pytest.mark.parametrize("gap_chars", [2, 5])
def test_truncated_sync_followed_closely_by_a_new_frame(gap_chars):
    """SPEC 5.7: SYNC SEQ, silence > 1.5 characters, then a full frame: only the full frame is answered, on its own
    timing (not the truncated one's)."""
    s = make_slave(0)
    Bench(s)  # locked on cycles -2, -1 (SPEC 5.9); cycle 0 is the one below
    c = SCH.char_ns
    t = T0
    assert s.receive(bytes([SYNC, encode_data(0)]), t + 2 * c) == []
    start = t + 2 * c + gap_chars * c
    frame = encode_sync(0, None)
    out = s.receive(frame, start + SCH.sync_end_ns)
    tx, decoded = sample_of(out)
    assert tx.t_start_ns == start + SCH.slots[0].start_ns
    assert decoded == (SampleStatus.OK, 14)


def test_sync_frame_characters_must_follow_within_1_5_chars():
    """SPEC 5.7: SEQ and MGMT delivered as separate bursts: a small gap is one frame, a long gap truncates it."""
    c = SCH.char_ns
    pre_sync = bytes([PREAMBLE_BYTE, SYNC])
    # 0.4 character of silence between characters: still one frame (each within 1.5 characters of the previous)
    s = make_slave(1)
    Bench(s)  # locked (SPEC 5.9): the frames below are cycle 0's, SEQ 0
    t = T0
    assert s.receive(pre_sync, t + 2 * c) == []
    assert s.receive(bytes([encode_data(0)]), t + 3 * c + 2 * c // 5) == []
    out = s.receive(bytes([IDLE]), t + 4 * c + 4 * c // 5)
    assert len(out) == 1 and out[0].t_start_ns == t + SCH.slots[1].start_ns
    # three characters of silence before MGMT: truncated
    s = make_slave(1)
    Bench(s)
    assert s.receive(pre_sync, t + 2 * c) == []
    assert s.receive(bytes([encode_data(0)]), t + 3 * c) == []
    assert s.receive(bytes([IDLE]), t + 7 * c) == []


def test_preamble_not_required():
    """SPEC 4.2: a missing or corrupted preamble does not prevent the sync; timing is from SYNC."""
    for pre in (
        b"",  # no preamble
        b"\x00",  # framing error on PRE
        b"\xff",  # collision on PRE
        bytes([encode_data(9)]),  # PRE hit into another data symbol
    ):
        b = Bench(make_slave(2))
        b.idle()
        k = b.k
        raw = pre + bytes([SYNC, encode_data(k), IDLE])
        tx, decoded = sample_of(b.cycle(raw=raw))
        assert tx.t_start_ns == b.T(k) + SCH.slots[2].start_ns, raw.hex()
        assert decoded == (SampleStatus.OK, 14)


def test_sync_with_corrupted_seq_or_mgmt_still_answered():
    """SPEC 5.7: SYNC followed by two characters *of any value* is a sync frame; corrupted ones are counted (9.2)."""
    for seq_byte, mgmt_byte, errors in ((0x00, IDLE, 1), (encode_data(1), 0xFF, 1), (0x00, 0x00, 2)):
        s = make_slave(5)
        b = Bench(s)
        b.idle()
        k = b.k
        tx, decoded = sample_of(b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, seq_byte, mgmt_byte])))
        assert tx.t_start_ns == b.T(k) + SCH.slots[5].start_ns
        assert decoded == (SampleStatus.OK, 14)
        assert s.read_register(Reg.RX_ERRORS) == (Status.OK, errors)


def test_corrupted_seq_flywheel_in_test_pattern():
    """SPEC 4.3: the reference firmware infers a corrupted SEQ from the last SEQ and the cycles elapsed."""
    s = make_slave(4)
    b = Bench(s)
    b.slave.write_register(Reg.MODE, int(Mode.TEST_PATTERN))
    b.idle(3)  # seq 0, 1, 2
    k = b.k  # 3
    _, decoded = sample_of(b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, 0x00, IDLE])))
    assert decoded == (SampleStatus.OK, pattern(k, 4))
    b.cycle(skip=True)  # 4 missed
    k = b.k  # 5
    _, decoded = sample_of(b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, 0xFF, IDLE])))
    assert decoded == (SampleStatus.OK, pattern(k, 4))


# ---------------------------------------------------------------- SPEC 9.2: garbage


def test_garbage_outside_sync_frames_counted_and_ignored():
    """SPEC 9.2/6.7: non-codewords, framing errors (0x00) and 0xff outside a frame are counted in RX_ERRORS and never
    answered; codewords outside a frame are ignored (not counted); the slave keeps answering."""
    s = make_slave(1)
    b = Bench(s)
    c = SCH.char_ns
    assert s.receive(bytes([0x00, 0xFF, 0x01, 0x7F]), T0 - 20 * c) == []  # before the first sync
    expected_errors = 4
    rng = random.Random(7)
    for i in range(20):
        k = b.k
        tx, decoded = sample_of(b.cycle())
        assert tx.t_start_ns == b.T(k) + SCH.slots[1].start_ns and decoded == (SampleStatus.OK, 14)
        # between syncs, after this cycle's window: a mix of non-codewords, data and control codewords (no SYNC)
        junk = bytes(
            rng.choice([0x00, 0xFF, rng.choice(NON_CODEWORDS), rng.choice(DATA_CODEWORDS), IDLE, int(Control.SAT_LOW)])
            for _ in range(rng.randint(1, 6))
        )
        expected_errors += sum(lookup_symbol(x) is None for x in junk)
        assert s.receive(junk, b.T(k) + SCH.sync_end_ns + (1 + len(junk)) * c) == []
    assert s.read_register(Reg.RX_ERRORS) == (Status.OK, expected_errors)
    # the same counter through the management path
    assert b.response(Request(1, Op.READ, Reg.RX_ERRORS)).value == expected_errors


def test_no_byte_but_sync_starts_a_frame():
    """SPEC 4.1/9.2: only SYNC starts a frame; every other byte, in runs or in the SYNC position, is never answered."""
    s = make_slave(0)
    c = SCH.char_ns
    t = T0
    for byte in range(256):
        if byte == SYNC:
            continue
        t += 10 * c
        assert s.receive(bytes([byte] * 4), t) == []
        assert s.receive(bytes([PREAMBLE_BYTE, byte, encode_data(1), IDLE]), t + 10 * c) == []
        t += 10 * c
    assert s.counters["replies"] == 0
    # 4 per junk burst + 1 per pseudo-frame for each non-codeword; codewords outside a frame are not errors
    assert s.read_register(Reg.RX_ERRORS) == (Status.OK, 5 * len(NON_CODEWORDS))


_NO_SYNC = st.integers(0, 255).filter(lambda x: x != SYNC)


@st.composite
def _garbage(draw, max_len=4):
    """Up to max_len bytes without SYNC, optionally ending in SYNC (+1 byte): a truncated frame the next burst resets."""
    body = draw(st.lists(_NO_SYNC, max_size=max_len))
    tail = draw(st.sampled_from([[], [SYNC], [SYNC, draw(_NO_SYNC)]]))
    return bytes(body[: max_len - len(tail)] + tail)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cycles=st.lists(st.tuples(st.booleans(), _garbage(), _garbage()), min_size=1, max_size=25),
    address=st.integers(0, 5),
)
def test_random_garbage_between_syncs_one_reply_per_valid_sync(cycles, address):
    """SPEC 9.2/5.7: with random garbage bursts before and after each (possibly missing) sync frame, spaced more than
    1.5 characters apart, the slave gives exactly one sample reply per valid sync, on time, and RX_ERRORS counts every
    non-codeword."""
    s = make_slave(address)
    b = Bench(s)
    c = SCH.char_ns
    errors = 0
    cycles = [(True, *cycles[0][1:])] + cycles[1:]  # cycle 0's sync completes the lock (LOCK_SYNCS in a row, SPEC 5.9)
    for present, before, after in cycles:
        k = b.k
        T = b.T(k)
        if before:  # ends 2 characters before the sync frame starts (first character by T - 1000 us)
            errors += sum(lookup_symbol(x) is None for x in before)
            assert s.receive(before, T - 2 * c) == []
        out = b.cycle(skip=not present)
        if present:
            tx, decoded = sample_of(out)
            assert out == [tx]
            assert tx.t_start_ns == T + SCH.slots[address].start_ns
            assert decoded == (SampleStatus.OK, 14)
        else:
            assert out == []
        if after:  # first character ends 2 characters after the sync frame; the last by T + 1800 us
            errors += sum(lookup_symbol(x) is None for x in after)
            assert s.receive(after, T + SCH.sync_end_ns + (1 + len(after)) * c) == []
    assert s.counters["replies"] == sum(p for p, _, _ in cycles)
    assert s.read_register(Reg.RX_ERRORS) == (Status.OK, errors)


_MGMT_BYTE = st.one_of(
    st.just(IDLE), st.sampled_from(DATA_CODEWORDS), st.integers(0, 255).filter(lambda x: x != SYNC)
)


@settings(max_examples=60, deadline=None)
@given(
    stream=st.lists(
        st.one_of(
            st.tuples(st.just("byte"), _MGMT_BYTE),
            st.tuples(st.just("skip"), st.none()),
            st.tuples(st.just("request"), st.builds(Request, st.integers(0, 15), st.integers(0, 3),
                                                      st.integers(0, 63), st.integers(0, 0xFFFF))),
        ),
        max_size=40,
    )
)
def test_samples_unaffected_by_anything_on_the_management_path(stream):
    """SPEC 9.2: whatever arrives in the MGMT position (garbage, partial or foreign requests, bad symbols, missed
    syncs) the slave answers every sync with its sample, on time; requests for other slaves change nothing."""
    s = make_slave(5)
    b = Bench(s)
    sample_of(b.cycle())  # cycle 0's sync completes the lock (LOCK_SYNCS in consecutive cycles, SPEC 5.9)
    for kind, item in stream:
        if kind == "request":
            if item.address in (5, BROADCAST) and item.op == Op.WRITE:
                continue  # a well-formed write to us legitimately changes things; tested elsewhere
            symbols = item.symbols()
            for sym in symbols[: len(symbols) - (item.register % 3)]:  # sometimes truncated
                k = b.k
                tx, _ = sample_of(b.cycle(sym))
                assert tx.t_start_ns == b.T(k) + SCH.slots[5].start_ns
            continue
        k = b.k
        if kind == "skip":
            assert b.cycle(skip=True) == []
            continue
        out = b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, encode_data(k % 64), item]))
        tx, decoded = sample_of(out)
        assert tx.t_start_ns == b.T(k) + SCH.slots[5].start_ns and decoded == (SampleStatus.OK, 14)
    assert s.mode is Mode.RUN and s.read_register(Reg.SLOT) == (Status.OK, 5)
    assert s.read_register(Reg.ADC_GAIN) == (Status.OK, 4096)


# ---------------------------------------------------------------- SPEC 6: management end to end


def test_read_protocol_version_and_firmware_id_timing():
    """SPEC 6.4/6.7: READ answered from the cycle after the last request symbol, 7 symbols one per cycle."""
    b = Bench(make_slave(3))
    last, syms = b.transact(Request(3, Op.READ, Reg.PROTOCOL_VERSION), tail=12)
    assert [k for k, _ in syms] == list(range(last + 1, last + 1 + RESPONSE_LENGTH))
    r = parse_response([s for _, s in syms])
    assert (r.address, r.status, r.register, r.value) == (3, Status.OK, Reg.PROTOCOL_VERSION, 0x0101)
    r = b.response(Request(3, Op.READ, Reg.FIRMWARE_ID))
    assert (r.address, r.status, r.register, r.value) == (3, Status.OK, Reg.FIRMWARE_ID, 0x4C01)


def test_request_needs_idle_at_power_up():
    """SPEC 6.3/6.8: at power-up the assembler waits for an IDLE; a request not preceded by one is not taken."""
    b = Bench(make_slave(0))
    for sym in Request(0, Op.READ, Reg.FIRMWARE_ID).symbols():
        b.cycle(sym)
    b.idle(RESPONSE_LENGTH + 2)
    assert b.mgmt_symbols(0) == []
    assert b.response(Request(0, Op.READ, Reg.FIRMWARE_ID)).value == 0x4C01  # after an IDLE it works


def test_samples_continue_during_management():
    """SPEC 1.3/6.9: management never takes a sample slot; samples are answered every cycle throughout."""
    b = Bench(make_slave(5))
    b.transact(Request(5, Op.READ, Reg.STATUS))
    for k in b.log:
        assert len(b.samples(k)) == 1
        assert b.samples(k)[0].t_start_ns == b.T(k) + SCH.slots[5].start_ns


def test_response_symbol_skipped_on_missed_sync():
    """SPEC 6.4: a response symbol is tied to its cycle; a missed sync skips that symbol, the rest keep their cycles."""
    b = Bench(make_slave(2))
    req = Request(2, Op.READ, Reg.FIRMWARE_ID)
    last = b.send_request(req.symbols())
    b.idle(2)  # symbols 0, 1
    b.cycle(skip=True)  # symbol 2 lost
    b.idle(6)
    syms = b.mgmt_symbols(last)
    full = Response(2, Status.OK, Reg.FIRMWARE_ID, 0x4C01).symbols()
    assert [k - last - 1 for k, _ in syms] == [0, 1, 3, 4, 5, 6]
    assert [s for _, s in syms] == [full[j] for j in (0, 1, 3, 4, 5, 6)]


def test_write_slot_moves_reply_and_reads_back():
    """SPEC 6.7: SLOT write answered OK with the new value; the sample reply moves to the new slot; read-back."""
    b = Bench(make_slave(1))
    r = b.response(Request(1, Op.WRITE, Reg.SLOT, 4))
    assert (r.status, r.register, r.value) == (Status.OK, Reg.SLOT, 4)
    k = b.k
    tx, _ = sample_of(b.cycle())
    assert tx.t_start_ns == b.T(k) + SCH.slots[4].start_ns
    assert b.response(Request(1, Op.READ, Reg.SLOT)).value == 4
    # the management response still comes in the management slot (checked in mgmt_symbols), under address 1
    assert b.response(Request(1, Op.READ, Reg.SLOT)).address == 1


def test_write_slot_takes_effect_from_the_next_cycle():
    """SPEC 6.7: SLOT 'takes effect from the next cycle': the reply of the cycle that completes the write is still in
    the old slot, every later one in the new slot."""
    b = Bench(make_slave(1))
    last = b.send_request(Request(1, Op.WRITE, Reg.SLOT, 4).symbols())
    b.idle(3)
    slots = {k: SCH.slot_for_start(b.samples(k)[0].t_start_ns - b.T(k)) for k in range(last - 1, last + 4)}
    assert slots == {last - 1: 1, last: 1, last + 1: 4, last + 2: 4, last + 3: 4}


def test_write_adc_gain_and_offset_change_the_value():
    """SPEC 6.7: ADC_GAIN (Q4.12) and ADC_OFFSET (signed Q12.4) writes read back and change the converted value."""
    b = Bench(make_slave(0))
    assert b.response(Request(0, Op.READ, Reg.ADC_GAIN)).value == 4096
    assert b.response(Request(0, Op.READ, Reg.ADC_OFFSET)).value == 4 * 16  # factory offset (SPEC 6.8)
    r = b.response(Request(0, Op.WRITE, Reg.ADC_GAIN, 8192))  # gain 2.0
    assert (r.status, r.value) == (Status.OK, 8192)
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.OK, 4 + 20) == adc_value(STRAIN_UE, gain=8192)
    assert b.response(Request(0, Op.READ, Reg.ADC_GAIN)).value == 8192
    r = b.response(Request(0, Op.WRITE, Reg.ADC_OFFSET, 0xFFF0))  # -1.0 counts
    assert (r.status, r.value) == (Status.OK, 0xFFF0)
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.OK, -1 + 20)
    r = b.response(Request(0, Op.WRITE, Reg.ADC_OFFSET, 0x0028))  # +2.5 counts: 2.5 + 20 + 0.5 rounds to 23
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.OK, 23)
    assert b.response(Request(0, Op.READ, Reg.ADC_OFFSET)).value == 0x0028


@settings(max_examples=25, deadline=None)
@given(reg=st.integers(0x10, 0x1F), value=st.integers(0, 0xFFFF))
def test_cal_registers_write_read_back(reg, value):
    """SPEC 6.7: CAL_0..CAL_15 are RW 16-bit registers: any value writes OK and reads back; others are untouched."""
    b = Bench(make_slave(4))
    r = b.response(Request(4, Op.WRITE, reg, value))
    assert (r.address, r.status, r.register, r.value) == (4, Status.OK, reg, value)
    assert b.response(Request(4, Op.READ, reg)).value == value
    other = 0x10 + (reg - 0x10 + 1) % 16
    assert b.slave.read_register(other) == (Status.OK, 0)


def test_write_read_only_registers():
    """SPEC 6.5/6.7: a WRITE to a RO register is answered READ_ONLY with its unchanged value."""
    b = Bench(make_slave(2, calibrated=True))
    b.idle()
    b.cycle(skip=True)  # SYNCS_MISSED = 1 so the counter is not trivially 0
    expect = {
        Reg.PROTOCOL_VERSION: 0x0101,
        Reg.FIRMWARE_ID: 0x4C01,
        Reg.STATUS: 1,
        Reg.SYNCS_MISSED: 1,
        Reg.RX_ERRORS: 0,
        Reg.MGMT_ERRORS: 0,
    }
    for reg, value in expect.items():
        r = b.response(Request(2, Op.WRITE, reg, 0x1234))
        assert (r.status, r.register, r.value) == (Status.READ_ONLY, reg, value), reg.name
        assert b.slave.read_register(reg) == (Status.OK, value), reg.name


@pytest.mark.parametrize("op", [Op.READ, Op.WRITE])
@pytest.mark.parametrize("reg", [0x0E, 0x0F, 0x20, 0x3F])
def test_bad_register(op, reg):
    """SPEC 6.7: any other register number is BAD_REGISTER (read or write); nothing changes."""
    s = make_slave(1)
    b = Bench(s)
    before = dict(s.registers)
    r = b.response(Request(1, op, reg, 77))
    assert (r.address, r.status, r.register) == (1, Status.BAD_REGISTER, reg)
    assert s.registers == before


@pytest.mark.parametrize(
    "reg, value", [(Reg.MODE, 7), (Reg.MODE, 3), (Reg.SLOT, 6), (Reg.SLOT, 15), (Reg.SLOT, 0xFFFF), (Reg.ADC_GAIN, 0), (Reg.CALIBRATED, 2)]
)
def test_out_of_range_write_bad_command_unchanged(reg, value):
    """SPEC 6.5/6.7: out-of-range values are BAD_COMMAND, answered with the unchanged value, and not applied."""
    s = make_slave(3)
    b = Bench(s)
    before = s.read_register(reg)[1]
    r = b.response(Request(3, Op.WRITE, reg, value))
    assert (r.status, r.register, r.value) == (Status.BAD_COMMAND, reg, before)
    assert s.read_register(reg) == (Status.OK, before)
    k = b.k
    tx, decoded = sample_of(b.cycle())  # still RUN, slot 3, gain 1.0
    assert tx.t_start_ns == b.T(k) + SCH.slots[3].start_ns and decoded == (SampleStatus.OK, 14)


@pytest.mark.parametrize("op", [2, 3])
def test_reserved_ops_bad_command(op):
    """SPEC 6.6: ops 2 and 3 have the READ length and are answered BAD_COMMAND."""
    req = Request(0, op, Reg.MODE)
    assert len(req.symbols()) == 4
    s = make_slave(0)
    b = Bench(s)
    r = b.response(req)
    assert (r.address, r.status, r.register) == (0, Status.BAD_COMMAND, Reg.MODE)
    assert s.mode is Mode.RUN


def test_requests_for_another_address_ignored():
    """SPEC 6.2/9.2: requests for another slave are not answered and change nothing."""
    s = make_slave(2)
    b = Bench(s)
    before = dict(s.registers)
    for req in (
        Request(3, Op.READ, Reg.FIRMWARE_ID),
        Request(1, Op.WRITE, Reg.MODE, int(Mode.IDLE)),
        Request(14, Op.WRITE, Reg.SLOT, 5),
        Request(0, Op.WRITE, Reg.CAL_0, 99),
    ):
        last, syms = b.transact(req)
        assert syms == []
    assert s.registers == before
    assert all(len(b.samples(k)) == 1 for k in b.log)
    assert s.read_register(Reg.MGMT_ERRORS) == (Status.OK, 0)  # well-formed, just not ours: not an error


def test_broadcast_write_applied_by_all_never_answered():
    """SPEC 6.2: a broadcast WRITE of MODE is applied by every slave and answered by none."""
    slaves = [make_slave(a) for a in range(DEFAULT.n_slaves)]
    b = Bench(*slaves)
    b.send_request(Request(BROADCAST, Op.WRITE, Reg.MODE, int(Mode.TEST_PATTERN)).symbols())
    b.idle(RESPONSE_LENGTH + 2)
    for i, s in enumerate(slaves):
        assert s.mode is Mode.TEST_PATTERN
        assert b.mgmt_symbols(0, slave=i) == []
        k = b.k - 1
        tx, = b.log[k][i]
        assert decode_sample(tx.data) == (SampleStatus.OK, pattern(k, i))
    # SPEC 7.5: slaves that latched the same sync satisfy value_i - 13 i = const (mod 64)
    k = b.k - 1
    vals = [decode_sample(b.log[k][i][0].data)[1] for i in range(len(slaves))]
    assert len({(v - 13 * i) % 64 for i, v in enumerate(vals)}) == 1


def test_broadcast_read_ignored():
    """SPEC 6.2: only WRITE may be broadcast; a broadcast READ (or reserved op) gets no answer from anyone."""
    slaves = [make_slave(a) for a in range(3)]
    b = Bench(*slaves)
    for req in (Request(BROADCAST, Op.READ, Reg.FIRMWARE_ID), Request(BROADCAST, 2, Reg.MODE)):
        b.send_request(req.symbols())
        b.idle(RESPONSE_LENGTH + 2)
    for i, s in enumerate(slaves):
        assert b.mgmt_symbols(0, slave=i) == []
        assert s.mode is Mode.RUN
    # and the slaves still answer a normal request right after
    assert b.response(Request(1, Op.READ, Reg.FIRMWARE_ID), slave=1).value == 0x4C01


def _request_broken_at(b, syms, at, broken_cycle, then_symbol=False):
    """An IDLE, then the request one symbol a cycle, except that ``broken_cycle()`` runs in place of symbol ``at`` (or
    just before it, ``then_symbol``)."""
    b.idle()
    for i, sym in enumerate(syms):
        if i == at:
            broken_cycle()
            if not then_symbol:
                continue
        b.cycle(sym)


def _abort_then_recover(s, b, send_broken, extra_checks=None):
    """Run a broken request, check no response and MGMT_ERRORS + 1, then a good one (after an IDLE) works."""
    errors = s.read_register(Reg.MGMT_ERRORS)[1]
    start = b.k
    send_broken()
    b.idle(RESPONSE_LENGTH + 2)
    assert b.mgmt_symbols(start) == []
    assert s.read_register(Reg.MGMT_ERRORS) == (Status.OK, errors + 1)
    assert s.read_register(Reg.CAL_0 + 3) == (Status.OK, 0)  # the broken write was not applied
    r = b.response(Request(s.address, Op.WRITE, Reg.CAL_0 + 3, 4242))
    assert (r.status, r.value) == (Status.OK, 4242)
    assert all(len(b.samples(k)) == 1 for k in b.log if k >= start and b.log[k][0])  # samples never stopped


def test_abort_on_corrupted_mgmt_symbol():
    """SPEC 6.3/9.2: a non-codeword in the MGMT position aborts the request, counted in MGMT_ERRORS."""
    s = make_slave(1)
    b = Bench(s)
    syms = Request(1, Op.WRITE, Reg.CAL_0 + 3, 777).symbols()
    broken = lambda: b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, encode_data(b.k % 64), 0x00]))
    _abort_then_recover(s, b, lambda: _request_broken_at(b, syms, 3, broken))
    assert s.read_register(Reg.RX_ERRORS) == (Status.OK, 1)


def test_abort_on_control_symbol_in_mgmt_position():
    """SPEC 4.4/6.3: MGMT must be a data symbol or IDLE; any other control symbol is a corrupted MGMT (abort)."""
    s = make_slave(1)
    b = Bench(s)
    syms = Request(1, Op.WRITE, Reg.CAL_0 + 3, 777).symbols()
    broken = lambda: b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, encode_data(b.k % 64), int(Control.SAT_HIGH)]))
    _abort_then_recover(s, b, lambda: _request_broken_at(b, syms, 1, broken))


def test_abort_on_bad_crc():
    """SPEC 6.5: a request whose CRC fails is discarded and counted."""
    s = make_slave(2)
    b = Bench(s)
    syms = Request(2, Op.WRITE, Reg.CAL_0 + 3, 777).symbols()
    syms[-1] ^= 0x01
    _abort_then_recover(s, b, lambda: b.send_request(syms))


def test_abort_on_value_wider_than_16_bits():
    """SPEC 6.5: V_HI > 15 fails the message even with a correct CRC."""
    s = make_slave(2)
    b = Bench(s)
    body = [(2 << 2) | int(Op.WRITE), Reg.CAL_0 + 3, 16, 0, 1]
    c = crc12(body)
    _abort_then_recover(s, b, lambda: b.send_request(body + [c >> 6, c & 63]))


def test_abort_on_idle_inside_request():
    """SPEC 6.3: an IDLE inside a request aborts it; that IDLE also frames the next request."""
    s = make_slave(0)
    b = Bench(s)
    syms = Request(0, Op.WRITE, Reg.CAL_0 + 3, 777).symbols()
    _abort_then_recover(s, b, lambda: b.send_request(syms[:3]))  # the following IDLE truncates it
    # the IDLE alone is enough framing: a request right after the aborting IDLE is taken
    b2 = Bench(make_slave(0))
    b2.idle()
    for sym in Request(0, Op.WRITE, Reg.CAL_0, 5).symbols()[:2]:
        b2.cycle(sym)
    last = b2.send_request(Request(0, Op.READ, Reg.CAL_0).symbols(), idle_before=1)
    b2.idle(RESPONSE_LENGTH + 1)
    syms = b2.mgmt_symbols(last)
    r = parse_response([x for _, x in syms])
    assert (r.status, r.register, r.value) == (Status.OK, Reg.CAL_0, 0)
    assert b2.slave.read_register(Reg.MGMT_ERRORS) == (Status.OK, 1)


def test_abort_on_missed_sync_inside_request():
    """SPEC 6.3/9.3: a missed sync inside a request aborts it (MGMT_ERRORS); SYNCS_MISSED counts the cycle."""
    s = make_slave(3)
    b = Bench(s)
    syms = Request(3, Op.WRITE, Reg.CAL_0 + 3, 777).symbols()
    _abort_then_recover(s, b, lambda: _request_broken_at(b, syms, 4, lambda: b.cycle(skip=True), then_symbol=True))
    assert s.read_register(Reg.SYNCS_MISSED) == (Status.OK, 1)


def test_after_abort_waits_for_idle_before_next_header():
    """SPEC 6.3: after a corrupted symbol the slave waits for an IDLE; a request sent without one is not taken."""
    s = make_slave(1)
    b = Bench(s)
    syms = Request(1, Op.WRITE, Reg.CAL_0 + 3, 777).symbols()
    b.idle()
    b.cycle(syms[0])
    b.cycle(raw=bytes([PREAMBLE_BYTE, SYNC, encode_data(b.k % 64), 0x00]))  # abort
    start = b.k
    for sym in syms:  # immediately, no IDLE in between
        b.cycle(sym)
    b.idle(RESPONSE_LENGTH + 2)
    assert b.mgmt_symbols(start) == []
    assert s.read_register(Reg.CAL_0 + 3) == (Status.OK, 0)
    assert b.response(Request(1, Op.WRITE, Reg.CAL_0 + 3, 777)).value == 777


def test_back_to_back_requests_without_idle_second_ignored():
    """SPEC 6.3: the master MUST send an IDLE between requests; a slave takes a header only after an IDLE, so a request
    that follows the previous one's last symbol directly is not taken."""
    s = make_slave(2)
    b = Bench(s)
    first = Request(2, Op.WRITE, Reg.CAL_0, 11).symbols()
    second = Request(2, Op.WRITE, Reg.CAL_0 + 1, 22).symbols()
    last = b.send_request(first + second)
    b.idle(RESPONSE_LENGTH + 3)
    assert s.read_register(Reg.CAL_0) == (Status.OK, 11)
    assert s.read_register(Reg.CAL_0 + 1) == (Status.OK, 0)
    first_last = last - len(second)
    syms = b.mgmt_symbols(first_last)
    assert [k for k, _ in syms] == list(range(first_last + 1, first_last + 1 + RESPONSE_LENGTH))
    assert parse_response([x for _, x in syms]).register == Reg.CAL_0


def test_mgmt_errors_readable_through_management():
    """SPEC 6.7: MGMT_ERRORS counts aborted and failed requests, readable over the management path."""
    s = make_slave(4)
    b = Bench(s)
    bad = Request(4, Op.READ, Reg.MODE).symbols()
    bad[2] ^= 0x20
    b.send_request(bad)
    b.send_request(Request(4, Op.READ, Reg.MODE).symbols()[:2])  # truncated by the next IDLE
    b.idle()
    assert b.response(Request(4, Op.READ, Reg.MGMT_ERRORS)).value == 2


# ---------------------------------------------------------------- SPEC 7: modes and statuses


def test_mode_idle_no_samples_but_management():
    """SPEC 7.6: MODE = IDLE: no sample replies, management still answered; RUN restores samples."""
    s = make_slave(2)
    b = Bench(s)
    assert s.mode is Mode.RUN  # SPEC 6.8 power-up
    r = b.response(Request(2, Op.WRITE, Reg.MODE, int(Mode.IDLE)))
    assert (r.status, r.value) == (Status.OK, int(Mode.IDLE))
    start = b.k
    r = b.response(Request(2, Op.READ, Reg.FIRMWARE_ID))
    assert r.value == 0x4C01
    assert all(b.samples(k) == [] for k in range(start, b.k))
    b.response(Request(2, Op.WRITE, Reg.MODE, int(Mode.RUN)))
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.OK, 14)


def test_mode_test_pattern_values():
    """SPEC 7.5: TEST_PATTERN replies (5*SEQ + 13*address + 7) mod 64 with the cycle's SEQ, across the SEQ wrap."""
    for address in (0, 5):
        s = make_slave(address)
        b = Bench(s)
        b.response(Request(address, Op.WRITE, Reg.MODE, int(Mode.TEST_PATTERN)))
        b.idle(60 - b.k)  # SEQ = k mod 64: on to the wrap
        for _ in range(10):
            k = b.k
            tx, decoded = sample_of(b.cycle())
            assert tx.t_start_ns == b.T(k) + SCH.slots[address].start_ns
            assert decoded == (SampleStatus.OK, pattern(k % 64, address))
        # a SEQ out of step is a foreign network's sync (SPEC 5.9): not answered, counted
        assert b.cycle(seq=17) == [] and s.read_register(Reg.FOREIGN_SYNCS) == (Status.OK, 1)


def test_not_calibrated_status():
    """SPEC 3.3/6.7/7.2: with CALIBRATED = 0 RUN replies NOT_CALIBRATED; writing 1 gives values; STATUS bit 0."""
    s = make_slave(1, calibrated=False)
    b = Bench(s)
    for _ in range(3):
        tx, decoded = sample_of(b.cycle())
        assert decoded == (SampleStatus.NOT_CALIBRATED, None)
        assert tx.data == bytes([int(Control.NOT_CALIBRATED)])
    assert s.latch_log[-1][1:] == (SampleStatus.NOT_CALIBRATED, None)
    assert b.response(Request(1, Op.READ, Reg.STATUS)).value & 1 == 0
    assert b.response(Request(1, Op.WRITE, Reg.CALIBRATED, 1)).status is Status.OK
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.OK, 14)
    assert b.response(Request(1, Op.READ, Reg.STATUS)).value & 1 == 1
    assert b.response(Request(1, Op.WRITE, Reg.CALIBRATED, 0)).value == 0
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.NOT_CALIBRATED, None)


def test_not_calibrated_test_pattern_unaffected():
    """SPEC 6.7/7.5: CALIBRATED = 0 affects RUN mode only; TEST_PATTERN still sends the pattern."""
    s = make_slave(3, calibrated=False)
    s.write_register(Reg.MODE, int(Mode.TEST_PATTERN))
    b = Bench(s)
    for _ in range(3):
        k = b.k
        _, decoded = sample_of(b.cycle())
        assert decoded == (SampleStatus.OK, pattern(k, 3))


@pytest.mark.parametrize(
    "strain, expected",
    [
        (1e5, (SampleStatus.SAT_HIGH, None)),
        (-1e5, (SampleStatus.SAT_LOW, None)),
        (1440.0, (SampleStatus.SAT_HIGH, None)),  # 4 + 60 = 64 counts: one above the top code
        (1416.0, (SampleStatus.OK, 63)),  # 4 + 59: the top code
        (-96.0, (SampleStatus.OK, 0)),  # 4 - 4: the bottom code
        (-120.0, (SampleStatus.SAT_LOW, None)),  # 4 - 5 = -1
    ],
)
def test_adc_saturation_status(strain, expected):
    """SPEC 7.2: outside the ADC range the slave replies SAT_LOW / SAT_HIGH; STATUS bit 2 flags saturation."""
    s = make_slave(0, strain)
    b = Bench(s)
    tx, decoded = sample_of(b.cycle())
    assert decoded == expected == adc_value(strain)
    assert s.latch_log[-1][1:] == expected
    saturated = expected[0] in (SampleStatus.SAT_LOW, SampleStatus.SAT_HIGH)
    assert (s.read_register(Reg.STATUS)[1] >> 2) & 1 == saturated


def test_adc_fault_status():
    """SPEC 7.2/6.7: a faulty gauge or converter replies ADC_FAULT; STATUS bit 1; clears when the fault does."""
    s = make_slave(4)
    b = Bench(s)
    s.adc.fault = True
    for _ in range(2):
        tx, decoded = sample_of(b.cycle())
        assert decoded == (SampleStatus.ADC_FAULT, None)
        assert tx.data == bytes([int(Control.ADC_FAULT)])
    assert b.response(Request(4, Op.READ, Reg.STATUS)).value == 0b011
    s.adc.fault = False
    _, decoded = sample_of(b.cycle())
    assert decoded == (SampleStatus.OK, 14)
    assert s.read_register(Reg.STATUS) == (Status.OK, 0b001)


def test_multi_symbol_status_padding():
    """SPEC 7.3: in a multi-symbol reply a status comes first, the rest is IDLE."""
    params = ProtocolParams(sample_bits=12, cycle_hz=200)
    s = make_slave(1, 1e6, params)
    b = Bench(s, params=params)
    tx, = b.cycle()
    assert tx.data == bytes([int(Control.SAT_HIGH), IDLE])


# ---------------------------------------------------------------- deliberate faults (SlaveFaults)


def test_fault_late_reply():
    """SPEC 5.4 (fault injection): late_reply_ns shifts every sample reply by exactly that much."""
    s = make_slave(2, faults=SlaveFaults(late_reply_ns=40_000))
    b = Bench(s)
    for _ in range(3):
        k = b.k
        tx, decoded = sample_of(b.cycle())
        assert tx.t_start_ns == b.T(k) + SCH.slots[2].start_ns + 40_000
        assert SCH.slot_for_start(tx.t_start_ns - b.T(k)) is None  # outside every window: LATE at the master
        assert decoded == (SampleStatus.OK, 14)


def test_fault_drop_all():
    """SPEC 8.3 MISSING (fault injection): drop_p = 1 sends no sample reply at all."""
    s = make_slave(0, faults=SlaveFaults(drop_p=1.0))
    b = Bench(s)
    for _ in range(20):
        assert b.cycle() == []
    assert len(s.latch_log) > 0  # it still latched


def test_fault_corrupt_all():
    """SPEC 3.4/7.4 (fault injection): corrupt_p = 1 sends a non-codeword or a different codeword, on time."""
    s = make_slave(3, faults=SlaveFaults(corrupt_p=1.0))
    clean = encode_data(14)
    b = Bench(s)
    for _ in range(30):
        k = b.k
        tx, = b.cycle()
        assert tx.kind == "sample" and tx.t_start_ns == b.T(k) + SCH.slots[3].start_ns
        assert len(tx.data) == 1 and tx.data[0] != clean
        assert lookup_symbol(tx.data[0]) is None or lookup_symbol(tx.data[0]) != 14


def test_fault_ignore_commands():
    """SPEC 6.4 (fault injection): ignore_commands never answers and never applies a request; samples continue."""
    s = make_slave(1, faults=SlaveFaults(ignore_commands=True))
    b = Bench(s)
    for req in (Request(1, Op.READ, Reg.FIRMWARE_ID), Request(1, Op.WRITE, Reg.MODE, int(Mode.IDLE)),
                Request(BROADCAST, Op.WRITE, Reg.SLOT, 5)):
        _, syms = b.transact(req)
        assert syms == []
    assert s.mode is Mode.RUN and s.read_register(Reg.SLOT) == (Status.OK, 1)
    assert all(len(b.samples(k)) == 1 for k in b.log)


def test_fault_stuck_sample():
    """SPEC 7.1 (fault injection): stuck_sample repeats the first value while the strain changes."""
    stuck = make_slave(0, Ramp(24.0 / 3.3333, T0), faults=SlaveFaults(stuck_sample=True))
    healthy = make_slave(0, Ramp(24.0 / 3.3333, T0))
    b = Bench(stuck, healthy)
    for _ in range(12):
        b.cycle()
    stuck_values = [decode_sample(b.log[k][0][0].data) for k in b.log]
    healthy_values = [decode_sample(b.log[k][1][0].data) for k in b.log]
    assert len(set(healthy_values)) > 5  # the strain really changes
    assert set(stuck_values) == {healthy_values[0]}


# ---------------------------------------------------------------- burst vs character-by-character delivery


_FRAME_BYTE = st.one_of(st.sampled_from(DATA_CODEWORDS), st.sampled_from([IDLE, 0x00, 0xFF, int(Control.SAT_LOW)]))


@settings(max_examples=60, deadline=None)
@given(
    cycles=st.lists(
        st.tuples(
            st.sampled_from(["frame", "skip", "no_pre", "bad_pre"]),
            _FRAME_BYTE,  # SEQ byte
            st.one_of(st.just(IDLE), st.sampled_from(DATA_CODEWORDS), _FRAME_BYTE),  # MGMT byte
        ),
        min_size=1,
        max_size=30,
    ),
    address=st.integers(0, 5),
    mode=st.sampled_from([Mode.RUN, Mode.TEST_PATTERN]),
)
def test_whole_frame_burst_equals_character_by_character(cycles, address, mode):
    """SPEC 3.1/5.2/5.7: a sync frame delivered as one burst or one character at a time (each ending at its own
    time) gives the same replies at the same times and the same counters: the latch is the SYNC stop bit either way."""
    burst, chars = make_slave(address), make_slave(address)
    for s in (burst, chars):
        s.write_register(Reg.MODE, int(mode))
    c = SCH.char_ns
    for k, (kind, seq_byte, mgmt_byte) in enumerate(cycles):
        if kind == "skip":
            continue
        T = T0 + DEFAULT.cycle_start_ns(k)
        pre = {"frame": [PREAMBLE_BYTE], "no_pre": [], "bad_pre": [0x00]}[kind]
        frame = bytes(pre + [SYNC, seq_byte, mgmt_byte])
        end = T + SCH.sync_end_ns
        out_burst = burst.receive(frame, end)
        out_chars = []
        for i, byte in enumerate(frame):
            out_chars += chars.receive(bytes([byte]), end - (len(frame) - 1 - i) * c)
        assert out_burst == out_chars
        assert burst.deaf_until_ns == chars.deaf_until_ns
        assert list(burst.latch_log) == list(chars.latch_log)
        if burst.latch_log:
            assert burst.latch_log[-1][0] == end - 2 * c  # the SYNC character's stop bit
    assert burst.counters == chars.counters
    assert burst.registers == chars.registers
    assert burst.assembler.errors == chars.assembler.errors


def test_counters_wrap_mod_2_16():
    """SPEC 6.7: SYNCS_MISSED counts cycles without a sync mod 2^16."""
    s = make_slave(0)
    b = Bench(s)
    b.idle()
    b.k += 65_537  # 65537 cycles without a sync
    b.idle(LOCK_SYNCS)  # the lock is lost over so long a gap and taken again (SPEC 5.9)
    assert s.read_register(Reg.SYNCS_MISSED) == (Status.OK, 1)
    assert b.response(Request(0, Op.READ, Reg.SYNCS_MISSED)).value == 1


def test_preamble_hit_into_sync_restarts_the_frame_at_the_real_sync():
    """SPEC 4.2 (1.1): PRE 0xf0 is two bit errors from SYNC 0xd8; SYNC where SEQ is due restarts the frame there, so the
    sampling instant and every reply are timed from the real SYNC, not one character early."""
    assert bin(PREAMBLE_BYTE ^ SYNC).count("1") == 2
    b = Bench(make_slave(3))
    b.idle()
    k = b.k
    tx, decoded = sample_of(b.cycle(raw=bytes([SYNC, SYNC, encode_data(k), IDLE])))
    assert tx.t_start_ns == b.T(k) + SCH.slots[3].start_ns and decoded == (SampleStatus.OK, 14)
