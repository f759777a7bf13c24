"""The C master's core (firmware_sim/avr/master_core.c) against the Python master, and the host-side reader of its
serial line (protocol/hostline.py, SPEC 12).

master_sim (tests/master_sim.c) drives the C core from text lines: the same received characters go to it and to
legnet/master.py's classification, and the C master's host stream, read back by HostStreamReader, must give the same
records. Then the reader is fuzzed with that stream: garbage, truncated frames, flipped bytes and a reset of the master
mid-stream; every frame that arrived intact must be delivered, in order, and nothing else. Needs gcc and make (the
host build of the core; no AVR tools)."""
import random
import shutil
import subprocess
from pathlib import Path

import pytest

from legnet.clocks import VirtualClock
from legnet.links.base import RxFrame
from legnet.master import Master
from protocol import hostline
from protocol.coding import Control, encode_data
from protocol.errors import ProtocolError
from protocol.frames import SampleStatus
from protocol.params import ProtocolParams
from protocol.records import CycleRecord
from protocol.schedule import CycleSchedule

from processes import require_avr_tools

ROOT = Path(__file__).parent.parent
PARAMS = ProtocolParams()
SCHEDULE = CycleSchedule(PARAMS)
F_CPU = 16_000_000
NS_PER_TICK = 62.5
FIRST_TICKS = 16000  # the first lead-in sync is due 1 ms after power-up
PERIOD_NUM, PERIOD_DEN = 160_000, 3  # ticks per cycle at 16 MHz and 300 Hz, as a fraction
CHAR_NS = PARAMS.airtime_ns(1)


@pytest.fixture(scope="module")
def master_sim(tmp_path_factory):
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("the C master's host build needs gcc and make")
    out = tmp_path_factory.mktemp("avr")
    subprocess.run(["make", "-s", "-C", str(ROOT / "firmware_sim" / "avr"), f"BUILD={out}", "master-tests"],
                   check=True, capture_output=True, timeout=120)
    return out / "master_sim"


def run_sim(exe: Path, lines: list[str]) -> list[str]:
    out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


def deadline_ticks(k: int) -> int:
    """The C master's deadline of cycle k: the absolute grid from the first lead-in sync (cycle -5)."""
    j = k + 5
    return FIRST_TICKS + j * PERIOD_NUM // PERIOD_DEN


def random_cycle(rng: random.Random) -> list[tuple[int, bytes, bool]]:
    """Characters one cycle may bring, as (offset of the frame's first bit from the sync's in ns, data, framing
    error), in time order and never overlapping (a UART receives one character at a time). Offsets are multiples of
    125 ns (two ticks at 16 MHz), so both sides see the same times."""
    frames = []
    t_free = 0  # the line is free from here on
    half = SCHEDULE.guard_ns // 2
    if rng.random() < 0.1:
        frames.append((rng.randrange(0, 600_000, 125), bytes([rng.randrange(256)]), False))  # stray, before slot 0
    for slot in SCHEDULE.slots:
        start = slot.start_ns
        kind = rng.choices(["none", "ok", "edge", "late", "status", "byte", "fe", "double", "idle"],
                           [1, 6, 2, 2, 1, 1, 1, 1, 1])[0]
        if kind == "none":
            continue
        if kind == "ok":
            off = start + rng.randrange(-half + 125, half, 125)
        elif kind == "edge":
            off = start + rng.choice([-half, half, -half - 125, half + 125])  # the last on-time and first late
        elif kind == "late":
            off = start + rng.choice([-1, 1]) * rng.randrange(half + 125, 2 * half, 125)
        else:
            off = start + rng.randrange(-5000, 5000, 125)
        off = max(off, t_free + 10_000)  # apart from the last: a frame of its own on both sides
        data = bytes([encode_data(rng.randrange(64))])
        fe = False
        if kind == "status":
            data = bytes([int(rng.choice([Control.SAT_LOW, Control.SAT_HIGH, Control.ADC_FAULT, Control.NOT_CALIBRATED]))])
        elif kind == "byte":
            data = bytes([rng.randrange(256)])
        elif kind == "fe":
            fe = True
        elif kind == "double":
            data = data + bytes([encode_data(rng.randrange(64))])  # two characters back to back: one frame of two
        elif kind == "idle":
            data = bytes([int(Control.IDLE)])
        frames.append((off, data, fe))
        t_free = off + len(data) * CHAR_NS
    if rng.random() < 0.1:
        frames.append((max(t_free + 10_000, SCHEDULE.slots[-1].start_ns + 130_000), bytes([encode_data(1)]), False))
    return frames


def python_records(cycles) -> list[CycleRecord]:
    master = Master(PARAMS, object(), VirtualClock())
    out = []
    for k, t_sync, frames in cycles:
        rx = [RxFrame(t_sync + off, t_sync + off + len(d) * CHAR_NS, b"\x00" * len(d) if fe else d)
              for off, d, fe in frames]
        out.append(master._assemble(k, t_sync, 0, rx))
    return out


def c_stream(exe: Path, cycles, lead_in: bool = True, reset_after: int | None = None) -> bytes:
    """The C master's host line for these cycles (each sync sent at its deadline rounded up to an even tick)."""
    lines = ["init 0 %d 1" % round(FIRST_TICKS * NS_PER_TICK)]
    for k in range(-5, 0):
        lines.append("sync %d" % round(deadline_ticks(k) * NS_PER_TICK))
    for i, (k, t_sync, frames) in enumerate(cycles):
        lines.append(f"sync {t_sync}")
        for off, data, fe in frames:
            for j, b in enumerate(data):
                lines.append(f"rx {b} {int(fe)} {t_sync + off + j * CHAR_NS}")
        lines.append("close")
        lines.append("drain")
    out = run_sim(exe, lines)
    assert not any(line.startswith("overrun") for line in out)
    return b"".join(bytes.fromhex(line[5:]) for line in out if line.startswith("host ") and line != "host -")


def make_cycles(rng: random.Random, n: int):
    cycles = []
    for k in range(n):
        d = deadline_ticks(k)
        t_ticks = d + d % 2 + 2 * rng.randrange(4)  # an even tick: a whole number of ns
        cycles.append((k, round(t_ticks * NS_PER_TICK), random_cycle(rng)))
    return cycles


def test_c_master_classifies_every_reply_as_the_python_master(master_sim):
    """SPEC 5.4, 7.4, 8.2: on time, at the window's edges, late, statuses, non-codewords, framing errors, two
    characters in a frame, IDLE in a sample slot, strays: status and value of every slot, cycle by cycle, equal."""
    rng = random.Random(24)
    cycles = make_cycles(rng, 400)
    reader = hostline.HostStreamReader(PARAMS)
    events = reader.feed(c_stream(master_sim, cycles))
    got = [e for e in events if isinstance(e, CycleRecord)]
    want = python_records(cycles)
    assert reader.bad_frames == 0 and isinstance(events[0], hostline.Hello)
    assert len(got) == len(want) == 400
    seen = set()
    for g, w in zip(got, want):
        assert g.cycle == w.cycle
        assert (g.status, g.value) == (w.status, w.value), f"cycle {g.cycle}"
        seen.update(g.status)
    # the stream exercised every verdict the master gives to a received frame
    assert {SampleStatus.OK, SampleStatus.LATE, SampleStatus.CORRUPT, SampleStatus.MISSING, SampleStatus.SAT_LOW} <= seen


def test_reader_times_records_as_the_python_master(master_sim):
    """SPEC 12.6: the sampling instant is cycle 0's deadline + cycle_start(k) + LATENESS + the latch offset, the
    lateness the master measured in its ticks."""
    rng = random.Random(5)
    cycles = make_cycles(rng, 20)
    epoch = round(deadline_ticks(0) * NS_PER_TICK)
    reader = hostline.HostStreamReader(PARAMS, epoch_ns=epoch)
    got = [e for e in reader.feed(c_stream(master_sim, cycles)) if isinstance(e, CycleRecord)]
    for g, (k, t_sync, _) in zip(got, cycles):
        assert g.lateness_ns == round((t_sync / NS_PER_TICK - deadline_ticks(k)) * NS_PER_TICK)
        assert abs(g.sample_time_ns - (t_sync + SCHEDULE.latch_offset_ns)) <= 63  # the grid in ns vs in ticks


def split_frames(stream: bytes) -> list[bytes]:
    """The stream as frames, each with its delimiter (empty chunks kept as b'\\x00')."""
    out, start = [], 0
    for i, b in enumerate(stream):
        if b == 0:
            out.append(stream[start:i + 1])
            start = i + 1
    assert start == len(stream)
    return out


def event_key(e):
    if isinstance(e, CycleRecord):
        return ("C", e.status, e.value, e.lateness_ns)
    return (type(e).__name__, e)


@pytest.mark.parametrize("seed", range(6))
def test_reader_fuzzed_loses_nothing_that_arrived_intact(master_sim, seed):
    """SPEC 12.3, 12.6: garbage (with and without delimiters), frames truncated by a line drop (their delimiter lost
    with them), flipped bytes, and the master reset mid-stream cutting a frame: every frame whose bytes and delimiter
    arrived is delivered, in order, nothing else is, bad chunks are counted, the reset is seen and the host's cycle
    numbers keep increasing."""
    rng = random.Random(seed)
    first = c_stream(master_sim, make_cycles(rng, 150))
    second = c_stream(master_sim, make_cycles(rng, 100))  # the master after a reset: 0x00, HELLO, cycles from 0
    frames_a, frames_b = split_frames(first), split_frames(second)
    cut = frames_a.pop()  # the reset cuts the last frame before it short
    frames = [(f, True) for f in frames_a] + [(cut[:rng.randrange(1, len(cut) - 1)], False)] + [(f, True) for f in frames_b]
    line = bytearray()
    intact = []
    damage = 1
    for f, ok in frames:
        r = rng.random()
        if ok and r < 0.05:  # garbage before it
            g = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            line += g
            damage += 1 + g.count(0)
        if ok and 0.05 <= r < 0.1:  # truncated: a line drop takes its tail and delimiter
            line += f[:rng.randrange(0, len(f) - 1)]
            damage += 1
            continue
        if ok and 0.1 <= r < 0.15 and len(f) > 2:  # a byte error
            i = rng.randrange(len(f) - 1)
            f = f[:i] + bytes([f[i] ^ (1 << rng.randrange(8))]) + f[i + 1:]
            damage += 2
            ok = False
        line += f
        if ok:
            intact.append(f)
    # what the intact frames say, each read alone
    want = []
    ref = hostline.HostStreamReader(PARAMS)
    for f in intact:
        want += [event_key(e) for e in ref.feed(f)]
    reader = hostline.HostStreamReader(PARAMS)
    got = []
    data = bytes(line)
    i = 0
    while i < len(data):  # in pieces of any size, as reads from a serial port come
        n = rng.randrange(1, 200)
        got += reader.feed(data[i:i + n])
        i += n
    assert [event_key(e) for e in got] == want
    assert 0 < reader.bad_frames <= damage
    assert reader.resets == 1
    cycles = [e.cycle for e in got if isinstance(e, CycleRecord)]
    assert cycles == sorted(set(cycles))


def test_reader_joined_midstream_and_refuses_another_version(master_sim):
    """SPEC 12.6: a line opened on a running master starts with a frame's tail: dropped, uncounted. SPEC 12.4: a
    HELLO of another host line version is refused with one clear error."""
    stream = c_stream(master_sim, make_cycles(random.Random(1), 3))
    frames = split_frames(stream)
    tail = frames[2][5:]
    reader = hostline.HostStreamReader(PARAMS, joined=False)
    got = reader.feed(tail + b"".join(frames[3:]))
    assert reader.bad_frames == 0 and len(got) == len(frames) - 3
    body = bytes([hostline.T_HELLO]) + hostline.HELLO.pack(2, 0x0101, 0x4D41, 6, 6, 300, 0, F_CPU, 1)
    with pytest.raises(ProtocolError, match="version 2"):
        hostline.HostStreamReader(PARAMS).feed(hostline.encode_frame(body))


def test_host_line_constants_agree_with_the_c_master():
    """protocol/hostline.py and firmware_sim/avr/master_core.h describe one line (SPEC 12): the frame types, the body
    lengths and the version are the same numbers on both sides."""
    import re

    text = (ROOT / "firmware_sim" / "avr" / "master_core.h").read_text()
    c = {m.group(1): m.group(2) for m in re.finditer(r"#define (LGM_\w+) (\S+)", text)}
    for name in ("HELLO", "CYCLE", "MGMT", "COUNTERS", "HELLO_REQ", "READ", "WRITE", "COUNTERS_REQ"):
        assert int(c[f"LGM_T_{name}"], 16) == getattr(hostline, f"T_{name}"), name
    assert int(c["LGM_HELLO_LEN"]) == 1 + hostline.HELLO.size
    assert int(c["LGM_MGMT_LEN"]) == 1 + hostline.MGMT.size
    assert int(c["LGM_COUNTERS_LEN"]) == 1 + hostline.COUNTERS.size
    assert c["LGM_CYCLE_LEN"] == "(7" and 1 + hostline.CYCLE_HEAD.size == 7  # (7 + 2 * LEGNET_N_SLAVES)
    assert int(c["LGM_HOST_VERSION"]) == hostline.HOST_VERSION and int(c["LGM_MAX_BODY"]) == hostline.MAX_BODY
    assert [int(c[f"LGM_RESULT_{n}"]) for n in ("OK", "FAILED", "QUEUE_FULL", "INVALID", "BROADCAST")] == list(range(5))


def test_cobs_round_trip():
    rng = random.Random(3)
    for n in [0, 1, 2, 253, 254, 255, 600]:
        data = bytes(rng.choice([0, 0, 1, 0xFF, rng.randrange(256)]) for _ in range(n))
        enc = hostline.cobs_encode(data)
        assert 0 not in enc and hostline.cobs_decode(enc) == data
    assert hostline.cobs_decode(b"\x05\x01") is None


# ---------------------------------------------------------------- the master firmware on the emulated ATmega1284P

@pytest.fixture(scope="module")
def master_build():
    from legnet.boards.avr_master import build_master

    require_avr_tools()
    return build_master()


def python_slaves(params):
    from firmware_sim.adc import AdcModel, AdcParams
    from firmware_sim.slave import SlaveFirmware
    from firmware_sim.sources import SineStrain

    return [SlaveFirmware(i, params, SineStrain(300.0, 2.0 + i, 768.0), AdcModel(AdcParams(noise_ue_rms=0.0), 6,
                                                                                 random.Random(i)))
            for i in range(params.n_slaves)]


def pattern(cycle: int, slot: int) -> int:
    return (5 * (cycle % 64) + 13 * slot + 7) % 64  # SPEC 7.5 with the master's SEQ (network 0: unwhitened)


def test_c_master_firmware_runs_the_python_slaves(master_build):
    """The C master on the emulated ATmega1284P in front of six Python slaves, BER 0, 300 cycles: every sample OK,
    the host line read into 300 consecutive records with no bad frame; management from the host line: a broadcast
    WRITE of MODE = TEST_PATTERN is sent and reported, a READ of slave 3's PROTOCOL_VERSION answers 0x0101, a READ of
    an absent slave fails after three attempts, and from the cycle the write took effect every value is the test
    pattern (SPEC 6, 7.5, 12); garbage and a truncated request on the host line are two bad frames in COUNTERS. The sampling instants the host
    reconstructs are those of the syncs on the emulated line to within 2 us; the transmitter is keyed before every
    sync by at least t_keyup (SPEC 5.3) and never dropped inside one."""
    from legnet.boards.avr_master import run_with_slaves
    from protocol.mgmt import Mode, Reg

    host = [(40_000_000, hostline.write_request(1, 15, Reg.MODE, Mode.TEST_PATTERN)),
            (40_100_000, hostline.read_request(2, 3, Reg.PROTOCOL_VERSION)),
            (40_200_000, hostline.read_request(3, 9, Reg.PROTOCOL_VERSION)),  # nobody there
            (50_000_000, b"\x07garbage\x00" + hostline.read_request(4, 1, 0)[:-3] + b"\x00"),  # two bad frames
            (60_000_000, hostline.counters_request())]
    run = run_with_slaves(python_slaves(PARAMS), 300, PARAMS, host_input=host, build=master_build)
    assert [r.cycle for r in run.records] == list(range(300))
    assert run.reader.bad_frames == 0 and run.reader.resets == 0
    counters = [e for e in run.events if isinstance(e, hostline.Counters)]
    assert counters[0].host_bad == 2 and counters[0].overruns == 0 and counters[0].dropped == 0  # asked for
    assert counters[0].stray == 0 and counters[0].radio_overflow == 0
    assert all(s is SampleStatus.OK for r in run.records for s in r.status)
    results = {e.tag: e for e in run.events if isinstance(e, hostline.MgmtResult)}
    assert results[1].result == hostline.RESULT_BROADCAST
    assert (results[2].result, results[2].status, results[2].value, results[2].attempts) == (hostline.RESULT_OK, 0, 0x0101, 1)
    assert (results[3].result, results[3].attempts) == (hostline.RESULT_FAILED, 3)  # two retries (SPEC 6.9)
    assert 4 not in results
    switched = next(r.cycle for r in run.records if all(v == pattern(r.cycle, i) for i, v in enumerate(r.value)))
    assert 0 < switched < 40
    assert all(v == pattern(r.cycle, i) for r in run.records[switched:] for i, v in enumerate(r.value))
    latch = SCHEDULE.latch_offset_ns
    assert all(abs(r.sample_time_ns - (run.syncs[r.cycle + 5][0] + latch)) <= 2000 for r in run.records)
    assert run.stats["unkeyed_frames"] == 0 and run.stats["key_short_frames"] == 0
    assert run.stats["key_lead_us_min"] >= 12.0


def test_c_master_firmware_reset_mid_stream(master_build):
    """SPEC 12.3, 12.6: the master reset (its reset pin) while a record is on the host line: the cut frame is one bad
    frame, the new HELLO says why (external reset), the host's cycle numbers keep increasing, and once the slaves have
    given up the old master's lock (at most 32 cycles, SPEC 5.9) the new master's samples are OK again."""
    from legnet.boards.avr_master import run_with_slaves

    run = run_with_slaves(python_slaves(PARAMS), 200, PARAMS, build=master_build,
                          reset_at_ns=200_000_000 + 2_471_000)  # inside cycle 54's record on the host line
    hellos = [e for e in run.events if isinstance(e, hostline.Hello)]
    assert [h.reset_cause for h in hellos] == [1, 2]  # power-on, then external
    assert run.reader.resets == 1 and run.reader.bad_frames == 1
    cycles = [r.cycle for r in run.records]
    assert cycles == list(range(200))
    ok = ["".join("." if s is SampleStatus.OK else "x" for s in r.status) == "......" for r in run.records]
    first_bad = ok.index(False)
    assert all(ok[:first_bad]) and 50 <= first_bad <= 56
    back = ok.index(True, first_bad)
    assert back - first_bad <= 34 and all(ok[back:])


def test_c_master_firmware_runs_the_c_slaves(master_build):
    """The C master and six C slave boards (legnet-avr-board --lockstep), each on its own emulated MCU, stepped
    together 100 us at a time, BER 0, 300 cycles: every sample OK (each board's ADC held at its own strain: one value
    per board, cycle after cycle), a READ of slave 3's FIRMWARE_ID answers the C slave's 0x4c41, and after the
    broadcast TEST_PATTERN every value is the pattern (SPEC 7.5: the C slaves latched the C master's SEQ)."""
    from legnet.boards import avr
    from legnet.boards.avr_master import run_with_slaves
    from protocol.mgmt import Mode, Reg

    boards = avr.LockstepHarness(avr.build(), [avr.eeprom_image(i, True, 0) for i in range(6)])
    try:
        for i in range(6):
            boards.strain(i, 0, avr.front_end_uv(240.0 + 96.0 * i))
        host = [(40_000_000, hostline.write_request(1, 15, Reg.MODE, Mode.TEST_PATTERN)),
                (40_100_000, hostline.read_request(2, 3, Reg.FIRMWARE_ID))]
        run = run_with_slaves(boards, 300, PARAMS, step_ns=100_000, host_input=host, build=master_build)
    finally:
        stats = boards.close()
    assert [r.cycle for r in run.records] == list(range(300)) and run.reader.bad_frames == 0
    assert all(s is SampleStatus.OK for r in run.records for s in r.status)
    results = {e.tag: e for e in run.events if isinstance(e, hostline.MgmtResult)}
    assert results[1].result == hostline.RESULT_BROADCAST
    assert (results[2].result, results[2].value) == (hostline.RESULT_OK, 0x4C41)
    switched = next(r.cycle for r in run.records if all(v == pattern(r.cycle, i) for i, v in enumerate(r.value)))
    assert 0 < switched < 40
    assert all(v == pattern(r.cycle, i) for r in run.records[switched:] for i, v in enumerate(r.value))
    before = {r.value for r in run.records[:switched - 1]}
    assert len(before) == 1 and len(set(before.pop())) == 6  # each board its own strain, held
    assert stats["late_inputs"] == 0 and run.stats["late_inputs"] == 0


def test_master_conformance_clauses_pass_against_the_c_master(master_build):
    """The master conformance suite's clauses (legnet/conformance/test_master_conformance.py: SPEC 4.1, 4.3, 5.1/8.1,
    6.3/6.4) on the C master's frames, captured in lock-step in front of the suite's slaves (slave 1 dead, slave 3
    babbling 120 us late into slot 4), with management from the host line (reads of live slaves, the dead one among
    them: it answers management, and of an absent address, whose retries must wait out each response window), as
    `legnet conformance` captures a master on a link. And the
    master's own verdicts on those slaves: slot 1 MISSING, slot 3 MISSING (its reply starts 120 us after S_3, nearer
    S_4), slot 4 CORRUPT (the late reply overlaps slot 4's own: two frames for the Python master, one frame of two
    characters for this one; either way SPEC 7.4)."""
    from firmware_sim.slave import SlaveFaults
    from legnet.boards.avr_master import run_with_slaves
    from legnet.conformance import test_master_conformance as suite
    from legnet.conformance.master_capture import MasterCapture
    from protocol.mgmt import Reg

    slaves = python_slaves(PARAMS)
    slaves[1].faults = SlaveFaults(drop_p=1.0)
    slaves[3].faults = SlaveFaults(late_reply_ns=120_000)
    host = [(30_000_000 + 100_000_000 * i, hostline.read_request(i, 9 if i % 3 == 0 else 1 + i % 2, Reg.SYNCS_MISSED))
            for i in range(6)]  # nobody at address 9: three attempts each
    run = run_with_slaves(slaves, 600, PARAMS, host_input=host, build=master_build)
    cap = MasterCapture(PARAMS, 2.0, list(run.syncs))
    verdicts = []
    for test in (suite.test_every_master_frame_is_a_well_formed_sync, suite.test_seq_counts_cycles,
                 suite.test_syncs_keep_the_absolute_cycle_grid_despite_faulty_slaves,
                 suite.test_management_requests_are_framed_and_wait_for_their_response):
        test(cap, lambda number, **kw: verdicts.append((number, kw.get("detail", ""))))
    assert [n for n, _ in verdicts] == ["4.1", "4.3", "5.1", "6.3"]
    assert verdicts[3][1].startswith("10 requests, 0 framing"), verdicts[3]  # 4 answered + 2 x 3 attempts
    results = [e for e in run.events if isinstance(e, hostline.MgmtResult)]
    assert [r.result for r in results] == [hostline.RESULT_FAILED if i % 3 == 0 else hostline.RESULT_OK for i in range(6)]
    last = run.records[-1].status
    assert (last[0], last[1], last[2], last[3], last[4], last[5]) == (
        SampleStatus.OK, SampleStatus.MISSING, SampleStatus.OK, SampleStatus.MISSING, SampleStatus.CORRUPT, SampleStatus.OK)


def test_c_host_command_decoder_fuzzed_under_sanitizers(tmp_path):
    """SPEC 12.3, 12.5: the C master's host line decoder (lgm_host_rx) fed random bytes, mangled requests and, between
    them, intact COUNTERS? requests, built with AddressSanitizer and UndefinedBehaviorSanitizer: it never reads or
    writes out of bounds, every intact request is answered, everything it sends is a valid frame, and the garbage is
    counted in HOST_BAD."""
    if shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    src = ROOT / "firmware_sim" / "avr"
    exe = tmp_path / "master_sim_asan"
    build = subprocess.run(["gcc", "-DF_CPU=16000000UL", "-O1", "-g", "-std=gnu11", "-fsanitize=address,undefined",
                            "-fno-sanitize-recover=all", f"-I{src}", "-o", str(exe), str(src / "tests" / "master_sim.c"),
                            str(src / "master_core.c")], capture_output=True, text=True)
    if build.returncode != 0:
        pytest.skip(f"gcc cannot build with sanitizers here: {build.stderr.strip().splitlines()[-1:]}")
    rng = random.Random(12)
    valid = [hostline.read_request(1, 2, 3), hostline.write_request(2, 15, 2, 1), hostline.hello_request(),
             hostline.counters_request(), hostline.read_request(3, 99, 1)]
    lines, asked = ["init 0 1000000 1"], 0
    for _ in range(400):
        kind = rng.random()
        if kind < 0.4:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
        elif kind < 0.8:
            f = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                f[rng.randrange(len(f))] = rng.randrange(256)
            data = bytes(f[:rng.randrange(1, len(f) + 1)])
        else:
            data = b"\x00" + hostline.counters_request()  # intact: its own delimiters on both sides
            asked += 1
        lines += ["host " + data.hex(), "drain"]  # the line carries the answers away as they come
    lines += ["counters"]
    out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "runtime error" not in out.stderr and "Sanitizer" not in out.stderr, out.stderr[-2000:]
    stream = b"".join(bytes.fromhex(x[5:]) for x in out.stdout.splitlines() if x.startswith("host ") and x != "host -")
    reader = hostline.HostStreamReader(PARAMS)
    events = reader.feed(stream)
    assert reader.bad_frames == 0
    assert sum(isinstance(e, hostline.Counters) for e in events) >= asked  # mangled ones may still be valid requests
    counters = next(x for x in out.stdout.splitlines() if x.startswith("counters")).split()
    assert int(counters[4]) > 100 and int(counters[3]) == 0  # HOST_BAD, and nothing DROPPED
