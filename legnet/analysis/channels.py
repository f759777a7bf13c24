"""The one reader of a recording's estimate and truth channels: typed arrays, joined by cycle, in SI units.

A recording of `legnet run --record` holds, one message per cycle (docs/recording.md):
- ``/legnet/estimate/pose`` and ``/legnet/estimate/legs``: the live estimates (legnet/records/foxglove.py; degrees and
  millimetres there, for the Foxglove plots, rounded to 1e-4);
- ``/legnet/truth/state``: the robot's ground truth at the cycle's sampling instant (legnet/analysis/recorded.py).

``read_channels`` turns them into ``Estimates`` (pose and legs of the same cycle, in file order) and ``Truth`` (every
truth message), numpy arrays in radians, metres and seconds; ``RecordedChannels.joined`` keeps the cycles both have.
The figures (legnet/analysis/figures.py: degrees and millimetres at the axis only), the scores (`legnet evaluate
--recording`) and the SLIP fit from LegNet's estimates (legnet/analysis/slip_legnet.py) all read them here, so a
figure and a score are computed from the same arrays. Reading streams: ``ChannelReader`` is an ``on_message`` of
records/recording.py's streaming reader and keeps only typed columns (8 bytes a number), never the messages.

The join key is the cycle number; a cycle repeated on one channel (it never is in a recording legnet writes) counts
with its last message.
"""
from __future__ import annotations

import math
from array import array
from typing import NamedTuple

import numpy as np

ESTIMATE_POSE_TOPIC = "/legnet/estimate/pose"  # legnet/records/foxglove.py
ESTIMATE_LEGS_TOPIC = "/legnet/estimate/legs"
TRUTH_TOPIC = "/legnet/truth/state"  # legnet/analysis/recorded.py
TOPICS = (ESTIMATE_POSE_TOPIC, ESTIMATE_LEGS_TOPIC, TRUTH_TOPIC)
SUPPORT_NAMES = ("none", "double", "tripod_a", "tripod_b")  # host.estimator.Support, as foxglove.py names them
LEGS = 6
_RAD = math.pi / 180  # the recorded degrees back to radians


class Estimates(NamedTuple):
    """The estimates of N cycles (the host's PoseEstimate fields as arrays), SI units."""

    cycle: np.ndarray  # (N,) int64
    sample_time_ns: np.ndarray  # (N,) int64, link time
    valid: np.ndarray  # (N,) bool: a tripod pose
    support: np.ndarray  # (N,) int8, host.estimator.Support
    roll_rad: np.ndarray  # (N,) NaN where no pose
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    height_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    leg_valid: np.ndarray  # (N, 6) bool
    length_m: np.ndarray  # (N, 6) effective leg length l
    deflection_rad: np.ndarray  # (N, 6) deflection delta
    leg_fault: np.ndarray | None = None  # (N, 6) int8, foxglove.LEG_FAULT_NAMES (None: recorded before the host's flags)

    @property
    def position_m(self) -> np.ndarray:
        """(N, 3): x, y and height."""
        return np.stack([self.x_m, self.y_m, self.height_m], axis=1).reshape(len(self.cycle), 3)

    def take(self, rows) -> "Estimates":
        if _identity(rows, len(self.cycle)):
            return self
        return Estimates(*(None if a is None else a[rows] for a in self))


def _identity(rows, n: int) -> bool:
    """``rows`` (a boolean mask or indices) selects every one of n rows in order."""
    rows = np.asarray(rows)
    if rows.dtype == bool:
        return rows.size == n and bool(rows.all())
    return rows.size == n and bool(np.array_equal(rows, np.arange(n)))


class Truth(NamedTuple):
    """The ground truth of N cycles, SI units; yaw unwrapped over the rows read."""

    cycle: np.ndarray  # (N,) int64
    sample_time_ns: np.ndarray  # (N,) int64
    t_s: np.ndarray  # (N,) run time, s since cycle 0's sampling instant
    leg_length_m: np.ndarray  # (N, 6)
    deflection_rad: np.ndarray  # (N, 6)
    hip_angle_rad: np.ndarray  # (N, 6)
    contact: np.ndarray  # (N, 6) bool
    body_position_m: np.ndarray  # (N, 3)
    rpy_rad: np.ndarray  # (N, 3)
    toe_force_n: np.ndarray | None = None  # (N, 6, 3) world force of the ground per toe (None: not in every message)

    def take(self, rows) -> "Truth":
        if _identity(rows, len(self.cycle)):  # (the usual case: one truth message a cycle, in order) no copy
            return self
        return Truth(*(None if a is None else a[rows] for a in self))

    def as_dict(self) -> dict:
        """evaluation.score's truth arrays (estimation.TruthLog's names)."""
        return {k: v for k, v in self._asdict().items() if v is not None and k not in ("cycle", "sample_time_ns", "toe_force_n")}


def estimates_dict(est: Estimates) -> dict:
    """evaluation.score's estimate arrays (evaluation.stack_estimates' names)."""
    out = {k: v for k, v in est._asdict().items() if v is not None and k not in ("x_m", "y_m", "sample_time_ns")}
    out["position_m"] = est.position_m
    return out


def lookup(keys: np.ndarray, query: np.ndarray) -> np.ndarray:
    """The row of each ``query`` value in ``keys`` (the last row of a repeated key), -1 where it is absent."""
    keys, query = np.asarray(keys), np.asarray(query)
    if not keys.size:
        return np.full(query.shape, -1, dtype=np.int64)
    order = np.argsort(keys, kind="stable")
    ordered = keys[order]
    pos = np.clip(np.searchsorted(ordered, query, side="right") - 1, 0, None)
    return np.where(ordered[pos] == query, order[pos], -1)


class RecordedChannels(NamedTuple):
    estimates: Estimates | None  # None: the recording has no live estimates
    truth: Truth | None  # None: no truth channel

    def joined(self) -> tuple[Estimates, Truth]:
        """The estimates and truth of the cycles both have, in the estimates' order (ValueError if none)."""
        if self.estimates is None or self.truth is None:
            raise ValueError("it has no estimates" if self.estimates is None else "it has no truth")
        at = lookup(self.truth.cycle, self.estimates.cycle)
        keep = at >= 0
        if not keep.any():
            raise ValueError("its estimates and truth share no cycle")
        return self.estimates.take(keep), self.truth.take(at[keep])

    def truth_at(self, cycles) -> Truth | None:
        """The truth of exactly these cycles, or None if one of them has none."""
        if self.truth is None:
            return None
        at = lookup(self.truth.cycle, np.asarray(cycles, dtype=np.int64))
        return None if (at < 0).any() else self.truth.take(at)


def _num(v) -> float:
    return math.nan if v is None else float(v)


# One message as one row, in SI units: the conversions every reader of these channels shares (ChannelReader's columns,
# ChannelStream's joined blocks).
_POSE_COLUMNS = ("cycle", "t", "valid", "support", "roll", "pitch", "yaw", "height", "x", "y")
_TRUTH_COLUMNS = ("cycle", "t", "t_s", "l", "d", "hip", "contact", "pos", "rpy")


def pose_row(m: dict) -> tuple:
    """An /legnet/estimate/pose message as (cycle, sample_time_ns, valid, support, roll, pitch, yaw, height, x, y)."""
    return (m["cycle"], m["sample_time_ns"], bool(m["valid"]), SUPPORT_NAMES.index(m["support"]),
            _num(m["roll_deg"]) * _RAD, _num(m["pitch_deg"]) * _RAD, _num(m["yaw_deg"]) * _RAD,
            _num(m["height_mm"]) / 1e3, _num(m["x_m"]), _num(m["y_m"]))


def legs_row(m: dict, want_fault: bool = True) -> tuple:
    """An /legnet/estimate/legs message as (cycle, valid, length_m, deflection_rad, fault or None), tuples of 6."""
    fault = None
    if "fault" in m and want_fault:
        from legnet.records.foxglove import LEG_FAULT_NAMES

        fault = tuple(LEG_FAULT_NAMES.index(f) for f in m["fault"][:LEGS])
    return (m["cycle"], tuple(bool(v) for v in m["valid"][:LEGS]), tuple(_num(v) / 1e3 for v in m["length_mm"][:LEGS]),
            tuple(_num(v) * _RAD for v in m["deflection_deg"][:LEGS]), fault)


def truth_row(m: dict, want_force: bool = True) -> tuple:
    """A /legnet/truth/state message as (cycle, sample_time_ns, t_s, leg_length, deflection, hip_angle, contact,
    body_position, rpy (yaw as recorded, not unwrapped), toe force (18 numbers) or None)."""
    force = m.get("toe_force_n")
    force = tuple(_num(v) for toe in force for v in toe) if force is not None and want_force else None
    return (m["cycle"], m["sample_time_ns"], _num(m["t_s"]), tuple(_num(v) for v in m["leg_length_m"]),
            tuple(_num(v) for v in m["deflection_rad"]), tuple(_num(v) for v in m["hip_angle_rad"]),
            tuple(bool(v) for v in m["contact"]), tuple(_num(v) for v in m["body_position_m"]),
            tuple(_num(v) for v in m["rpy_rad"]), force)


class _Columns:
    """Typed columns (array.array: 8 bytes a number, not a Python object each)."""

    def __init__(self, spec: dict[str, str]):
        self.cols = {k: array(code) for k, code in spec.items()}

    def add(self, name: str, values) -> None:
        self.cols[name].extend(values)

    def numpy(self, name: str, dtype, width: int | None = None) -> np.ndarray:
        """The column as an array (a read-only view of the column's own buffer where the type is the same: no copy)."""
        col = self.cols[name]
        a = np.frombuffer(col, dtype=np.dtype(col.typecode)) if len(col) else np.zeros(0, dtype=np.dtype(col.typecode))
        a = a.astype(dtype, copy=False)
        return a if width is None else a.reshape(-1, width)


def _select(a: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
    return a if rows is None else a[rows]


class _ChannelConsumer:
    """What both channel readers do with each message (``on_message(topic, message)``): one of the estimate and truth
    channels (TOPICS) goes to ``_take`` and is counted in ``counts``; any other topic is handed on to ``also`` if it is
    set, else ignored."""

    also = None
    counts: dict

    def __call__(self, topic: str, m: dict) -> None:
        if topic not in TOPICS:
            if self.also is not None:
                self.also(topic, m)
            return
        self._take(topic, m)
        self.counts[topic] += 1

    def _take(self, topic: str, m: dict) -> None:
        raise NotImplementedError


class ChannelReader(_ChannelConsumer):
    """An ``on_message(topic, message)`` for records/recording.py's streaming reader that keeps the estimate and truth
    channels as typed columns; ``result()`` gives the RecordedChannels. Other topics are ignored (or, with
    ``also``, handed on to it)."""

    def __init__(self, also=None):
        self.also = also
        self.pose = _Columns({"cycle": "q", "t": "q", "valid": "b", "support": "b", "roll": "d", "pitch": "d",
                              "yaw": "d", "height": "d", "x": "d", "y": "d"})
        self.legs = _Columns({"cycle": "q", "valid": "b", "length": "d", "deflection": "d", "fault": "b"})
        self.legs_have_fault = True
        self.truth = _Columns({"cycle": "q", "t": "q", "t_s": "d", "l": "d", "d": "d", "hip": "d", "contact": "b",
                               "pos": "d", "rpy": "d", "force": "d"})
        self.truth_have_force = True
        self.counts = dict.fromkeys(TOPICS, 0)

    def _take(self, topic: str, m: dict) -> None:
        if topic == ESTIMATE_POSE_TOPIC:
            for name, v in zip(_POSE_COLUMNS, pose_row(m)):
                self.pose.add(name, (v,))
        elif topic == ESTIMATE_LEGS_TOPIC:
            c = self.legs
            cycle, valid, length, deflection, fault = legs_row(m, self.legs_have_fault)
            c.add("cycle", (cycle,))
            c.add("valid", valid)
            c.add("length", length)
            c.add("deflection", deflection)
            if fault is not None:
                c.add("fault", fault)
            else:
                self.legs_have_fault = False
        elif topic == TRUTH_TOPIC:
            c = self.truth
            row = truth_row(m, self.truth_have_force)
            for name, v in zip(_TRUTH_COLUMNS, row[:-1]):
                c.add(name, v if isinstance(v, tuple) else (v,))
            if row[-1] is not None:
                c.add("force", row[-1])
            else:
                self.truth_have_force = False

    def _estimates(self) -> Estimates | None:
        p, lg = self.pose, self.legs
        if not self.counts[ESTIMATE_POSE_TOPIC] or not self.counts[ESTIMATE_LEGS_TOPIC]:
            return None
        cycle = p.numpy("cycle", np.int64)
        at = lookup(lg.numpy("cycle", np.int64), cycle)
        keep = at >= 0
        rows = at[keep]
        # (the usual case, one legs message after each pose message: no row is moved and no column copied)
        keep = None if keep.all() else keep
        rows = None if keep is None and np.array_equal(rows, np.arange(rows.size)) else rows
        pose = {k: _select(p.numpy(k, float), keep) for k in ("roll", "pitch", "yaw", "height", "x", "y")}
        return Estimates(
            cycle=_select(cycle, keep), sample_time_ns=_select(p.numpy("t", np.int64), keep),
            valid=_select(p.numpy("valid", bool), keep), support=_select(p.numpy("support", np.int8), keep),
            roll_rad=pose["roll"], pitch_rad=pose["pitch"], yaw_rad=pose["yaw"], height_m=pose["height"],
            x_m=pose["x"], y_m=pose["y"], leg_valid=_select(lg.numpy("valid", bool, LEGS), rows),
            length_m=_select(lg.numpy("length", float, LEGS), rows),
            deflection_rad=_select(lg.numpy("deflection", float, LEGS), rows),
            leg_fault=_select(lg.numpy("fault", np.int8, LEGS), rows) if self.legs_have_fault else None)

    def _truth(self) -> Truth | None:
        c = self.truth
        if not self.counts[TRUTH_TOPIC]:
            return None
        rpy = c.numpy("rpy", float, 3).copy()
        rpy[:, 2] = np.unwrap(rpy[:, 2])
        return Truth(
            cycle=c.numpy("cycle", np.int64), sample_time_ns=c.numpy("t", np.int64), t_s=c.numpy("t_s", float),
            leg_length_m=c.numpy("l", float, LEGS), deflection_rad=c.numpy("d", float, LEGS),
            hip_angle_rad=c.numpy("hip", float, LEGS), contact=c.numpy("contact", bool, LEGS),
            body_position_m=c.numpy("pos", float, 3), rpy_rad=rpy,
            toe_force_n=c.numpy("force", float, LEGS * 3).reshape(-1, LEGS, 3) if self.truth_have_force else None)

    def result(self) -> RecordedChannels:
        return RecordedChannels(self._estimates(), self._truth())


def read_channels(source) -> RecordedChannels:
    """The estimate and truth channels of a recording: ``source`` a path (streamed: the file's other messages are
    never kept) or a Recording already read (records/recording.py)."""
    reader = ChannelReader()
    if hasattr(source, "channels"):
        for topic in TOPICS:
            for m in source.channels.get(topic, ()):
                reader(topic, m)
    else:
        from legnet.records.recording import iter_messages

        for topic, m in iter_messages(source, topics=set(TOPICS)):
            reader(topic, m)
    return reader.result()


JOIN_WINDOW = 4096  # cycles an estimate waits for its truth (and a pose for its legs) in ChannelStream
BLOCK_ROWS = 2048  # joined cycles handed on at a time


class _Unwrap:
    """np.unwrap of one series, a value at a time (the same operations in the same order: equal results)."""

    def __init__(self):
        self.prev = None
        self.correction = np.float64(0.0)

    def __call__(self, p: float) -> float:
        p = np.float64(p)
        if self.prev is None:
            self.prev = p
            return float(p)
        dd = p - self.prev
        self.prev = p
        ddmod = np.mod(dd + np.pi, 2 * np.pi) - np.pi
        if ddmod == -np.pi and dd > 0:
            ddmod = np.float64(np.pi)
        corr = ddmod - dd
        if abs(dd) < np.pi:
            corr = np.float64(0.0)
        self.correction = self.correction + corr
        return float(p + self.correction)


def _estimates_block(rows: list) -> Estimates:
    """Estimates of rows (pose_row + legs_row[1:] each)."""
    n = len(rows)
    col = list(zip(*rows))
    six = lambda i, dtype: np.array(col[i], dtype=dtype).reshape(n, LEGS)  # noqa: E731
    return Estimates(cycle=np.array(col[0], np.int64), sample_time_ns=np.array(col[1], np.int64),
                     valid=np.array(col[2], bool), support=np.array(col[3], np.int8),
                     roll_rad=np.array(col[4], float), pitch_rad=np.array(col[5], float),
                     yaw_rad=np.array(col[6], float), height_m=np.array(col[7], float), x_m=np.array(col[8], float),
                     y_m=np.array(col[9], float), leg_valid=six(10, bool), length_m=six(11, float),
                     deflection_rad=six(12, float),
                     leg_fault=None if any(f is None for f in col[13]) else six(13, np.int8))


def _truth_block(rows: list) -> Truth:
    n = len(rows)
    col = list(zip(*rows))
    return Truth(cycle=np.array(col[0], np.int64), sample_time_ns=np.array(col[1], np.int64),
                 t_s=np.array(col[2], float), leg_length_m=np.array(col[3], float).reshape(n, -1),
                 deflection_rad=np.array(col[4], float).reshape(n, -1),
                 hip_angle_rad=np.array(col[5], float).reshape(n, -1), contact=np.array(col[6], bool).reshape(n, -1),
                 body_position_m=np.array(col[7], float).reshape(n, 3), rpy_rad=np.array(col[8], float).reshape(n, 3))


class ChannelStream(_ChannelConsumer):
    """The estimates joined with their truth by cycle as a recording streams, handed on in blocks of at most
    BLOCK_ROWS cycles: ``sink(estimates, truth)`` (an Estimates and a Truth of the same rows; with ``need_truth``
    False, truth is None for a block whose cycles have none). Memory is bounded whatever the file's length: an
    estimate waits for its truth (a pose message for its legs) at most JOIN_WINDOW cycles, and ``close()`` hands on
    the rest.

    The same rows, in the same order and with the same numbers, as ``ChannelReader``'s ``joined()`` (the batch reader)
    for every recording legnet writes (the truth follows its cycle's estimates within TRUTH_BATCH cycles); they
    differ only where one channel repeats a cycle (the batch reader takes its last message, this one the first that
    completes the cycle) or a cycle's messages lie more than JOIN_WINDOW cycles apart (here not joined). The truth's
    yaw is unwrapped over every truth message in file order, as ``ChannelReader`` does. Estimates computed rather than
    recorded (the estimator run over a recording's records) come in through ``add_estimates``."""

    def __init__(self, sink, need_truth: bool = True, also=None, window: int = JOIN_WINDOW, block: int = BLOCK_ROWS):
        from collections import OrderedDict, deque

        self.sink, self.need_truth, self.also, self.window, self.block = sink, need_truth, also, window, block
        self.pose: OrderedDict = OrderedDict()  # cycle -> pose_row waiting for its legs
        self.legs: OrderedDict = OrderedDict()  # cycle -> legs_row waiting for its pose
        self.truth: OrderedDict = OrderedDict()  # cycle -> truth_row (yaw unwrapped) waiting for its estimate
        self.queue = deque()  # estimate rows (pose_row + legs_row[1:]) in file order, waiting for their truth
        self.out_est, self.out_truth = [], []
        self.out_has_truth = None
        self.unwrap = _Unwrap()
        self.counts = dict.fromkeys(TOPICS, 0)
        self.legs_have_fault = True
        self.rows = 0  # estimate rows handed on
        self.rows_without_truth = 0

    def _take(self, topic: str, m: dict) -> None:
        if topic == ESTIMATE_POSE_TOPIC:
            r = pose_row(m)
            legs = self.legs.pop(r[0], None)
            if legs is not None:
                self._estimate(r + legs[1:])
            else:
                self._put(self.pose, r[0], r)
        elif topic == ESTIMATE_LEGS_TOPIC:
            r = legs_row(m, self.legs_have_fault)
            if r[4] is None:
                self.legs_have_fault = False
            pose = self.pose.pop(r[0], None)
            if pose is not None:
                self._estimate(pose + r[1:])
            else:
                self._put(self.legs, r[0], r)
        elif topic == TRUTH_TOPIC:
            r = truth_row(m, want_force=False)
            rpy = r[8]
            r = r[:8] + ((rpy[0], rpy[1], self.unwrap(rpy[2])),)
            self._put(self.truth, r[0], r)
            self._drain(False)

    def _put(self, waiting, cycle, row) -> None:
        waiting[cycle] = row
        waiting.move_to_end(cycle)
        # (twice the queue's window: the truth of the estimates queued behind one that waits for ever stays)
        while len(waiting) > 2 * self.window:
            waiting.popitem(last=False)

    def _estimate(self, row: tuple) -> None:
        if not self.legs_have_fault and row[13] is not None:
            row = row[:13] + (None,)
        self.queue.append(row)
        self._drain(False)

    def add_estimates(self, est: Estimates) -> None:
        """Estimates computed from the records (in cycle order), to join with the recorded truth."""
        faults = est.leg_fault
        for i in range(len(est.cycle)):
            self.queue.append((int(est.cycle[i]), int(est.sample_time_ns[i]), bool(est.valid[i]), int(est.support[i]),
                               float(est.roll_rad[i]), float(est.pitch_rad[i]), float(est.yaw_rad[i]),
                               float(est.height_m[i]), float(est.x_m[i]), float(est.y_m[i]),
                               tuple(est.leg_valid[i].tolist()), tuple(est.length_m[i].tolist()),
                               tuple(est.deflection_rad[i].tolist()),
                               None if faults is None else tuple(faults[i].tolist())))
            self._drain(False)

    def _drain(self, final: bool) -> None:
        q = self.queue
        while q:
            truth = self.truth.pop(q[0][0], None)
            if truth is None and not final and len(q) <= self.window:
                return
            row = q.popleft()
            if truth is None:
                self.rows_without_truth += 1
                if self.need_truth:
                    continue
            self._emit(row, truth)

    def _emit(self, row, truth) -> None:
        has = truth is not None
        if self.out_est and (has != self.out_has_truth or len(self.out_est) >= self.block):
            self._flush()
        self.out_has_truth = has
        self.out_est.append(row)
        if has:
            self.out_truth.append(truth)

    def _flush(self) -> None:
        if not self.out_est:
            return
        est = _estimates_block(self.out_est)
        if not self.legs_have_fault:
            est = est._replace(leg_fault=None)
        tru = _truth_block(self.out_truth) if self.out_has_truth else None
        self.rows += len(self.out_est)
        self.out_est, self.out_truth = [], []
        self.sink(est, tru)

    def close(self) -> None:
        """The end of the recording: the estimates still waiting are handed on (without truth) or dropped."""
        self._drain(True)
        self._flush()
        self.pose.clear()
        self.legs.clear()
        self.truth.clear()
