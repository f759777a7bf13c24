"""The C reference slave firmware (firmware_sim/avr/) and the emulated AVR bench board.

Needs the AVR toolchain and simavr (README); without them these tests skip with one line saying what to install, and
under CI (CI=true) they fail instead. The conformance runs use the lock-step target avr:// (deterministic, the
firmware's own timing); one real-time test runs `legnet slaves --avr` behind a TCP link inside `legnet run`."""
import json
import os
import random
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import SlaveFirmware
from legnet.boards import avr
from protocol.c_header import HEADER_NAME, render_c_header
from protocol.coding import PREAMBLE_BYTE, Control, encode_data
from protocol.identity import seq_whitening
from protocol.mgmt import BROADCAST, Mode, Op, Reg, Request
from protocol.params import ProtocolParams

ROOT = Path(__file__).parent.parent
LEGNET = [sys.executable, "-m", "legnet"]


@pytest.fixture(scope="module")
def products():
    missing = avr.missing_tools()
    if missing:
        message = f"AVR toolchain missing ({', '.join(missing)}): {avr.INSTALL_HINT}"
        if os.environ.get("CI") == "true":
            pytest.fail(message)  # CI installs them (.ci/run): a missing tool there is a failure, never a skip
        pytest.skip(message)
    return avr.build()


# ------------------------------------------------------------------------------------------------ the header
def test_committed_header_is_what_the_protocol_generates():
    """C and Python never drift: legnet_protocol.h is regenerated from protocol/ and must equal the committed copy."""
    committed = (ROOT / "firmware_sim" / "avr" / HEADER_NAME).read_text()
    assert committed == render_c_header(), "firmware_sim/avr/legnet_protocol.h is stale: run legnet codegen c --out firmware_sim/avr"


def test_codegen_cli_writes_the_header_and_refuses_a_missing_folder(tmp_path):
    out = subprocess.run(LEGNET + ["codegen", "c", "--out", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / HEADER_NAME).read_text() == render_c_header()
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[protocol]\ncycle_hz = 400\n")
    out = subprocess.run(LEGNET + ["codegen", "c", "--out", str(tmp_path), "--config", str(cfg)], capture_output=True, text=True)
    assert out.returncode == 0 and "cycle 400 Hz" in (tmp_path / HEADER_NAME).read_text()
    bad = subprocess.run(LEGNET + ["codegen", "c", "--out", str(tmp_path / "nope")], capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "not a directory" in bad.stderr


def test_header_tables_match_the_python_codec():
    text = render_c_header()
    cw = re.search(r"LEGNET_DATA_CODEWORDS\[64\] LEGNET_PROGMEM = \{(.+?)\};", text, re.S).group(1)
    assert [int(x, 16) for x in re.findall(r"0x[0-9a-f]+", cw)] == [encode_data(v) for v in range(64)]
    assert f"#define LEGNET_SYNC 0x{int(Control.SYNC):02x}u" in text
    assert "#define LEGNET_SLOT_DELAY_NS {460000UL, 690000UL, 920000UL, 1150000UL, 1380000UL, 1610000UL, 1840000UL}" in text


# ------------------------------------------------------------------------------------------------ unit tests
def test_firmware_unit_tests_pass_on_the_host_and_on_the_emulator(products):
    host = subprocess.run([str(products.test_core_host)], capture_output=True, text=True, timeout=30)
    assert host.returncode == 0, host.stdout
    emulated = subprocess.run([str(products.harness), "--selftest", str(products.test_core_avr)], capture_output=True,
                              text=True, timeout=60)
    assert emulated.returncode == 0, emulated.stdout + emulated.stderr
    done_host = re.search(r"DONE (\d+) (\d+)", host.stdout).groups()
    done_avr = re.search(r"DONE (\d+) (\d+)", emulated.stdout).groups()
    assert done_host == done_avr and done_avr[1] == "0" and int(done_avr[0]) > 150


class _Table:
    """A strain source that reads a given value at each sampling instant."""

    def __init__(self):
        self.at: dict[int, float] = {}

    def strain_ue(self, t_ns: int) -> float:
        return self.at[t_ns]


def _scenario(seed: int, network_id: int = 0, n_cycles: int = 400):
    """Random cycles (good syncs, truncated and corrupted ones, missed syncs, garbage, corrupted SEQ and MGMT, a
    foreign network's syncs) with management requests of every kind riding on them; each event is (byte, stop-bit end
    ns), or ("adc", ue)."""
    rng = random.Random(seed)
    whiten, foreign = seq_whitening(network_id), seq_whitening(network_id ^ 0x155)
    period = 3_333_375  # a whole number of 125 ns (two ticks at 16 MHz), so C and Python see the same instants
    char = 200_000
    t = 20_000_000
    mgmt: list = []
    events = []
    for k in range(n_cycles):
        if not mgmt and rng.random() < 0.3:
            reg = rng.choice([Reg.MODE, Reg.SLOT, Reg.ADC_GAIN, Reg.ADC_OFFSET, Reg.CALIBRATED, Reg.CAL_0 + 3,
                              Reg.STATUS, Reg.SYNCS_MISSED, Reg.RX_ERRORS, Reg.MGMT_ERRORS, Reg.FIRMWARE_ID, 0x0B, 0x3F])
            address = rng.choice([2, 2, 2, 4, BROADCAST])
            op = rng.choice([Op.READ, Op.WRITE, Op.WRITE, 2])
            value = rng.choice([0, 1, 2, 3, 5, 4096, 8000, 0xBEEF, 0x8000])
            if reg == Reg.MODE and rng.random() < 0.7:
                value = rng.choice([Mode.RUN, Mode.TEST_PATTERN, Mode.IDLE])
            symbols = Request(address, op, reg, value if op == Op.WRITE else 0).symbols(network_id)
            if rng.random() < 0.1:
                symbols[-1] ^= 1  # a bad CRC
            mgmt = [None] + symbols
        sym = mgmt.pop(0) if mgmt else None
        mgmt_byte = int(Control.IDLE) if sym is None else encode_data(sym)
        latch = t + char
        kind = rng.random()
        if kind < 0.04:  # garbage well before the sync
            for i, b in enumerate([0x00, 0xFF, encode_data(5), int(Control.IDLE), 0x81]):
                events.append((b, t - 1_600_000 + i * char))
        if kind < 0.08 and kind >= 0.04:
            pass  # a missed sync: nothing at all this cycle
        else:
            seq_byte = encode_data(whiten[k % 64]) if not 0.08 <= kind < 0.11 else 0x00
            sync_byte = int(Control.SYNC) if not 0.11 <= kind < 0.13 else int(Control.SYNC) ^ 1
            if 0.13 <= kind < 0.15:
                mgmt_byte = 0x00  # a corrupted MGMT character
            events.append((PREAMBLE_BYTE, t))
            events.append((sync_byte, latch))
            events.append(("adc", rng.randrange(-150, 500) * 3))  # steps of one ADC code (3 ue), inside its range
            if not 0.15 <= kind < 0.18:  # else truncated after SYNC
                events.append((seq_byte, latch + char))
                events.append((mgmt_byte, latch + 2 * char))
        if 0.18 <= kind < 0.22:  # a foreign network's sync, 0.3 cycle after ours (SPEC 5.9)
            t_f = t + 1_000_000
            for i, b in enumerate([PREAMBLE_BYTE, int(Control.SYNC), encode_data(foreign[rng.randrange(64)]), int(Control.IDLE)]):
                events.append((b, t_f + i * char))
                if i == 1:
                    events.append(("adc", 0))
        t += period
    return events


def test_c_core_agrees_with_the_python_slave_model_on_random_cycles(products):
    """Differential: the firmware's core (compiled for the host) and firmware_sim/slave.py, fed the same characters
    and conversions, send the same bytes at the same nanosecond and end with the same registers."""
    for seed, network_id in ((0, 0), (1, 0), (2, 9)):
        params = ProtocolParams(network_id=network_id)
        table = _Table()
        model = SlaveFirmware(2, params, table, AdcModel(AdcParams(noise_ue_rms=0.0), 6, random.Random(0)),
                              firmware_id=0x4C41)
        lines = [f"init 2 1 {model.registers[Reg.ADC_OFFSET]} {network_id}"]
        expected = []
        latch = None
        for ev, value in ((e[0], e[1]) for e in _scenario(seed, network_id)):
            if ev == "adc":
                lines.append(f"adc {avr.ADC_ZERO_CODE + value // 3}")
                table.at[latch] = float(value)
                continue
            if ev == int(Control.SYNC):
                latch = value
            lines.append(f"rx {ev} {value} 0")
            expected += [f"tx {tx.kind} {tx.t_start_ns} {tx.data.hex()}" for tx in model.receive(bytes([ev]), value)]
        regs = [r for r in range(0x20)]
        lines += [f"reg {r}" for r in regs]
        out = subprocess.run([str(products.core_sim)], input="\n".join(lines) + "\n", capture_output=True, text=True,
                             timeout=30).stdout.splitlines()
        got = [line for line in out if line.startswith("tx ")]
        assert got == expected, f"seed {seed}: first difference at {next(i for i, (a, b) in enumerate(zip(got, expected)) if a != b) if got[:len(expected)] != expected[:len(got)] else min(len(got), len(expected))}"
        assert len(expected) > 300 and any(" mgmt " in e for e in expected)
        c_regs = {int(m.group(1)): (int(m.group(2)), int(m.group(3))) for m in (re.match(r"reg (\d+) (\d+) (\d+)", x) for x in out) if m}
        for r in regs:
            status, value = model.read_register(r)
            assert c_regs[r] == (int(status), value), f"seed {seed}: register 0x{r:02x}: C {c_regs[r]}, model {(int(status), value)}"


# ------------------------------------------------------------------------------------------------ conformance
def _conformance(target, *extra):
    out = subprocess.run(LEGNET + ["conformance", target, "--json", *extra], capture_output=True, text=True, timeout=180)
    assert out.stdout, out.stderr
    return out.returncode, json.loads(out.stdout)


def test_the_whole_conformance_suite_is_green_against_emulated_avr_boards(products):
    rc, res = _conformance("avr://")
    failed = [r for r in res["results"] if r["verdict"] != "pass"]
    assert rc == 0 and not failed, failed
    assert {r["clause"] for r in res["results"]} >= {"5.4", "5.7", "6.2", "6.3", "6.6", "6.7", "7.1", "7.5", "7.6", "9.2", "9.3"}
    margin = next(r["margin_us"] for r in res["results"] if r["clause"] == "5.4")
    assert margin > 14.0  # the firmware's replies start within 1 us of their slots, in emulated time


@pytest.mark.parametrize("fault, tests, clause", [
    ("late-reply-us=40", "slot_window", "5.4"),
    ("wrong-slot", "test_pattern", "7.5"),
    ("ignore-commands", "read_back", "6.7"),
])
def test_every_planted_firmware_defect_fails_on_its_clause(products, fault, tests, clause):
    """The defects compiled into the firmware (board.h) are caught by the clause that names them. Each runs only the
    tests of that clause (-k), which the defect-free firmware passes in the test above: one clause each keeps this test short."""
    rc, res = _conformance(f"avr://?fault={fault}", "-k", tests)
    failed = {r["clause"] for r in res["results"] if r["verdict"] == "fail"}
    assert rc != 0 and clause in failed, (fault, res["results"])
    assert any(f"SPEC {clause}" in r["detail"] for r in res["results"] if r["verdict"] == "fail")


def test_avr_targets_refuse_an_unknown_defect(products):
    out = subprocess.run(LEGNET + ["conformance", "avr://?fault=drop=0.5"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "wrong-slot" in out.stderr, out.stderr


# ------------------------------------------------------------------------------------------------ real time
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _board(*args):
    return subprocess.Popen(LEGNET + ["slaves", "--avr", *args, "--duration", "25", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _stop(board) -> dict:
    board.send_signal(2)
    out, err = board.communicate(timeout=30)
    assert board.returncode == 0, err
    return json.loads(out)


def test_emulated_avr_boards_behind_a_link_answer_a_master_and_the_virtual_network(products):
    """Real time, on a shared host (bounds generous: a loaded 2-core host overruns cycles and stalls the hops).
    Six boards behind TCP answer `legnet master` in their slots, stamped with the emulated MCUs' time; one board as
    slave 5 of `legnet run --remote-slave` lands in its slot (the radio hands the sync over at its end and the master
    closes the cycle at 2.455 ms, so that emulation may run only about 1.1 ms behind the wall clock, docs/hil.md)."""
    port = _free_port()
    board = _board("--link", f"tcp-listen://127.0.0.1:{port}")
    try:
        time.sleep(1.0)
        run = subprocess.run(LEGNET + ["master", "--link", f"tcp://127.0.0.1:{port}", "--duration", "3", "--json",
                                       "--quiet"], capture_output=True, text=True, timeout=90)
    finally:
        summary = _stop(board)
    assert run.returncode == 0, run.stderr
    s = json.loads(run.stdout)
    for slot, c in s["slaves"].items():
        ran = s["cycles"] - c["overrun"]
        # a frame that reached the harness too late is shifted and may land in a neighbour's slot: rare, bounded.
        # How many answer in their slot is how well six emulated MCUs keep up with the wall clock beside the master:
        # 60-90 % on a quiet slow 2-core VM, 13-20 % when another process shares it (2026-12-22); a firmware that does
        # not answer gives none
        assert c["ok"] > 0.05 * ran and c["corrupt"] <= 0.02 * ran, (slot, c)
    assert summary["harness"]["frames_in"] > 0.25 * s["cycles"] and summary["harness"]["late_inputs"] >= 0
    # the emulation is the board's real-time work: SCHED_FIFO one below the loops' 10 where this user may (boards/avr.py)
    assert summary["harness"]["scheduling"] == {"policy": "SCHED_FIFO", "priority": 9} or (
        summary["harness"]["scheduling"]["policy"] == "normal" and os.geteuid() != 0)

    port = _free_port()
    board = _board("--lag-us", "1100", "--ids", "5", "--link", f"tcp-listen://127.0.0.1:{port}")
    try:
        time.sleep(1.0)
        run = subprocess.run(LEGNET + ["run", "--remote-slave", f"5=tcp://127.0.0.1:{port}", "--duration", "3", "--json",
                                       "--quiet", "--no-pose"], capture_output=True, text=True, timeout=90)
    finally:
        summary = _stop(board)
    assert run.returncode == 0, run.stderr
    s = json.loads(run.stdout)
    slave5 = s["slaves"]["5"]
    ran = s["cycles"] - slave5["overrun"]
    # as above: a reply the emulation sent late may be cut by the cycle's close or land across a slot edge, and is
    # then CORRUPT (1 of ~690 once in a fresh-clone run on an idle VM); never an undetected error
    assert slave5["ok"] > 0 and slave5["corrupt"] <= 0.02 * ran and s["undetected_errors"] == 0, slave5
    assert summary["replies"]["5"] > 0.25 * s["cycles"], summary


def test_the_transmitter_keys_up_before_every_reply_and_the_core_sleeps(products):
    """SPEC 5.3 / 1.4: the firmware raises its transmitter key (PD4) at least 12 us before each frame's first start bit,
    never sends unkeyed, and sleeps between interrupts (a busy core costs the emulator every cycle)."""
    from protocol.frames import encode_sync

    h = avr.LockstepHarness(products, [avr.eeprom_image(a, True, 64) for a in range(6)])
    try:
        for i in range(6):
            h.strain(i, 0, avr.front_end_uv(300.0))
        t, frames = 10_000_000, 0
        for k in range(60):
            h.frame(t, encode_sync(k % 64, None))
            frames += len(h.advance(t + 3_333_333))
            t += 3_333_333
    finally:
        stats = h.close()
    assert frames == 6 * (60 - 2)  # the first two syncs lock the boards on (SPEC 5.9)
    for b in stats["boards"]:
        assert b["unkeyed_frames"] == 0 and 12.0 <= b["key_lead_us_min"] <= b["key_lead_us_max"] < 20.0, b
        assert b["steps"] < 0.1 * b["cycles"], b  # asleep most of the time


def test_calibration_written_over_management_lands_in_eeprom(products):
    """SPEC 6.7 + board.h: CAL_n and CALIBRATED written by the host persist in the unit's EEPROM (interrupt-driven,
    3.4 ms a byte, never blocking a cycle); other registers do not."""
    from legnet.conformance.driver import TargetDriver

    t = TargetDriver("avr://?ids=0-1")
    try:
        before = t.harness.eeprom(1, 0, avr.EE_SIZE)
        for req in (Request(1, Op.WRITE, Reg.CAL_0 + 3, 0xBEEF), Request(1, Op.WRITE, Reg.CALIBRATED, 0),
                    Request(1, Op.WRITE, Reg.ADC_GAIN, 5000)):
            resp, _ = t.request(req)
            assert resp is not None and resp.value == req.value, resp
        t.cycles(5)  # the last bytes' writes finish
        after = t.harness.eeprom(1, 0, avr.EE_SIZE)
        other = t.harness.eeprom(0, 0, avr.EE_SIZE)
    finally:
        t.close()
    assert after[0x16:0x18] == b"\xef\xbe" and after[3] == 0  # CAL_3 (LE) and CALIBRATED
    changed = {i for i in range(avr.EE_SIZE) if after[i] != before[i]}
    assert changed == {0x16, 0x17, 3}, changed  # ADC_GAIN is not kept (SPEC 6.8: 4096 at power-up)
    assert other[0x16:0x18] != b"\xef\xbe"


def test_emulated_avr_boards_that_no_master_ever_reached_are_an_error(products):
    """The Python board's rule for both boards: no peer during the whole run is an error line and exit 2 (after the
    link's state lines), not exit 0 with an empty summary."""
    out = subprocess.run(LEGNET + ["slaves", "--avr", "--link", "tcp://127.0.0.1:1", "--duration", "1", "--json"],
                         capture_output=True, text=True, timeout=120)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2 and out.stdout == "", out.stderr
    assert lines[-1].startswith("legnet: tcp://127.0.0.1:1 never came up during the run"), out.stderr
    assert "Traceback" not in out.stderr
