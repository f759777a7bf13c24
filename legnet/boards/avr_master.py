"""The C master firmware (firmware_sim/avr/main_master_avr.c) on an emulated ATmega1284P, in lock-step.

``build_master()`` compiles the master ELF and its harness (``make master``). ``AvrMaster`` runs ``legnet-avr-master``:
emulated time starts at 0 and moves only on ``advance(t)``, which returns the radio frames the master sent (first bit
times in ns) and the bytes it sent on its host line; ``send_frame`` puts a frame on its radio receiver at its own time,
``send_host`` bytes on its host line. ``run_with_slaves`` closes the loop with any slaves that answer frames the way
firmware_sim/slave.py does (``receive(data, t_end_ns)`` -> transmissions), and reads the host line into CycleRecords
with protocol/hostline.py, the same records legnet/master.py produces (docs/hil.md "The C master").
"""
from __future__ import annotations

import fcntl
import json
import struct
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from legnet.boards.avr import INSTALL_HINT, SOURCE_DIR, ToolchainMissing, _make, build_dir, missing_tools
from protocol import hostline
from protocol.params import ProtocolParams
from protocol.records import CycleRecord

MASTER_ELF = "legnet-master.elf"
MASTER_HARNESS = "legnet-avr-master"


@dataclass(frozen=True)
class MasterBuild:
    firmware: Path
    harness: Path


def build_master() -> MasterBuild:
    """Build what is stale of the master (make master); ToolchainMissing without the tools, RuntimeError on a failed
    build (one line)."""
    missing = missing_tools()
    if missing:
        raise ToolchainMissing(f"the AVR master needs {', '.join(missing)}: {INSTALL_HINT}")
    out = build_dir()
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _make(["make", "-s", "-C", str(SOURCE_DIR), f"BUILD={out}", "master"])
    return MasterBuild(out / MASTER_ELF, out / MASTER_HARNESS)


class AvrMaster:
    """One emulated master, lock-step (the records of the harness's header comment)."""

    def __init__(self, build: MasterBuild | None = None):
        self.build = build or build_master()
        self._proc = subprocess.Popen([str(self.build.harness), str(self.build.firmware)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self._out = self._proc.stdout
        if self._read(1) != b"R":
            raise RuntimeError(f"legnet-avr-master did not start: {self._stderr()}")
        self._read(8)
        self.stats: dict | None = None

    def _read(self, n: int) -> bytes:
        data = self._out.read(n)
        if len(data) != n:
            raise RuntimeError(f"legnet-avr-master stopped: {self._stderr()}")
        return data

    def _stderr(self) -> str:
        try:
            self._proc.wait(timeout=5)
            return (self._proc.stderr.read().decode(errors="replace").strip().splitlines() or ["no message"])[-1]
        except subprocess.TimeoutExpired:
            return "no answer"

    def send_frame(self, t_start_ns: int, data: bytes) -> None:
        self._proc.stdin.write(b"F" + struct.pack("<qB", t_start_ns, len(data)) + data)

    def send_host(self, data: bytes) -> None:
        for i in range(0, len(data), 255):
            chunk = data[i:i + 255]
            self._proc.stdin.write(b"H" + bytes([len(chunk)]) + chunk)

    def reset(self) -> None:
        """Reset the MCU at the present emulated time (its reset pin): it boots again, HELLO first (SPEC 12.6)."""
        self._proc.stdin.write(b"X")

    def advance(self, t_ns: int) -> tuple[list[tuple[int, bytes]], bytes]:
        """Run the master up to t_ns: the radio frames it sent meanwhile and its host line output."""
        self.advance_start(t_ns)
        return self.advance_finish()

    def advance_start(self, t_ns: int) -> None:
        """The first half of ``advance``: the master runs while the caller does something else (steps other boards)."""
        self._proc.stdin.write(b"A" + struct.pack("<q", t_ns))
        self._proc.stdin.flush()

    def advance_finish(self) -> tuple[list[tuple[int, bytes]], bytes]:
        """The second half of ``advance``: what the master sent up to the time given to ``advance_start``."""
        frames, host = [], bytearray()
        while True:
            kind = self._read(1)
            if kind == b"D":
                self._read(8)
                return frames, bytes(host)
            if kind == b"F":
                t, n = struct.unpack("<qB", self._read(9))
                frames.append((t, self._read(n)))
            elif kind == b"H":
                host += self._read(self._read(1)[0])
            else:
                raise RuntimeError(f"legnet-avr-master sent an unknown record {kind!r}")

    def close(self) -> dict:
        """Stop the harness; its statistics (key timing, frame counts)."""
        if self._proc.poll() is None:
            try:
                self._proc.stdin.write(b"Q")
                self._proc.stdin.flush()
                if self._read(1) == b"T":
                    n = struct.unpack("<H", self._read(2))[0]
                    self.stats = json.loads(self._read(n))
            except (BrokenPipeError, RuntimeError):
                pass
            finally:
                try:
                    self._proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
        return self.stats or {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class MasterRun:
    records: list[CycleRecord] = field(default_factory=list)
    events: list = field(default_factory=list)  # everything the reader gave: Hello, MgmtResult, Counters, records
    reader: hostline.HostStreamReader | None = None
    syncs: list[tuple[int, bytes]] = field(default_factory=list)
    stats: dict = field(default_factory=dict)


def run_with_slaves(slaves, n_cycles: int, params: ProtocolParams | None = None, *, step_ns: int | None = None,
                    host_input: list[tuple[int, bytes]] = (), build: MasterBuild | None = None,
                    limit_ns: int | None = None, reset_at_ns: int | None = None) -> MasterRun:
    """The C master in lock-step with ``slaves`` until it has sent ``n_cycles`` records (or ``limit_ns`` of emulated
    time). ``slaves``: slave models (``receive(data, t_end_ns)`` -> transmissions, firmware_sim/slave.py), each hearing
    every master frame, or a ``LockstepHarness`` of emulated slave boards (legnet/boards/avr.py), stepped with the
    master ``step_ns`` at a time. With boards at most 150 us (default 100): a frame reaches the other side within a
    step of its first bit, before its first character's receive interrupt 190 us after it. With models (default
    500 us): they answer a sync at once, and its first reply is due 860 us after the sync's first bit, its receive
    interrupt 190 us later, so two steps must stay under 1050 us. ``host_input``: (time, bytes) for the master's host
    line; ``reset_at_ns``: reset the master then."""
    params = params or ProtocolParams()
    char_ns = params.airtime_ns(1)
    boards = slaves if hasattr(slaves, "advance") else None
    if step_ns is None:
        step_ns = 100_000 if boards is not None else 500_000
    if step_ns > (150_000 if boards is not None else 500_000):
        raise ValueError(f"step {step_ns} ns: at most 150000 with emulated boards, 500000 with models")
    run = MasterRun()
    pending = sorted(host_input)
    with AvrMaster(build) as master:
        reader = run.reader = hostline.HostStreamReader(params)
        t = 0
        limit = limit_ns if limit_ns is not None else (n_cycles + 20) * 4_000_000

        def take(frames, host):
            for e in reader.feed(host):
                run.events.append(e)
                if isinstance(e, CycleRecord):
                    run.records.append(e)
            for t0, data in frames:
                run.syncs.append((t0, data))
                if reader.epoch_ns == 0 and len(run.syncs) == 6:  # the first sync after the five lead-in ones
                    reader.epoch_ns = t0
                if boards is not None:
                    boards.frame(t0, data)
                    continue
                t_end = t0 + len(data) * char_ns
                replies = []
                for s in slaves:
                    replies += s.receive(data, t_end)
                for tx in sorted(replies, key=lambda x: x.t_start_ns):
                    master.send_frame(tx.t_start_ns, tx.data)

        def step(to):
            take(*master.advance(to))
            if boards is not None:
                for _, t0, data in sorted(boards.advance(to), key=lambda x: x[1]):
                    master.send_frame(t0, data)

        while len(run.records) < n_cycles and t < limit:
            t += step_ns
            while pending and pending[0][0] <= t:
                master.send_host(pending.pop(0)[1])
            if reset_at_ns is not None and t - step_ns < reset_at_ns <= t:
                step(reset_at_ns)
                master.reset()
            step(t)
        run.stats = master.close()
    return run
