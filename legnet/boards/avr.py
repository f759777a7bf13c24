"""Emulated AVR bench boards: the C reference firmware (firmware_sim/avr/) on simavr, behind any link.

``build()`` compiles the firmware, its tests and the bench harness with make (incremental; a file lock serialises
concurrent builds). ``AvrHarness`` runs ``legnet-avr-board``, which steps up to fifteen emulated ATmega328Ps on one
emulated time line mapped onto CLOCK_MONOTONIC, running ``lag_us`` behind the wall clock so that a master frame that
reaches it late by less than that is still put on every UART at its own first-bit time; every byte a board sends comes
back stamped with its emulated first-bit time. ``AvrBoard`` joins the harness to a link: frames from the link go to
every board, frames from the boards go on the link at their emulated times (timed link frames keep them exactly,
SPEC 11.2), and every board's ADC0 is driven from the configured strain source through the board's analog front end
(board.h). ``run_avr_slaves`` is ``legnet slaves --avr``.
"""
from __future__ import annotations

import asyncio
import fcntl
import hashlib
import json
import os
import random
import re
import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import firmware_sim
from legnet.clocks import RealtimeClock, RealtimePriority
from legnet.config import Config
from legnet.links import open_link
from legnet.links.transport import TransportLink, arrivals
from legnet.links.url import LinkError
from legnet.roles.common import install_stop, serve_board
from legnet.slaves import make_slaves

SOURCE_DIR = Path(firmware_sim.__file__).parent / "avr"
INSTALL_HINT = ("install the AVR toolchain and simavr: apt-get install gcc-avr avr-libc binutils-avr simavr libsimavr-dev "
                "libelf-dev make gcc")
# how far the emulation runs behind the wall clock: a master frame that reaches the harness later than this after its
# first bit loses its timing (counted: late_inputs). A master publishes a cycle one cycle late over timed links
# (SPEC 8.2), and a board's replies leave once its sync frame has been emulated (0.8 ms into the cycle), so they must be
# back within 3.3 + 2.4 - 0.8 ms: 3 ms leaves about 2 ms for the hops. Measured behind `legnet master` on a loaded
# 2-core host (benchmarks/bench_avr.py --realtime): 1.2 ms 85 %, 2 ms 75 %, 3.5 ms 95 % of samples in their slots.
DEFAULT_LAG_US = 3000
STRAIN_STEP_NS = 1_000_000  # strain points every 1 ms, linearly interpolated by the harness
STRAIN_AHEAD_NS = 40_000_000  # points are sent this far ahead of the present
# the compile-time defects the firmware can carry (board.h), by their --fault names
FAULTS = {"late-reply-us": "late", "wrong-slot": "wrong-slot", "ignore-commands": "ignore-commands",
          "mgmt-crc": "mgmt-crc", "no-foreign-check": "no-foreign-check", "no-drift-tracking": "no-drift-tracking",
          "no-bitclock-restart": "no-bitclock-restart", "key-late": "key-late", "stale-sample": "stale-sample",
          "hang-once": "hang-once"}


class ToolchainMissing(LinkError):
    """The AVR toolchain or simavr is not installed; the message says what to install."""


def _board_define(name: str) -> int:
    """A number from board.h: the front end is defined once, in C, and read here."""
    text = (SOURCE_DIR / "board.h").read_text()
    m = re.search(rf"^#define {name} (0x[0-9a-fA-F]+|\d+)\b", text, re.M)
    if m is None:
        raise RuntimeError(f"board.h has no #define {name}")
    return int(m.group(1), 0)


AVCC_MV = _board_define("LG_BOARD_AVCC_MV")
ADC_ZERO_CODE = _board_define("LG_BOARD_ADC_ZERO_CODE")
ADC_CODES_PER_COUNT = _board_define("LG_BOARD_ADC_CODES_PER_COUNT")
UE_PER_COUNT = _board_define("LG_BOARD_UE_PER_COUNT")


def missing_tools() -> list[str]:
    """What the firmware and harness builds need and this machine lacks (empty when all is there)."""
    missing = [t for t in ("avr-gcc", "avr-size", "make", "gcc") if shutil.which(t) is None]
    if not Path("/usr/include/simavr/sim_avr.h").exists() and not _pkg_config("simavr"):
        missing.append("libsimavr-dev")
    if not Path("/usr/include/libelf.h").exists() and not Path("/usr/include/gelf.h").exists():
        missing.append("libelf-dev")
    if not list(Path("/usr/lib/avr/include/avr").glob("io.h")):
        missing.append("avr-libc")
    return missing


def _pkg_config(name: str) -> bool:
    try:
        return subprocess.run(["pkg-config", "--exists", name], capture_output=True).returncode == 0
    except OSError:
        return False


def build_dir() -> Path:
    """Where builds go: $LEGNET_AVR_BUILD, else a cache folder per source folder (~/.cache/legnet/avr-<hash>, or under
    $XDG_CACHE_HOME): never inside the package, and two checkouts never share (make goes by timestamps)."""
    env = os.environ.get("LEGNET_AVR_BUILD")
    if env:
        return Path(env)
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    key = hashlib.sha1(str(SOURCE_DIR.resolve()).encode()).hexdigest()[:12]
    return cache / "legnet" / f"avr-{key}"


@dataclass(frozen=True)
class Build:
    firmware: Path
    harness: Path
    test_core_host: Path
    test_core_avr: Path
    core_sim: Path


def firmware_name(fault: str | None, late_us: int = 40) -> str:
    if fault is None:
        return "legnet-slave.elf"
    return f"legnet-slave-{fault}-{late_us}.elf" if fault == "late" else f"legnet-slave-{fault}.elf"


def build(fault: str | None = None, late_us: int = 40) -> Build:
    """Build what is stale (make); ToolchainMissing if the tools are not installed, RuntimeError if the build fails."""
    missing = missing_tools()
    if missing:
        raise ToolchainMissing(f"AVR boards need {', '.join(missing)}: {INSTALL_HINT}")
    if fault is not None and fault not in FAULTS.values():
        raise LinkError(f"no such firmware defect {fault!r}: {', '.join(FAULTS.values())}")
    out = build_dir()
    out.mkdir(parents=True, exist_ok=True)
    name = firmware_name(fault, late_us)
    args = ["make", "-s", "-C", str(SOURCE_DIR), f"BUILD={out}", "all"]
    with open(out / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _make(args)
        if fault is not None:
            _make(["make", "-s", "-C", str(SOURCE_DIR), f"BUILD={out}", f"FAULT={fault}", f"LATE_US={late_us}",
                   f"FIRMWARE={out / name}", "firmware"])
    return Build(out / name, out / "legnet-avr-board", out / "test_core", out / "test_core.elf", out / "core_sim")


def _make(args: list[str]) -> None:
    proc = subprocess.run(args, capture_output=True, text=True)
    if proc.returncode != 0:  # one line: the first error the compiler or make reported
        lines = (proc.stderr + proc.stdout).splitlines()
        first = next((x for x in lines if "error" in x.lower()), lines[-1] if lines else "no output")
        raise RuntimeError(f"building the AVR firmware failed ({' '.join(args[:4])} ...): {first.strip()}")


def firmware_size(elf: Path) -> dict[str, int]:
    """Flash (text + data) and RAM (data + bss) of an ELF, from avr-size."""
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sizes = {m.group(1): int(m.group(2)) for m in re.finditer(r"^\.(\w+)\s+(\d+)", out, re.M)}
    return {"flash": sizes.get("text", 0) + sizes.get("data", 0), "ram": sizes.get("data", 0) + sizes.get("bss", 0)}


# ---------------------------------------------------------------------------------------------- the front end
EE_SIZE = _board_define("LG_EE_SIZE")  # one record
EE_COPY_A = _board_define("LG_EE_COPY_A")
EE_COPY_B = _board_define("LG_EE_COPY_B")
EE_LAYOUT = _board_define("LG_EE_LAYOUT")
EE_IMAGE_SIZE = EE_COPY_B + EE_SIZE  # both copies


def _crc_xmodem(data: bytes) -> int:
    """CRC-16/XMODEM (polynomial 0x1021, from 0): avr-libc's _crc_xmodem_update, the record's check (board.h)."""
    import binascii

    return binascii.crc_hqx(data, 0)


def eeprom_record(address: int, calibrated: bool, factory_offset_q4: int, network_id: int = 0,
                  cal: list[int] | None = None, seq: int = 0) -> bytes:
    """One record of a unit's EEPROM (board.h's layout, its CRC included)."""
    rec = bytearray(b"\xff" * EE_SIZE)
    rec[0:2] = b"LN"
    rec[2] = address
    rec[3] = int(calibrated)
    rec[4:6] = struct.pack("<H", factory_offset_q4 & 0xFFFF)
    rec[6:8] = struct.pack("<H", network_id)
    rec[8] = EE_LAYOUT
    rec[9] = seq & 0xFF
    for i, v in enumerate(cal or [0] * 16):
        rec[0x10 + 2 * i : 0x12 + 2 * i] = struct.pack("<H", v & 0xFFFF)
    rec[EE_SIZE - 2 : EE_SIZE] = struct.pack("<H", _crc_xmodem(bytes(rec[: EE_SIZE - 2])))
    return bytes(rec)


def eeprom_image(address: int, calibrated: bool, factory_offset_q4: int, network_id: int = 0,
                 cal: list[int] | None = None) -> bytes:
    """What the factory writes into a unit's EEPROM: the record in copy A, copy B blank (board.h)."""
    img = bytearray(b"\xff" * EE_IMAGE_SIZE)
    img[EE_COPY_A : EE_COPY_A + EE_SIZE] = eeprom_record(address, calibrated, factory_offset_q4, network_id, cal)
    return bytes(img)


def read_eeprom_record(image: bytes) -> dict | None:
    """The record a unit with this EEPROM uses (the valid copy with the later SEQ), decoded; None if unprovisioned."""
    best = None
    for base in (EE_COPY_A, EE_COPY_B):
        rec = image[base : base + EE_SIZE]
        if (len(rec) == EE_SIZE and rec[0:2] == b"LN" and rec[8] == EE_LAYOUT
                and struct.unpack_from("<H", rec, EE_SIZE - 2)[0] == _crc_xmodem(rec[: EE_SIZE - 2])):
            if best is None or 0 < (rec[9] - best[1][9]) & 0xFF < 128:  # the later write count, mod 256
                best = (base, rec)
    if best is None:
        return None
    base, rec = best
    return {"copy": "A" if base == EE_COPY_A else "B", "seq": rec[9], "address": rec[2], "calibrated": rec[3],
            "factory_offset": struct.unpack_from("<h", rec, 4)[0], "network_id": struct.unpack_from("<H", rec, 6)[0],
            "cal": list(struct.unpack_from("<16H", rec, 0x10))}


def front_end_uv(strain_ue: float) -> int:
    """The bridge amplifier's output on ADC0 for a gauge strain (board.h: code = 512 + strain / 3 at 5 V), microvolts."""
    code = ADC_ZERO_CODE + strain_ue * ADC_CODES_PER_COUNT / UE_PER_COUNT
    return max(0, min(AVCC_MV * 1000, round(code * AVCC_MV * 1000 / 1024)))


# ---------------------------------------------------------------------------------------------- the harness process
class AvrHarness:
    """One legnet-avr-board process and its record stream (the harness's header comment documents the records)."""

    def __init__(self, build_: Build, eeproms: list[bytes], lag_us: int = DEFAULT_LAG_US, rt_priority: int = 0,
                 vcd: str | None = None):
        self.vcd = vcd
        self.build = build_
        self.eeproms = eeproms
        self.lag_us = lag_us
        self.rt_priority = rt_priority
        self.scheduling: dict = RealtimePriority(0).summary()
        self.proc: asyncio.subprocess.Process | None = None
        self.t0_ns = 0
        self.stats: dict | None = None
        self.frames_out = 0

    async def start(self, timeout: float = 10.0) -> None:
        args = [str(self.build.harness), "--boards", str(len(self.eeproms)), "--lag-us", str(self.lag_us)]
        if self.vcd:
            args += ["--vcd", self.vcd]
        for ee in self.eeproms:
            args += ["--eeprom", ee.hex()]
        self.proc = await asyncio.create_subprocess_exec(*args, str(self.build.firmware), stdin=asyncio.subprocess.PIPE,
                                                         stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        self._raise_priority()
        try:
            head = await asyncio.wait_for(self.proc.stdout.readexactly(10), timeout)
        except (asyncio.IncompleteReadError, asyncio.TimeoutError):
            err = (await self.proc.stderr.read()).decode(errors="replace").strip() if self.proc.returncode is not None else ""
            await self.aclose()
            raise RuntimeError(f"legnet-avr-board did not start: {err or 'no READY'}") from None
        if head[0:1] != b"R":
            await self.aclose()
            raise RuntimeError("legnet-avr-board: unexpected first record")
        (self.t0_ns,) = struct.unpack_from("<q", head, 2)

    def _raise_priority(self) -> None:
        """The emulation is this board's real-time work: SCHED_FIFO one below the link side's loop where permitted,
        else a master at SCHED_FIFO on this host takes the CPU it needs to keep up. Measured behind `legnet master`
        (SCHED_FIFO 10) with two busy processes beside: replies in their slots 0-197 of 900 per slot with the harness
        normal, 171-572 with it at SCHED_FIFO 9 (idle: 663-760). It paces itself on the wall clock (about half a
        core for six boards here); a host too slow to keep up gives it up to the kernel's real-time throttling."""
        priority = RealtimePriority(max(1, self.rt_priority - 1) if self.rt_priority else 0, pid=self.proc.pid)
        priority.acquire()  # never released: the process ends with the board
        self.scheduling = priority.summary()

    def send_frame(self, t_start_ns: int, data: bytes) -> None:
        self.proc.stdin.write(b"F" + struct.pack("<qB", t_start_ns, len(data)) + data)

    def send_strain(self, board: int, t_ns: int, uv: int) -> None:
        self.proc.stdin.write(b"S" + struct.pack("<Bqi", board, t_ns, uv))

    async def frames(self):
        """(board index, first-bit time ns, data) for every frame a board sends, until the harness ends."""
        rd = self.proc.stdout
        while True:
            try:
                kind = await rd.readexactly(1)
                if kind == b"F":
                    board, t, n = struct.unpack("<BqB", await rd.readexactly(10))
                    data = await rd.readexactly(n)
                    self.frames_out += 1
                    yield board, t, data
                elif kind == b"T":
                    (n,) = struct.unpack("<H", await rd.readexactly(2))
                    self.stats = json.loads(await rd.readexactly(n))
                else:
                    raise RuntimeError(f"legnet-avr-board: bad record {kind!r}")
            except asyncio.IncompleteReadError:
                return

    async def aclose(self) -> dict | None:
        """Stop the harness (always: an orphan would keep running) and return its statistics."""
        proc = self.proc
        if proc is None:
            return self.stats
        if proc.returncode is None:
            try:
                proc.stdin.write(b"Q")
                await proc.stdin.drain()
                proc.stdin.close()
            except (BrokenPipeError, ConnectionResetError):
                pass
            try:
                rest = await asyncio.wait_for(proc.stdout.read(), 5.0)
                await asyncio.wait_for(proc.wait(), 5.0)
            except asyncio.TimeoutError:
                proc.kill()
                await proc.wait()
                rest = b""
            self._parse_tail(rest)
        return self.stats

    def _parse_tail(self, rest: bytes) -> None:
        """The records left after the reader stopped: frames nobody waits for any more, then the statistics."""
        i = 0
        while i < len(rest):
            if rest[i : i + 1] == b"F" and i + 11 <= len(rest):
                i += 11 + rest[i + 10]
            elif rest[i : i + 1] == b"T" and i + 3 <= len(rest):
                (n,) = struct.unpack_from("<H", rest, i + 1)
                try:
                    self.stats = json.loads(rest[i + 3 : i + 3 + n])
                except ValueError:
                    pass
                return
            else:
                return


class LockstepHarness:
    """legnet-avr-board --lockstep, driven synchronously: time is the caller's (ns from 0), the boards advance only when
    told, so a run is deterministic and as fast as the host allows (the conformance suite's ``avr://`` target)."""

    def __init__(self, build_: Build, eeproms: list[bytes], vcd: str | None = None, crystal_ppm: float = 0.0):
        args = [str(build_.harness), "--lockstep", "--boards", str(len(eeproms))] + (["--vcd", vcd] if vcd else [])
        if crystal_ppm:
            args += ["--crystal-ppm", repr(float(crystal_ppm))]
        for ee in eeproms:
            args += ["--eeprom", ee.hex()]
        self.proc = subprocess.Popen(args + [str(build_.firmware)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE)
        self.stats: dict | None = None
        head = self.proc.stdout.read(10)
        if len(head) != 10 or head[:1] != b"R":
            err = self.proc.stderr.read().decode(errors="replace").strip()
            self.close()
            raise RuntimeError(f"legnet-avr-board did not start: {err or 'no READY'}")

    def frame(self, t_start_ns: int, data: bytes) -> None:
        self.proc.stdin.write(b"F" + struct.pack("<qB", t_start_ns, len(data)) + data)

    def strain(self, board: int, t_ns: int, uv: int) -> None:
        self.proc.stdin.write(b"S" + struct.pack("<Bqi", board, t_ns, uv))

    def advance(self, t_ns: int) -> list[tuple[int, int, bytes]]:
        """Run every board up to t_ns; the frames they sent meanwhile, as (board index, first-bit ns, data)."""
        self.advance_start(t_ns)
        return self.advance_finish()

    def advance_start(self, t_ns: int) -> None:
        """``advance``'s asking half: the harness steps while the caller does other work (another harness's step)."""
        self.proc.stdin.write(b"A" + struct.pack("<q", t_ns))
        self.proc.stdin.flush()

    def advance_finish(self) -> list[tuple[int, int, bytes]]:
        """``advance``'s reading half: the frames sent up to the time ``advance_start`` asked for."""
        out = []
        rd = self.proc.stdout
        while True:
            kind = rd.read(1)
            if kind == b"F":
                board, t, n = struct.unpack("<BqB", rd.read(10))
                out.append((board, t, rd.read(n)))
            elif kind == b"D":
                rd.read(8)
                return out
            else:
                err = self.proc.stderr.read().decode(errors="replace").strip() if kind == b"" else ""
                raise RuntimeError(f"legnet-avr-board stopped: {err or kind!r}")

    def stats_now(self) -> dict:
        """The harness's statistics so far (per board: the transmitter key's timing, interrupt cycles, ...)."""
        self.proc.stdin.write(b"K")
        self.proc.stdin.flush()
        rd = self.proc.stdout
        if rd.read(1) != b"T":
            raise RuntimeError("legnet-avr-board: no statistics record")
        (n,) = struct.unpack("<H", rd.read(2))
        return json.loads(rd.read(n))

    def eeprom(self, board: int, address: int, n: int) -> bytes:
        """What a board's EEPROM holds now (the calibration it keeps over a power cycle)."""
        return self._read_memory(b"E", board, address, n)

    def ram(self, board: int, address: int, n: int) -> bytes:
        return self._read_memory(b"P", board, address, n)

    def _read_memory(self, kind: bytes, board: int, address: int, n: int) -> bytes:
        self.proc.stdin.write(kind + struct.pack("<BHB", board, address, n))
        self.proc.stdin.flush()
        head = self.proc.stdout.read(2)
        if len(head) != 2 or head[:1] != kind.lower():
            raise RuntimeError("legnet-avr-board: no answer to a memory read")
        return self.proc.stdout.read(head[1])

    def close(self) -> dict | None:
        proc = self.proc
        if proc.poll() is None:
            try:
                proc.stdin.write(b"Q")
                proc.stdin.close()
                rest = proc.stdout.read()
                if rest[:1] == b"T":
                    (n,) = struct.unpack_from("<H", rest, 1)
                    self.stats = json.loads(rest[3 : 3 + n])
            except (BrokenPipeError, ValueError):
                pass
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for f in (proc.stdout, proc.stderr):
            f.close()
        return self.stats


# ---------------------------------------------------------------------------------------------- the board on a link
class AvrBoard:
    """Emulated AVR slave units behind one link: what the link brings goes to every board's UART, what the boards send
    goes on the link at its emulated first-bit time, and each board's ADC0 follows its strain source."""

    def __init__(self, link: TransportLink, harness: AvrHarness, addresses: list[int], strains, noise_ue: float,
                 rng: random.Random):
        self.link = link
        self.harness = harness
        self.addresses = addresses
        self.strains = strains
        self.noise_ue = noise_ue
        self.rng = rng
        self.frames_in = 0
        self.replies = {a: 0 for a in addresses}

    async def _forward_in(self, stop: asyncio.Event) -> None:
        async for frames in arrivals(self.link, stop):
            for f in frames:
                self.frames_in += 1
                self.harness.send_frame(f.t_start_ns, f.data)

    async def _forward_out(self, stop: asyncio.Event) -> None:
        async for board, t, data in self.harness.frames():
            address = self.addresses[board]
            self.replies[address] += 1
            self.link.send(data, t, sender=address)
        stop.set()  # the harness ended

    async def _feed_strain(self, stop: asyncio.Event, clock) -> None:
        """Strain points 1 ms apart, sent 40 ms ahead: the harness interpolates at each conversion's start."""
        t_next = clock.now_ns() - STRAIN_STEP_NS
        while not stop.is_set():
            horizon = clock.now_ns() + STRAIN_AHEAD_NS
            while t_next <= horizon:
                for i, source in enumerate(self.strains):
                    ue = source.strain_ue(t_next) + (self.rng.gauss(0.0, self.noise_ue) if self.noise_ue else 0.0)
                    self.harness.send_strain(i, t_next, front_end_uv(ue))
                t_next += STRAIN_STEP_NS
            await asyncio.sleep(0.01)

    async def run(self, stop: asyncio.Event, clock) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._feed_strain(stop, clock))
            out = tg.create_task(self._forward_out(stop))
            await self._forward_in(stop)
            out.cancel()
            stop.set()


def vcd_path(vcd: str | None) -> str | None:
    """--vcd FILE / ?vcd=FILE: a file the harness can create (checked here, so a bad path is one line, not a crash)."""
    if not vcd:
        return None
    path = Path(vcd)
    if path.is_dir():
        raise LinkError(f"--vcd {vcd}: is a directory; give a file name")
    if not path.parent.is_dir():
        raise LinkError(f"--vcd {vcd}: no such directory {str(path.parent)!r}")
    return str(path)


def parse_avr_faults(items: list[str]) -> tuple[str | None, int]:
    """``--fault`` for AVR boards: the defects planted in the firmware at compile time (board.h)."""
    fault, late_us = None, 40
    for item in items or []:
        name, _, value = item.partition("=")
        if name not in FAULTS or (name == "late-reply-us") != bool(value):
            raise LinkError(f"--fault {item!r}: AVR boards take late-reply-us=N, {', '.join(list(FAULTS)[1:])} "
                            "(defects compiled into the firmware)")
        if fault is not None:
            raise LinkError("AVR boards take one --fault (each is a firmware build of its own)")
        fault = FAULTS[name]
        if name == "late-reply-us":
            try:
                late_us = int(value)
            except ValueError:
                raise LinkError(f"--fault {item!r}: N must be a whole number of microseconds") from None
            if not 0 <= late_us <= 1000:
                raise LinkError(f"--fault {item!r}: N must be 0..1000 us")
    return fault, late_us


def run_avr_slaves(config: Config, url: str, ids: list[int], faults: list[str], duration_s: float | None, log=None,
                   stop_flag=None, lag_us: int = DEFAULT_LAG_US, vcd: str | None = None) -> dict:
    """`legnet slaves --avr`: one emulated ATmega328P per id behind the link; returns a summary."""
    fault, late_us = parse_avr_faults(faults)
    products = build(fault, late_us)
    clock = RealtimeClock.for_run(config.run)
    adc = config.adc

    async def main():
        from firmware_sim.adc import factory_offset_q4

        link = open_link(url, config.protocol, clock, node=ids[0])
        models = make_slaves(config, ids, None, clock.now_ns())  # the same strain sources as the Python board
        eeproms = []
        for a in ids:
            sp = config.slaves[a] if a < len(config.slaves) else config.slaves[-1]
            eeproms.append(eeprom_image(a, sp.calibrated, factory_offset_q4(adc, config.protocol.sample_bits),
                                        config.protocol.network_id))
        harness = AvrHarness(products, eeproms, lag_us, config.run.rt_priority, vcd=vcd_path(vcd))
        await harness.start()
        board = AvrBoard(link, harness, ids, [m.strain for m in models], adc.noise_ue_rms,
                         random.Random(f"{config.run.seed}/avr-noise"))
        stop = asyncio.Event()
        install_stop(stop)
        await link.start()
        if log is not None:
            log(f"{len(ids)} emulated ATmega328P boards ({products.firmware.name}), {lag_us} us behind the wall clock")
        stats = await serve_board(link, lambda s: board.run(s, clock), stop, duration_s, stop_flag, log, harness.aclose)
        return {
            "ids": ids,
            "firmware": products.firmware.name,
            "frames_in": board.frames_in,
            "replies": {str(a): n for a, n in board.replies.items()},
            "harness": {**(stats or {}), "scheduling": harness.scheduling},
            "link": dict(link.counters),
        }

    return clock.run(main)
