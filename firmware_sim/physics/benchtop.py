"""The virtual benchtop on the MuJoCo leg (LegNet seed section 4.1, Fig. 4): what the host's calibration is fitted to.

The rig clamps the leg at hip angle 0 (the MJCF of model.py with ``bench=True``: the same legs, the same knee spring and
damping, the same gauge chain with this build's per-leg spread) and an operator pushes the toe by hand. Here the hand is
a force on the toe sphere's centre in the leg plane, F = (F_s forward, F_n up towards the hip), ramped over strokes and
applied through ``mj_applyFT`` while MuJoCo steps the leg; the leg settles wherever its knee spring balances the moment
of F about the knee, so the toe stays on its one-dimensional circle (a 1-DOF leg: a force across the locus is carried
by the structure). Strokes:
- ``strokes`` press-and-release strokes, each ``min..max_samples_per_stroke`` samples at ``sample_rate_hz``, the
  magnitude following F_j sin^2(pi s) (samples crowd near rest and at the turning point: uneven, as the seed's);
- the direction of each stroke: shear ratio F_s / F_n drawn in [``shear_ratio_lo``, ``shear_ratio_hi``], about half of
  them beyond the friction cone mu = 0.5 (configurations where a toe on the ground would slip, which the seed's filter
  drops), and a ``pull_fraction`` of the strokes pulling the toe away from the hip (F_n < 0);
- hand tremor: white noise on the force.
The rig records the strain (the leg's own analogue chain, logged at bench resolution: no 6-bit quantisation), the toe's
(l, delta) from its encoders (the toe sphere centre in the clamp frame, with noise) and the force (with noise). It does
NOT record what the host must never know: the gauge gain, the ADC gain or offset. It writes firmware_sim/benchtop.py's
CSV (``write_csv``; columns leg, time_s, strain_ue, length_m, deflection_rad, force_normal_n, force_shear_n).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from firmware_sim.benchtop import BenchtopData
from firmware_sim.robot import NUM_LEGS, RobotParams

from .gauge import GaugeChain, LegSpread
from .model import build_mjcf
from .params import PhysicsParams


@dataclass(frozen=True)
class MujocoBenchParams:
    strokes: int = 40
    min_samples_per_stroke: int = 40
    max_samples_per_stroke: int = 160
    sample_rate_hz: float = 50.0
    timestep_s: float = 0.002  # the bench is quasi-static: 2 ms steps of the discrete integrator (background.md#mujoco)
    max_force_n: float = 45.0  # past the walks' peak toe force (~37 N); the jog's peaks go beyond (stated in docs)
    min_force_n: float = 3.0
    pull_fraction: float = 0.12
    max_pull_n: float = 15.0
    shear_ratio_lo: float = -1.0
    shear_ratio_hi: float = 1.0
    tremor_n_rms: float = 0.3
    length_noise_m_rms: float = 0.00005
    deflection_noise_rad_rms: float = 0.001
    force_noise_n_rms: float = 0.05
    strain_noise_ue_rms: float = 1.0  # the bench logger, on top of the gauge's own noise

    def validate(self) -> None:
        if not (1 <= self.strokes <= 100_000):
            raise ValueError(f"MujocoBenchParams.strokes = {self.strokes!r} must be in 1..100000")
        if not (2 <= self.min_samples_per_stroke <= self.max_samples_per_stroke <= 100_000):
            raise ValueError("MujocoBenchParams: need 2 <= min_samples_per_stroke <= max_samples_per_stroke")
        for name in ("sample_rate_hz", "timestep_s", "max_force_n", "min_force_n", "max_pull_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"MujocoBenchParams.{name} = {v!r} must be positive")
        if self.timestep_s * self.sample_rate_hz > 0.5:
            raise ValueError("MujocoBenchParams: need at least two steps per sample")


def run_mujoco_benchtop(robot: RobotParams = RobotParams(), physics: PhysicsParams = PhysicsParams(),
                        legs=range(NUM_LEGS), params: MujocoBenchParams = MujocoBenchParams(),
                        seed: int = 0) -> BenchtopData:
    """Bench sessions of ``legs`` (all clamped at once, each with its own strokes from ``seed``), concatenated."""
    params.validate()
    legs = [int(leg) for leg in legs]
    if not legs or any(not 0 <= leg < NUM_LEGS for leg in legs):
        raise ValueError(f"legs {legs!r} must be a non-empty set of 0..{NUM_LEGS - 1}")
    bench_physics = PhysicsParams(**{**physics.__dict__, "timestep_s": params.timestep_s, "warmup_s": 0.0})
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot, bench_physics, bench=True))
    data = mujoco.MjData(model)
    name = mujoco.mj_name2id
    knee_q = [int(model.jnt_qposadr[name(model, mujoco.mjtObj.mjOBJ_JOINT, f"knee{i}")]) for i in range(NUM_LEGS)]
    clamp_q = ([int(model.jnt_qposadr[name(model, mujoco.mjtObj.mjOBJ_JOINT, f"clamp{i}")]) for i in range(NUM_LEGS)]
               if physics.seed_leg else None)
    shin = [name(model, mujoco.mjtObj.mjOBJ_BODY, f"shin{i}") for i in range(NUM_LEGS)]
    toe = [name(model, mujoco.mjtObj.mjOBJ_SITE, f"toe{i}") for i in range(NUM_LEGS)]
    hip = [name(model, mujoco.mjtObj.mjOBJ_SITE, f"hip{i}") for i in range(NUM_LEGS)]
    gauge = GaugeChain(bench_physics, LegSpread.draw(physics), seed)  # this build's chains, the bench's noise

    rng = np.random.default_rng([seed, 0xBE7C])
    plans = {}
    for leg in legs:  # force plan per leg: (M, 2) F_s, F_n at the sample instants
        n = params.strokes
        lengths = rng.integers(params.min_samples_per_stroke, params.max_samples_per_stroke + 1, n)
        pulls = rng.random(n) < params.pull_fraction
        peak = np.where(pulls, -rng.uniform(params.min_force_n, params.max_pull_n, n),
                        rng.uniform(params.min_force_n, params.max_force_n, n))
        ratio = rng.uniform(params.shear_ratio_lo, params.shear_ratio_hi, n)
        stroke = np.repeat(np.arange(n), lengths)
        first = np.r_[0, np.cumsum(lengths)[:-1]]
        s = (np.arange(stroke.size) - first[stroke]) / (lengths[stroke] - 1.0)
        f_n = peak[stroke] * np.sin(np.pi * s) ** 2
        f_s = ratio[stroke] * np.abs(f_n)
        tremor = rng.normal(0.0, params.tremor_n_rms, (stroke.size, 2))
        plans[leg] = np.stack([f_s, f_n], axis=-1) + tremor
    m_samples = max(p.shape[0] for p in plans.values())
    steps_per_sample = max(1, round(1.0 / (params.sample_rate_hz * params.timestep_s)))
    out = {leg: [] for leg in legs}
    force = np.zeros(3)
    torque = np.zeros(3)
    for k in range(m_samples):
        for _ in range(steps_per_sample):  # hold the sample's force while the leg settles (quasi-static)
            data.qfrc_applied[:] = 0.0
            for leg in legs:
                plan = plans[leg]
                if k < plan.shape[0]:
                    force[0], force[2] = plan[k]
                    mujoco.mj_applyFT(model, data, force, torque, data.site_xpos[toe[leg]], shin[leg],
                                      data.qfrc_applied)
            strain = gauge.step([float(data.qpos[j]) for j in knee_q],
                                None if clamp_q is None else [float(data.qpos[j]) for j in clamp_q])
            mujoco.mj_step(model, data)
        mujoco.mj_kinematics(model, data)
        for leg in legs:
            if k < plans[leg].shape[0]:
                v = data.site_xpos[toe[leg]] - data.site_xpos[hip[leg]]  # clamp frame = world here (body level)
                out[leg].append((k / params.sample_rate_hz, strain[leg], math.hypot(v[0], v[2]),
                                 math.atan2(-v[0], -v[2]), plans[leg][k][1], plans[leg][k][0]))
    cols = []
    for leg in legs:
        a = np.array(out[leg])
        m = a.shape[0]
        cols.append(BenchtopData(
            leg=np.full(m, leg, dtype=int), time_s=a[:, 0],
            strain_ue=a[:, 1] + rng.normal(0.0, params.strain_noise_ue_rms, m),
            length_m=a[:, 2] + rng.normal(0.0, params.length_noise_m_rms, m),
            deflection_rad=a[:, 3] + rng.normal(0.0, params.deflection_noise_rad_rms, m),
            force_normal_n=a[:, 4] + rng.normal(0.0, params.force_noise_n_rms, m),
            force_shear_n=a[:, 5] + rng.normal(0.0, params.force_noise_n_rms, m),
            compression_m=physics.toe_centre_length_m(robot.rest_length_m) - a[:, 2], perpendicular_m=np.zeros(m)))
    return BenchtopData(*(np.concatenate(c) for c in zip(*cols)))
