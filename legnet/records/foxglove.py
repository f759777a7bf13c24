"""The Foxglove view of a run: per cycle, the messages that make the 3D and plot panels show something.

``FoxgloveView.messages(record, estimate)`` gives (topic, payload) pairs for one CycleRecord and the pose estimator's
estimate of it (None when no estimator runs): Foxglove's well-known schemas where one fits (the body pose as a
``foxglove.FrameTransforms`` on ``/tf`` and a ``foxglove.PoseInFrame``; toes, legs and contact as a
``foxglove.SceneUpdate``), written as protobuf from the foxglove-sdk message classes, and plottable JSON messages with
our own schemas (per-leg strain, (l, delta), leg states, pose in degrees and millimetres, link quality and cycle
lateness against the budget). The same pairs go to a recording (``RecorderSink``) and to the live WebSocket server
(``legnet.records.live``). docs/recording.md lists every channel and field.

Frames: ``world`` (z up; the estimator's world frame, tied at the first stride) and ``body`` (the hip plane's frame,
host/kinematics.py). The 3D messages are sent every ``scene_every`` cycles (30 Hz at 300 Hz by default: enough to
watch, a tenth of the bytes); the plottable ones every cycle.
"""
from __future__ import annotations

import math
from collections import deque

from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from protocol.frames import SampleStatus

TF_TOPIC = "/tf"
POSE_TOPIC = "/legnet/pose"  # foxglove.PoseInFrame
SCENE_TOPIC = "/legnet/scene"  # foxglove.SceneUpdate
ESTIMATE_POSE_TOPIC = "/legnet/estimate/pose"  # legnet.PoseEstimate (plottable; every cycle)
ESTIMATE_LEGS_TOPIC = "/legnet/estimate/legs"  # legnet.LegEstimates (plottable; every cycle)
LINK_TOPIC = "/legnet/link"  # legnet.LinkQuality (plottable; every cycle)
MGMT_TOPIC = "/legnet/mgmt"  # legnet.Management (one per finished management transaction)
WORLD_FRAME, BODY_FRAME = "world", "body"

_OK = SampleStatus.OK
_STATUS_NAMES = tuple(s.name.lower() for s in SampleStatus)
_SUPPORT_NAMES = ("none", "double", "tripod_a", "tripod_b")
TRIPOD_A_LEGS, TRIPOD_B_LEGS = (0, 2, 4), (1, 3, 5)  # host/stance.py TRIPOD_LEGS (seed 5.2: alternating tripods)
BODY_SIZE_M = (0.51, 0.20, 0.05)  # the 3D panel's body box (length, width, height): near the 0.53 m overall length, background.md#rhex

_NUM = {"type": ["number", "null"]}
_NUMS = {"type": "array", "items": _NUM}


def _schema(title: str, description: str, properties: dict) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": properties,
            "required": sorted(properties)}


LEG_FAULT_NAMES = ("none", "no_sample", "out_of_range", "stuck")  # host/estimator.py LegFault, by value
POSE_SCHEMA = _schema("legnet.PoseEstimate", "The pose estimator's output for one cycle (host/estimator.py); null where "
                      "the cycle's data cannot support it", {
                          "cycle": {"type": "integer"}, "sample_time_ns": {"type": "integer", "description": "link time"},
                          "valid": {"type": "boolean"}, "support": {"type": "string", "enum": list(_SUPPORT_NAMES)},
                          "stride": {"type": "integer"}, "roll_deg": _NUM, "pitch_deg": _NUM, "yaw_deg": _NUM,
                          "height_mm": _NUM, "x_m": _NUM, "y_m": _NUM, "rho_rms_mm": _NUM})
LEGS_SCHEMA = _schema("legnet.LegEstimates", "Per leg (index = leg = slot): the strain and the leg configuration "
                      "(seed eq. 1), and the leg state", {
                          "cycle": {"type": "integer"}, "sample_time_ns": {"type": "integer"},
                          "valid": {"type": "array", "items": {"type": "boolean"}},
                          "strain_ue": _NUMS, "length_mm": _NUMS, "deflection_deg": _NUMS,
                          "state": {"type": "array", "items": {"type": "string", "enum": ["stance", "swing", "unknown"]}},
                          "fault": {"type": "array", "items": {"type": "string", "enum": list(LEG_FAULT_NAMES)},
                                    "description": "the host's flag per leg (host/estimator.py LegFault)"},
                          "toe_body_m": {"type": "array", "items": _NUMS}})
LINK_SCHEMA = _schema("legnet.LinkQuality", "Per slot the share of valid samples over the last window, and the cycle's "
                      "lateness against the budget's slack (SPEC 8.1)", {
                          "cycle": {"type": "integer"}, "sample_time_ns": {"type": "integer"},
                          "status": {"type": "array", "items": {"type": "string"}},
                          "ok_pct": _NUMS, "window_cycles": {"type": "integer"},
                          "lateness_us": {"type": "number"}, "slack_us": {"type": "number"},
                          "lateness_pct_of_slack": {"type": "number"}, "overruns": {"type": "integer"}})
MGMT_SCHEMA = _schema("legnet.Management", "One finished management transaction (SPEC 6): the request and its answer", {
    "t_ns": {"type": "integer", "description": "link time the transaction finished"},
    "address": {"type": "integer"}, "op": {"type": "string"}, "register": {"type": "integer"},
    "value": {"type": "integer", "description": "written value (WRITE)"},
    "result": {"type": "string", "enum": ["ok", "failed", "broadcast"]},
    "status": {"type": ["string", "null"], "description": "the slave's status code"},
    "response_value": {"type": ["integer", "null"]}, "error": {"type": ["string", "null"]}})
JSON_SCHEMAS = {ESTIMATE_POSE_TOPIC: POSE_SCHEMA, ESTIMATE_LEGS_TOPIC: LEGS_SCHEMA, LINK_TOPIC: LINK_SCHEMA,
                MGMT_TOPIC: MGMT_SCHEMA}


def mgmt_message(request, response=None, error=None) -> dict:
    """The /legnet/mgmt message of one finished transaction (legnet.master.Master.on_mgmt)."""
    from protocol.mgmt import Op

    try:
        op = Op(request.op).name.lower()
    except ValueError:
        op = f"op{request.op}"
    result = "failed" if error is not None else ("broadcast" if response is None else "ok")
    return {"address": int(request.address), "op": op, "register": int(request.register), "value": int(request.value),
            "result": result, "status": None if response is None else getattr(response.status, "name", str(response.status)).lower(),
            "response_value": None if response is None else int(response.value),
            "error": None if error is None else str(error)}


def _f(x: float, scale: float = 1.0, digits: int = 4):
    """A JSON number rounded to ``digits`` decimals (0.1 um in mm, 1e-4 deg: far below what 6-bit samples resolve,
    and short numbers are quicker to write), or null for NaN (JSON has no NaN)."""
    return None if x != x else round(x * scale, digits)


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll), the estimator's convention (host/estimator.py)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def leg_states(support: int) -> list[str]:
    """Per leg: stance, swing or unknown, from the support state (seed 5.2)."""
    if support == 1:
        return ["stance"] * 6
    if support in (2, 3):
        down = TRIPOD_A_LEGS if support == 2 else TRIPOD_B_LEGS
        return ["stance" if i in down else "swing" for i in range(6)]
    return ["unknown"] * 6


def _timestamp(wall_ns: int) -> Timestamp:
    return Timestamp(sec=wall_ns // 1_000_000_000, nsec=wall_ns % 1_000_000_000)


_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_COLORS = {"stance": Color(r=0.2, g=0.75, b=0.3, a=1.0), "swing": Color(r=0.3, g=0.5, b=0.95, a=1.0),
           "unknown": Color(r=0.6, g=0.6, b=0.6, a=1.0), "invalid": Color(r=0.9, g=0.2, b=0.2, a=1.0)}


class LinkWindow:
    """Per slot, valid samples over the last ``window`` cycles (a bounded window: nothing grows with the run)."""

    def __init__(self, n_slots: int, window: int):
        self.window = window
        self._hist: deque[tuple[bool, ...]] = deque()
        self._ok = [0] * n_slots
        self.overruns = 0

    def update(self, record) -> list[float]:
        ok = tuple(s is _OK for s in record.status)
        if record.status and record.status[0] is SampleStatus.OVERRUN:
            self.overruns += 1
        self._hist.append(ok)
        for i, v in enumerate(ok):
            self._ok[i] += v
        if len(self._hist) > self.window:
            for i, v in enumerate(self._hist.popleft()):
                self._ok[i] -= v
        n = len(self._hist)
        return [round(100.0 * c / n, 3) for c in self._ok]


class FoxgloveView:
    """Builds the messages of one cycle (module docstring). ``calibration``: for counts -> microstrain (None: no strain
    channel values); ``hip_positions_m``: the legs' hips in the body frame (lines hip -> toe); ``slack_ns``: the
    schedule's free time per cycle (SPEC 5.8), the budget lateness is held against."""

    def __init__(self, n_slots: int, slack_ns: float, *, calibration=None, hip_positions_m=None, wall_offset_ns: int = 0,
                 scene_every: int = 10, link_window: int = 300):
        self.slack_us = slack_ns / 1e3
        self.calibration = calibration
        self.hips = [tuple(float(c) for c in h) for h in hip_positions_m] if hip_positions_m is not None else None
        self.wall_offset_ns = wall_offset_ns
        self.scene_every = max(1, int(scene_every))
        self.link = LinkWindow(n_slots, link_window)
        self.sinks: list = []  # objects with log(topic, link_time_ns, payload): RecorderSink, the live server
        if calibration is not None:
            self._strain = [(lc.adc.offset_counts, 1.0 / lc.adc.counts_per_ue) for lc in calibration.legs]

    def link_message(self, record) -> dict:
        ok_pct = self.link.update(record)
        lat_us = record.lateness_ns / 1e3
        return {"cycle": record.cycle, "sample_time_ns": record.sample_time_ns,
                "status": [_STATUS_NAMES[s] for s in record.status], "ok_pct": ok_pct,
                "window_cycles": len(self.link._hist), "lateness_us": lat_us, "slack_us": self.slack_us,
                "lateness_pct_of_slack": 100.0 * lat_us / self.slack_us if self.slack_us > 0 else 0.0,
                "overruns": self.link.overruns}

    def strain_ue(self, record) -> list:
        if self.calibration is None:
            return [None] * len(record.value)
        return [None if (v is None or s is not _OK or i >= 6) else round((v - self._strain[i][0]) * self._strain[i][1], 3)
                for i, (v, s) in enumerate(zip(record.value, record.status))]

    def publish(self, record, estimate=None) -> None:
        """Build one cycle's messages and hand them to every sink."""
        msgs = self.messages(record, estimate)
        for sink in self.sinks:
            for topic, payload in msgs:
                sink.log(topic, record.sample_time_ns, payload)

    def publish_mgmt(self, link_time_ns: int, request, response=None, error=None) -> None:
        msg = {"t_ns": link_time_ns, **mgmt_message(request, response, error)}
        for sink in self.sinks:
            sink.log(MGMT_TOPIC, link_time_ns, msg)

    def hook_master(self, master) -> None:
        """Management transactions of ``master`` go to the sinks as they finish."""
        master.on_mgmt.append(lambda rq, rs, er: self.publish_mgmt(master.clock.now_ns(), rq, rs, er))

    def messages(self, record, estimate=None) -> list[tuple[str, object]]:
        out: list[tuple[str, object]] = [(LINK_TOPIC, self.link_message(record))]
        if estimate is None:
            return out
        e = estimate
        support = int(e.support)
        out.append((ESTIMATE_POSE_TOPIC, {
            "cycle": e.cycle, "sample_time_ns": e.sample_time_ns, "valid": bool(e.valid),
            "support": _SUPPORT_NAMES[support], "stride": int(e.stride),
            "roll_deg": _f(math.degrees(e.roll_rad)), "pitch_deg": _f(math.degrees(e.pitch_rad)),
            "yaw_deg": _f(math.degrees(e.yaw_rad)), "height_mm": _f(e.height_m, 1e3),
            "x_m": _f(e.position_m[0], digits=6), "y_m": _f(e.position_m[1], digits=6),
            "rho_rms_mm": _f(e.rho_rms_m, 1e3)}))
        states = leg_states(support)
        out.append((ESTIMATE_LEGS_TOPIC, {
            "cycle": e.cycle, "sample_time_ns": e.sample_time_ns, "valid": [bool(v) for v in e.leg_valid],
            "strain_ue": self.strain_ue(record)[:6], "length_mm": [_f(x, 1e3) for x in e.length_m],
            "deflection_deg": [_f(math.degrees(x)) for x in e.deflection_rad], "state": states,
            "fault": [LEG_FAULT_NAMES[f] for f in e.leg_fault],
            "toe_body_m": [[_f(c, digits=6) for c in toe] for toe in e.toe_body_m]}))
        if record.cycle % self.scene_every == 0:
            out.extend(self._scene(e, states))
        return out

    def _scene(self, e, states) -> list[tuple[str, object]]:
        ts = _timestamp(e.sample_time_ns + self.wall_offset_ns)
        out = []
        if e.valid:
            q = Quaternion(**dict(zip("xyzw", quaternion_from_rpy(e.roll_rad, e.pitch_rad, e.yaw_rad))))
            p = Vector3(x=float(e.position_m[0]), y=float(e.position_m[1]), z=float(e.height_m))
            out.append((TF_TOPIC, FrameTransforms(transforms=[FrameTransform(
                timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id=BODY_FRAME, translation=p, rotation=q)])))
            out.append((POSE_TOPIC, PoseInFrame(timestamp=ts, frame_id=WORLD_FRAME, pose=Pose(position=p, orientation=q))))
        spheres, points, line_colors = [], [], []
        for i, toe in enumerate(e.toe_body_m):
            if not e.leg_valid[i] or any(c != c for c in toe):
                continue
            color = _COLORS[states[i]]
            spheres.append(SpherePrimitive(pose=Pose(position=Vector3(x=toe[0], y=toe[1], z=toe[2]), orientation=_IDENTITY),
                                           size=Vector3(x=0.03, y=0.03, z=0.03), color=color))
            if self.hips is not None:
                h = self.hips[i]
                points += [Point3(x=h[0], y=h[1], z=h[2] if len(h) > 2 else 0.0), Point3(x=toe[0], y=toe[1], z=toe[2])]
                line_colors += [color, color]
        body = CubePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY),
                             size=Vector3(x=BODY_SIZE_M[0], y=BODY_SIZE_M[1], z=BODY_SIZE_M[2]),
                             color=Color(r=0.55, g=0.55, b=0.6, a=0.8))
        lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                                                                              orientation=_IDENTITY),
                               thickness=0.01, scale_invariant=False, points=points, colors=line_colors,
                               color=_COLORS["unknown"])] if points else []
        out.append((SCENE_TOPIC, SceneUpdate(entities=[SceneEntity(
            timestamp=ts, frame_id=BODY_FRAME, id="robot", frame_locked=True, cubes=[body], spheres=spheres, lines=lines)])))
        return out


class RecorderSink:
    """Writes a view's messages into a Recorder (legnet.records.recording): JSON channels with our schemas, protobuf
    channels with Foxglove's."""

    def __init__(self, recorder):
        self.recorder = recorder
        self._ids: dict[str, int] = {}

    def log(self, topic: str, link_time_ns: int, payload) -> None:
        cid = self._ids.get(topic)
        if isinstance(payload, dict):
            if cid is None:
                cid = self._ids[topic] = self.recorder.json_channel(topic, JSON_SCHEMAS[topic])
            self.recorder.log(cid, link_time_ns, payload)
        else:
            if cid is None:
                sch = type(payload).get_schema()
                cid = self._ids[topic] = self.recorder.protobuf_channel(topic, sch.name, sch.data)
            self.recorder.log(cid, link_time_ns, payload.encode())
