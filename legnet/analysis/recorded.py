"""The truth on its own recording channel, and a recording's estimates and truth read back for scoring.

``legnet run --record`` writes, besides the frames and cycles (docs/recording.md):
- the estimates, on the Foxglove view's JSON channels ``/legnet/estimate/pose`` and ``/legnet/estimate/legs`` (one
  message per cycle, legnet/records/foxglove.py), when the live pose runs;
- the robot's ground truth at every cycle's sampling instant on ``/legnet/truth/state`` (``TRUTH_SCHEMA``): leg
  configuration, hip angles, contact and (MuJoCo world) the ground's force on each toe, body position and attitude.
``legnet evaluate --recording FILE`` joins the three by cycle and scores them (evaluation.score) without rerunning.
The truth channel is for evaluation only: nothing on the host side reads it.
"""
from __future__ import annotations

import math

import numpy as np

from legnet.analysis.estimation import TRUTH_BATCH

TRUTH_TOPIC = "/legnet/truth/state"
_NUM = {"type": ["number", "null"]}
_NUMS = {"type": "array", "items": _NUM}
TRUTH_SCHEMA = {
    "title": "legnet.Truth",
    "description": "The robot's ground truth at one cycle's sampling instant (firmware_sim/robot.py or the MuJoCo world, "
                   "firmware_sim/physics/): for evaluation, never seen by the estimators",
    "type": "object",
    "properties": {
        "cycle": {"type": "integer"}, "sample_time_ns": {"type": "integer", "description": "link time"},
        "t_s": {"type": "number", "description": "run time (s since cycle 0's sampling instant)"},
        "leg_length_m": _NUMS, "deflection_rad": _NUMS, "hip_angle_rad": _NUMS,
        "contact": {"type": "array", "items": {"type": "boolean"}},
        "toe_force_n": {"type": ["array", "null"], "items": _NUMS, "description": "world force of the ground per toe"},
        "body_position_m": _NUMS, "rpy_rad": _NUMS,
    },
    "required": ["cycle", "sample_time_ns", "t_s", "leg_length_m", "deflection_rad", "hip_angle_rad", "contact",
                 "body_position_m", "rpy_rad"],
}


class RecordingFormatError(ValueError):
    """A recording that lacks what scoring needs; the message says what."""


def truth_recorder(recorder, queue_length: int = 1024):
    """A network consumer (``run_virtual_network(consumers=...)``) writing the truth of every record to ``recorder``
    on TRUTH_TOPIC, queried in batches while the world still holds it (estimation.TruthLog)."""
    channel = recorder.json_channel(TRUTH_TOPIC, TRUTH_SCHEMA)

    async def consume(net):
        physics = hasattr(net.robot, "truth_at")
        pending = []

        def flush():
            if not pending:
                return
            t = np.array([(r.sample_time_ns - net.epoch_ns) / 1e9 for r in pending])
            tr = net.robot.truth_at(t) if physics else net.robot.truth(t)
            for k, r in enumerate(pending):
                recorder.log(channel, r.sample_time_ns, {
                    "cycle": r.cycle, "sample_time_ns": r.sample_time_ns, "t_s": float(t[k]),
                    "leg_length_m": tr.leg_length_m[k].tolist(), "deflection_rad": tr.deflection_rad[k].tolist(),
                    "hip_angle_rad": tr.hip_angle_rad[k].tolist(), "contact": [bool(c) for c in tr.contact[k]],
                    "toe_force_n": tr.toe_force_n[k].tolist() if physics else None,
                    "body_position_m": tr.body_position_m[k].tolist(), "rpy_rad": tr.rpy_rad[k].tolist()})
            pending.clear()

        async for record in net.master.subscribe(queue_length):
            pending.append(record)
            if len(pending) >= TRUTH_BATCH:
                flush()
        flush()

    return consume


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def recorded_estimates_and_truth(rec) -> tuple[dict, dict, float]:
    """(estimate arrays, truth arrays, toe radius m) of a recording, joined by cycle (module docstring)."""
    from legnet.records.foxglove import ESTIMATE_LEGS_TOPIC, ESTIMATE_POSE_TOPIC

    missing = [t for t in (TRUTH_TOPIC, ESTIMATE_POSE_TOPIC, ESTIMATE_LEGS_TOPIC) if not rec.channels.get(t)]
    if missing:
        raise RecordingFormatError(f"{rec.path}: no {', '.join(missing)} messages to score (record with `legnet run "
                                   "--record` and the live pose on)")
    truth_by = {m["cycle"]: m for m in rec.channels[TRUTH_TOPIC]}
    legs_by = {m["cycle"]: m for m in rec.channels[ESTIMATE_LEGS_TOPIC]}
    poses = [m for m in rec.channels[ESTIMATE_POSE_TOPIC] if m["cycle"] in truth_by and m["cycle"] in legs_by]
    if not poses:
        raise RecordingFormatError(f"{rec.path}: its estimates and truth share no cycle")
    support_names = ("none", "double", "tripod_a", "tripod_b")
    rad = math.pi / 180
    est = {
        "cycle": np.array([p["cycle"] for p in poses], dtype=np.int64),
        "valid": np.array([p["valid"] for p in poses], dtype=bool),
        "support": np.array([support_names.index(p["support"]) for p in poses], dtype=np.int8),
        "roll_rad": np.array([_num(p["roll_deg"]) * rad for p in poses]),
        "pitch_rad": np.array([_num(p["pitch_deg"]) * rad for p in poses]),
        "yaw_rad": np.array([_num(p["yaw_deg"]) * rad for p in poses]),
        "height_m": np.array([_num(p["height_mm"]) / 1e3 for p in poses]),
        "position_m": np.array([[_num(p["x_m"]), _num(p["y_m"]), _num(p["height_mm"]) / 1e3] for p in poses]),
    }
    legs = [legs_by[p["cycle"]] for p in poses]
    est["leg_valid"] = np.array([m["valid"][:6] for m in legs], dtype=bool)
    est["length_m"] = np.array([[_num(v) / 1e3 for v in m["length_mm"][:6]] for m in legs])
    est["deflection_rad"] = np.array([[_num(v) * rad for v in m["deflection_deg"][:6]] for m in legs])
    if all("fault" in m for m in legs):  # the host's flags (recordings made before they were recorded have none)
        from legnet.records.foxglove import LEG_FAULT_NAMES

        est["leg_fault"] = np.array([[LEG_FAULT_NAMES.index(f) for f in m["fault"][:6]] for m in legs], dtype=np.int8)
    tr = [truth_by[p["cycle"]] for p in poses]
    truth = {k: np.array([m[k] for m in tr], dtype=float) for k in
             ("t_s", "leg_length_m", "deflection_rad", "hip_angle_rad", "body_position_m", "rpy_rad")}
    truth["contact"] = np.array([m["contact"] for m in tr], dtype=bool)
    truth["rpy_rad"][:, 2] = np.unwrap(truth["rpy_rad"][:, 2])
    cfg = rec.config
    robot = cfg.get("robot", {})
    toe_radius = float(cfg.get("physics", {}).get("toe_radius_m", 0.0)) if robot.get("model") == "mujoco" else 0.0
    return est, truth, toe_radius
