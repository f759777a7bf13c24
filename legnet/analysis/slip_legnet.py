"""`legnet slip --from-legnet RUN.mcap`: the SLIP fitted from LegNet's own estimates, no force plate.

The recording's cycle records go through the host's pose estimator (host/estimator.py) exactly as on the robot:
estimated leg lengths give the tripod's toes, the toes give the tripod body pose (LegNet seed section 5), and the
body's path (forward position along the run's heading, height above the ground) is the COM path the SLIP is fitted to
(host.slip.analyze_kinematics: accelerations by differentiation stand in for the force plate). Cycles without a valid
tripod pose (double support, a missing leg) are bridged by linear interpolation; the fit's populations lie in tripod
stance (mid-stance to the zero crossing of the vertical force), where the pose is valid.

The comparison: for a recording of the MuJoCo robot (`[robot] model = "mujoco"`) the same run's ground force is made
again by re-running the deterministic world from the recorded configuration and seed (``world_forces``), it goes
through the virtual force plate and the force-plate fit, and the report gives both fits and their differences in
kappa, q_r0 and Delta_L2. A recording of the kinematic robot has no forces (it computes none): the report says so and
gives the LegNet fit alone.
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
    """(t_s, forward_m, height_m, cfg, valid fraction, calibration source) from the recording's cycles through the
    pose estimator."""
    from legnet.analysis.estimation import virtual_calibration

    cfg = recording_config(rec)
    records = rec.records()
    if len(records) < 10:
        raise ConfigError(f"{rec.path}: {len(records)} cycle records, too few for a SLIP fit")
    cal_source = "given"
    if calibration is None:
        try:
            calibration, cal_source = virtual_calibration(cfg, seed=0)[0], "virtual benchtop of the recorded config"
        except AttributeError:
            # the stance-threshold walk labels contact from the kinematic robot's truth, which the MuJoCo world does
            # not offer (issue 8): calibrate as for the kinematic robot with the same legs on its default walk
            import dataclasses

            from firmware_sim.robot import RobotParams

            walk = {f: getattr(RobotParams(), f) for f in ("cycle_time_s", "duty_factor", "sweep_rad", "leg_offset_rad",
                                                           "body_mass_kg", "forward_speed_mps", "body_height_m")}
            kin = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, model="kinematic", **walk))
            calibration = virtual_calibration(kin, seed=0)[0]
            cal_source = ("virtual benchtop and stance walk of the kinematic robot's default walk (the MuJoCo world "
                          "has no stance-calibration walk yet)")
    cal = calibration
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
    return t, forward, height, cfg, float(ok.mean()), cal_source


def world_forces(rec, cfg, duration_s: float):
    """((t_s, f_z, f_y, mean speed), source) of the run's summed ground force on the robot, or (None, None).
    Recordings do not carry the world's contact forces (yet); the MuJoCo world is deterministic (the same config and
    seed give a bitwise identical run, mujoco-rhex.md "Determinism"), so the run is re-simulated from the recording's
    configuration and seed, from link time 0 over the recording's length."""
    if getattr(cfg.robot, "model", "kinematic") != "mujoco":
        return None, None
    from firmware_sim.physics import simulate

    traj = simulate(cfg.robot, cfg.physics, duration_s=max(duration_s, 1.0), sample_hz=1000.0, seed=cfg.run.seed)
    return ((traj.truth.t_s, traj.ground_force_n[:, 2], traj.ground_force_n[:, 0], traj.speed_mps),
            "the MuJoCo world re-run from the recording's configuration and seed (deterministic)")


def compare_from_recording(rec, calibration=None, mass_kg=None, cycle_time_s=None):
    """The LegNet SLIP fit of a recording and, when the recording has contact forces, the force-plate fit of the
    same run. Returns (report dict, the LegNet RunningAnalysis)."""
    t, forward, height, cfg, valid_fraction, cal_source = legnet_path(rec, calibration)
    mass = mass_kg or (cfg.robot.body_mass_kg + (6 * cfg.physics.leg_mass_kg
                                                 if getattr(cfg.robot, "model", "") == "mujoco" else 0.0))
    cycle = cycle_time_s or cfg.robot.cycle_time_s
    inputs = {"mass_kg": mass, "cycle_time_s": cycle, "cycles": int(t.size), "valid_pose_fraction": valid_fraction,
              "robot": getattr(cfg.robot, "model", "kinematic"), "calibration": cal_source}
    try:
        analysis = slipfit.analyze_kinematics(t, forward, height, mass, cycle)
    except slipfit.SlipError as exc:
        raise ConfigError(f"{rec.path}: {exc}") from None
    legnet_rep = report(analysis, inputs)
    forces, source = world_forces(rec, cfg, t[-1])
    out = {"inputs": inputs, "legnet": legnet_rep, "forceplate": None, "difference": None, "forceplate_source": source,
           "forceplate_reason": None if forces is not None else
           "the recording is of the kinematic robot, which computes no forces: no force-plate fit to compare with"}
    if forces is not None:
        from firmware_sim.forceplate import sample_plate

        t_w, fz, fy, speed = forces
        plate = sample_plate(t_w, fz, fy, seed=cfg.run.seed)
        fp_analysis = slipfit.analyze_running(plate.fz_n, plate.fy_n, plate.rate_hz, mass, cycle, speed,
                                              float(np.mean(height)), require_running=False)
        fp_rep = report(fp_analysis, {"rate_hz": plate.rate_hz, "forward_speed_mps": speed})
        out["forceplate"] = fp_rep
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
        lines += [f"SLIP from the virtual force plate of the same run ({rep['forceplate_source']}):",
                  render(rep["forceplate"]), ""]
        d = rep["difference"]
        lines.append(f"LegNet - force plate: kappa {d['kappa_N_per_m']:+.0f} N/m, q_r0 {d['q_r0_m']:+.4f} m, "
                     f"ΔL2 {d['L2_avg_percent']:+.2f} %")
    return "\n".join(lines)
