"""`legnet plot FILE.mcap --figure ...`: the seed's figures from a recording (matplotlib, no display needed).

- ``leg-states``: seed Fig. 5: each leg's effective length l (top row) and deflection delta (bottom row) over the first
  seconds, the estimate (dashed) over the truth (solid) where the recording has a truth.
- ``pose``: seed Fig. 7: roll, pitch, yaw, height and x, y of the body, estimate (dashed) over truth (solid); the
  estimate exists only in tripod support (seed 5.2), so it has gaps.
- ``timing``: the measured link timing against the budget (`legnet timing --plot`).
- ``link``: per slot the share of valid samples per second, and each cycle's lateness against the schedule's slack.

Estimates: the recording's own (``/legnet/estimate/*``, what the live run computed), else the pose estimator run over
its records with the stored calibration (or the virtual benchtop's). Truth: ``/legnet/truth/state`` when the recording
has it (`legnet run --record` writes it, legnet/analysis/recorded.py), else, for a recording of `legnet run` on the
kinematic robot, that robot's own truth at the sampling instants (its own kinematics, not the estimators'); a recording
of real slaves has no truth and shows the estimate alone.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

FIGURES = ("leg-states", "pose", "timing", "link")  # legnet/cli/export.py repeats them (the parser must not import matplotlib)
SHOW_SECONDS = 3.0  # the seed's Figs. 5 and 7 show a few strides


def _nan(v):
    return np.nan if v is None else v


def estimates(rec, cfg, calibration):
    """Per-cycle arrays (t_s from the first record; l_mm, delta_deg (N, 6); roll/pitch/yaw deg, height mm, x, y m)."""
    pose = rec.channels.get("/legnet/estimate/pose")
    legs = rec.channels.get("/legnet/estimate/legs")
    if pose and legs:
        t = np.array([m["sample_time_ns"] for m in pose], dtype=np.int64)
        out = {k: np.array([_nan(m[k]) for m in pose], dtype=float) for k in
               ("roll_deg", "pitch_deg", "yaw_deg", "height_mm", "x_m", "y_m")}
        out["length_mm"] = np.array([[_nan(x) for x in m["length_mm"]] for m in legs], dtype=float)
        out["deflection_deg"] = np.array([[_nan(x) for x in m["deflection_deg"]] for m in legs], dtype=float)
        out["sample_time_ns"] = t
        out["source"] = "recorded estimates"
        return out
    from host.estimator import PoseEstimator, records_to_arrays
    from legnet.analysis.estimation import foot_arc_of
    from legnet.records.replay import recorded_records

    records, _ = recorded_records(rec, cfg)
    b = PoseEstimator(calibration, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg)).estimate_batch(*records_to_arrays(records))
    return {"sample_time_ns": b.sample_time_ns, "roll_deg": np.degrees(b.roll_rad), "pitch_deg": np.degrees(b.pitch_rad),
            "yaw_deg": np.degrees(b.yaw_rad), "height_mm": 1e3 * b.height_m, "x_m": b.position_m[:, 0],
            "y_m": b.position_m[:, 1], "length_mm": 1e3 * b.length_m, "deflection_deg": np.degrees(b.deflection_rad),
            "source": "estimator run over the records"}


def truth(rec, cfg, sample_time_ns: np.ndarray):
    """Truth arrays at the sampling instants, or None (module docstring)."""
    from legnet.analysis.recorded import TRUTH_TOPIC

    recorded = rec.channels.get(TRUTH_TOPIC)
    if recorded:
        by_time = {m["sample_time_ns"]: m for m in recorded}
        rows = [by_time.get(int(t)) for t in sample_time_ns]
        if all(r is not None for r in rows):
            pos = np.array([r["body_position_m"] for r in rows], dtype=float)
            rpy = np.array([r["rpy_rad"] for r in rows], dtype=float)
            rpy[:, 2] = np.unwrap(rpy[:, 2])
            return {"roll_deg": np.degrees(rpy[:, 0]), "pitch_deg": np.degrees(rpy[:, 1]), "yaw_deg": np.degrees(rpy[:, 2]),
                    "height_mm": 1e3 * pos[:, 2], "x_m": pos[:, 0], "y_m": pos[:, 1],
                    "length_mm": 1e3 * np.array([r["leg_length_m"] for r in rows], dtype=float),
                    "deflection_deg": np.degrees(np.array([r["deflection_rad"] for r in rows], dtype=float)),
                    "source": "recorded truth"}
    raw = rec.config
    sources = [s.get("source", {}).get("kind") for s in raw.get("slaves", [])] if isinstance(raw.get("slaves"), list) else []
    if ("link_url" in raw or not rec.cycles or (sources and any(k != "robot" for k in sources))
            or raw.get("robot", {}).get("model", "kinematic") != "kinematic"):
        return None  # real slaves, a bridge, strain not from the kinematic robot, or the MuJoCo world without its truth
    from firmware_sim.robot import VirtualRobot
    from protocol.schedule import CycleSchedule

    # the network's epoch is cycle 0's deadline: its record's sampling instant less its lateness and the latch offset
    first = rec.cycles[0]
    epoch = first["sample_time_ns"] - first.get("lateness_ns", 0) - CycleSchedule(cfg.protocol).latch_offset_ns
    tr = VirtualRobot(cfg.robot).truth((np.asarray(sample_time_ns, dtype=np.int64) - epoch) / 1e9)
    return {"roll_deg": np.degrees(tr.rpy_rad[:, 0]), "pitch_deg": np.degrees(tr.rpy_rad[:, 1]),
            "yaw_deg": np.degrees(np.unwrap(tr.rpy_rad[:, 2])), "height_mm": 1e3 * tr.body_position_m[:, 2],
            "x_m": tr.body_position_m[:, 0], "y_m": tr.body_position_m[:, 1], "length_mm": 1e3 * tr.leg_length_m,
            "deflection_deg": np.degrees(tr.deflection_rad), "source": "virtual robot"}


def _window(t_s: np.ndarray) -> np.ndarray:
    return t_s < (t_s[0] if t_s.size else 0.0) + SHOW_SECONDS


def leg_states_figure(est, tru, path: str, title: str) -> None:
    t = (est["sample_time_ns"] - est["sample_time_ns"][0]) / 1e9
    m = _window(t)
    fig, axes = plt.subplots(2, 6, figsize=(18, 5.5), sharex=True, squeeze=False)
    for leg in range(6):
        for row, (key, unit) in enumerate((("length_mm", "l (mm)"), ("deflection_deg", "delta (deg)"))):
            ax = axes[row][leg]
            if tru is not None:
                ax.plot(t[m], tru[key][m, leg], color="black", linewidth=1, label=f"true ({tru['source']})")
            ax.plot(t[m], est[key][m, leg], "--", color="#c44e52", linewidth=1, label="estimated")
            if leg == 0:
                ax.set_ylabel(unit)
            if row == 0:
                ax.set_title(f"leg {leg}", fontsize=9)
            else:
                ax.set_xlabel("time (s)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"leg configuration states, seed Fig. 5 style: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def pose_figure(est, tru, path: str, title: str) -> None:
    t = (est["sample_time_ns"] - est["sample_time_ns"][0]) / 1e9
    m = _window(t)
    keys = (("roll_deg", "roll (deg)"), ("pitch_deg", "pitch (deg)"), ("yaw_deg", "yaw (deg)"),
            ("height_mm", "height (mm)"), ("x_m", "x (m)"), ("y_m", "y (m)"))
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 11), sharex=True)
    for ax, (key, unit) in zip(axes, keys):
        if tru is not None:
            true = tru[key]
            if key == "yaw_deg" or key in ("x_m", "y_m"):
                # the estimator's world frame is tied at its first valid cycle (host/estimator.py): compare from there
                first = np.flatnonzero(np.isfinite(est[key]))
                if first.size:
                    true = true - true[first[0]] + est[key][first[0]]
            ax.plot(t[m], true[m], color="black", linewidth=1, label=f"true ({tru['source']})")
        ax.plot(t[m], est[key][m], "--", color="#c44e52", linewidth=1.2, label="estimated (tripod support)")
        ax.set_ylabel(unit)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"body pose, seed Fig. 7 style: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def link_figure(rec, cfg, path: str, title: str) -> None:
    from protocol.schedule import CycleSchedule

    cycles = rec.cycles
    if not cycles:
        from legnet.records.replay import recorded_records

        records, _ = recorded_records(rec, cfg)
        cycles = [{"sample_time_ns": r.sample_time_ns, "lateness_ns": r.lateness_ns,
                   "status": [s.name.lower() for s in r.status]} for r in records]
    t = np.array([c["sample_time_ns"] for c in cycles], dtype=np.int64)
    ts = (t - t[0]) / 1e9 if t.size else t
    ok = np.array([[s == "ok" for s in c["status"]] for c in cycles], dtype=bool).reshape(len(cycles), -1)
    lat_us = np.array([c.get("lateness_ns", 0) for c in cycles]) / 1e3
    slack_us = CycleSchedule(cfg.protocol).slack_ns / 1e3
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    sec = np.floor(ts).astype(int) if ts.size else np.zeros(0, int)
    if ts.size:
        bins = np.arange(sec.max() + 1)
        for slot in range(ok.shape[1]):
            pct = [100.0 * ok[sec == b, slot].mean() if np.any(sec == b) else np.nan for b in bins]
            a1.step(bins + 1, pct, where="pre", label=f"slot {slot}")
    a1.set_ylabel("valid samples per second (%)")
    a1.set_ylim(-2, 102)
    a1.legend(fontsize=7, ncol=6)
    a2.plot(ts, lat_us, ".", markersize=2, color="#4c72b0", label="sync lateness")
    a2.axhline(slack_us, color="#c44e52", linestyle="--", label=f"slack {slack_us:.0f} us (SPEC 5.8; later = overrun)")
    a2.set_ylabel("cycle lateness (us)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=7)
    fig.suptitle(f"link quality and cycle timing: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
