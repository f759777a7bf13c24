"""Recording to MCAP (the robotics log container; Foxglove and the `mcap` CLI open it). docs/recording.md is the format.

Channels, JSON messages with JSON-schema schemas:
- ``/legnet/frames``: every frame on the link: sender, direction, link-time start and end, wall time, the bytes sent, and
  for each receiver that did not get them intact, what it got and the fault the link applied.
- ``/legnet/cycles``: every CycleRecord.
A metadata record ``legnet`` holds the tool version, the full configuration, the protocol version and the seed.

Further channels (the estimates, the Foxglove views, the physics world's truth) are added with ``json_channel`` /
``protobuf_channel`` and written with ``log``; ``read_recording`` keeps every JSON channel's messages by topic.

Time: every message's ``log_time`` is on the host's wall clock (``wall_offset_ns`` + link time, the offset taken once at
the start and stored in the metadata), so viewers show the real date; the link times stay in the messages' fields.
Within each channel ``log_time`` never decreases: frames are put in order in a small reorder buffer (a master on a timed
link publishes a cycle late and records late replies after the next sync went out), and a straggler that arrives after
its place was written is logged at the last written time (counted in ``frames_reordered_late``).

Crash safety: chunks are small (``chunk_size``, CHUNK_BYTES) and the file is flushed every cycle, so a killed process
loses at most the chunk still in memory; ``read_recording`` reads what a truncated file holds and says it was truncated.
Chunks are zstd-compressed; no message indexes are written (MCAP makes them optional).
"""
from __future__ import annotations

import hashlib
import heapq
import io
import json
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from legnet import __version__
from protocol.frames import SampleStatus
from protocol.mgmt import PROTOCOL_VERSION
from protocol.records import CycleRecord

FRAMES_TOPIC = "/legnet/frames"
CYCLES_TOPIC = "/legnet/cycles"
MCAP_MAGIC = b"\x89MCAP0\r\n"  # the MCAP specification's leading magic
MASTER = "master"
# frames are held at most this long (link time behind the newest frame) or this many, waiting for a late one to sort in
REORDER_WINDOW_NS = 100_000_000
CHUNK_BYTES = 256 * 1024  # uncompressed: about a quarter of a second of `legnet run --record` (what a kill can lose)
REORDER_MAX_FRAMES = 1024


def wall_offset_ns(clock=None) -> int:
    """Wall clock minus link time, now: link time + this = CLOCK_REALTIME. Without a clock, the real-time master's
    link time (CLOCK_MONOTONIC)."""
    link_now = time.monotonic_ns() if clock is None else clock.now_ns()
    return time.time_ns() - link_now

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

# Metadata records are outside every chunk, so no chunk CRC covers them, and the data section CRC is only read once the
# whole file is (a truncated recording has none): each of legnet's metadata records carries the sha256 of its other
# values (METADATA_HASH_KEY, over seal_metadata's canonical JSON), checked on read. The header's library string says the
# file's records are sealed, so a seal whose key was damaged is missed, not taken for an older recording.
METADATA_HASH_KEY = "sha256"
LIBRARY_SEALED = "; metadata sha256"


def _metadata_digest(name: str, values: dict[str, str]) -> str:
    """SHA-256 of the record's name and values: canonical JSON of [name, {values but the seal}] (keys sorted)."""
    body = {k: v for k, v in values.items() if k != METADATA_HASH_KEY}
    return hashlib.sha256(json.dumps([name, body], sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def seal_metadata(name: str, values: dict[str, str]) -> dict[str, str]:
    """The values of metadata record ``name`` with their sha256 added (METADATA_HASH_KEY)."""
    return {**values, METADATA_HASH_KEY: _metadata_digest(name, values)}


def metadata_damage(name: str, values: dict[str, str], sealed: bool) -> str | None:
    """Why a metadata record read back cannot be trusted, or None. ``sealed``: the header says records carry a seal
    (recordings made before seals are read as they are, unverified)."""
    digest = values.get(METADATA_HASH_KEY)
    if digest is None:
        return f"metadata record {name!r} is damaged: its {METADATA_HASH_KEY} is missing" if sealed else None
    if digest != _metadata_digest(name, values):
        return f"metadata record {name!r} is damaged: its {METADATA_HASH_KEY} does not match its contents"
    return None


def _check_legnet_metadata(values: dict[str, str]) -> str | None:
    """What the ``legnet`` record's values must be for its readers (an unsealed, older one is checked too)."""
    try:
        config = json.loads(values.get("config", "{}"))
        if not isinstance(config, dict):
            return "its config is not a JSON object"
        for key in ("seed", "wall_offset_ns"):
            if key in values:
                int(values[key])
    except (ValueError, RecursionError) as exc:
        return f"{type(exc).__name__}: {exc}"[:160]
    return None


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

    def __init__(self, path: str | Path, *, config: dict, seed: int, chunk_size: int = CHUNK_BYTES,
                 wall_offset: int | None = None):
        self.path = Path(path)
        self.wall_offset_ns = wall_offset_ns() if wall_offset is None else int(wall_offset)
        # a buffered file, flushed after every cycle: a finished chunk is in the OS within one cycle (a raw file would
        # be wrapped in a BufferedWriter by mcap that nobody flushes)
        self._file = open(self.path, "wb")
        # the data section CRC (MCAP DataEnd) is written: it covers what no chunk CRC does (header, metadata records)
        # no message indexes (optional in MCAP: readers decompress a chunk and sort it): they were 35 % of the file,
        # uncompressed, and their chunk indexes held ~1 KB per 32 KB chunk in the writer for the whole run (100 MB/h)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True,
                              index_types=IndexType.CHUNK | IndexType.METADATA | IndexType.ATTACHMENT)
        self._writer.start(profile="legnet", library=f"legnet {__version__}{LIBRARY_SEALED}")
        self._writer.add_metadata("legnet", seal_metadata("legnet", {
            "tool_version": __version__,
            "protocol_version": f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}",
            "seed": str(seed),
            "config": json.dumps(config),
            "wall_offset_ns": str(self.wall_offset_ns),
        }))
        self._schemas: dict[tuple[str, str], int] = {}
        self._frames = self.json_channel(FRAMES_TOPIC, FRAME_SCHEMA)
        self._cycles = self.json_channel(CYCLES_TOPIC, CYCLE_SCHEMA)
        self._last_log: dict[int, int] = {}
        self._pending: list[tuple[int, int, int, bytes]] = []  # (t_end, seq, t_start, json): the reorder buffer
        self._newest_frame_ns = -(1 << 62)
        self._seq = 0
        self.frames = 0
        self.cycles = 0
        self.frames_reordered_late = 0
        self.closed = False

    # ------------------------------------------------------------------ channels
    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record of its own, sealed with its sha256 as the ``legnet`` record is."""
        self._writer.add_metadata(name, seal_metadata(name, {k: str(v) for k, v in values.items()}))

    def json_channel(self, topic: str, schema: dict) -> int:
        """A channel of JSON messages with a JSON schema (its ``title`` is the schema name)."""
        key = (schema["title"], "jsonschema")
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        return self._writer.register_channel(topic, "json", self._schemas[key])

    def protobuf_channel(self, topic: str, name: str, descriptor_set: bytes) -> int:
        """A channel of protobuf messages (Foxglove's well-known schemas: ``name`` and its FileDescriptorSet)."""
        key = (name, "protobuf")
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(name, "protobuf", descriptor_set)
        return self._writer.register_channel(topic, "protobuf", self._schemas[key])

    def log(self, channel_id: int, link_time_ns: int, data: bytes | dict, publish_link_ns: int | None = None) -> None:
        """One message at a link time; ``log_time`` is its wall-clock time, never below the channel's last one."""
        if isinstance(data, dict):
            data = json.dumps(data, separators=(",", ":")).encode()
        t = link_time_ns + self.wall_offset_ns
        last = self._last_log.get(channel_id)
        if last is not None and t < last:
            t = last
        self._last_log[channel_id] = t
        pub = t if publish_link_ns is None else publish_link_ns + self.wall_offset_ns
        self._seq += 1
        self._writer.add_message(channel_id, t, data, pub, self._seq)

    # ------------------------------------------------------------------ the link
    def frame(self, sender, t_start_ns: int, t_end_ns: int, data: bytes, receivers=(), faults=()) -> None:
        """One frame on the link. ``faults``: (node, fault, received bytes) for each receiver that did not get ``data``."""
        msg = frame_message(sender, t_start_ns, t_end_ns, data, receivers, faults)
        self.frames += 1
        self._seq += 1
        if t_end_ns < self._last_log.get(self._frames, -(1 << 62)) - self.wall_offset_ns:
            self.frames_reordered_late += 1  # its place in the file is already written: logged at the last time
        heapq.heappush(self._pending, (t_end_ns, self._seq, t_start_ns, json.dumps(msg, separators=(",", ":")).encode()))
        self._newest_frame_ns = max(self._newest_frame_ns, t_end_ns)
        self._flush_frames(self._newest_frame_ns - REORDER_WINDOW_NS)

    def _flush_frames(self, until_ns: int | None) -> None:
        """Write held frames, in link-time order, that end at or before ``until_ns`` (all with None), and the oldest
        while more than REORDER_MAX_FRAMES are held."""
        pending = self._pending
        while pending and (until_ns is None or pending[0][0] <= until_ns or len(pending) > REORDER_MAX_FRAMES):
            t_end, _, t_start, body = heapq.heappop(pending)
            self.log(self._frames, t_end, body, t_start)

    def cycle(self, record: CycleRecord) -> None:
        self.cycles += 1
        t = record.sample_time_ns
        # a published cycle's frames have all arrived: everything up to its sampling instant can be written
        self._flush_frames(t)
        self.log(self._cycles, t, cycle_message(record))
        self._file.flush()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._flush_frames(None)
            self._writer.finish()
            self._file.close()


def record_from_json(msg: dict) -> CycleRecord:
    return CycleRecord(
        msg["cycle"], msg["sample_time_ns"], tuple(_STATUS_BY_NAME[s] for s in msg["status"]),
        tuple(msg["value"]), tuple(msg["hip_angle_rad"]), msg.get("lateness_ns", 0),
    )


class RecordingDamage(ValueError):
    """A part of a recording its reader needs is damaged (one line: what and why)."""


@dataclass
class Recording:
    """What a recording holds, as read back (complete or not)."""

    path: Path
    metadata: dict = field(default_factory=dict)
    frames: list[dict] = field(default_factory=list)
    cycles: list[dict] = field(default_factory=list)
    channels: dict[str, list[dict]] = field(default_factory=dict)  # every other JSON channel, by topic
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic (every channel, protobuf ones too)
    other_metadata: dict[str, dict] = field(default_factory=dict)  # metadata records other than ``legnet``
    log_times: dict[str, list[int]] = field(default_factory=dict)  # per topic, when ``keep_log_times``
    complete: bool = False  # the footer was reached
    error: str | None = None  # why reading stopped early, if it did
    bytes_read: int = 0
    size: int = 0
    damaged_chunks: list[dict] = field(default_factory=list)  # skipped: byte range and why (the rest was recovered)
    lost_messages: int = 0  # messages of a channel whose every channel record was damaged
    damaged_metadata: dict[str, str] = field(default_factory=dict)  # metadata record name -> why it is not trusted
    sealed: bool = False  # the header says metadata records carry their sha256 (recordings since they do)
    data_crc: str = "absent"  # the data section CRC: "ok", "mismatch", or "absent" (not reached, or not written)

    @property
    def integrity(self) -> str:
        """complete, damaged (a chunk, a metadata record or the data section CRC failed its check), truncated."""
        if self.complete:
            return "complete"
        return "damaged" if self.damaged_chunks or self.damaged_metadata or self.data_crc == "mismatch" else "truncated"

    @property
    def metadata_error(self) -> str | None:
        """Why the ``legnet`` metadata record (tool, configuration, seed) cannot be used, or None."""
        if "legnet" in self.damaged_metadata:
            return self.damaged_metadata["legnet"]
        if not self.metadata:
            return "it holds no 'legnet' metadata record (lost to damage, or not a legnet recording)"
        return None

    @property
    def config(self) -> dict:
        """The recorded configuration; RecordingDamage if its metadata record is damaged or missing (never another
        configuration in its place)."""
        why = self.metadata_error
        if why is not None:
            raise RecordingDamage(f"recording {self.path}: {why}")
        return json.loads(self.metadata.get("config", "{}"))

    @property
    def wall_offset_ns(self) -> int | None:
        """Wall clock minus link time (None in recordings made before it was stored, or with damaged metadata)."""
        v = self.metadata.get("wall_offset_ns")
        return None if v is None else int(v)

    @property
    def seed(self) -> int | None:
        return int(self.metadata["seed"]) if "seed" in self.metadata else None

    def records(self) -> list[CycleRecord]:
        return [record_from_json(m) for m in self.cycles]


# the top-level records of an MCAP file (MCAP specification: opcode byte, uint64 length, body) that legnet reads
_RECORD_TYPES = {Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                 Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk, Opcode.METADATA: Metadata, Opcode.DATA_END: DataEnd}
_RECORD_HEAD = 9  # opcode + length


_FRAME_FIELDS = {"sender": str, "t_start_ns": int, "t_end_ns": int, "data": str}
_CYCLE_FIELDS = {"cycle": int, "sample_time_ns": int, "status": list, "value": list, "hip_angle_rad": list}


def _checked(msg, fields: dict, topic: str):
    """A message with the fields its readers use, of their types (a chunk CRC makes a mismatch unlikely, not
    impossible: an MCAP chunk may carry CRC 0, 'not computed'); ValueError otherwise, as for a damaged chunk."""
    if not isinstance(msg, dict):
        raise ValueError(f"a {topic} message is not a JSON object")
    for name, kind in fields.items():
        v = msg.get(name)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise ValueError(f"a {topic} message's {name} is not a {kind.__name__}")
    return msg


def _checked_cycle(msg):
    _checked(msg, _CYCLE_FIELDS, CYCLES_TOPIC)
    if not all(s in _STATUS_BY_NAME for s in msg["status"]) or len(msg["value"]) != len(msg["status"]):
        raise ValueError(f"a {CYCLES_TOPIC} message's status is not one of {', '.join(_STATUS_NAMES)} per slot")
    return msg


MAX_RECORD_BYTES = 64 << 20  # no record legnet writes comes near (chunks are ~32 KB): a longer one is a damaged length
_WINDOW = 1 << 20  # FileView.find reads this much at a time


class FileView:
    """A file read on demand, as ``bytes`` would be (len, an index, a slice, find): the reader holds one record at a
    time, never the file (a 30-minute recording is 440 MB)."""

    def __init__(self, f):
        self._f = f
        f.seek(0, 2)
        self._len = f.tell()

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, key):
        if isinstance(key, slice):
            start, stop, step = key.indices(self._len)
            if step != 1:
                raise ValueError("FileView slices have no step")
            if stop <= start:
                return b""
            self._f.seek(start)
            return self._f.read(stop - start)
        if key < 0:
            key += self._len
        if not 0 <= key < self._len:
            raise IndexError(key)
        self._f.seek(key)
        return self._f.read(1)[0]

    def find(self, sub: bytes, start: int = 0, end: int | None = None) -> int:
        end = self._len if end is None else min(end, self._len)
        pos = start
        while pos < end:
            block = self[pos:min(pos + _WINDOW + len(sub) - 1, end)]
            i = block.find(sub)
            if i >= 0:
                return pos + i
            pos += _WINDOW
        return -1

    def crc32(self, stop: int) -> int:
        """CRC-32 of bytes 0..stop, read a window at a time."""
        crc, pos = 0, 0
        while pos < stop:
            block = self[pos:min(pos + _WINDOW, stop)]
            crc = zlib.crc32(block, crc)
            pos += len(block)
        return crc


def _record_at(data, pos: int):
    """(record or None for a type legnet skips, end offset) of the record at ``pos``; ValueError if it is not one."""
    if pos + _RECORD_HEAD > len(data):
        raise EOFError(f"file ends inside a record header at byte {pos}")
    head = data[pos:pos + _RECORD_HEAD]
    opcode = head[0]
    (length,) = struct.unpack_from("<Q", head, 1)
    end = pos + _RECORD_HEAD + length
    if opcode not in _VALID_OPCODES:
        raise ValueError(f"byte {pos}: 0x{opcode:02x} is not an MCAP record opcode")
    if end > len(data):
        raise EOFError(f"file ends inside a record at byte {pos} ({length} bytes announced, {len(data) - pos} left)")
    if length > MAX_RECORD_BYTES:
        raise ValueError(f"byte {pos}: a record of {length} bytes (legnet's are under {MAX_RECORD_BYTES})")
    kind = _RECORD_TYPES.get(opcode)
    if kind is None:
        return None, end
    body = ReadDataStream(io.BytesIO(data[pos + _RECORD_HEAD : end]))
    record = kind.read(body, length) if kind is Message else kind.read(body)
    return record, end


_VALID_OPCODES = {int(o) for o in Opcode}


def _chunk_records(chunk: Chunk) -> list:
    """The records inside a chunk, CRC-checked (a flipped byte anywhere in it is caught by zstd or the CRC)."""
    return breakup_chunk(chunk, validate_crc=True)


def _next_chunk(data: bytes, pos: int) -> int:
    """The offset of the next intact chunk at or after ``pos`` (resynchronisation after damage), or -1."""
    chunk_op = bytes([Opcode.CHUNK])
    while True:
        pos = data.find(chunk_op, pos)
        if pos < 0:
            return -1
        try:
            record, _ = _record_at(data, pos)
            if isinstance(record, Chunk):
                _chunk_records(record)
                return pos
        except MemoryError:
            raise
        except Exception:  # not a chunk here (any parse or decompression error): look further
            pass
        pos += 1


MAX_ORPHANS = 100_000  # messages held for a channel record not seen yet (beyond: counted lost, memory stays bounded)


def _summary_channels(data) -> list:
    """The Channel records of the summary section, if the file ends with an intact footer whose summary CRC matches
    (MCAP: CRC-32 from the summary's start through the footer's summary_offset_start); else []."""
    n = len(data)
    footer_len = _RECORD_HEAD + 20
    if n < len(MCAP_MAGIC) * 2 + footer_len or data[n - len(MCAP_MAGIC):] != MCAP_MAGIC:
        return []
    at = n - len(MCAP_MAGIC) - footer_len
    head = data[at:at + footer_len]
    if head[0] != Opcode.FOOTER or struct.unpack_from("<Q", head, 1)[0] != 20:
        return []
    summary_start, _, summary_crc = struct.unpack_from("<QQI", head, _RECORD_HEAD)
    if not 0 < summary_start < at or at - summary_start > MAX_RECORD_BYTES:
        return []
    summary = data[summary_start:at]
    if summary_crc and zlib.crc32(head[:_RECORD_HEAD + 16], zlib.crc32(summary)) != summary_crc:
        return []
    out, pos = [], 0
    try:
        while pos < len(summary):
            record, end = _record_at(summary, pos)
            if isinstance(record, Channel):
                out.append(record)
            pos = end
    except (ValueError, EOFError, struct.error):
        return []
    return out


def read_recording(path: str | Path, keep_log_times: bool = False, on_progress=None, on_message=None,
                   rec: Recording | None = None) -> Recording:
    """Read every message of a recording, in file order, a record at a time (the file is never held whole). A
    truncated file yields what was recovered, with ``complete`` False and ``error`` saying where reading stopped. A
    damaged chunk (flipped bytes: its CRC or its compression fails) is skipped and listed in ``damaged_chunks``, and
    reading resumes at the next intact chunk, so one bad chunk costs its own messages only. A file that is not MCAP at
    all raises ValueError. ``on_progress(bytes_read)`` is called after every chunk (a progress bar).

    ``on_message(topic, message)``: every JSON message (the decoded object; protobuf ones are counted only) goes to it
    instead of into the Recording's lists, so memory does not grow with the file: the streaming form of every reader
    (inspect, replay, export, timing). A MemoryError is never taken for damage: it propagates. ``rec``: a Recording
    to fill (so an ``on_message`` can see the metadata, read before the first message, while the file streams)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not an MCAP file")
    with open(path, "rb") as f:
        return _read(path, FileView(f), keep_log_times, on_progress, on_message, rec)


def iter_messages(path: str | Path, rec: Recording | None = None, topics=None, on_progress=None):
    """(topic, message) of every JSON message of a recording, in file order, read lazily a record at a time (the
    pull form of ``read_recording(on_message=...)``: replay feeds records to its player from it). ``rec``, if given,
    is filled as reading goes (metadata, counts, integrity once the generator is exhausted); ``topics`` keeps only those.
    The file is open while the generator lives."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not an MCAP file")
    with open(path, "rb") as f:
        data = FileView(f)
        rec = rec if rec is not None else Recording(path)
        rec.path, rec.size = path, len(data)
        for topic, msg in _scan(path, data, rec, False, on_progress):
            if topics is None or topic in topics:
                yield topic, msg


def _read(path: Path, data, keep_log_times, on_progress, on_message, rec: Recording | None = None) -> Recording:
    if rec is None:
        rec = Recording(path)
    rec.path, rec.size = path, len(data)
    for topic, msg in _scan(path, data, rec, keep_log_times, on_progress):
        if on_message is not None:
            on_message(topic, msg)
        elif topic == FRAMES_TOPIC:
            rec.frames.append(msg)
        elif topic == CYCLES_TOPIC:
            rec.cycles.append(msg)
        else:
            rec.channels.setdefault(topic, []).append(msg)
    return rec


def _scan(path: Path, data, rec: Recording, keep_log_times, on_progress):
    channels: dict[int, str] = {}
    encodings: dict[int, str] = {}
    orphans: dict[int, list] = {}  # messages whose channel record was in a damaged chunk: resolved by the summary's copy
    n_orphans = [0]
    if data[: len(MCAP_MAGIC)] != MCAP_MAGIC:  # empty, text, or another format: not a recording (not a truncated one)
        what = "is empty" if not len(data) else "does not start with the MCAP magic"
        raise ValueError(f"{path} is not an MCAP file: it {what}")
    summary_channels = _summary_channels(data)  # known up front: no message waits for its channel record

    def message(r):
        topic = channels.get(r.channel_id)
        if topic is None:
            if n_orphans[0] >= MAX_ORPHANS:
                rec.lost_messages += 1
                return None
            n_orphans[0] += 1
            orphans.setdefault(r.channel_id, []).append(r)
            return None
        if topic == FRAMES_TOPIC:
            msg = _checked(json.loads(r.data), _FRAME_FIELDS, topic)
        elif topic == CYCLES_TOPIC:
            msg = _checked_cycle(json.loads(r.data))
        elif encodings[r.channel_id] == "json":
            msg = json.loads(r.data)
        else:
            msg = None
        rec.counts[topic] += 1
        if keep_log_times:
            rec.log_times.setdefault(topic, []).append(r.log_time)
        return None if msg is None else (topic, msg)

    def metadata(r) -> None:
        values = dict(r.metadata)
        why = metadata_damage(r.name, values, rec.sealed)
        if why is None and r.name == "legnet":
            bad = _check_legnet_metadata(values)
            why = None if bad is None else f"metadata record 'legnet' is damaged: {bad}"
        if why is not None:
            rec.damaged_metadata[r.name] = why
        elif r.name == "legnet":
            rec.metadata = values
        else:
            rec.other_metadata[r.name] = values

    def channel(r) -> None:
        if r.id not in channels:
            channels[r.id] = r.topic
            encodings[r.id] = r.message_encoding
            rec.counts.setdefault(r.topic, 0)

    for r in summary_channels:
        channel(r)
    pos = len(MCAP_MAGIC)
    while pos < len(data) and not rec.complete:
        try:
            record, end = _record_at(data, pos)
            inner = _chunk_records(record) if isinstance(record, Chunk) else [record]
            for r in inner:
                if isinstance(r, Channel):
                    channel(r)
                elif isinstance(r, Message):
                    out = message(r)
                    if out is not None:
                        yield out
                elif isinstance(r, Metadata):
                    metadata(r)
                elif isinstance(r, Header):
                    rec.sealed = LIBRARY_SEALED in r.library
                elif isinstance(r, DataEnd) and r.data_section_crc:
                    rec.data_crc = "ok" if data.crc32(pos) == r.data_section_crc else "mismatch"
                elif isinstance(r, Footer):
                    rec.complete = True
            pos = end
            if on_progress is not None and isinstance(record, Chunk):
                on_progress(pos)
        except EOFError as exc:  # the file ends inside a record: a process killed mid-write
            rec.error = f"truncated: {exc}"
            break
        except MemoryError:  # the host's limit, not the file's damage: never reported as damage
            raise
        except Exception as exc:  # flipped bytes: a record that does not parse, a chunk whose CRC or zstd fails
            resume = _next_chunk(data, pos + 1)
            if resume < 0:
                rec.error = f"{type(exc).__name__} at byte {pos}: {exc}; no intact chunk after it"
                break
            rec.damaged_chunks.append({"from_byte": pos, "to_byte": resume, "why": f"{type(exc).__name__}: {exc}"[:200]})
            pos = resume
    for cid, messages in orphans.items():  # the summary section repeats every channel record
        if cid in channels:
            for r in messages:
                try:
                    out = message(r)
                except (ValueError, RecursionError):  # (a chunk whose CRC was lost with its channel record)
                    rec.lost_messages += 1
                    continue
                if out is not None:
                    yield out
        else:
            rec.lost_messages += len(messages)
    rec.bytes_read = min(pos, len(data))
    if rec.damaged_chunks:
        skipped = ", ".join(f"{d['from_byte']}-{d['to_byte']}" for d in rec.damaged_chunks)
        rec.error = (f"skipped {len(rec.damaged_chunks)} damaged chunk(s) at bytes {skipped}"
                     + (f"; {rec.error}" if rec.error else ""))
        rec.complete = False
    if rec.data_crc == "mismatch" and rec.metadata and METADATA_HASH_KEY not in rec.metadata:
        # an unsealed record (older, or its seal and the header's word for it both damaged) in a file whose CRC failed
        rec.damaged_metadata["legnet"] = "metadata record 'legnet' is unverified and the data section CRC does not match"
        rec.metadata = {}
    damage = list(rec.damaged_metadata.values())
    if rec.data_crc == "mismatch":
        damage.append("the data section CRC does not match (bytes outside the chunks were changed)")
    if damage:
        rec.error = "; ".join(damage + ([rec.error] if rec.error else []))
        rec.complete = False
    if not rec.complete and rec.error is None:
        rec.error = "file ends before the footer"
    return
