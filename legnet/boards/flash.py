"""Flashing a slave unit through its bootloader: `legnet flash` (docs/hil.md, bring-up; docs/cli.md).

An Arduino Uno's bootloader (Optiboot) speaks STK500v1 at 115200 baud and writes flash only, never EEPROM, so a unit's
identity goes into flash too: the record ``legnet provision`` makes is placed at board.h's LG_PROVISION_FLASH (the last
application page) and the firmware takes it into its EEPROM at the next boot (main_avr.c). avrdude does the talking
(``-c arduino``, as the Arduino IDE runs it) and reads every page back to verify it.
"""
from __future__ import annotations

import fcntl
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from legnet.boards.avr import (EE_COPY_A, EE_COPY_B, EE_LAYOUT, EE_SIZE, SOURCE_DIR, _board_define, _crc_xmodem,
                               _make, build_dir)
from legnet.config import ConfigError

PROVISION_FLASH = _board_define("LG_PROVISION_FLASH")
FLASH_SIZE = 0x8000  # ATmega328P: 32 KB
BOOT_SECTION = 0x7E00  # the Uno's 512-byte boot section (high fuse 0xDE)
AVRDUDE_HINT = "apt-get install avrdude"
OPTIBOOT_HINT = "apt-get install arduino-core-avr (the Optiboot source the emulated Uno's bootloader is built from)"


def read_intel_hex(text: str, what: str) -> dict[int, int]:
    """Intel HEX (types 00, 01, 02, 04; 03 and 05, start addresses, ignored) as {address: byte}; ConfigError if bad."""
    data: dict[int, int] = {}
    base = 0
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        try:
            if not line.startswith(":"):
                raise ValueError
            rec = bytes.fromhex(line[1:])
            if len(rec) < 5 or len(rec) != 5 + rec[0] or sum(rec) & 0xFF:
                raise ValueError
        except ValueError:
            raise ConfigError(f"{what}: line {n} is not an Intel HEX record") from None
        kind, addr, payload = rec[3], rec[1] << 8 | rec[2], rec[4:-1]
        if kind == 0:
            for i, b in enumerate(payload):
                data[base + addr + i] = b
        elif kind == 1:
            return data
        elif kind == 2 and len(payload) == 2:
            base = (payload[0] << 8 | payload[1]) << 4
        elif kind == 4 and len(payload) == 2:
            base = (payload[0] << 8 | payload[1]) << 16
    raise ConfigError(f"{what}: no end-of-file record (a truncated Intel HEX file?)")


def write_intel_hex(data: dict[int, int]) -> str:
    """{address: byte} (below 64 KB) as Intel HEX, 16 bytes a record, runs of consecutive addresses."""
    lines = []
    addrs = sorted(data)
    i = 0
    while i < len(addrs):
        start = addrs[i]
        chunk = [data[start]]
        while i + 1 < len(addrs) and addrs[i + 1] == start + len(chunk) and len(chunk) < 16 and (start + len(chunk)) % 16:
            i += 1
            chunk.append(data[addrs[i]])
        i += 1
        rec = bytes([len(chunk), start >> 8 & 0xFF, start & 0xFF, 0]) + bytes(chunk)
        lines.append(":" + rec.hex().upper() + f"{-sum(rec) & 0xFF:02X}")
    return "\n".join(lines + [":00000001FF"]) + "\n"


def identity_record(eeprom_hex: str, what: str) -> bytes:
    """The record a `legnet provision` image holds (the valid copy with the later SEQ): what goes into flash."""
    img = read_intel_hex(eeprom_hex, what)
    best = None
    for base in (EE_COPY_A, EE_COPY_B):
        rec = bytes(img.get(base + i, 0xFF) for i in range(EE_SIZE))
        if rec[0:2] == b"LN" and rec[8] == EE_LAYOUT and int.from_bytes(rec[-2:], "little") == _crc_xmodem(rec[:-2]):
            if best is None or 0 < (rec[9] - best[9]) & 0xFF < 128:
                best = rec
    if best is None:
        raise ConfigError(f"{what}: no valid identity record (make one with legnet provision)")
    return best


def firmware_image(elf: Path) -> dict[int, int]:
    """The flash an ELF fills (.text and .data; not .eeprom, .fuse, .lock, .signature), via avr-objcopy."""
    if shutil.which("avr-objcopy") is None:
        raise ConfigError(f"{elf}: reading an ELF needs avr-objcopy (apt-get install binutils-avr), or give --hex")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "fw.hex"
        proc = subprocess.run(["avr-objcopy", "-O", "ihex", "-R", ".eeprom", "-R", ".fuse", "-R", ".lock", "-R",
                               ".signature", str(elf), str(out)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise ConfigError(f"{elf}: not an AVR ELF ({proc.stderr.strip().splitlines()[-1:] or ['avr-objcopy failed']})")
        return read_intel_hex(out.read_text(), str(elf))


def flash_image(firmware: dict[int, int], record: bytes | None, what: str) -> dict[int, int]:
    """The firmware, and the identity record at LG_PROVISION_FLASH; the firmware must stay below both."""
    top = max(firmware, default=-1)
    if not firmware:
        raise ConfigError(f"{what}: no flash data")
    if top >= BOOT_SECTION:
        raise ConfigError(f"{what}: data at 0x{top:04x}, in the bootloader's section (0x7e00..): not an application")
    image = dict(firmware)
    if record is not None:
        if top >= PROVISION_FLASH:
            raise ConfigError(f"{what}: the firmware reaches 0x{top:04x}, over the identity page at 0x{PROVISION_FLASH:04x}")
        for i, b in enumerate(record):
            image[PROVISION_FLASH + i] = b
    return image


def bootloader_hex() -> Path:
    """The emulated Uno's bootloader (Optiboot 4.4, the Uno's settings; firmware_sim/avr/Makefile `optiboot`)."""
    out = build_dir()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with open(out / ".lock", "w") as lock:  # as avr.build: two processes never run make in one folder at once
            fcntl.flock(lock, fcntl.LOCK_EX)
            _make(["make", "-s", "-C", str(SOURCE_DIR), f"BUILD={out}", "optiboot"])
    except RuntimeError as exc:
        raise ConfigError(f"optiboot: {exc} ({OPTIBOOT_HINT})") from None
    return out / "optiboot_atmega328.hex"


def preflight(port: str) -> str:
    """avrdude's path; ConfigError if it is missing or the port is not there (checked before anything is built)."""
    exe = shutil.which("avrdude")
    if exe is None:
        raise ConfigError(f"flash: avrdude not found ({AVRDUDE_HINT})")
    if not os.path.exists(port):
        raise ConfigError(f"--port {port}: no such device")
    return exe


def avrdude(port: str, image: dict[int, int], baud: int = 115200, attempts: int = 10, timeout_s: float = 300.0) -> dict:
    """Write and verify `image` through the bootloader at `port` (avrdude -c arduino -p m328p -D, as the Arduino IDE
    does: no chip erase, which Optiboot cannot do), trying `attempts` times to get the bootloader's attention (avrdude
resets the board before each, by DTR/RTS); ConfigError, one line, if anything fails."""
    exe = preflight(port)
    with tempfile.TemporaryDirectory() as tmp:
        hexfile = Path(tmp) / "flash.hex"
        hexfile.write_text(write_intel_hex(image))
        t = time.monotonic()
        try:
            proc = subprocess.run([exe, "-c", "arduino", "-p", "m328p", "-P", port, "-b", str(baud), "-D",
                                   "-x", f"attempts={attempts}", "-U", f"flash:w:{hexfile}:i"],
                                  capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise ConfigError(f"--port {port}: avrdude did not finish within {timeout_s:.0f} s") from None
        seconds = time.monotonic() - t
    log = proc.stderr + proc.stdout
    written = re.search(r"(\d+) bytes of flash written", log)
    verified = re.search(r"(\d+) bytes of flash verified", log)
    if proc.returncode != 0 or not verified:
        if re.search(r"not in sync|not responding|programmer is not|getsync", log):
            why = (f"no answer from the bootloader at {baud} baud in {attempts} attempt{'s' * (attempts != 1)} "
                   "(an Uno with its bootloader? reset by DTR?)")
        elif "verification error" in log or "mismatch" in log:
            why = "the flash read back differs from what was written: " + _last_error(log)
        else:
            why = _last_error(log)
        raise ConfigError(f"--port {port}: {why}")
    return {"port": port, "bytes": int(written.group(1)) if written else len(image),
            "verified": int(verified.group(1)), "seconds": round(seconds, 2), "baud": baud}


def _last_error(log: str) -> str:
    lines = [x.strip() for x in log.splitlines() if "error" in x.lower() and "TIOCM" not in x]
    return lines[-1] if lines else (log.strip().splitlines() or ["avrdude failed"])[-1]
