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


class ChannelReader:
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

    def __call__(self, topic: str, m: dict) -> None:
        if topic == ESTIMATE_POSE_TOPIC:
            c = self.pose
            c.add("cycle", (m["cycle"],))
            c.add("t", (m["sample_time_ns"],))
            c.add("valid", (bool(m["valid"]),))
            c.add("support", (SUPPORT_NAMES.index(m["support"]),))
            for name, key, scale in (("roll", "roll_deg", _RAD), ("pitch", "pitch_deg", _RAD), ("yaw", "yaw_deg", _RAD)):
                c.add(name, (_num(m[key]) * scale,))
            c.add("height", (_num(m["height_mm"]) / 1e3,))
            c.add("x", (_num(m["x_m"]),))
            c.add("y", (_num(m["y_m"]),))
        elif topic == ESTIMATE_LEGS_TOPIC:
            c = self.legs
            c.add("cycle", (m["cycle"],))
            c.add("valid", (bool(v) for v in m["valid"][:LEGS]))
            c.add("length", (_num(v) / 1e3 for v in m["length_mm"][:LEGS]))
            c.add("deflection", (_num(v) * _RAD for v in m["deflection_deg"][:LEGS]))
            if "fault" in m and self.legs_have_fault:
                from legnet.records.foxglove import LEG_FAULT_NAMES

                c.add("fault", (LEG_FAULT_NAMES.index(f) for f in m["fault"][:LEGS]))
            else:
                self.legs_have_fault = False
        elif topic == TRUTH_TOPIC:
            c = self.truth
            c.add("cycle", (m["cycle"],))
            c.add("t", (m["sample_time_ns"],))
            c.add("t_s", (_num(m["t_s"]),))
            c.add("l", (_num(v) for v in m["leg_length_m"]))
            c.add("d", (_num(v) for v in m["deflection_rad"]))
            c.add("hip", (_num(v) for v in m["hip_angle_rad"]))
            c.add("contact", (bool(v) for v in m["contact"]))
            c.add("pos", (_num(v) for v in m["body_position_m"]))
            c.add("rpy", (_num(v) for v in m["rpy_rad"]))
            force = m.get("toe_force_n")
            if force is not None and self.truth_have_force:
                for toe in force:
                    c.add("force", (_num(v) for v in toe))
            else:
                self.truth_have_force = False
        elif self.also is not None:
            self.also(topic, m)
            return
        else:
            return
        self.counts[topic] += 1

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
