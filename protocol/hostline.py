"""The C master's host serial line (SPEC.md section 12): frames, and a sans-I/O reader of the master's stream.

``HostStreamReader.feed(bytes)`` turns whatever arrives on the line into events: CycleRecords (the same records
legnet/master.py produces), Hello, MgmtResult and Counters. It never raises for what the line carries: a chunk that is
not a valid frame is counted (``bad_frames``) and the frames around it are delivered (SPEC 12.6). Pure: no I/O.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable

from .errors import ProtocolError
from .frames import STATUS_BY_VALUE, SampleStatus
from .linkframe import crc16_ccitt
from .params import ProtocolParams
from .records import CycleRecord

HOST_VERSION = 1  # SPEC 12
MAX_BODY = 64
MAX_CHUNK = MAX_BODY + 2 + 1  # BODY, CRC16, one COBS code byte
T_HELLO, T_CYCLE, T_MGMT, T_COUNTERS = 0x48, 0x43, 0x4D, 0x45
T_HELLO_REQ, T_READ, T_WRITE, T_COUNTERS_REQ = 0x68, 0x72, 0x77, 0x65
HELLO = struct.Struct("<BHHBBHHIB")
MGMT = struct.Struct("<BBBBBBHB")
COUNTERS = struct.Struct("<7I")
CYCLE_HEAD = struct.Struct("<IH")
RESULT_OK, RESULT_FAILED, RESULT_QUEUE_FULL, RESULT_INVALID, RESULT_BROADCAST = range(5)
RESULT_NAMES = ("ok", "failed", "queue full", "invalid", "broadcast sent")
DEFAULT_TICK_HZ = 16_000_000  # the reference master's timer, until a HELLO says otherwise


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing (Cheshire and Baker 1999): no 0x00 in the result (the delimiter not added)."""
    out = bytearray([0])
    code_at, code = 0, 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at, code = len(out), 1
                out.append(0)
    out[code_at] = code
    return bytes(out)


def cobs_decode(chunk: bytes) -> bytes | None:
    """The bytes a COBS chunk (without its delimiter) stands for, or None if it is malformed."""
    out = bytearray()
    i, n = 0, len(chunk)
    while i < n:
        code = chunk[i]
        i += 1
        if code == 0 or i + code - 1 > n:
            return None
        block = chunk[i:i + code - 1]
        if 0 in block:
            return None
        out += block
        i += code - 1
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def encode_frame(body: bytes) -> bytes:
    """One frame on the line: COBS(BODY || CRC16 LE) || 0x00 (SPEC 12.3)."""
    if not 1 <= len(body) <= MAX_BODY:
        raise ProtocolError(f"frame body of {len(body)} bytes (1..{MAX_BODY})", "12.3")
    return cobs_encode(body + struct.pack("<H", crc16_ccitt(body))) + b"\x00"


def read_request(tag: int, address: int, register: int) -> bytes:
    return encode_frame(bytes([T_READ, tag, address, register]))


def write_request(tag: int, address: int, register: int, value: int) -> bytes:
    return encode_frame(bytes([T_WRITE, tag, address, register]) + struct.pack("<H", value))


def hello_request() -> bytes:
    return encode_frame(bytes([T_HELLO_REQ]))


def counters_request() -> bytes:
    return encode_frame(bytes([T_COUNTERS_REQ]))


@dataclass(frozen=True)
class Hello:
    host_version: int
    protocol: int
    firmware_id: int
    n_slaves: int
    sample_bits: int
    cycle_hz: int
    network_id: int
    tick_hz: int
    reset_cause: int


@dataclass(frozen=True)
class MgmtResult:
    tag: int
    result: int  # RESULT_*
    address: int
    op: int
    register: int
    status: int  # the slave's response status (SPEC 6.5) when result is RESULT_OK
    value: int
    attempts: int


@dataclass(frozen=True)
class Counters:
    cycle: int
    overruns: int
    stray: int
    dropped: int
    host_bad: int
    host_overflow: int
    radio_overflow: int


def parse_body(body: bytes, n_slaves: int):
    """A frame's body (type first) -> ('H', Hello) / ('C', (cycle, lateness_ticks, statuses, values)) / ('M', ...) /
    ('E', ...); None for an unknown type or a wrong length (a bad frame, SPEC 12.3)."""
    t, payload = body[0], body[1:]
    if t == T_HELLO and len(payload) == HELLO.size:
        return "H", Hello(*HELLO.unpack(payload))
    if t == T_CYCLE and len(payload) == CYCLE_HEAD.size + 2 * n_slaves:
        cycle, lateness = CYCLE_HEAD.unpack_from(payload)
        words = struct.unpack_from(f"<{n_slaves}H", payload, CYCLE_HEAD.size)
        if any(w >> 12 >= len(STATUS_BY_VALUE) for w in words):
            return None
        return "C", (cycle, lateness, tuple(w >> 12 for w in words), tuple(w & 0xFFF for w in words))
    if t == T_MGMT and len(payload) == MGMT.size:
        return "M", MgmtResult(*MGMT.unpack(payload))
    if t == T_COUNTERS and len(payload) == COUNTERS.size:
        return "E", Counters(*COUNTERS.unpack(payload))
    return None


class HostStreamReader:
    """The master's byte stream -> events, with the host's rules of SPEC 12.6.

    ``joined`` False: the line was opened on a running master, the bytes before the first 0x00 are a frame's tail
    (discarded, uncounted). ``epoch_ns``: the host's time of cycle 0's deadline (sampling instants, SPEC 12.6).
    ``hip_angles``: the hip angles at a sampling instant (from the motor side, SPEC 8.3). A HELLO of an unknown
    HOST_VERSION, or one for another network shape than ``params``, raises ProtocolError (the caller reports one line).
    """

    def __init__(self, params: ProtocolParams, *, epoch_ns: int = 0, joined: bool = True,
                 hip_angles: Callable[[int], tuple[float, ...]] | None = None):
        self.params = params
        self.epoch_ns = epoch_ns
        self.hip_angles = hip_angles or (lambda t_ns: (float("nan"),) * 6)
        self._latch = params.airtime_ns(params.preamble_chars + 1)  # SPEC 5.2
        self._chunk = bytearray()
        self._overlong = False  # the chunk outgrew every frame: only its tail is kept
        self._skipping = not joined
        self.tick_hz = DEFAULT_TICK_HZ
        self.hello: Hello | None = None
        self.bad_frames = 0
        self.frames = 0
        self.records = 0
        self.resets = 0  # master power-ups seen after the first
        self.gaps = 0  # device cycles that never arrived (dropped by the master or in bad frames)
        self._last_device: int | None = None  # the last record's cycle as the master numbered it
        self._last_host = -1  # the last record's cycle as delivered (always increasing)
        self._offset = 0  # host cycle = device cycle + offset
        self._reset_pending = False

    def feed(self, data: bytes) -> list:
        events: list = []
        for b in data:
            if b:
                if len(self._chunk) < 4 * MAX_CHUNK:  # longer is garbage whatever follows; its end is still scanned
                    self._chunk.append(b)
                else:
                    self._chunk = self._chunk[-MAX_CHUNK:] + bytes([b])
                    self._overlong = True
                continue
            chunk, self._chunk = bytes(self._chunk), bytearray()
            overlong, self._overlong = self._overlong, False
            if self._skipping:
                self._skipping = False
                continue
            if chunk:
                self._take_chunk(chunk, events, overlong)
        return events

    def _take_chunk(self, chunk: bytes, events: list, overlong: bool = False) -> None:
        parsed = None if overlong else self._parse(chunk)
        if parsed is None:
            self.bad_frames += 1
            # a frame whose leading delimiter was lost (a truncated frame or garbage before it) is the chunk's tail:
            # the last valid frame that ends the chunk is still delivered (nothing that arrived intact is lost)
            for i in range(max(1, len(chunk) - MAX_CHUNK), len(chunk) - 2):
                parsed = self._parse(chunk[i:])
                if parsed is not None:
                    break
            else:
                return
        self.frames += 1
        kind, value = parsed
        if kind == "H":
            self._on_hello(value)
            events.append(value)
        elif kind == "C":
            events.append(self._record(*value))
        else:
            events.append(value)

    def _parse(self, chunk: bytes):
        raw = cobs_decode(chunk)
        if raw is None or len(raw) < 3 or crc16_ccitt(raw[:-2]) != raw[-2] | raw[-1] << 8:
            return None
        return parse_body(raw[:-2], self.params.n_slaves)

    def _on_hello(self, hello: Hello) -> None:
        if hello.host_version != HOST_VERSION:
            raise ProtocolError(f"master speaks host line version {hello.host_version}, this host {HOST_VERSION}", "12.4")
        p = self.params
        if (hello.n_slaves, hello.sample_bits, hello.network_id) != (p.n_slaves, p.sample_bits, p.network_id):
            raise ProtocolError(f"master runs {hello.n_slaves} slaves at {hello.sample_bits} bits on network "
                                f"{hello.network_id}, the host expects {p.n_slaves} at {p.sample_bits} on {p.network_id}",
                                "12.4")
        self.tick_hz = hello.tick_hz or DEFAULT_TICK_HZ
        if self.hello is not None or self._last_device is not None:
            self.resets += 1
            self._reset_pending = True
        self.hello = hello

    def _record(self, device_cycle: int, lateness_ticks: int, status, value) -> CycleRecord:
        last = self._last_device
        if self._reset_pending or (last is not None and device_cycle <= last):
            if not self._reset_pending:
                self.resets += 1  # its HELLO was lost: the count went back (SPEC 12.6)
            self._offset = self._last_host + 1 - device_cycle
            self._reset_pending = False
        elif last is not None:
            self.gaps += device_cycle - last - 1
        self._last_device = device_cycle
        k = device_cycle + self._offset
        self._last_host = k
        self.records += 1
        lateness = round(lateness_ticks * 1_000_000_000 / self.tick_hz)
        t_sample = self.epoch_ns + self.params.cycle_start_ns(k) + lateness + self._latch
        ok = SampleStatus.OK
        st = tuple(STATUS_BY_VALUE[s] for s in status)
        return CycleRecord(k, t_sample, st, tuple(v if s is ok else None for s, v in zip(st, value)),
                           tuple(self.hip_angles(t_sample)), lateness)
