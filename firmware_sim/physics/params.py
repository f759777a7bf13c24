"""Parameters of the MuJoCo RHex that are not the kinematic robot's (``[physics]`` in the config; docs/config.md).

The gait (cycle time, duty factor, sweep, leg offset), the hips, the body mass and the rest leg length are the
``[robot]`` section's ``RobotParams`` (firmware_sim/robot.py), shared by both robots. Everything here is physics the
kinematic robot does not have: the compliant leg, the motors, the contacts, the terrain, the gauge and the encoders.
Every default says where it comes from (background.md#rhex, background.md#mujoco, the LegNet seed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

TERRAINS = ("flat", "tilted", "bumps")


@dataclass(frozen=True)
class PhysicsParams:
    # --- simulation (background.md#mujoco "Integrator and timestep": discrete at 1 ms; implicitfast chatters) ---
    timestep_s: float = 0.001
    integrator: str = "discrete"
    warmup_s: float = 2.0  # gait run before link time 0 (rounded up to whole cycles), so t = 0 is a steady walk
    # --- body (background.md#rhex: SimSect J about lateral, forward, vertical = 0.0992, 0.0292, 0.117; REP-103 order here) ---
    body_inertia_kg_m2: tuple[float, float, float] = (0.0292, 0.0992, 0.117)
    body_size_m: tuple[float, float, float] = (0.40, 0.20, 0.10)  # background.md#rhex box 0.2 x 0.4 x 0.1 (x forward here)
    # --- compliant 1-DOF leg (background.md#mujoco, "C-leg split at mid-arc") ---
    # The rigid upper arc ends at a spring hinge ("knee") knee_back_m behind and knee_down_m below the hip; a rigid
    # lower link carries the toe at rest length below the hip. The toe moves on a circle about the knee: one degree
    # of freedom that couples l and delta (seed Fig. 4), d(delta)/dl about +5.7 rad/m.
    knee_back_m: float = 0.085
    knee_down_m: float = 0.085
    # k_theta = k_r d^2 = 3700 N/m x 0.085^2 (background.md#mujoco: 3660 N/m radial at small load, 3280 at 30 N; background.md#rhex
    # seed legs 3100-4300 N/m)
    knee_stiffness_nm_per_rad: float = 26.7
    knee_damping_nms_per_rad: float = 1.0  # "strongly damped" (background.md#rhex); background.md#mujoco used 1 N m s/rad
    leg_mass_kg: float = 0.085  # (7.51 - 7.0) / 6 (background.md#mujoco: 7.51 kg in all)
    toe_radius_m: float = 0.01  # a rolling toe: the contact point rolls over the sphere (background.md#mujoco r = 0.01)
    # --- contacts ---
    friction: float = 0.5  # background.md#rhex / seed 4.1: mu = 0.5 for 4-bar legs on card board
    # solref[0], MuJoCo's default. Stiffer contacts chatter at 1 ms: with 0.005 s a toe lost and regained contact
    # 14-32 times per gait cycle (single-step dropouts at touchdown), with 0.02 s 4-9 times; penetration 0.3 mm here
    contact_timeconst_s: float = 0.02
    # --- hip motors (background.md#rhex: RHexLib hardware; background.md#mujoco: kp/kd as hip-level gains) ---
    hip_kp_nm_per_rad: float = 24.0
    hip_kd_nms_per_rad: float = 0.67
    hip_torque_limit_nm: float = 8.0  # background.md#mujoco: clamped to +-8 N m
    hip_armature_kg_m2: float = 0.0012
    gear_ratio: float = 33.0625  # background.md#rhex: 1/33.0625
    motor_kt_nm_per_a: float = 0.0161
    motor_resistance_ohm: float = 1.33
    supply_v: float = 24.0
    # --- hip encoders (background.md#rhex: 2000 counts per motor revolution, through the gear) ---
    encoder_counts_per_rev: int = 2000
    encoder_latency_s: float = 0.001  # the hip stream's value at a sampling instant was read this long before
    hip_zero_error_rad_rms: float = 0.001  # per-leg error of the encoder index (manufacturing spread)
    # --- the gauge (seed section 2: ~1000 microstrain peak in walking; background.md#estimation: a function of the spring) ---
    strain_per_moment_ue_per_nm: float = 280.0  # ~3.5 N m knee moment in a walk -> ~1000 ue (seed section 2)
    strain_nonlinearity_per_nm: float = -0.02  # -2 % per N m: a mildly saturating gauge
    # material hysteresis: the composite member creeps, so a fraction of the strain follows the moment with a lag
    # (loading and unloading read differently; background.md#estimation: "plus material hysteresis")
    strain_creep_fraction: float = 0.05
    strain_creep_time_s: float = 0.05
    gauge_noise_ue_rms: float = 2.0  # gauge + bridge noise before the slave's ADC (which adds its own)
    # per-leg manufacturing spread (relative rms, drawn once per build): gauge gain, amplifier/ADC gain, offset
    gauge_gain_spread: float = 0.05
    adc_gain_spread: float = 0.02
    adc_offset_spread_ue: float = 25.0
    build_seed: int = 1  # the robot's build (spread draw); independent of the run seed
    # --- terrain ---
    terrain: str = "flat"
    slope_rad: float = 0.0  # tilted: ground pitched about the world y axis (uphill along +x for positive slope)
    bump_height_m: float = 0.01  # bumps: largest protrusion of the half-buried spheres
    bump_density_per_m2: float = 20.0
    terrain_seed: int = 0

    RANGES = {
        "timestep_s": (1e-4, 0.005),
        "warmup_s": (0.0, 60.0),
        "knee_back_m": (-0.2, 0.2),
        "knee_down_m": (0.01, 0.2),
        "knee_stiffness_nm_per_rad": (0.5, 1000.0),
        "knee_damping_nms_per_rad": (0.0, 100.0),
        "leg_mass_kg": (0.005, 2.0),
        "toe_radius_m": (0.001, 0.05),
        "friction": (0.05, 3.0),
        "contact_timeconst_s": (0.001, 0.1),
        "hip_kp_nm_per_rad": (0.0, 1000.0),
        "hip_kd_nms_per_rad": (0.0, 100.0),
        "hip_torque_limit_nm": (0.1, 1000.0),
        "hip_armature_kg_m2": (0.0, 1.0),
        "gear_ratio": (1.0, 1000.0),
        "motor_kt_nm_per_a": (1e-4, 10.0),
        "motor_resistance_ohm": (0.01, 100.0),
        "supply_v": (1.0, 1000.0),
        "encoder_counts_per_rev": (1, 10_000_000),
        "encoder_latency_s": (0.0, 0.1),
        "hip_zero_error_rad_rms": (0.0, 0.1),
        "strain_per_moment_ue_per_nm": (1.0, 1e5),
        "strain_nonlinearity_per_nm": (-0.2, 0.2),
        "strain_creep_fraction": (0.0, 0.5),
        "strain_creep_time_s": (1e-4, 10.0),
        "gauge_noise_ue_rms": (0.0, 1000.0),
        "gauge_gain_spread": (0.0, 0.5),
        "adc_gain_spread": (0.0, 0.5),
        "adc_offset_spread_ue": (0.0, 1000.0),
        "build_seed": (0, 2**63 - 1),
        "slope_rad": (-0.3, 0.3),
        "bump_height_m": (0.0, 0.05),
        "bump_density_per_m2": (0.0, 1000.0),
        "terrain_seed": (0, 2**63 - 1),
    }
    CHOICES = {"terrain": TERRAINS, "integrator": ("discrete", "implicitfast", "euler")}

    def __post_init__(self) -> None:
        for name in ("body_inertia_kg_m2", "body_size_m"):
            try:
                value = tuple(float(v) for v in getattr(self, name))
            except TypeError:
                raise ValueError(f"PhysicsParams.{name} must be three positive numbers") from None
            object.__setattr__(self, name, value)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first field outside its allowed range."""
        for name, (lo, hi) in self.RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"PhysicsParams.{name} = {v!r} is outside the allowed range [{lo}, {hi}]")
        for name, choices in self.CHOICES.items():
            if getattr(self, name) not in choices:
                raise ValueError(f"PhysicsParams.{name} = {getattr(self, name)!r}: must be one of {choices}")
        for name in ("body_inertia_kg_m2", "body_size_m"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) and c > 0.0 for c in v):
                raise ValueError(f"PhysicsParams.{name} = {v!r} must be three positive numbers")

    @property
    def radial_stiffness_n_per_m(self) -> float:
        """Small-load radial stiffness of the leg: k_theta / d^2 with d the knee's distance to the toe line."""
        return self.knee_stiffness_nm_per_rad / self.knee_back_m ** 2 if self.knee_back_m else math.inf
