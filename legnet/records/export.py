"""Export a recording's channels as tables: CSV (the standard library's writer) or Parquet (pyarrow).

One table per channel; columns are flat and carry their unit in the name (docs/recording.md lists them):

- ``cycles`` (``/legnet/cycles``): cycle, sample_time_ns, wall_time_ns, lateness_us, then per slot ``status_slotI``,
  ``counts_slotI`` (empty where not ok) and per leg ``hip_angle_rad_legI``.
- ``frames`` (``/legnet/frames``): t_start_ns, t_end_ns, wall_ns, sender, direction, data_hex, n_bytes, receivers
  (space-separated), faults (``node:fault`` space-separated).
- ``pose`` (``/legnet/estimate/pose``): cycle, sample_time_ns, valid, support, stride, roll_deg, pitch_deg, yaw_deg,
  height_mm, x_m, y_m, rho_rms_mm.
- ``legs`` (``/legnet/estimate/legs``): cycle, sample_time_ns, then per leg ``valid_legI``, ``strain_ue_legI``,
  ``length_mm_legI``, ``deflection_deg_legI``, ``state_legI``, ``toe_x_m_legI``/``toe_y_m_legI``/``toe_z_m_legI``.
- ``truth`` (``/legnet/truth/state``, legnet/analysis/recorded.py): flattened as any other channel
  (``leg_length_m_0``, ``rpy_rad_2``, ``toe_force_n_3_2`` ...).
- ``mgmt`` (``/legnet/mgmt``): address, op, register, value, result, status, response_value, error.
- ``link`` (``/legnet/link``): cycle, sample_time_ns, lateness_us, slack_us, lateness_pct_of_slack, overruns,
  window_cycles, per slot ``ok_pct_slotI``.

Any other JSON channel (the physics world's truth, for one) is flattened the same way: scalars as they are, arrays
as ``NAME_I`` (nested ones ``NAME_I_J``). All files or none are written (legnet.files.AtomicOutputs).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

from legnet.files import AtomicOutputs
from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC, Recording

SHORT_NAMES = {"cycles": CYCLES_TOPIC, "frames": FRAMES_TOPIC, "pose": "/legnet/estimate/pose",
               "legs": "/legnet/estimate/legs", "link": "/legnet/link", "mgmt": "/legnet/mgmt",
               "truth": "/legnet/truth/state"}
FORMATS = ("csv", "parquet")


class ExportError(ValueError):
    """An export that cannot be made: unknown channel, empty channel, missing pyarrow."""


def _cycles_rows(rec: Recording):
    off = rec.wall_offset_ns
    for m in rec.cycles:
        row = {"cycle": m["cycle"], "sample_time_ns": m["sample_time_ns"],
               "wall_time_ns": None if off is None else m["sample_time_ns"] + off,
               "lateness_us": m.get("lateness_ns", 0) / 1e3}
        for i, st in enumerate(m["status"]):
            row[f"status_slot{i}"] = st
        for i, v in enumerate(m["value"]):
            row[f"counts_slot{i}"] = v
        for i, a in enumerate(m["hip_angle_rad"]):
            row[f"hip_angle_rad_leg{i}"] = a
        yield row


def _frames_rows(rec: Recording):
    for m in rec.frames:
        yield {"t_start_ns": m["t_start_ns"], "t_end_ns": m["t_end_ns"], "wall_ns": m.get("wall_ns"),
               "sender": m["sender"], "direction": m["direction"], "data_hex": m["data"], "n_bytes": len(m["data"]) // 2,
               "receivers": " ".join(m.get("receivers") or []),
               "faults": " ".join(f"{f['node']}:{f['fault']}" for f in m.get("faults") or [])}


_PER_LEG = {"/legnet/estimate/legs": "leg", "/legnet/link": "slot"}


def _flatten(msg: dict, index_word: str = "") -> dict:
    row = {}
    for k, v in msg.items():
        if isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, list):
                    if k == "toe_body_m":
                        for axis, c in zip("xyz", x):
                            row[f"toe_{axis}_m_{index_word}{i}"] = c
                    else:
                        for j, c in enumerate(x):
                            row[f"{k}_{i}_{j}"] = c
                else:
                    row[f"{k}_{index_word}{i}" if index_word else f"{k}_{i}"] = x
        elif isinstance(v, dict):
            for kk, c in v.items():
                row[f"{k}_{kk}"] = c
        else:
            row[k] = v
    return row


def channel_rows(rec: Recording, topic: str) -> list[dict]:
    if topic == CYCLES_TOPIC:
        return list(_cycles_rows(rec))
    if topic == FRAMES_TOPIC:
        return list(_frames_rows(rec))
    word = _PER_LEG.get(topic, "")
    return [_flatten(m, word) for m in rec.channels.get(topic, [])]


def row_of(topic: str, msg: dict, wall_offset_ns: int | None) -> dict:
    """One message as a table row (the same columns as channel_rows)."""
    if topic == CYCLES_TOPIC:
        return next(_cycles_rows(_One(cycles=[msg], wall_offset_ns=wall_offset_ns)))
    if topic == FRAMES_TOPIC:
        return next(_frames_rows(_One(frames=[msg])))
    return _flatten(msg, _PER_LEG.get(topic, ""))


class _One:
    """Stands in for a Recording holding one message (the row functions read these attributes)."""

    def __init__(self, cycles=(), frames=(), wall_offset_ns=None):
        self.cycles, self.frames, self.wall_offset_ns = cycles, frames, wall_offset_ns


class ColumnScan:
    """``on_message`` for a first pass over a recording: each topic's columns, in first-seen order, and which topics
    are JSON (so a CSV export can stream its rows on a second pass, memory not growing with the file)."""

    def __init__(self, names: list[str] | None = None):
        self.wanted = {SHORT_NAMES.get(n, n) for n in names or ["cycles"]}  # only the channels to export
        self.columns: dict[str, dict[str, None]] = {}
        self.kinds: dict[str, dict[str, set]] = {}  # per topic and column, the Python types of its values (Parquet)
        self.json_topics: set[str] = set()

    def __call__(self, topic: str, msg) -> None:
        self.json_topics.add(topic)
        if topic not in self.wanted:
            return
        cols = self.columns.setdefault(topic, {})
        kinds = self.kinds.setdefault(topic, {})
        for k, v in row_of(topic, msg, 0).items():
            if k not in cols:
                cols[k] = None
                kinds[k] = set()
            kinds[k].add(type(v))

    def arrow_schema(self, topic: str):
        """The Parquet schema of a topic's table, from the value types the scan saw (what pyarrow would infer from
        the whole table: bool, int64, double where ints and floats mix, string; null for a column never set)."""
        import pyarrow as pa

        fields = []
        for col in self.columns.get(topic, {}):
            kinds = self.kinds[topic][col] - {type(None)}
            kind = (pa.null() if not kinds else pa.bool_() if kinds == {bool} else pa.int64() if kinds == {int}
                    else pa.float64() if kinds <= {int, float} else pa.string())
            fields.append(pa.field(col, kind))
        return pa.schema(fields)


PARQUET_GROUP_CELLS = 200_000  # cells (rows x columns) held per table before a Parquet row group is written


class _ParquetTable:
    """A Parquet file written a row group at a time (pyarrow.parquet.ParquetWriter), the schema from the scan; the
    rows of a group are held as columns (a reference a cell), about 6 MB a table."""

    def __init__(self, path, schema):
        import pyarrow.parquet as pq

        self.schema = schema
        self.names = schema.names
        self.group_rows = max(1, PARQUET_GROUP_CELLS // max(1, len(self.names)))
        self.cols: list[list] = [[] for _ in self.names]
        self.n = 0
        self.writer = pq.ParquetWriter(path, schema)

    def writerow(self, row: dict) -> None:
        for col, name in zip(self.cols, self.names):
            col.append(row.get(name))
        self.n += 1
        if self.n >= self.group_rows:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa

        if self.n:
            arrays = []
            for f, values in zip(self.schema, self.cols):
                if pa.types.is_string(f.type):  # a column that mixes text with numbers: all of it as text
                    values = [None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values]
                arrays.append(pa.array(values, type=f.type))
            self.writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
            self.cols = [[] for _ in self.names]
            self.n = 0

    def close(self) -> None:
        self.flush()
        self.writer.close()


def export_streaming(rec: Recording, scan: ColumnScan, out: str | Path, names: list[str] | None = None,
                     fmt: str = "csv") -> dict:
    """export(rec, fmt, ...) for a recording read with ``on_message=scan`` (no messages kept): the rows are
    written as a second pass reads them (records/recording.py: iter_messages), CSV a row at a time, Parquet a row
    group (PARQUET_GROUP_CELLS cells) at a time: memory does not grow with the recording."""
    from legnet.records.recording import iter_messages

    if fmt not in FORMATS:
        raise ExportError(f"--to {fmt!r}: expected csv or parquet")
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
            import pyarrow.parquet  # noqa: F401
        except ImportError:
            raise ExportError("Parquet needs pyarrow: pip install 'legnet[parquet]'") from None

    rec.channels = {t: [] for t in scan.json_topics if t not in (CYCLES_TOPIC, FRAMES_TOPIC)}  # JSON topics, for resolve
    topics = resolve_channels(rec, names)
    out = _check_out(Path(out), topics)
    short = {t: s for s, t in SHORT_NAMES.items()}
    written = {}
    with AtomicOutputs() as outputs:  # every table or none
        files, writers, counts = {}, {}, {}
        try:
            for topic in topics:
                path = out if len(topics) == 1 else out / f"{short.get(topic, topic.strip('/').replace('/', '_'))}.{fmt}"
                cols = list(scan.columns.get(topic, {}))
                if fmt == "parquet":
                    writers[topic] = files[topic] = _ParquetTable(outputs.path(path, "--out"), scan.arrow_schema(topic))
                else:
                    f = files[topic] = open(outputs.path(path, "--out"), "w", newline="")
                    writers[topic] = csv.DictWriter(f, fieldnames=cols, restval="")
                    writers[topic].writeheader()
                counts[topic] = 0
                written[topic] = {"path": str(path), "rows": 0, "columns": len(cols)}
            off = rec.wall_offset_ns
            for topic, msg in iter_messages(rec.path, topics=set(topics)):
                row = row_of(topic, msg, off)
                writers[topic].writerow(row if fmt == "parquet" else {k: ("" if v is None else v) for k, v in row.items()})
                written[topic]["rows"] += 1
        finally:
            for f in files.values():
                f.close()
    return written



def _check_out(out: Path, topics: list[str]) -> Path:
    if len(topics) > 1 and out.exists() and not out.is_dir():
        raise ExportError(f"--out {out}: several channels need a folder, and this is a file")
    if len(topics) == 1 and out.is_dir():
        raise ExportError(f"--out {out} is a folder: give a file name for one channel")
    if not out.parent.exists():
        raise ExportError(f"--out {out}: folder {out.parent} does not exist")
    if len(topics) > 1:
        out.mkdir(exist_ok=True)
    return out


def resolve_channels(rec: Recording, names: list[str] | None) -> list[str]:
    """Topics for ``--channels`` names (short names or topics); default: ``cycles``."""
    topics = []
    for name in names or ["cycles"]:
        topic = SHORT_NAMES.get(name, name)
        if rec.counts.get(topic, 0) == 0 and not (topic == CYCLES_TOPIC and rec.cycles) and not (
                topic == FRAMES_TOPIC and rec.frames):
            have = sorted(t for t, n in rec.counts.items() if n)
            raise ExportError(f"channel {name!r} is not in {rec.path} (it has: {', '.join(have) or 'nothing'})")
        if topic not in (CYCLES_TOPIC, FRAMES_TOPIC) and topic not in rec.channels:
            raise ExportError(f"channel {name!r} is not JSON: only JSON channels export as tables")
        topics.append(topic)
    return topics


def _columns(rows: list[dict]) -> list[str]:
    cols: dict[str, None] = {}
    for r in rows:
        for k in r:
            cols.setdefault(k, None)
    return list(cols)


def write_table(rows: list[dict], path: str | Path, fmt: str) -> int:
    """One table to ``path`` (the caller makes it atomic: legnet.files.AtomicOutputs)."""
    cols = _columns(rows)
    if fmt == "csv":
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, restval="")
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    else:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ExportError("Parquet needs pyarrow: pip install 'legnet[parquet]'") from None
        pq.write_table(pa.table({c: [r.get(c) for r in rows] for c in cols}), path)
    return len(rows)


def export(rec: Recording, fmt: str, out: str | Path, names: list[str] | None = None) -> dict:
    """Write the chosen channels; one channel: ``out`` is the file; several: ``out`` is a folder with one file per
    channel, named by its short name (``cycles.csv``) or its topic with ``/`` as ``_``."""
    if fmt not in FORMATS:
        raise ExportError(f"--to {fmt!r}: expected csv or parquet")
    topics = resolve_channels(rec, names)
    out = _check_out(Path(out), topics)
    short = {t: s for s, t in SHORT_NAMES.items()}
    written = {}
    with AtomicOutputs() as outputs:  # every table or none
        for topic in topics:
            rows = channel_rows(rec, topic)
            path = out if len(topics) == 1 else out / f"{short.get(topic, topic.strip('/').replace('/', '_'))}.{fmt}"
            n = write_table(rows, outputs.path(path, "--out"), fmt)
            written[topic] = {"path": str(path), "rows": n, "columns": len(_columns(rows))}
    return written
