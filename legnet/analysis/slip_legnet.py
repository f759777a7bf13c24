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
    data = dict(rec.config)  # the slaves as a list of tables, one per slave: from_dict keeps each
    try:
        return from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{rec.path}: its configuration does not load: {exc}") from None


ESTIMATE_POSE_TOPIC = "/legnet/estimate/pose"  # legnet/records/foxglove.py: the live pose of `legnet run --record`
TRUTH_TOPIC = "/legnet/truth/state"  # legnet/analysis/recorded.py


def _channels(rec, channels):
    """The recording's estimate and truth channels (analysis/channels.py: the reader figures and scores use too)."""
    from legnet.analysis.channels import RecordedChannels, read_channels

    if channels is not None:
        return channels
    return read_channels(rec) if hasattr(rec, "channels") else RecordedChannels(None, None)


def _along_heading(t, ok, xy, height):
    heading = xy[ok][-1] - xy[ok][0]
    norm = float(np.hypot(*heading))
    heading = heading / norm if norm > 0 else np.array([1.0, 0.0])
    return np.interp(t, t[ok], xy[ok] @ heading), np.interp(t, t[ok], height[ok])


def recorded_path(rec, channels=None):
    """(t_s, forward_m, height_m, valid fraction) from the live estimates a recording holds, or None."""
    est = _channels(rec, channels).estimates
    if est is None or len(est.cycle) < 10:
        return None
    t = (est.sample_time_ns - est.sample_time_ns[0]) / 1e9
    xy = np.stack([est.x_m, est.y_m], axis=1)
    height = est.height_m
    ok = est.valid & np.isfinite(height) & np.isfinite(xy).all(axis=1)
    if ok.sum() < 10:
        return None
    forward, h = _along_heading(t, ok, xy, height)
    return t, forward, h, float(ok.mean())


def legnet_path(rec, calibration=None, channels=None):
    """(t_s, forward_m, height_m, cfg, valid fraction, source) of LegNet's pose: the live estimates recorded on
    /legnet/estimate/pose when the recording has them (and no --calibration asks for another), else the recording's
    cycles through the pose estimator."""
    from legnet.analysis.estimation import virtual_calibration

    cfg = recording_config(rec)
    recorded = recorded_path(rec, channels) if calibration is None else None
    if recorded is not None:
        return (*recorded[:3], cfg, recorded[3], f"the live estimates recorded on {ESTIMATE_POSE_TOPIC}")
    records = rec.records()
    if len(records) < 10:
        raise ConfigError(f"{rec.path}: {len(records)} cycle records, too few for a SLIP fit")
    cal_source = "given"
    if calibration is None:
        try:
            calibration, cal_source = virtual_calibration(cfg, seed=0)[0], "virtual benchtop of the recorded config"
        except AttributeError:
            # the stance-threshold walk labels contact from the kinematic robot's truth, which the MuJoCo world does
            # not offer: calibrate as for the kinematic robot with the same legs on its default walk
            import dataclasses

            from firmware_sim.robot import RobotParams

            walk = {f: getattr(RobotParams(), f) for f in ("cycle_time_s", "duty_factor", "sweep_rad", "leg_offset_rad",
                                                           "body_mass_kg", "forward_speed_mps", "body_height_m")}
            kin = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, model="kinematic", **walk))
            calibration = virtual_calibration(kin, seed=0)[0]
            cal_source = ("virtual benchtop and stance walk of the kinematic robot's default walk (the MuJoCo world "
                          "has no stance-calibration walk yet)")
    cal = calibration
    from legnet.analysis.estimation import foot_arc_of

    batch = PoseEstimator(cal, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg)).estimate_records(records)
    t = (batch.sample_time_ns - batch.sample_time_ns[0]) / 1e9
    ok = batch.valid & np.isfinite(batch.height_m)
    if ok.sum() < 10:
        raise ConfigError(f"{rec.path}: only {int(ok.sum())} cycles have a valid tripod pose")
    forward, height = _along_heading(t, ok, batch.position_m[:, :2], batch.height_m)
    return t, forward, height, cfg, float(ok.mean()), f"the pose estimator on the recorded cycles ({cal_source})"


def world_forces(rec, cfg, duration_s: float, channels=None):
    """((t_s, f_z, f_y, mean speed, plate params, the true body height at t_s), source) of the run's
    summed ground force on the robot, or
    (None, None) for the kinematic robot (it computes no forces). From the recording's truth channel (the ground's
    force on each toe at every cycle's sampling instant, 300 Hz) when it has forces; else, for a MuJoCo recording, by
    re-running the world from the recorded configuration and seed (deterministic: the same config and seed give a
    bitwise identical run, background.md#mujoco "Determinism"), at 1 kHz from link time 0 over the recording's length."""
    from firmware_sim.forceplate import ForcePlateParams

    truth = _channels(rec, channels).truth
    if truth is not None and truth.toe_force_n is not None:
        t = truth.t_s
        force = truth.toe_force_n.sum(axis=1)
        pos = truth.body_position_m
        span = float(t[-1] - t[0])
        speed = float(np.hypot(*(pos[-1, :2] - pos[0, :2])) / span) if span > 0 else float("nan")
        rate = 1.0 / float(np.median(np.diff(t)))
        # a plate sampled with the cycles: its anti-alias filter a third of the rate (100 Hz at 300 Hz)
        plate = ForcePlateParams(rate_hz=rate, bandwidth_hz=rate / 3)
        return ((t, force[:, 2], force[:, 0], speed, plate, pos[:, 2]),
                f"the recording's truth channel {TRUTH_TOPIC} ({rate:.0f} Hz)")
    if getattr(cfg.robot, "model", "kinematic") != "mujoco":
        return None, None
    from firmware_sim.physics import simulate

    traj = simulate(cfg.robot, cfg.physics, duration_s=max(duration_s, 1.0), sample_hz=1000.0, seed=cfg.run.seed)
    return ((traj.truth.t_s, traj.ground_force_n[:, 2], traj.ground_force_n[:, 0], traj.speed_mps, ForcePlateParams(),
             traj.truth.com_m[:, 2]),
            "the MuJoCo world re-run from the recording's configuration and seed (deterministic), 1 kHz")


def compare_from_recording(rec, calibration=None, mass_kg=None, cycle_time_s=None, neutral_height_m=None,
                           channels=None):
    """The LegNet SLIP fit of a recording and, when the recording has contact forces, the force-plate fit of the
    same run (its neutral height ``neutral_height_m``, else the true body height at its steps' starts). Returns
    (report dict, the LegNet RunningAnalysis). The report's ``warnings`` are both fits', each saying which.
    ``channels``: the recording's estimate and truth channels if already read (analysis/channels.py)."""
    channels = _channels(rec, channels)
    t, forward, height, cfg, valid_fraction, path_source = legnet_path(rec, calibration, channels)
    mass = mass_kg or (cfg.robot.body_mass_kg + (6 * cfg.physics.leg_mass_kg
                                                 if getattr(cfg.robot, "model", "") == "mujoco" else 0.0))
    cycle = cycle_time_s or cfg.robot.cycle_time_s
    inputs = {"mass_kg": mass, "cycle_time_s": cycle, "cycles": int(t.size), "valid_pose_fraction": valid_fraction,
              "robot": getattr(cfg.robot, "model", "kinematic"), "pose_source": path_source}
    try:
        analysis = slipfit.analyze_kinematics(t, forward, height, mass, cycle)
    except slipfit.SlipError as exc:
        raise ConfigError(f"{rec.path}: {exc}") from None
    legnet_rep = report(analysis, inputs)
    forces, source = world_forces(rec, cfg, t[-1], channels)
    out = {"inputs": inputs, "legnet": legnet_rep, "forceplate": None, "difference": None, "forceplate_source": source,
           "forceplate_reason": None if forces is not None else
           "the recording is of the kinematic robot, which computes no forces: no force-plate fit to compare with"}
    if forces is not None:
        from firmware_sim.forceplate import sample_plate

        from legnet.analysis.slip import start_height

        t_w, fz, fy, speed, plate_params, z_w = forces
        plate = sample_plate(t_w, fz, fy, plate_params, seed=cfg.run.seed)
        neutral = start_height(t_w, z_w, plate, cycle) if neutral_height_m is None else neutral_height_m
        fp_analysis = slipfit.analyze_running(plate.fz_n, plate.fy_n, plate.rate_hz, mass, cycle, speed, neutral,
                                              require_running=False)
        fp_rep = report(fp_analysis, {"rate_hz": plate.rate_hz, "forward_speed_mps": speed,
                                      "neutral_height_m": neutral})
        out["forceplate"] = fp_rep
        a, b = legnet_rep["table1"], fp_rep["table1"]
        out["difference"] = {"kappa_N_per_m": a["kappa_N_per_m"][0] - b["kappa_N_per_m"][0],
                             "q_r0_m": a["q_r0_m"][0] - b["q_r0_m"][0],
                             "L2_avg_percent": a["L2"]["avg"][0] - b["L2"]["avg"][0]}
    out["warnings"] = [f"LegNet fit: {w}" for w in legnet_rep["warnings"]] + (
        [f"force-plate fit: {w}" for w in out["forceplate"]["warnings"]] if out["forceplate"] else [])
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
