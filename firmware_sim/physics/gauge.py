"""The leg's sensor chain as physics: gauge microstrain from the compliant member's load, and the hip encoders.

The gauge (LegNet seed section 2: on the rear compliant member, ~1000 microstrain peak in a walk)
-------------------------------------------------------------------------------------------------
A strain gauge reads the member's elastic deformation, not the damper force (background.md#mujoco "Ground truth pitfalls"):
here the elastic bending moment of the knee spring, M = -k_theta phi (N m; phi the knee angle, negative under load).
- Material hysteresis (creep of the composite and the adhesive): a fraction beta (``strain_creep_fraction``) of the
  strain follows M through a first-order lag of ``strain_creep_time_s``: M_g = (1 - beta) M + beta lag(M), so
  loading and unloading read differently and the loop widens with speed.
- Mild nonlinearity: sigma = c M_g (1 + a M_g) (``strain_per_moment_ue_per_nm``, ``strain_nonlinearity_per_nm``).
- Per-leg manufacturing spread (``LegSpread``, drawn once per build from ``build_seed``): the gauge's gain factor
  (placement, gauge factor), and the slave's analogue front end and ADC gain and offset, all folded into what the
  ADC model of firmware_sim/adc.py converts: strain_seen = g_adc (g_gauge sigma + noise) + offset. The slave's
  registers (ADC_GAIN, ADC_OFFSET) stay at their power-up values: the spread is what a host cannot read from them.
- Gauge noise: white, ``gauge_noise_ue_rms`` per step (the ADC model adds its own conversion noise), drawn in fixed
  blocks of steps from the run seed, so the stream does not depend on when it is asked for.

The hip encoders (background.md#rhex: 2000 counts per motor revolution, gear 33.0625)
--------------------------------------------------------------------------
The motor shaft turns G times the hip; its encoder counts floor(G (theta + e_i) cpr / 2 pi), with e_i the per-leg
error of the index (``hip_zero_error_rad_rms``). The host's hip angle is counts 2 pi / (G cpr): a 95 urad quantum by
default. A reading is taken every step; the stream joined at a sampling instant t carries the newest reading taken
at or before t - ``encoder_latency_s`` (world.py).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from firmware_sim.robot import NUM_LEGS

from .params import PhysicsParams

NOISE_BLOCK_STEPS = 1024


class LegSpread(NamedTuple):
    """One build's per-leg deviations from nominal (each (6,))."""

    gauge_gain: np.ndarray  # multiplies the gauge's strain
    adc_gain: np.ndarray  # multiplies what the front end passes to the ADC
    adc_offset_ue: np.ndarray  # added at the ADC input, in nominal microstrain
    hip_zero_rad: np.ndarray  # encoder index error

    @classmethod
    def draw(cls, physics: PhysicsParams) -> LegSpread:
        rng = np.random.default_rng([physics.build_seed, 0x5EED])
        return cls(1.0 + physics.gauge_gain_spread * rng.standard_normal(NUM_LEGS),
                   1.0 + physics.adc_gain_spread * rng.standard_normal(NUM_LEGS),
                   physics.adc_offset_spread_ue * rng.standard_normal(NUM_LEGS),
                   physics.hip_zero_error_rad_rms * rng.standard_normal(NUM_LEGS))


class GaugeChain:
    """Knee angles, one step at a time -> the six chains' outputs (nominal microstrain at the ADC input). Scalar
    Python: it runs once per world step (1 kHz) on six numbers."""

    def __init__(self, physics: PhysicsParams, spread: LegSpread, seed: int) -> None:
        self.k = physics.knee_stiffness_nm_per_rad
        self.c = physics.strain_per_moment_ue_per_nm
        self.a = physics.strain_nonlinearity_per_nm
        self.beta = physics.strain_creep_fraction
        self.noise_rms = physics.gauge_noise_ue_rms
        self.gain = (spread.gauge_gain * spread.adc_gain).tolist()
        self.noise_gain = spread.adc_gain.tolist()
        self.offset = spread.adc_offset_ue.tolist()
        self._alpha = 1.0 - math.exp(-physics.timestep_s / physics.strain_creep_time_s)  # first-order lag per step
        self._lag: list[float] | None = None
        self._seed = seed
        self._step = 0
        self._noise: list = []

    def moment_nm(self, knee_angle_rad):
        """Elastic moment of the knee spring (N m; positive when the toe is pushed up towards the hip)."""
        return -self.k * np.asarray(knee_angle_rad, dtype=float)

    def static_strain_ue(self, moment_nm):
        """The gauge's reading of a moment held long enough for the creep to settle, before spread and noise."""
        m = np.asarray(moment_nm, dtype=float)
        return self.c * m * (1.0 + self.a * m)

    def step(self, knee_angle_rad: list[float]) -> list[float]:
        """The six outputs of the next step, from its six knee angles (rad)."""
        k = self._step
        r = k % NOISE_BLOCK_STEPS
        if r == 0:  # noise in fixed blocks of steps: the stream does not depend on how it is queried
            rng = np.random.default_rng([self._seed, 0x6A06E, k // NOISE_BLOCK_STEPS])
            self._noise = rng.normal(0.0, self.noise_rms, (NOISE_BLOCK_STEPS, NUM_LEGS)).tolist()
        self._step = k + 1
        noise = self._noise[r]
        kk, c, a, beta, alpha = self.k, self.c, self.a, self.beta, self._alpha
        moments = [-kk * phi for phi in knee_angle_rad]
        lag = self._lag
        if lag is None:
            lag = self._lag = list(moments)  # start settled
        out = []
        for i in range(NUM_LEGS):
            m = moments[i]
            lag[i] += alpha * (m - lag[i])
            mg = m + beta * (lag[i] - m)
            out.append(self.gain[i] * (c * mg * (1.0 + a * mg)) + self.noise_gain[i] * noise[i] + self.offset[i])
        return out


class HipEncoders:
    """True hip angles (..., 6) -> the encoders' quantised angles, unwrapped."""

    def __init__(self, physics: PhysicsParams, spread: LegSpread) -> None:
        self.counts_per_rad = physics.gear_ratio * physics.encoder_counts_per_rev / (2.0 * math.pi)
        self.zero = spread.hip_zero_rad

        self._zero = self.zero.tolist()

    def read(self, hip_angle_rad):
        """Quantised readings of true hip angles (rad; (..., 6) array)."""
        return np.floor((np.asarray(hip_angle_rad) + self.zero) * self.counts_per_rad) / self.counts_per_rad

    def read_list(self, hip_angle_rad: list[float]) -> list[float]:
        """``read`` for six plain floats (the per-step path)."""
        cpr, floor = self.counts_per_rad, math.floor
        return [floor((th + z) * cpr) / cpr for th, z in zip(hip_angle_rad, self._zero)]
