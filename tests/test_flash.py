"""`legnet flash` and `legnet provision` end to end, against an emulated Arduino Uno: an ATmega328P in simavr with the
Uno's bootloader (Optiboot 4.4, built from the source Debian's arduino-core-avr ships) in its boot section, UART0 on a
pty, reset when the pty is opened (firmware_sim/avr/harness/legnet_uno.c). avrdude talks to it as to a board on USB.

Needs the AVR toolchain, simavr, avrdude and arduino-core-avr; without them these tests skip with one line saying what to
install, and under CI (CI=true, .ci/run installs them) they fail instead."""
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from legnet.boards import avr

LEGNET = [sys.executable, "-m", "legnet"]
OPTIBOOT_SRC = Path("/usr/share/arduino/hardware/arduino/avr/bootloaders/optiboot/optiboot.c")


def _need(message):
    if os.environ.get("CI") == "true":
        pytest.fail(message)  # CI installs them (.ci/run): a missing tool there is a failure, never a skip
    pytest.skip(message)


@pytest.fixture(scope="module")
def uno_parts():
    missing = avr.missing_tools()
    if missing:
        _need(f"AVR toolchain missing ({', '.join(missing)}): {avr.INSTALL_HINT}")
    if shutil.which("avrdude") is None:
        _need("avrdude missing: apt-get install avrdude")
    if not OPTIBOOT_SRC.exists():
        _need("the Uno's bootloader source missing: apt-get install arduino-core-avr")
    from legnet.boards.flash import bootloader_hex

    products = avr.build()
    return products, products.harness.parent / "legnet-uno", bootloader_hex()


class Uno:
    """One legnet-uno process; stopped (stdin closed, then its pid killed if need be) whatever happens."""

    def __init__(self, exe, bootloader, eeprom_out):
        self.proc = subprocess.Popen([str(exe), "--bootloader", str(bootloader), "--eeprom-out", str(eeprom_out)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("pty "), (line, self.proc.stderr.read() if self.proc.poll() is not None else "")
        self.port = line.split()[1]

    def cycles(self):
        self.proc.stdin.write("C")
        self.proc.stdin.flush()
        parts = self.proc.stdout.readline().split()
        return int(parts[1]), int(parts[3], 16)

    def run_for(self, cycles, wall_limit_s=120.0):
        """Until the emulation has run `cycles` more (it is paced on the wall clock; a loaded host only slows it)."""
        start, _ = self.cycles()
        deadline = time.monotonic() + wall_limit_s
        while True:
            now, pc = self.cycles()
            if now >= start + cycles or time.monotonic() > deadline:
                return now - start, pc
            time.sleep(0.05)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        out = self.proc.stdout.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        return json.loads(out.strip().splitlines()[-1])


def _read_flash(port, out):
    proc = subprocess.run(["avrdude", "-q", "-q", "-c", "arduino", "-p", "m328p", "-b", "115200", "-P", port, "-U",
                           f"flash:r:{out}:i"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


def _slots(products, elf, eeprom, network_id, cycles=10):
    """The slot of every reply of a bench board running `elf` with `eeprom`, synced on `network_id` (lock-step)."""
    from protocol.frames import encode_sync
    from protocol.params import ProtocolParams

    h = avr.LockstepHarness(dataclasses.replace(products, firmware=elf), [eeprom])
    slots = []
    try:
        h.strain(0, 0, avr.front_end_uv(300.0))
        t = 10_000_000
        for k in range(cycles):
            h.frame(t, encode_sync(k % 64, None, ProtocolParams().preamble_chars, network_id))
            slots += [round((ts - t - 860_000) / 230_000) for _, ts, data in h.advance(t + 3_333_333)]
            t += 3_333_333
    finally:
        h.close()
    return slots


def test_flash_and_provision_through_the_uno_bootloader(uno_parts, tmp_path):
    """`legnet provision` makes unit 3 on network 9; `legnet flash --provision` writes the slave firmware and that
    identity through the emulated Uno's bootloader and verifies it; the bootloader then starts the firmware, which
    takes the identity into its EEPROM (the two-copy record, address 3, network 9, calibrated); the flash read back
    through the bootloader, on a bench board with that EEPROM, answers network 9's syncs in slot 3 and network 0's not
    at all."""
    products, uno_exe, bootloader = uno_parts
    unit = tmp_path / "unit3.hex"
    out = subprocess.run(LEGNET + ["provision", "--address", "3", "--network-id", "9", "--calibrated", "--out", str(unit)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    uno = Uno(uno_exe, bootloader, tmp_path / "ee.hex")
    try:
        fl = subprocess.run(LEGNET + ["flash", "--port", uno.port, "--provision", str(unit), "--json"],
                            capture_output=True, text=True, timeout=300)
        assert fl.returncode == 0, fl.stderr
        res = json.loads(fl.stdout)
        assert res["verified"] == res["bytes"] > 4000 and res["provision"]["address"] == 3, res
        ran, pc = uno.run_for(16_000_000)  # one emulated second: the bootloader's watchdog reset, then the firmware
        assert ran >= 16_000_000 and pc < 0x7D80, (ran, hex(pc))
        _read_flash(uno.port, tmp_path / "readback.hex")  # opening the port resets it into the bootloader again
        uno.run_for(16_000_000)
    finally:
        stats = uno.stop()
    assert stats["in_app"] and stats["ubrr0"] == 19 and stats["open_resets"] == 2, stats  # the firmware's 50 kbaud
    eeprom = bytes.fromhex((tmp_path / "ee.hex").read_text().strip())
    rec = avr.read_eeprom_record(eeprom)
    assert rec is not None and (rec["address"], rec["network_id"], rec["calibrated"]) == (3, 9, 1), rec

    from legnet.boards.flash import PROVISION_FLASH, read_intel_hex

    flash = read_intel_hex((tmp_path / "readback.hex").read_text(), "readback")
    assert bytes(flash[PROVISION_FLASH + i] for i in range(3)) == b"LN\x03"
    elf = tmp_path / "readback.elf"
    subprocess.run(["avr-objcopy", "-I", "ihex", "-O", "elf32-avr", "--rename-section",
                    ".sec1=.text,contents,alloc,load,readonly,code", str(tmp_path / "readback.hex"), str(elf)], check=True)
    from protocol.identity import LOCK_SYNCS

    assert _slots(products, elf, eeprom[:256], 9) == [3] * (10 - (LOCK_SYNCS - 1))  # locked on (SPEC 5.9), slot 3
    assert _slots(products, elf, eeprom[:256], 0) == []  # another network's syncs are foreign (SPEC 4.5)
    # a blank EEPROM: the firmware takes the identity from flash itself at its first boot
    assert _slots(products, elf, b"\xff" * 256, 9) == [3] * (10 - (LOCK_SYNCS - 1))


def test_flash_refuses_what_it_cannot_do_in_one_line(uno_parts, tmp_path):
    """No such port, a port with no bootloader behind it, a bad HEX file, a provision file with no identity: one line
    `legnet: ...` each, exit status 2."""
    products, uno_exe, bootloader = uno_parts
    bad_hex = tmp_path / "bad.hex"
    bad_hex.write_text(":10000000ZZ\n")
    blank = tmp_path / "blank.hex"
    blank.write_text(":00000001FF\n")
    cases = [(["--port", str(tmp_path / "ttyNONE")], "no such device"),
             (["--port", "/dev/null", "--hex", str(bad_hex)], "not an Intel HEX record"),
             (["--port", "/dev/null", "--provision", str(blank)], "no valid identity record"),
             (["--port", "/dev/null", "--hex", str(tmp_path / "missing.hex")], "missing.hex")]
    for args, why in cases:
        out = subprocess.run(LEGNET + ["flash", *args], capture_output=True, text=True, timeout=120)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1, (args, out.stderr)
        assert lines[0].startswith("legnet: ") and why in lines[0], (args, out.stderr)
    # a pty nobody answers on: avrdude gives up, legnet says so in one line
    import pty

    master, peer = pty.openpty()
    try:
        out = subprocess.run(LEGNET + ["flash", "--port", os.ttyname(peer), "--attempts", "1"], capture_output=True,
                             text=True, timeout=300)
    finally:
        os.close(master)
        os.close(peer)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and "no answer from the bootloader" in lines[0], out.stderr
