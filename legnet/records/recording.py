"""Recording to MCAP (the robotics log container; Foxglove and the `mcap` CLI open it). docs/recording.md is the format.

Channels, JSON messages with JSON-schema schemas:
- ``/legnet/frames``: every frame on the link: sender, direction, link-time start and end, wall time, the bytes sent, and
  for each receiver that did not get them intact, what it got and the fault the link applied.
- ``/legnet/cycles``: every CycleRecord.
A metadata record ``legnet`` holds the tool version, the full configuration, the protocol version and the seed.

Crash safety: chunks are small (``chunk_size``) and the file is flushed every cycle, so a killed process loses at most the
chunk still in memory; ``read_recording`` reads what a truncated file holds and says it was truncated.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from legnet import __version__
from protocol.frames import SampleStatus
from protocol.mgmt import PROTOCOL_VERSION
from protocol.records import CycleRecord

FRAMES_TOPIC = "/legnet/frames"
CYCLES_TOPIC = "/legnet/cycles"
MCAP_MAGIC = b"\x89MCAP0\r\n"  # the MCAP specification's leading magic
MASTER = "master"

FRAME_SCHEMA = {
    "title": "legnet.Frame",
    "description": "One frame on the LegNet link (docs/recording.md).",
    "type": "object",
    "properties": {
        "sender": {"type": "string", "description": "'master' or the slave's node id"},
        "direction": {"type": "string", "enum": ["master->slaves", "slave->master"]},
        "t_start_ns": {"type": "integer", "description": "first bit, link time (ns)"},
        "t_end_ns": {"type": "integer", "description": "last bit, link time (ns)"},
        "wall_ns": {"type": "integer", "description": "host wall clock (CLOCK_REALTIME, ns) when recorded"},
        "data": {"type": "string", "description": "bytes sent, hex"},
        "receivers": {"type": "array", "items": {"type": "string"}, "description": "nodes that heard the frame"},
        "faults": {
            "type": "array",
            "description": "receivers that did not get the frame intact",
            "items": {"type": "object", "properties": {"node": {"type": "string"}, "fault": {"type": "string"},
                                                        "received": {"type": "string", "description": "hex"}}},
        },
    },
    "required": ["sender", "direction", "t_start_ns", "t_end_ns", "wall_ns", "data"],
}

CYCLE_SCHEMA = {
    "title": "legnet.CycleRecord",
    "description": "What the master delivered for one cycle (protocol/records.py, SPEC 8.3).",
    "type": "object",
    "properties": {
        "cycle": {"type": "integer"},
        "sample_time_ns": {"type": "integer", "description": "sampling instant, link time (ns)"},
        "lateness_ns": {"type": "integer", "description": "sync lateness against the cycle's absolute deadline"},
        "status": {"type": "array", "items": {"type": "string"}, "description": "per slot: ok, missing, corrupt, late, ..."},
        "value": {"type": "array", "items": {"type": ["integer", "null"]}, "description": "ADC counts where ok"},
        "hip_angle_rad": {"type": "array", "items": {"type": "number"}},
    },
    "required": ["cycle", "sample_time_ns", "status", "value", "hip_angle_rad"],
}

_STATUS_NAMES = tuple(s.name.lower() for s in SampleStatus)
_STATUS_BY_NAME = {n: SampleStatus[n.upper()] for n in _STATUS_NAMES}


def frame_message(sender, t_start_ns: int, t_end_ns: int, data: bytes, receivers=(), faults=()) -> dict:
    """The /legnet/frames message. ``faults``: (node, fault, received bytes) for each receiver that did not get ``data``."""
    return {
        "sender": str(sender),
        "direction": "master->slaves" if sender == MASTER else "slave->master",
        "t_start_ns": t_start_ns,
        "t_end_ns": t_end_ns,
        "wall_ns": time.time_ns(),
        "data": data.hex(),
        "receivers": [str(r) for r in receivers],
        "faults": [{"node": str(n), "fault": f, "received": r.hex()} for n, f, r in faults],
    }


def cycle_message(record: CycleRecord) -> dict:
    """The /legnet/cycles message."""
    return {
        "cycle": record.cycle,
        "sample_time_ns": record.sample_time_ns,
        "lateness_ns": record.lateness_ns,
        "status": [_STATUS_NAMES[s] for s in record.status],
        "value": list(record.value),
        "hip_angle_rad": list(record.hip_angle_rad),
    }


class MemoryRecorder:
    """The same messages as Recorder, kept in lists (tests, and analysis without a file)."""

    def __init__(self):
        self.frame_messages: list[dict] = []
        self.cycle_messages: list[dict] = []

    def frame(self, *args) -> None:
        self.frame_messages.append(frame_message(*args))

    def cycle(self, record: CycleRecord) -> None:
        self.cycle_messages.append(cycle_message(record))


class Recorder:
    """Writes one MCAP file. Not thread-safe; call from the event loop."""

    def __init__(self, path: str | Path, *, config: dict, seed: int, chunk_size: int = 32 * 1024):
        self.path = Path(path)
        # a buffered file, flushed after every cycle: a finished chunk is in the OS within one cycle (a raw file would
        # be wrapped in a BufferedWriter by mcap that nobody flushes)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="legnet", library=f"legnet {__version__}")
        self._writer.add_metadata(
            "legnet",
            {
                "tool_version": __version__,
                "protocol_version": f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}",
                "seed": str(seed),
                "config": json.dumps(config),
            },
        )
        fs = self._writer.register_schema("legnet.Frame", "jsonschema", json.dumps(FRAME_SCHEMA).encode())
        cs = self._writer.register_schema("legnet.CycleRecord", "jsonschema", json.dumps(CYCLE_SCHEMA).encode())
        self._frames = self._writer.register_channel(FRAMES_TOPIC, "json", fs)
        self._cycles = self._writer.register_channel(CYCLES_TOPIC, "json", cs)
        self._seq = 0
        self.frames = 0
        self.cycles = 0
        self.closed = False

    def frame(self, sender, t_start_ns: int, t_end_ns: int, data: bytes, receivers=(), faults=()) -> None:
        """One frame on the link. ``faults``: (node, fault, received bytes) for each receiver that did not get ``data``."""
        msg = frame_message(sender, t_start_ns, t_end_ns, data, receivers, faults)
        self._seq += 1
        self.frames += 1
        self._writer.add_message(self._frames, t_end_ns, json.dumps(msg, separators=(",", ":")).encode(), t_start_ns, self._seq)

    def cycle(self, record: CycleRecord) -> None:
        self._seq += 1
        self.cycles += 1
        t = record.sample_time_ns
        self._writer.add_message(self._cycles, t, json.dumps(cycle_message(record), separators=(",", ":")).encode(), t, self._seq)
        self._file.flush()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._file.close()


def record_from_json(msg: dict) -> CycleRecord:
    return CycleRecord(
        msg["cycle"], msg["sample_time_ns"], tuple(_STATUS_BY_NAME[s] for s in msg["status"]),
        tuple(msg["value"]), tuple(msg["hip_angle_rad"]), msg.get("lateness_ns", 0),
    )


@dataclass
class Recording:
    """What a recording holds, as read back (complete or not)."""

    path: Path
    metadata: dict = field(default_factory=dict)
    frames: list[dict] = field(default_factory=list)
    cycles: list[dict] = field(default_factory=list)
    complete: bool = False  # the footer was reached
    error: str | None = None  # why reading stopped early, if it did
    bytes_read: int = 0
    size: int = 0

    @property
    def config(self) -> dict:
        return json.loads(self.metadata.get("config", "{}"))

    @property
    def seed(self) -> int | None:
        return int(self.metadata["seed"]) if "seed" in self.metadata else None

    def records(self) -> list[CycleRecord]:
        return [record_from_json(m) for m in self.cycles]


def read_recording(path: str | Path) -> Recording:
    """Read every message of a recording, in file order. A truncated or damaged file yields what was recovered,
    with ``complete`` False and ``error`` saying where reading stopped; a file that is not MCAP at all raises ValueError."""
    path = Path(path)
    rec = Recording(path, size=path.stat().st_size)
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:  # empty, text, or another format: not a recording at all (not a truncated one)
            what = "is empty" if not head else "does not start with the MCAP magic"
            raise ValueError(f"{path} is not an MCAP file: it {what}")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True)
        try:
            for r in reader.records:
                if isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message):
                    topic = channels.get(r.channel_id)
                    if topic == FRAMES_TOPIC:
                        rec.frames.append(json.loads(r.data))
                    elif topic == CYCLES_TOPIC:
                        rec.cycles.append(json.loads(r.data))
                elif isinstance(r, Metadata) and r.name == "legnet":
                    rec.metadata = dict(r.metadata)
                elif isinstance(r, Footer):
                    rec.complete = True
                elif isinstance(r, Schema):
                    pass
        except McapError as exc:
            if not rec.metadata and not rec.frames and not rec.cycles and "magic" in str(exc).lower():
                raise ValueError(f"{path} is not an MCAP file ({exc})") from None
            rec.error = f"{type(exc).__name__}: {exc}"
        except (EOFError, ValueError, KeyError, json.JSONDecodeError, OSError) as exc:  # torn record, bad JSON
            rec.error = f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # the decompressor's own errors on a torn chunk
            rec.error = f"{type(exc).__name__}: {exc}"
        rec.bytes_read = f.tell()
    if not rec.complete and rec.error is None:
        rec.error = "file ends before the footer"
    return rec
