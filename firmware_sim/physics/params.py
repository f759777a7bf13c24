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
    """The ``[physics]`` section: the MuJoCo RHex's physics beyond the shared robot parameters (docs/config.md)."""

    # --- simulation (background.md#mujoco "Integrator and timestep": discrete; implicitfast chatters at 1 ms) ---
    # A toe's first contact step is detected only after it has crossed the surface, so a foot landing at v sinks
    # v h before its contact acts. The seed leg's rolling arc lands gently enough for 1 ms (the jog's deepest landing
    # 2.0 mm, the run's 1.6 mm); the ideal leg's toe sphere lands at ~2 m/s in the jog (3.5 mm at 1 ms, 1.6 mm at
    # 0.5 ms: set 0.0005 for it; docs/estimation.md "The ground")
    timestep_s: float = 0.001
    integrator: str = "discrete"
    # the hip loop (motor model), the truth ring and the gauge run once per control period, MuJoCo steps in between
    # with the torque held (a 1 kHz motor loop; the world's Python cost is per period, not per step)
    control_period_s: float = 0.001
    warmup_s: float = 2.0  # gait run before link time 0 (rounded up to whole cycles), so t = 0 is a steady walk
    # --- body (background.md#rhex: SimSect J about lateral, forward, vertical = 0.0992, 0.0292, 0.117; REP-103 order here) ---
    body_inertia_kg_m2: tuple[float, float, float] = (0.0292, 0.0992, 0.117)
    body_size_m: tuple[float, float, float] = (0.40, 0.20, 0.10)  # background.md#rhex box 0.2 x 0.4 x 0.1 (x forward here)
    # --- the leg (docs/estimation.md "The seed's leg"): "seed" (default) adds to the compliant knee below a torsional
    # compliance at the hip clamp (the seed's "torsional and radial compliance", section 3), the C-leg's rolling arc,
    # gauge temperature drift, a remount between bench and walk and hip assembly errors; "ideal" is the 1-DOF knee
    # leg with a toe sphere and none of these (the world before them, for side-by-side figures) ---
    leg: str = "seed"
    # torsion of the leg in its clamp about the hip axis, in series with the motor (the motor's inertia is
    # hip_armature_kg_m2). No figure is published for the 4-bar leg's clamp; SimSect's hip springs (background.md#rhex, lateral
    # 300 / 400 N m/rad) are the only published hip-spring figures for RHex and set the order
    clamp_stiffness_nm_per_rad: float = 300.0
    clamp_damping_nms_per_rad: float = 0.3  # damping ratio ~0.3 with the leg's ~1e-3 kg m^2 about the hip
    # the C-leg's outer arc near the toe: the semicircle from hip to toe (radius rest length / 2, background.md#mujoco's
    # C-leg) plus the tread (toe_radius_m): the ground contact rolls along it as the leg turns, 0.095 m x the turn
    toe_roll_radius_m: float = 0.095
    hip_position_error_m_rms: float = 0.001  # per axis, per hip (assembly; drawn with build_seed); the host is nominal
    # remount between bench and walk: the clamp preload moves the gauge's zero and gain (no published figure for the
    # seed's legs: 10 ue is under half a 6-bit ADC count, 24 ue)
    remount_offset_ue_rms: float = 10.0
    remount_gain_rms: float = 0.01
    # temperature: a foil gauge's thermal output on a mismatched substrate, a few ue per deg C (gauge makers' thermal
    # output curves; 2 ue/C rms per leg), the leg warming by leg_temperature_rise_c towards its running temperature
    # with leg_temperature_time_s from the world's start (motor heat; the bench is at the reference temperature)
    # where the gauge sits (seed section 2: "on the inside face near the hinge"): this fraction of the way from the
    # knee hinge towards the hip along the upper member. The member's bending moment there is the toe force's moment
    # about that section, (1 - u) M_knee + u M_hip (linear in the section's position), so the reading depends on the
    # direction of the load, not only on the knee's deflection
    gauge_position_from_knee: float = 0.15
    gauge_thermal_ue_per_c_rms: float = 2.0
    leg_temperature_rise_c: float = 10.0
    leg_temperature_time_s: float = 600.0
    # --- compliant knee (background.md#mujoco, "C-leg split at mid-arc") ---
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
    # --- contacts (docs/estimation.md "The ground": why each value) ---
    friction: float = 0.5  # background.md#rhex / seed 4.1: mu = 0.5 for 4-bar legs on card board
    # solref (time constant, damping ratio): the stiffest MuJoCo allows at the 1 ms step (time constant 2 h),
    # critically damped; with contact_solimp a floor that carries the robot on ~0.5 mm and stops a landing foot
    # within ~2 mm
    contact_timeconst_s: float = 0.002
    contact_dampratio: float = 1.0
    # solimp (d0, d_width, width): the impedance rises from 0.01 at first touch to 0.99 at 1 mm, so the force of a
    # contact grows from zero with its depth, like an elastic floor. MuJoCo's default (0.9, 0.95, 1 mm) carries the
    # full load at zero depth: a sliding toe that the body lifts by 0.05 mm drops its whole load in one step and lands
    # again (5-9 contact runs per stance at 0.02 s, 14-32 at 0.005 s)
    contact_solimp: tuple[float, float, float] = (0.01, 0.99, 0.001)
    # elliptic friction cones: MuJoCo's pyramidal cone lifts a sliding toe out of the ground (with it the stiff
    # contacts above chattered 20-30 times per stance)
    cone: str = "elliptic"
    impratio: float = 1.0  # frictional-to-normal impedance (elliptic cones); 10 changed slip by < 1 mm per stance
    noslip_iterations: int = 0  # MuJoCo's no-slip pass: removes soft-friction creep (mu 3: 12 -> 2.5 mm per stance)
    # --- hip motors (background.md#rhex: RHexLib hardware; background.md#mujoco: kp/kd as hip-level gains) ---
    # cubic smoothing of the clock's two switches over this fraction of a cycle; 0: the bare piecewise-linear clock.
    # RHexLib's walk uses 0.11 (background.md#rhex: WALK_SMOOTH_DFLT, cubic), and so does the `run` gait (gaits.py);
    # the other gaits' clocks were measured bare (with 0.11 the jog's tripods land leg by leg: docs/slip.md)
    clock_smoothing: float = 0.0
    hip_kp_nm_per_rad: float = 24.0
    hip_kd_nms_per_rad: float = 0.67
    hip_torque_limit_nm: float = 8.0  # background.md#mujoco: clamped to +-8 N m
    hip_armature_kg_m2: float = 0.0012
    gear_ratio: float = 33.0625  # background.md#rhex: 1/33.0625
    motor_kt_nm_per_a: float = 0.0161
    motor_resistance_ohm: float = 1.33
    # the motor drive's voltage drop per amp (background.md#rhex: RHexLib's McGill DRIVE_DROP 0.75 V/A): in series with
    # the armature, so the hip's stall torque at 24 V is G Kt 24 / (1.33 + 0.75) = 6.2 N m, not 9.6
    drive_drop_v_per_a: float = 0.75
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
    # --- a foam mat on the floor (the SLIP seed's running trials, 3.2 and 3.4.2: the force plates "covered with an
    # elastic foam mat to reduce slippage"; it publishes no stiffness: docs/slip.md "The foam mat"). Each toe presses
    # its own patch of mat (foam is compliant locally): a light plate on a vertical spring and damper under each toe,
    # touched by that toe alone, with mat_stiffness_n_per_m and mat_damping_ns_per_m per toe. 0: no mat (the toes
    # touch the floor); flat terrain only ---
    mat_stiffness_n_per_m: float = 0.0
    mat_damping_ns_per_m: float = 0.0
    # --- terrain ---
    terrain: str = "flat"
    slope_rad: float = 0.0  # tilted: ground pitched about the world y axis (uphill along +x for positive slope)
    bump_height_m: float = 0.01  # bumps: largest protrusion of the half-buried spheres
    bump_density_per_m2: float = 20.0
    terrain_seed: int = 0

    RANGES = {
        "timestep_s": (1e-4, 0.005),
        "warmup_s": (0.0, 60.0),
        "control_period_s": (1e-4, 0.01),
        "clamp_stiffness_nm_per_rad": (1.0, 1e5),
        "clamp_damping_nms_per_rad": (0.0, 100.0),
        "toe_roll_radius_m": (0.001, 0.2),
        "hip_position_error_m_rms": (0.0, 0.01),
        "remount_offset_ue_rms": (0.0, 1000.0),
        "remount_gain_rms": (0.0, 0.5),
        "gauge_position_from_knee": (0.0, 1.0),
        "gauge_thermal_ue_per_c_rms": (0.0, 100.0),
        "leg_temperature_rise_c": (0.0, 100.0),
        "leg_temperature_time_s": (1.0, 1e5),
        "knee_back_m": (-0.2, 0.2),
        "knee_down_m": (0.01, 0.2),
        "knee_stiffness_nm_per_rad": (0.5, 1000.0),
        "knee_damping_nms_per_rad": (0.0, 100.0),
        "leg_mass_kg": (0.005, 2.0),
        "toe_radius_m": (0.001, 0.05),
        "friction": (0.05, 3.0),
        "contact_timeconst_s": (0.001, 0.1),
        "contact_dampratio": (0.1, 10.0),
        "impratio": (1.0, 1000.0),
        "noslip_iterations": (0, 1000),
        "hip_kp_nm_per_rad": (0.0, 1000.0),
        "hip_kd_nms_per_rad": (0.0, 100.0),
        "hip_torque_limit_nm": (0.1, 1000.0),
        "drive_drop_v_per_a": (0.0, 10.0),
        "clock_smoothing": (0.0, 0.5),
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
        "mat_stiffness_n_per_m": (0.0, 1e7),
        "mat_damping_ns_per_m": (0.0, 1e5),
        "slope_rad": (-0.3, 0.3),
        "bump_height_m": (0.0, 0.05),
        "bump_density_per_m2": (0.0, 1000.0),
        "terrain_seed": (0, 2**63 - 1),
    }
    CHOICES = {"leg": ("seed", "ideal"), "cone": ("pyramidal", "elliptic"), "terrain": TERRAINS, "integrator": ("discrete", "implicitfast", "euler")}

    def __post_init__(self) -> None:
        for name in ("body_inertia_kg_m2", "body_size_m", "contact_solimp"):
            try:
                value = tuple(float(v) for v in getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"PhysicsParams.{name} must be three numbers") from None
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
        d0, dw, width = self.contact_solimp if len(self.contact_solimp) == 3 else (math.nan,) * 3
        if self.seed_leg and self.toe_roll_radius_m < self.toe_radius_m:
            raise ValueError(f"PhysicsParams.toe_roll_radius_m = {self.toe_roll_radius_m!r} must be at least "
                             f"toe_radius_m = {self.toe_radius_m!r}")
        if self.mat_stiffness_n_per_m and self.terrain != "flat":
            raise ValueError(f"PhysicsParams.mat_stiffness_n_per_m = {self.mat_stiffness_n_per_m!r}: the foam mat "
                             f"lies on flat ground, not terrain = {self.terrain!r}")
        if not (0.0001 <= d0 <= dw <= 0.9999 and 1e-5 <= width <= 0.05):
            raise ValueError(f"PhysicsParams.contact_solimp = {self.contact_solimp!r} must be (d0, d_width, width) with "
                             "0.0001 <= d0 <= d_width <= 0.9999 and width in [1e-05, 0.05] m")

    @property
    def mat(self) -> bool:
        """Whether the toes stand on the foam mat (mat_stiffness_n_per_m > 0)."""
        return self.mat_stiffness_n_per_m > 0.0

    @property
    def seed_leg(self) -> bool:
        return self.leg == "seed"

    def toe_centre_length_m(self, rest_length_m: float) -> float:
        """Hip to the toe sphere's centre at rest: the rest length reaches the ground (SimSect's touchdown leg length
        q_rt 0.17 m is hip to contact, background.md#rhex), so the seed leg's toe centre sits one toe radius short of
        it; the ideal leg keeps its centre at the rest length (the world before, for side-by-side figures)."""
        return rest_length_m - self.toe_radius_m if self.seed_leg else rest_length_m

    @property
    def foot_radius_m(self) -> float:
        """Radius of the surface that meets the ground: the C-leg's arc (seed leg) or the toe sphere (ideal)."""
        return max(self.toe_roll_radius_m, self.toe_radius_m) if self.seed_leg else self.toe_radius_m

    @property
    def radial_stiffness_n_per_m(self) -> float:
        """Small-load radial stiffness of the leg: k_theta / d^2 with d the knee's distance to the toe line."""
        return self.knee_stiffness_nm_per_rad / self.knee_back_m ** 2 if self.knee_back_m else math.inf
