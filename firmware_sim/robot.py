"""The virtual RHex: a kinematic ground-truth model of body pose, hip angles and leg strain.

This module makes the truth that every LegNet estimator is later scored against, so it shares no code with
them (docs/decisions.md#the-ground-truth-shares-no-code-with-the-estimators): it prescribes the body pose in the world, drives the hips with the Buehler clock and finds
each leg's compression by putting the toe on the ground plane, all in the world frame. It imports only
numpy and the standard library.

Conventions
-----------
- Time: the vectorised functions take ``t_s``, float seconds since run start (arrays of any length N).
  The sampler and the strain sources take ``t_ns``, integer link-time nanoseconds since run start.
  t = 0 is the touchdown (start of stance) of tripod A.
- Legs 0..5: 0 LF (left front), 1 LM, 2 LR, 3 RF, 4 RM, 5 RR. Tripod A = {0, 2, 4} (LF, LR, RM),
  tripod B = {1, 3, 5} (LM, RF, RR); B runs half a cycle behind A.
- Body frame REP-103: x forward, y left, z up; origin at the hip plane. Hip positions are a parameter;
  the defaults are background.md#rhex's SimSect hips (there y forward) rotated into this frame.
- World frame: z up, flat ground z = 0. Orientation R = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic Z-Y'-X'',
  scipy ``Rotation.from_euler("ZYX", [yaw, pitch, roll])``); a world vector is R @ body vector.
  Positive roll lifts the left side, positive pitch lowers the nose.
- Hip angle theta (rad) about the body's lateral axis: 0 = leg straight down, increasing in the direction the
  legs recirculate when walking forward (the toe moves backward in stance). Undeflected toe direction in the
  body frame u(theta) = (-sin theta, 0, -cos theta); reported wrapped to (-pi, pi].
- Leg configuration (LegNet seed, section 3): polar coordinates of the toe in the hip clamp frame, effective
  length l (m) and deflection delta (rad, same sense as theta): toe_body = hip + l * u(theta + delta).
- The 4-bar leg is one degree of freedom (seed section 3 and Fig. 4; background.md#estimation): a compression x >= 0 (m)
  gives l = l0 - x and delta = k_delta x + k_delta2 x^2, a thin 1-D locus. The gauge reads
  sigma = k_sigma x (1 + a_nl x) microstrain, noise-free (the slave ADC model adds noise).

The gait (Buehler clock, background.md#rhex)
---------------------------------
Each tripod's hip angle is piecewise linear in the cycle phase u in [0, 1): during stance (u < duty) it sweeps
slowly from phi_0 - phi_s/2 to phi_0 + phi_s/2; during swing it turns the remaining 2 pi - phi_s in the same
direction, so the legs recirculate without reversing. The per-leg swing time is the RHexLib "flight time"
t_f = (1 - duty) t_c: with the RHexLib walk 0.53 s x (1 - 0.6226) = 0.200 s, the SLIP seed's 0.2 s, and the
SLIP seed notes that t_f < t_c / 2 (duty > 0.5) means double support.

Body motion and compression: a kinematic model, not dynamics
------------------------------------------------------------
The body pose is prescribed: speed v along the heading, yaw = yaw_0 + yaw_rate t, height
h(t) = h_0 + A_h cos(4 pi s / t_c), roll = A_r sin(2 pi s / t_c + phase_r), pitch = A_p sin(4 pi s / t_c +
phase_p), with s = t - duty t_c / 2 the time since tripod A's mid-stance: the body is highest at every
mid-stance, rolls once per cycle (A stands on two left legs, B on two right legs) and pitches and bobs once
per tripod step. With the default phases the pitch is zero at mid-stance and the roll leans towards the
stance tripod's lone middle leg. A leg is in contact when its rest-length toe u(theta) would be below the
ground; its compression is then the unique x > 0 that puts the toe exactly on z = 0 (Newton on a monotone
1-D equation), otherwise x = 0. Consequences a user must know:
- No forces are computed. h_0 defaults to the height at which a leg at the hip-plane origin would carry
  m g / 3 on its radial spring at mid-stance; the real legs differ by the roll (corners less, middle more),
  and in double support both tripods are compressed by geometry, not by load sharing.
- Contact begins and ends where the geometry says, which is where the clock says only approximately. With
  roll = pitch = 0 and the default bob, each leg is down for its clock stance minus well under a millisecond
  at each end. The default roll and pitch move each leg's edges by a few milliseconds, and a leg can still
  touch the ground for up to ~2 ms after its fast swing has begun (compression up to ~5 mm there).
- Toes slide: a constant forward speed cannot keep every stance toe fixed while l and delta change. The
  world toe positions are returned so the slip can be measured. With ``RobotParams.for_speed`` and a level
  body, the net slip over a stance is under 0.1 mm and the toe wanders 8 mm fore-aft within it (mostly
  from delta); the default roll and pitch add up to ~5 mm of net slip and ~2 mm sideways.
- Speed and gait: a rigid leg of length l0 touching down and lifting off at the clock's stance limits carries
  the hip forward by the stride 2 l0 sin(phi_s / 2) cos(phi_0) over the stance time duty t_c, so the no-slip
  speed is v = stride / (duty t_c). ``for_speed`` keeps duty, sweep and offset and sets t_c from v (the real
  RHex changes all four parameters per speed setting, background.md#rhex).
- With zero yaw rate, or any yaw rate on flat ground, every body-frame quantity (hip angles, compression,
  strain, toe_body) is periodic with the cycle t_c, because the bob, roll and pitch are. The fast sampler
  relies on this and tabulates one cycle.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

NUM_LEGS = 6
LEG_NAMES = ("LF", "LM", "LR", "RF", "RM", "RR")
TRIPOD_A = (0, 2, 4)  # LF, LR, RM
TRIPOD_B = (1, 3, 5)  # LM, RF, RR
TRIPOD_OF_LEG = (0, 1, 0, 1, 0, 1)  # 0 = A, 1 = B

# background.md#rhex "Body and legs": SimSect hips, corner (+-0.10, +-0.20, 0) and middle (+-0.15, 0, 0) with y forward,
# rotated to REP-103 (x forward, y left).
DEFAULT_HIP_POSITIONS_M = (
    (0.20, 0.10, 0.0),  # LF
    (0.00, 0.15, 0.0),  # LM
    (-0.20, 0.10, 0.0),  # LR
    (0.20, -0.10, 0.0),  # RF
    (0.00, -0.15, 0.0),  # RM
    (-0.20, -0.10, 0.0),  # RR
)

STANDARD_GRAVITY_MPS2 = 9.80665

# Sampler table step: the tabulated function is smooth between nodes (see RobotSampler), so linear
# interpolation at 50 us is off by well under 0.1 microstrain; 0.53 s -> 10600 entries a leg.
DEFAULT_TABLE_STEP_S = 50e-6

_NEWTON_TOL_M = 1e-13
_NEWTON_MAX_ITER = 30
_EXTENSION_SOLVE_M = 0.02
_TWO_PI = 2.0 * math.pi


def wrap_angle_rad(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    return math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), _TWO_PI)


def buehler_clock_rad(phase_cycles: np.ndarray, sweep_rad: float, offset_rad: float, duty: float) -> np.ndarray:
    """Hip angle (rad, wrapped to (-pi, pi]) of the Buehler clock at ``phase_cycles`` (cycles, any real;
    0 = touchdown). Stance u in [0, duty): offset - sweep/2 -> offset + sweep/2; swing: the remaining
    2 pi - sweep, same direction (background.md#rhex, "The open-loop gait")."""
    u = np.mod(np.asarray(phase_cycles, dtype=float), 1.0)
    start = offset_rad - 0.5 * sweep_rad
    stance = start + sweep_rad * (u / duty)
    swing = start + sweep_rad + (_TWO_PI - sweep_rad) * ((u - duty) / (1.0 - duty))
    return wrap_angle_rad(np.where(u < duty, stance, swing))


def _check(name: str, value: float, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ValueError(f"RobotParams.{name} = {value!r} is outside the allowed range {lb}{lo}, {hi}{rb}")


@dataclass(frozen=True)
class RobotParams:
    """Everything the virtual robot needs; all defaults are documented where they come from.

    Validated on construction (``validate``); derive variants with ``dataclasses.replace`` or ``for_speed``.
    """

    # --- geometry (background.md#rhex "Body and legs") ---
    hip_positions_m: tuple[tuple[float, float, float], ...] = DEFAULT_HIP_POSITIONS_M
    rest_length_m: float = 0.17  # background.md#rhex: rest length 0.17-0.175 m; SLIP fit q_r0 = 0.171 m
    # --- 4-bar leg locus and gauge (seed section 3, Fig. 4) ---
    # delta = k x + k2 x^2: 10 mm of compression -> 0.050 + 0.005 rad = 3.2 deg ("a few degrees"); the
    # quadratic term keeps the seed's linear model from being exact (its Table 1: delta fit 4.9 % linear).
    deflection_per_compression_rad_per_m: float = 5.0
    deflection_quadratic_rad_per_m2: float = 50.0
    # sigma = k_sigma x (1 + a_nl x): ~1000 microstrain at the largest compression of the default walk
    # (seed section 2: "maximum strain measured during tripod walking gait is approximately 1000").
    strain_per_compression_ue_per_m: float = 9.5e4
    strain_nonlinearity_per_m: float = -5.0  # -5 % at 10 mm: a mildly saturating gauge
    # --- load (background.md#rhex) ---
    body_mass_kg: float = 7.0  # SimSect default
    # Radial stiffness of one leg: the seed's 4-bar composite legs, about 3100 N/m (background.md#rhex); gives
    # m g / 3 / k = 7.4 mm of compression at mid-stance.
    leg_stiffness_n_per_m: float = 3100.0
    # --- Buehler clock (background.md#rhex: RHexLib default walk) ---
    cycle_time_s: float = 0.53
    duty_factor: float = 0.6226
    sweep_rad: float = 0.698
    # RHexLib's walk uses -0.15 rad. With a prescribed body height on flat ground, contact is centred on the
    # vertical, so an offset makes geometric touchdown come late and liftoff spill into the swing (at -0.15
    # each leg is down for only 0.4-0.55 of the cycle, at times only one or two legs in all). 0, the SLIP
    # seed's fast setting, keeps contact on the clock's stance. Set -0.15 to reproduce RHexLib's clock.
    leg_offset_rad: float = 0.0
    # --- prescribed body motion ---
    forward_speed_mps: float | None = None  # None: the gait's no-slip speed (see gait_speed_mps)
    yaw_rate_rad_per_s: float = 0.0
    initial_yaw_rad: float = 0.0
    body_height_m: float | None = None  # None: mid-stance legs carry m g / 3 (see stand_height_m)
    # 1.5 mm of bob makes compression ~0 at the clock's touchdown and liftoff with the default gait and a
    # level body (touchdown height h_0 + A_h cos(2 pi duty) = l0 cos(phi_s / 2) to 0.2 mm).
    bob_amplitude_m: float = 0.0015
    # Roll: statics of a tripod on the default hips puts 0.4 m g on the lone middle leg and 0.3 m g on each
    # corner leg, 2.2 mm more compression on the lone-leg side at 3100 N/m, i.e. about 0.5 deg of roll towards
    # it at mid-stance (phase pi/2: roll = +A_r at A's mid-stance, left side up, -A_r at B's).
    roll_amplitude_rad: float = 0.009
    roll_phase_rad: float = math.pi / 2
    # Pitch: 1 deg, zero at mid-stance; background.md#estimation's MuJoCo walk kept roll and pitch under 0.03 rad.
    pitch_amplitude_rad: float = 0.0175
    pitch_phase_rad: float = 0.0
    # --- which robot makes the truth: this kinematic one, or the MuJoCo world (firmware_sim/physics/, which takes
    # the gait, hips, body mass and rest length from these parameters and its physics from [physics]) ---
    model: str = "kinematic"

    CHOICES = {"model": ("kinematic", "mujoco")}

    def __post_init__(self) -> None:
        # Normalise the hips to a tuple of float triples so the frozen dataclass stays hashable.
        try:
            hips = tuple(tuple(float(c) for c in h) for h in self.hip_positions_m)
        except TypeError:
            raise ValueError("RobotParams.hip_positions_m must be 6 (x, y, z) triples in metres") from None
        object.__setattr__(self, "hip_positions_m", hips)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first field outside its allowed range."""
        hips = self.hip_positions_m
        if len(hips) != NUM_LEGS or any(len(h) != 3 or not all(map(math.isfinite, h)) for h in hips):
            raise ValueError("RobotParams.hip_positions_m must be 6 finite (x, y, z) triples in metres")
        _check("rest_length_m", self.rest_length_m, 0.05, 0.5)
        l0 = self.rest_length_m
        # |k| l0 <= 1 keeps the contact equation monotone in x for leg angles up to about 45 deg from vertical
        # (monotone while l d(delta)/dx tan(alpha) < 1; stance is bounded to 40 deg below).
        _check("deflection_per_compression_rad_per_m", self.deflection_per_compression_rad_per_m, -1.0 / l0, 1.0 / l0)
        _check("deflection_quadratic_rad_per_m2", self.deflection_quadratic_rad_per_m2, -5.0 / l0**2, 5.0 / l0**2)
        _check("strain_per_compression_ue_per_m", self.strain_per_compression_ue_per_m, 0.0, 1e7, lo_open=True)
        # sigma stays increasing for x up to l0 / 2.
        _check("strain_nonlinearity_per_m", self.strain_nonlinearity_per_m, -1.0 / l0, 1.0 / l0)
        _check("body_mass_kg", self.body_mass_kg, 0.0, 100.0, lo_open=True)
        _check("leg_stiffness_n_per_m", self.leg_stiffness_n_per_m, 0.0, 1e6, lo_open=True)
        _check("cycle_time_s", self.cycle_time_s, 0.05, 20.0)
        _check("duty_factor", self.duty_factor, 0.05, 0.95)
        _check("sweep_rad", self.sweep_rad, 0.0, math.pi / 2, lo_open=True)
        _check("leg_offset_rad", self.leg_offset_rad, -math.pi / 4, math.pi / 4)
        if abs(self.leg_offset_rad) + 0.5 * self.sweep_rad > 0.7:  # stance within 40 deg of vertical
            raise ValueError(
                f"RobotParams.leg_offset_rad = {self.leg_offset_rad!r} with sweep_rad = {self.sweep_rad!r}: "
                "|leg_offset_rad| + sweep_rad / 2 must be at most 0.7 rad")
        if self.forward_speed_mps is not None:
            _check("forward_speed_mps", self.forward_speed_mps, -5.0, 5.0)
        _check("yaw_rate_rad_per_s", self.yaw_rate_rad_per_s, -10.0, 10.0)
        _check("initial_yaw_rad", self.initial_yaw_rad, -math.pi, math.pi)
        if self.body_height_m is not None:
            _check("body_height_m", self.body_height_m, 0.5 * l0, l0, hi_open=True)
        _check("bob_amplitude_m", self.bob_amplitude_m, 0.0, 0.1 * l0)
        _check("roll_amplitude_rad", self.roll_amplitude_rad, 0.0, 0.2)
        _check("pitch_amplitude_rad", self.pitch_amplitude_rad, 0.0, 0.2)
        _check("roll_phase_rad", self.roll_phase_rad, -_TWO_PI, _TWO_PI)
        _check("pitch_phase_rad", self.pitch_phase_rad, -_TWO_PI, _TWO_PI)
        if self.model not in self.CHOICES["model"]:
            raise ValueError(f"RobotParams.model = {self.model!r}: must be one of {self.CHOICES['model']}")

    # --- derived gait quantities ---
    @property
    def stance_time_s(self) -> float:
        return self.duty_factor * self.cycle_time_s

    @property
    def flight_time_s(self) -> float:
        """RHexLib/SLIP-seed "flight time": each leg's swing (fast-phase) duration, (1 - duty) t_c."""
        return (1.0 - self.duty_factor) * self.cycle_time_s

    @property
    def stride_length_m(self) -> float:
        """Hip travel over a rest-length toe during one stance: 2 l0 sin(phi_s/2) cos(phi_0)."""
        return 2.0 * self.rest_length_m * math.sin(0.5 * self.sweep_rad) * math.cos(self.leg_offset_rad)

    @property
    def gait_speed_mps(self) -> float:
        """The forward speed at which the stance toes do not slip net over a stance: stride / (duty t_c)."""
        return self.stride_length_m / self.stance_time_s

    @property
    def speed_mps(self) -> float:
        """The prescribed forward body speed (``forward_speed_mps`` or, if None, ``gait_speed_mps``)."""
        return self.gait_speed_mps if self.forward_speed_mps is None else self.forward_speed_mps

    # --- derived load quantities ---
    @property
    def load_compression_m(self) -> float:
        """Radial compression of a leg carrying a third of the weight: m g / (3 k)."""
        return self.body_mass_kg * STANDARD_GRAVITY_MPS2 / (3.0 * self.leg_stiffness_n_per_m)

    def deflection_rad(self, compression_m):
        """delta(x) on the 1-D 4-bar locus (rad)."""
        x = compression_m
        return self.deflection_per_compression_rad_per_m * x + self.deflection_quadratic_rad_per_m2 * x * x

    def strain_ue(self, compression_m):
        """Gauge strain (microstrain) at compression x (m)."""
        x = compression_m
        return self.strain_per_compression_ue_per_m * x * (1.0 + self.strain_nonlinearity_per_m * x)

    @property
    def stand_height_m(self) -> float:
        """Mean hip-plane height h_0. Default: at mid-stance (theta = phi_0, highest point of the bob) a leg
        at the hip-plane origin of a body with zero roll and pitch is compressed by ``load_compression_m``
        (so with zero roll amplitude every stance leg is)."""
        if self.body_height_m is not None:
            return self.body_height_m
        x = self.load_compression_m
        return (self.rest_length_m - x) * math.cos(self.leg_offset_rad + self.deflection_rad(x)) - self.bob_amplitude_m

    # --- constructors ---
    @classmethod
    def for_speed(cls, speed_mps: float, **fields) -> RobotParams:
        """Parameters (``fields`` override the defaults) with the cycle time that walks at ``speed_mps``
        without net toe slip: t_c = stride / (duty v). Duty, sweep and offset are kept; the body speed is
        the gait's own (``forward_speed_mps`` = None)."""
        if not (math.isfinite(speed_mps) and speed_mps > 0.0):
            raise ValueError(f"speed_mps = {speed_mps!r} must be a positive finite speed")
        base = cls(**fields)
        cycle_time_s = base.stride_length_m / (base.duty_factor * speed_mps)
        return dataclasses.replace(base, cycle_time_s=cycle_time_s, forward_speed_mps=None)

    @classmethod
    def from_flight_time(cls, cycle_time_s: float, flight_time_s: float, **fields) -> RobotParams:
        """Parameters given the clock as (t_c, t_f) in RHexLib's terms: duty = 1 - t_f / t_c."""
        if not (cycle_time_s > 0.0 and 0.0 < flight_time_s < cycle_time_s):
            raise ValueError(
                f"flight_time_s = {flight_time_s!r} must lie in (0, cycle_time_s = {cycle_time_s!r})")
        return cls(cycle_time_s=cycle_time_s, duty_factor=1.0 - flight_time_s / cycle_time_s, **fields)


class RobotTruth(NamedTuple):
    """Ground truth at N instants. Shapes in brackets; units in the names."""

    t_s: np.ndarray  # (N,)
    hip_angle_rad: np.ndarray  # (N, 6) wrapped to (-pi, pi]
    compression_m: np.ndarray  # (N, 6) >= 0
    leg_length_m: np.ndarray  # (N, 6) l = l0 - x
    deflection_rad: np.ndarray  # (N, 6) delta(x)
    contact: np.ndarray  # (N, 6) bool, compression > 0
    strain_ue: np.ndarray  # (N, 6) noise-free gauge strain
    toe_body_m: np.ndarray  # (N, 6, 3) body frame
    toe_world_m: np.ndarray  # (N, 6, 3) world frame; contact toes have z = 0
    body_position_m: np.ndarray  # (N, 3) world position of the body (hip-plane) origin
    rpy_rad: np.ndarray  # (N, 3) roll, pitch, yaw; R = Rz(yaw) Ry(pitch) Rx(roll); yaw not wrapped


class VirtualRobot:
    """The kinematic RHex of the module docstring. ``truth`` is exact and vectorised; ``sampler`` is the
    per-sample hot path for the slave models."""

    def __init__(self, params: RobotParams = RobotParams()) -> None:
        params.validate()
        self.params = params
        self._hips = np.array(params.hip_positions_m, dtype=float)  # (6, 3)
        self._lag_cycles = np.array([0.5 * tri for tri in TRIPOD_OF_LEG])  # B half a cycle behind A

    # --- pieces of the truth, each usable alone ---
    def hip_angles_rad(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 6) Buehler-clock hip angles, wrapped to (-pi, pi]."""
        p = self.params
        phase = np.asarray(t_s, dtype=float)[:, None] / p.cycle_time_s - self._lag_cycles
        return buehler_clock_rad(phase, p.sweep_rad, p.leg_offset_rad, p.duty_factor)

    def pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prescribed body pose: (position (N, 3) m, rpy (N, 3) rad)."""
        p = self.params
        t = np.asarray(t_s, dtype=float)
        w = _TWO_PI / p.cycle_time_s
        s = t - 0.5 * p.stance_time_s  # time since tripod A's mid-stance
        z = p.stand_height_m + p.bob_amplitude_m * np.cos(2.0 * w * s)
        roll = p.roll_amplitude_rad * np.sin(w * s + p.roll_phase_rad)
        pitch = p.pitch_amplitude_rad * np.sin(2.0 * w * s + p.pitch_phase_rad)
        yaw = p.initial_yaw_rad + p.yaw_rate_rad_per_s * t
        # Integral of v (cos yaw, sin yaw) dt with yaw linear in t, in the form that stays exact as the yaw
        # rate goes to 0: v t (cos, sin)(yaw_0 + rate t / 2) sin(rate t / 2) / (rate t / 2).
        half = 0.5 * p.yaw_rate_rad_per_s * t
        chord = p.speed_mps * t * np.sinc(half / math.pi)
        mid_yaw = p.initial_yaw_rad + half
        x, y = chord * np.cos(mid_yaw), chord * np.sin(mid_yaw)
        return np.stack([x, y, z], axis=-1), np.stack([roll, pitch, yaw], axis=-1)

    @staticmethod
    def rotation_matrices(rpy_rad: np.ndarray) -> np.ndarray:
        """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll), written out."""
        cr, sr = np.cos(rpy_rad[:, 0]), np.sin(rpy_rad[:, 0])
        cp, sp = np.cos(rpy_rad[:, 1]), np.sin(rpy_rad[:, 1])
        cy, sy = np.cos(rpy_rad[:, 2]), np.sin(rpy_rad[:, 2])
        return np.stack([
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ], axis=-2)

    def _signed_compression_m(self, theta: np.ndarray, hip_z: np.ndarray, r20: np.ndarray,
                              r22: np.ndarray) -> np.ndarray:
        """Compression (N, 6) that puts each toe on z = 0; negative where the toe is off the ground.

        With alpha = theta + delta(x), the toe height is hip_z - l(x) c(alpha), c(alpha) = R20 sin alpha +
        R22 cos alpha (the downward world component of u). g(x) = l c - hip_z is strictly decreasing on the
        locus (see the validate() bound on k_delta), so Newton from the rigid-leg guess converges. Contact
        is x > 0. The negative values (a virtual extension) only serve to make the function smooth through
        touchdown and liftoff, for the sampler's table: Newton continues them for toes within
        ``_EXTENSION_SOLVE_M`` of the ground, farther ones get the rigid-leg guess, any negative number
        would do there."""
        p = self.params
        l0, k1, k2 = p.rest_length_m, p.deflection_per_compression_rad_per_m, p.deflection_quadratic_rad_per_m2
        r20, r22 = np.broadcast_to(r20, theta.shape), np.broadcast_to(r22, theta.shape)
        c_rest = r20 * np.sin(theta) + r22 * np.cos(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_rigid = np.where(c_rest > 0.1, l0 - hip_z / c_rest, -1.0)  # leg within 84 deg of straight down
        x_out = np.maximum(x_rigid, -1.0)
        near = x_rigid > -_EXTENSION_SOLVE_M
        if not near.any():
            return x_out
        th, h, a20, a22 = theta[near], hip_z[near], r20[near], r22[near]
        x = x_rigid[near]
        for _ in range(_NEWTON_MAX_ITER):
            length = l0 - x
            alpha = th + k1 * x + k2 * x * x
            sa, ca = np.sin(alpha), np.cos(alpha)
            c = a20 * sa + a22 * ca
            g = length * c - h
            dg = -c + length * (a20 * ca - a22 * sa) * (k1 + 2.0 * k2 * x)
            x = x - g / dg
            if np.max(np.abs(g)) < _NEWTON_TOL_M:
                break
        else:
            raise RuntimeError("leg compression did not converge; check body height and leg parameters")
        x_out[near] = x
        return x_out

    def _legs_at(self, t: np.ndarray):
        """Hip angles, pose, rotations and signed compressions at the instants t (s, shape (N,))."""
        theta = self.hip_angles_rad(t)
        position, rpy = self.pose(t)
        rot = self.rotation_matrices(rpy)
        hip_z = position[:, 2:3] + rot[:, 2, :] @ self._hips.T  # (N, 6) world height of each hip
        x = self._signed_compression_m(theta, hip_z, rot[:, 2:3, 0], rot[:, 2:3, 2])
        return theta, position, rpy, rot, x

    def truth(self, t_s: np.ndarray) -> RobotTruth:
        """Exact ground truth at the instants ``t_s`` (seconds, shape (N,))."""
        p = self.params
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        theta, position, rpy, rot, x = self._legs_at(t)
        x = np.maximum(x, 0.0)
        length = p.rest_length_m - x
        delta = p.deflection_rad(x)
        alpha = theta + delta
        toe_body = self._hips + length[..., None] * np.stack(
            [-np.sin(alpha), np.zeros_like(alpha), -np.cos(alpha)], axis=-1)
        toe_world = position[:, None, :] + np.einsum("nij,nkj->nki", rot, toe_body)
        return RobotTruth(
            t_s=t, hip_angle_rad=theta, compression_m=x, leg_length_m=length, deflection_rad=delta,
            contact=x > 0.0, strain_ue=p.strain_ue(x), toe_body_m=toe_body, toe_world_m=toe_world,
            body_position_m=position, rpy_rad=rpy)

    def sampler(self, table_step_s: float = DEFAULT_TABLE_STEP_S, tables=None) -> RobotSampler:
        """The scalar sampler; ``tables``: its strain tables as an earlier sampler's ``tables`` gave them (a cache's
        copy, legnet/cache.py), instead of solving them again."""
        return RobotSampler(self, table_step_s, tables)


class RobotSampler:
    """Scalar, pure-Python access to the robot for the slave models (called ~1800 times a second).

    Strain comes from one tabulated cycle (the body-frame quantities are t_c-periodic, module docstring),
    linearly interpolated with ``math`` only; hip angles are the Buehler clock evaluated exactly. The last
    ``t_ns`` is cached, so the six legs sampled at one instant share one index computation.

    The strain has slope kinks where the clock switches between its slow and fast phases and where a toe
    touches or leaves the ground (up to ~4e5 microstrain/s when a loaded leg enters the fast swing); linear
    interpolation across them at 50 us would be off by microstrains. So each tripod's table is indexed by
    that tripod's clock phase with a node exactly at each clock switch, and it holds a function smooth
    through contact changes, clipped at zero after interpolating: off the ground the table holds k_sigma x
    for the negative virtual extension x, which continues sigma(x) with a matching slope.
    """

    __slots__ = ("_tables_np", "_cycles_per_ns", "_duty", "_n_stance", "_n_total", "_stance_scale", "_swing_scale",
                 "_t_ns", "_where", "_hip_t_ns", "_hips", "_start", "_sweep", "_swing_rate", "period_s", "_many_key",
                 "_many_phases", "_many_where")

    def __init__(self, robot: VirtualRobot, table_step_s: float = DEFAULT_TABLE_STEP_S, tables=None) -> None:
        p = robot.params
        if not (table_step_s > 0.0):
            raise ValueError(f"table_step_s = {table_step_s!r} must be positive")
        d = p.duty_factor
        n_stance = max(8, math.ceil(p.stance_time_s / table_step_s))
        n_swing = max(8, math.ceil(p.flight_time_s / table_step_s))
        # Tripod phase grid, closed at both ends, with the stance/swing switch on a node.
        u = np.r_[np.arange(n_stance) * (d / n_stance), d + np.arange(n_swing + 1) * ((1.0 - d) / n_swing)]
        if tables is not None:
            tables = np.asarray(tables, dtype=float)
            if tables.shape != (NUM_LEGS, u.size) or not np.all(np.isfinite(tables)):
                raise ValueError(f"sampler tables of shape {tables.shape}: expected ({NUM_LEGS}, {u.size}), finite")
        else:
            tables = np.empty((NUM_LEGS, u.size))
            for tripod, legs in ((0, TRIPOD_A), (1, TRIPOD_B)):
                x = robot._legs_at((u + 0.5 * tripod) * p.cycle_time_s)[-1]  # the Newton solve: ~0.1 s at every start
                table = np.where(x > 0.0, p.strain_ue(np.maximum(x, 0.0)), p.strain_per_compression_ue_per_m * x)
                for leg in legs:
                    tables[leg] = table[:, leg]
        # one row of nodes per leg, read by both paths (strain_ue takes Python floats out with .item(): lists of the
        # 64k nodes cost ~4 ms of every start, for a run whose cycles are batched and sample one at a time only a few)
        self._tables_np = tuple(np.ascontiguousarray(t) for t in tables)
        self._cycles_per_ns = 1e-9 / p.cycle_time_s
        self._duty, self._n_stance, self._n_total = d, n_stance, n_stance + n_swing
        self._stance_scale, self._swing_scale = n_stance / d, n_swing / (1.0 - d)
        self.period_s = p.cycle_time_s
        self._t_ns = self._hip_t_ns = None
        self._where: tuple = ()
        self._hips: tuple = ()
        # strain_many and hip_angles_many: the instants of the last call, their phases and table positions
        self._many_key: bytes | None = None
        self._many_phases: tuple = ()
        self._many_where: tuple | None = None
        self._start = p.leg_offset_rad - 0.5 * p.sweep_rad
        self._sweep = p.sweep_rad
        self._swing_rate = (_TWO_PI - p.sweep_rad) / (1.0 - d)

    def _locate(self, u: float) -> tuple[int, float]:
        """Table interval and fraction for tripod phase u in [0, 1)."""
        x = u * self._stance_scale if u < self._duty else self._n_stance + (u - self._duty) * self._swing_scale
        i = int(x)
        if i >= self._n_total:  # u within rounding of a whole cycle
            i = self._n_total - 1
        return i, x - i

    def strain_ue(self, leg: int, t_ns: int) -> float:
        """Noise-free strain (microstrain) of ``leg`` at link time ``t_ns``."""
        if t_ns != self._t_ns:
            u = t_ns * self._cycles_per_ns
            u -= math.floor(u)
            self._where = (self._locate(u), self._locate(u - 0.5 if u >= 0.5 else u + 0.5))
            self._t_ns = t_ns
        i, f = self._where[TRIPOD_OF_LEG[leg]]
        table = self._tables_np[leg]
        a = table.item(i)
        a += (table.item(i + 1) - a) * f
        return a if a > 0.0 else 0.0

    @property
    def tables(self) -> np.ndarray:
        """The strain tables (6, nodes): what ``VirtualRobot.sampler(tables=...)`` takes back."""
        return np.array(self._tables_np)

    def _locate_many(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_locate`` over an array of phases, the same float operations in the same order (bit-exact)."""
        stance = u < self._duty
        x = np.where(stance, u * self._stance_scale, self._n_stance + (u - self._duty) * self._swing_scale)
        i = np.minimum(x.astype(np.int64), self._n_total - 1)  # x >= 0: truncation is int()
        return i, x - i

    def _phases_at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_phases_many``, kept for the last instants asked (the legs and the hips of a batch share them)."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        key = t_ns.tobytes()
        if key != self._many_key:
            self._many_phases, self._many_where, self._many_key = self._phases_many(t_ns), None, key
        return self._many_phases

    def _phases_many(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(t_ns, dtype=np.int64) * self._cycles_per_ns  # int -> float, then the product: as int * float
        u = u - np.floor(u)
        return u, np.where(u >= 0.5, u - 0.5, u + 0.5)

    def strain_many(self, leg: int, t_ns: np.ndarray) -> np.ndarray:
        """``strain_ue(leg, t)`` at every instant of ``t_ns`` (int ns), bit for bit: the batch of ordinary cycles
        must give the scalar path's samples. The table positions of the last instants are kept (the six legs are
        sampled at the same instants, as strain_ue keeps them for one instant)."""
        ua, ub = self._phases_at(t_ns)
        if self._many_where is None:
            self._many_where = (self._locate_many(ua), self._locate_many(ub))
        i, f = self._many_where[TRIPOD_OF_LEG[leg]]
        table = self._tables_np[leg]
        a = table[i]
        a = a + (table[i + 1] - a) * f
        return np.where(a > 0.0, a, 0.0)

    def _clock_many(self, u: np.ndarray) -> np.ndarray:
        theta = np.where(u < self._duty, self._start + self._sweep * (u / self._duty),
                         (self._start + self._sweep) + self._swing_rate * (u - self._duty))
        return np.where(theta > math.pi, theta - _TWO_PI, theta)

    def hip_angles_many(self, t_ns: np.ndarray) -> np.ndarray:
        """(N, 6) ``hip_angles_rad`` at every instant of ``t_ns``, bit for bit."""
        ua, ub = self._phases_at(t_ns)
        a, b = self._clock_many(ua), self._clock_many(ub)
        return np.stack([a, b, a, b, a, b], axis=1)

    def strain_all_ue(self, t_ns: int) -> tuple[float, ...]:
        """Strain of all six legs at ``t_ns``."""
        return tuple(self.strain_ue(leg, t_ns) for leg in range(NUM_LEGS))

    def _clock(self, u: float) -> float:
        if u < self._duty:
            theta = self._start + self._sweep * (u / self._duty)
        else:
            theta = self._start + self._sweep + self._swing_rate * (u - self._duty)
        return theta - _TWO_PI if theta > math.pi else theta

    def hip_angles_rad(self, t_ns: int) -> tuple[float, ...]:
        """The six hip angles (rad, wrapped to (-pi, pi]) at ``t_ns``, leg order 0..5."""
        if t_ns != self._hip_t_ns:
            u = t_ns * self._cycles_per_ns
            u -= math.floor(u)
            a = self._clock(u)
            b = self._clock(u - 0.5 if u >= 0.5 else u + 0.5)
            self._hips, self._hip_t_ns = (a, b, a, b, a, b), t_ns
        return self._hips
