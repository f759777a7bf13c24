"""`legnet slip --from-legnet RUN.mcap`: the SLIP fitted from LegNet's own estimates, no force plate.

The recording's cycle records go through the host's pose estimator (host/estimator.py) exactly as on the robot:
estimated leg lengths give the tripod's toes, the toes give the tripod body pose (LegNet seed section 5), and the
body's path (forward position along the run's heading, height above the ground) is the COM path the SLIP is fitted to
(host.slip.analyze_kinematics: accelerations by differentiation stand in for the force plate). Cycles without a valid
tripod pose (double support, a missing leg) are bridged by linear interpolation; the fit's populations lie in tripod
stance (mid-stance to the zero crossing of the vertical force), where the pose is valid.

The comparison: when the recording also holds the world's contact forces (a MuJoCo run, `[robot] kind = "mujoco"`,
its truth channels), the same run's force-plate fit is made from them through the virtual force plate, and the
report gives both and their differences in kappa, q_r0 and Delta_L2. A recording of the kinematic robot has no
forces (it computes none): the report says so and gives the LegNet fit alone.
"""
from __future__ import annotations

import numpy as np

from host import slip as slipfit
from host.estimator import PoseEstimator
from legnet.analysis.slip import report
from legnet.config import ConfigError, from_dict


def recording_config(rec):
    data = dict(rec.config)
    slaves = data.get("slaves")
    if isinstance(slaves, list):  # recordings store the slaves as a list of tables (issue 8 notes from_dict's gap)
        data["slaves"] = dict(slaves[0]) if slaves else {}
    try:
        return from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{rec.path}: its configuration does not load: {exc}") from None


def legnet_path(rec, calibration=None):
    """(t_s, forward_m, height_m, cfg) from the recording's cycles through the pose estimator."""
    from legnet.analysis.estimation import virtual_calibration

    cfg = recording_config(rec)
    records = rec.records()
    if len(records) < 10:
        raise ConfigError(f"{rec.path}: {len(records)} cycle records, too few for a SLIP fit")
    cal = calibration if calibration is not None else virtual_calibration(cfg, seed=0)[0]
    batch = PoseEstimator(cal, cfg.robot.hip_positions_m).estimate_records(records)
    t = (batch.sample_time_ns - batch.sample_time_ns[0]) / 1e9
    ok = batch.valid & np.isfinite(batch.height_m)
    if ok.sum() < 10:
        raise ConfigError(f"{rec.path}: only {int(ok.sum())} cycles have a valid tripod pose")
    pos = batch.position_m[ok]
    heading = pos[-1, :2] - pos[0, :2]
    norm = float(np.hypot(*heading))
    heading = heading / norm if norm > 0 else np.array([1.0, 0.0])
    forward = np.interp(t, t[ok], pos[:, :2] @ heading)
    height = np.interp(t, t[ok], batch.height_m[ok])
    return t, forward, height, cfg, float(ok.mean())


def compare_from_recording(rec, calibration=None, mass_kg=None, cycle_time_s=None):
    """The LegNet SLIP fit of a recording and, when the recording has contact forces, the force-plate fit of the
    same run. Returns (report dict, the LegNet RunningAnalysis)."""
    t, forward, height, cfg, valid_fraction = legnet_path(rec, calibration)
    mass = mass_kg or cfg.robot.body_mass_kg
    cycle = cycle_time_s or cfg.robot.cycle_time_s
    inputs = {"mass_kg": mass, "cycle_time_s": cycle, "cycles": int(t.size), "valid_pose_fraction": valid_fraction,
              "robot": getattr(cfg.robot, "kind", "kinematic")}
    try:
        analysis = slipfit.analyze_kinematics(t, forward, height, mass, cycle)
    except slipfit.SlipError as exc:
        raise ConfigError(f"{rec.path}: {exc}") from None
    legnet_rep = report(analysis, inputs)
    forces = getattr(rec, "contact_forces", None)
    out = {"inputs": inputs, "legnet": legnet_rep, "forceplate": None, "difference": None,
           "forceplate_reason": "the recording holds no contact forces (the kinematic robot computes none): "
                                "no force-plate fit to compare with"}
    if callable(forces):
        forces = forces()
    if forces is not None:
        from firmware_sim.forceplate import sample_plate

        t_w, fz, fy, speed = forces
        plate = sample_plate(t_w, fz, fy, seed=cfg.run.seed)
        fp_analysis = slipfit.analyze_running(plate.fz_n, plate.fy_n, plate.rate_hz, mass, cycle, speed,
                                              require_running=False)
        fp_rep = report(fp_analysis, {"rate_hz": plate.rate_hz, "forward_speed_mps": speed})
        out["forceplate"], out["forceplate_reason"] = fp_rep, None
        a, b = legnet_rep["table1"], fp_rep["table1"]
        out["difference"] = {"kappa_N_per_m": a["kappa_N_per_m"][0] - b["kappa_N_per_m"][0],
                             "q_r0_m": a["q_r0_m"][0] - b["q_r0_m"][0],
                             "L2_avg_percent": a["L2"]["avg"][0] - b["L2"]["avg"][0]}
    return out, analysis


def render_comparison(rep: dict) -> str:
    from legnet.analysis.slip import render

    lines = ["SLIP from LegNet's estimates (leg lengths -> tripod pose -> COM path):", render(rep["legnet"]), ""]
    if rep["forceplate"] is None:
        lines.append(f"force plate: {rep['forceplate_reason']}")
    else:
        lines += ["SLIP from the virtual force plate of the same run:", render(rep["forceplate"]), ""]
        d = rep["difference"]
        lines.append(f"LegNet - force plate: kappa {d['kappa_N_per_m']:+.0f} N/m, q_r0 {d['q_r0_m']:+.4f} m, "
                     f"ΔL2 {d['L2_avg_percent']:+.2f} %")
    return "\n".join(lines)
