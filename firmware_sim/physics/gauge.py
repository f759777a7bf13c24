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
    thermal_ue_per_c: np.ndarray  # the gauge's thermal output (seed leg; zero on the ideal leg)

    @classmethod
    def draw(cls, physics: PhysicsParams) -> LegSpread:
        """The build as the bench meets it (the legs as first mounted, at the reference temperature)."""
        rng = np.random.default_rng([physics.build_seed, 0x5EED])
        spread = (1.0 + physics.gauge_gain_spread * rng.standard_normal(NUM_LEGS),
                  1.0 + physics.adc_gain_spread * rng.standard_normal(NUM_LEGS),
                  physics.adc_offset_spread_ue * rng.standard_normal(NUM_LEGS),
                  physics.hip_zero_error_rad_rms * rng.standard_normal(NUM_LEGS))
        thermal = np.random.default_rng([physics.build_seed, 0x7E3]).standard_normal(NUM_LEGS)
        return cls(*spread, physics.gauge_thermal_ue_per_c_rms * thermal if physics.seed_leg else np.zeros(NUM_LEGS))

    def remounted(self, physics: PhysicsParams) -> LegSpread:
        """The legs after the remount between bench and walk (seed leg): the clamp's preload moves each gauge's zero
        (``remount_offset_ue_rms``) and gain (``remount_gain_rms``). The ideal leg is unchanged."""
        if not physics.seed_leg:
            return self
        rng = np.random.default_rng([physics.build_seed, 0x4E3])
        gain = 1.0 + physics.remount_gain_rms * rng.standard_normal(NUM_LEGS)
        offset = physics.remount_offset_ue_rms * rng.standard_normal(NUM_LEGS)
        return self._replace(gauge_gain=self.gauge_gain * gain, adc_offset_ue=self.adc_offset_ue + self.adc_gain * offset)


class GaugeChain:
    """Knee angles, one step at a time -> the six chains' outputs (nominal microstrain at the ADC input). Scalar
    Python: it runs once per world step (1 kHz) on six numbers."""

    def __init__(self, physics: PhysicsParams, spread: LegSpread, seed: int, step_s: float | None = None,
                 warming: bool = False) -> None:
        self.k = physics.knee_stiffness_nm_per_rad
        # the gauge's section (seed leg): its moment mixes the knee's and the clamp's elastic moments
        self.u = physics.gauge_position_from_knee if physics.seed_leg else 0.0
        self.k_clamp = physics.clamp_stiffness_nm_per_rad
        self.c = physics.strain_per_moment_ue_per_nm
        self.a = physics.strain_nonlinearity_per_nm
        self.beta = physics.strain_creep_fraction
        self.noise_rms = physics.gauge_noise_ue_rms
        self.gain = (spread.gauge_gain * spread.adc_gain).tolist()
        self.noise_gain = spread.adc_gain.tolist()
        self.offset = spread.adc_offset_ue.tolist()
        step_s = physics.timestep_s if step_s is None else step_s  # the interval between step() calls
        self._alpha = 1.0 - math.exp(-step_s / physics.strain_creep_time_s)  # first-order lag per step
        # temperature (``warming``: the walking robot; the bench stays at the reference): the leg warms by
        # rise (1 - exp(-t / tau)) from the first step; the zero moves by the gauge's thermal output times that
        self._thermal = (spread.thermal_ue_per_c * spread.adc_gain).tolist() if warming else None
        self._rise = physics.leg_temperature_rise_c
        self._warm_decay = math.exp(-step_s / physics.leg_temperature_time_s)
        self._cold = 1.0  # exp(-t / tau) at the current step
        self._lag: list[float] | None = None
        self._seed = seed
        self._step = 0
        self._noise: list = []
        self._noise_block = None  # (block number, (NOISE_BLOCK_STEPS, 6) noise) for ``block``

    def moment_nm(self, knee_angle_rad, clamp_angle_rad=0.0):
        """Bending moment at the gauge's section (N m; positive when the toe is pushed up towards the hip): the knee
        spring's elastic moment on the ideal leg, (1 - u) M_knee + u M_hip on the seed leg."""
        knee = -self.k * np.asarray(knee_angle_rad, dtype=float)
        return (1.0 - self.u) * knee - self.u * self.k_clamp * np.asarray(clamp_angle_rad, dtype=float)

    def static_strain_ue(self, moment_nm):
        """The gauge's reading of a moment held long enough for the creep to settle, before spread and noise."""
        m = np.asarray(moment_nm, dtype=float)
        return self.c * m * (1.0 + self.a * m)

    def step(self, knee_angle_rad: list[float], clamp_angle_rad: list[float] | None = None) -> list[float]:
        """The six outputs of the next step, from its six knee angles and (seed leg) clamp torsion angles (rad)."""
        k = self._step
        r = k % NOISE_BLOCK_STEPS
        if r == 0:  # noise in fixed blocks of steps: the stream does not depend on how it is queried
            rng = np.random.default_rng([self._seed, 0x6A06E, k // NOISE_BLOCK_STEPS])
            self._noise = rng.normal(0.0, self.noise_rms, (NOISE_BLOCK_STEPS, NUM_LEGS)).tolist()
        self._step = k + 1
        noise = self._noise[r]
        kk, c, a, beta, alpha = self.k, self.c, self.a, self.beta, self._alpha
        if clamp_angle_rad is None or not self.u:
            moments = [-kk * phi for phi in knee_angle_rad]
        else:  # the bending moment at the gauge's section: (1 - u) M_knee + u M_hip
            u, kc = self.u, self.k_clamp
            moments = [-(1.0 - u) * kk * phi - u * kc * psi for phi, psi in zip(knee_angle_rad, clamp_angle_rad)]
        lag = self._lag
        if lag is None:
            lag = self._lag = list(moments)  # start settled
        out = []
        for i in range(NUM_LEGS):
            m = moments[i]
            lag[i] += alpha * (m - lag[i])
            mg = m + beta * (lag[i] - m)
            out.append(self.gain[i] * (c * mg * (1.0 + a * mg)) + self.noise_gain[i] * noise[i] + self.offset[i])
        if self._thermal is not None:
            warm = self._rise * (1.0 - self._cold)
            self._cold *= self._warm_decay
            out = [v + th * warm for v, th in zip(out, self._thermal)]
        return out


    def block(self, knee_angle_rad: np.ndarray, clamp_angle_rad: np.ndarray | None = None) -> np.ndarray:
        """``step`` for B steps at once ((B, 6) angles -> (B, 6) outputs), the same chain and state (the world feeds
        its ring in blocks: numpy per block, not Python per step)."""
        phi = np.asarray(knee_angle_rad, dtype=float)
        b = phi.shape[0]
        if b == 0:
            return np.zeros((0, NUM_LEGS))
        if clamp_angle_rad is None or not self.u:
            moments = -self.k * phi
        else:
            moments = -(1.0 - self.u) * self.k * phi - self.u * self.k_clamp * np.asarray(clamp_angle_rad, dtype=float)
        k0 = self._step
        rows = np.arange(k0, k0 + b)
        noise = np.empty((b, NUM_LEGS))
        for blk in np.unique(rows // NOISE_BLOCK_STEPS):  # the fixed blocks of ``step`` (one chain uses one of the two)
            sel = rows // NOISE_BLOCK_STEPS == blk
            if self._noise_block is None or self._noise_block[0] != blk:
                rng = np.random.default_rng([self._seed, 0x6A06E, int(blk)])
                self._noise_block = (blk, rng.normal(0.0, self.noise_rms, (NOISE_BLOCK_STEPS, NUM_LEGS)))
            noise[sel] = self._noise_block[1][rows[sel] % NOISE_BLOCK_STEPS]
        self._step = k0 + b
        if self._lag is None:
            self._lag = moments[0].tolist()  # start settled
        alpha = self._alpha
        state = self._lag
        lag_rows = []
        for row in moments.tolist():  # the first-order lag, row by row on plain floats (cheaper than any import)
            state = [y + alpha * (m - y) for y, m in zip(state, row)]
            lag_rows.append(state)
        lag = np.array(lag_rows)
        self._lag = state
        mg = moments + self.beta * (lag - moments)
        out = (np.asarray(self.gain) * (self.c * mg * (1.0 + self.a * mg)) + np.asarray(self.noise_gain) * noise
               + np.asarray(self.offset))
        if self._thermal is not None:
            cold = self._cold * self._warm_decay ** np.arange(b)
            out += np.asarray(self._thermal) * (self._rise * (1.0 - cold))[:, None]
            self._cold = float(cold[-1] * self._warm_decay)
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
