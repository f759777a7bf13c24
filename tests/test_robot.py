"""The virtual robot: Buehler clock, contact geometry, the leg locus, the prescribed pose and the sampler."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim.robot import (
    TRIPOD_A,
    TRIPOD_B,
    RobotParams,
    VirtualRobot,
)

LEVEL = dict(roll_amplitude_rad=0.0, pitch_amplitude_rad=0.0)  # isolates the clock/bob geometry


def one_cycle(p: RobotParams, n: int = 4001, cycles: float = 1.0) -> np.ndarray:
    return np.linspace(0.0, cycles * p.cycle_time_s, n)


def angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + math.pi) % (2 * math.pi) - math.pi)


# --- Buehler clock ---------------------------------------------------------------------------------------

CLOCK = RobotParams(cycle_time_s=0.5, duty_factor=0.6, sweep_rad=0.6, leg_offset_rad=-0.1)


@pytest.mark.parametrize("t_s, theta", [
    (0.0, -0.4),  # stance start: offset - sweep/2
    (0.15, -0.1),  # mid-stance: offset
    (0.3 - 1e-12, 0.2),  # stance end: offset + sweep/2
    (0.3, 0.2),  # swing starts where stance ended
    (0.4, 0.2 + 0.5 * (2 * math.pi - 0.6)),  # half the swing: 3.0416, still below pi
    (0.45, 0.2 + 0.75 * (2 * math.pi - 0.6) - 2 * math.pi),  # past pi: wrapped to -1.8208
    (0.5 - 1e-12, -0.4),  # cycle end = next stance start
    (0.5, -0.4),
])
def test_buehler_clock_hand_worked_values(t_s, theta):
    angles = VirtualRobot(CLOCK).hip_angles_rad(np.array([t_s]))[0]
    assert angle_diff(angles[list(TRIPOD_A)], theta).max() < 1e-9
    assert np.all(angles > -math.pi) and np.all(angles <= math.pi)


def test_buehler_clock_recirculates_monotonically_at_two_rates():
    t = one_cycle(CLOCK, 20001, cycles=2.0)
    theta = np.unwrap(VirtualRobot(CLOCK).hip_angles_rad(t)[:, 0])
    step = np.diff(theta) / np.diff(t)
    assert np.all(step > 0.0)  # never reverses
    stance_rate, swing_rate = 0.6 / 0.3, (2 * math.pi - 0.6) / 0.2
    assert np.all(step < swing_rate * (1 + 1e-6))
    assert np.isclose(step.min(), stance_rate) and np.isclose(step.max(), swing_rate)
    assert theta[-1] - theta[0] == pytest.approx(4 * math.pi)  # two full turns in two cycles


def test_tripod_b_is_half_a_cycle_behind_a():
    robot = VirtualRobot(CLOCK)
    t = np.linspace(0.0, 1.0, 777)
    angles = robot.hip_angles_rad(t)
    for tri in (TRIPOD_A, TRIPOD_B):
        assert np.ptp(angles[:, list(tri)], axis=1).max() == 0.0
    later = robot.hip_angles_rad(t + 0.25)
    assert angle_diff(later[:, 1], angles[:, 0]).max() < 1e-9


def test_flight_time_is_the_swing_duration():
    # RHexLib walk: 0.53 s x (1 - 0.6226) = 0.2 s, the SLIP seed's flight time.
    assert RobotParams().flight_time_s == pytest.approx(0.2, abs=1e-3)
    p = RobotParams.from_flight_time(0.5, 0.2)
    assert p.duty_factor == pytest.approx(0.6) and p.stance_time_s == pytest.approx(0.3)


# --- contact pattern and the leg geometry ----------------------------------------------------------------

def contact_at_phases(p: RobotParams, phases) -> np.ndarray:
    return VirtualRobot(p).truth(np.asarray(phases) * p.cycle_time_s).contact


def test_duty_half_alternates_tripods():
    p = RobotParams(duty_factor=0.5, **LEVEL)
    a_down = contact_at_phases(p, np.linspace(0.03, 0.47, 50))
    b_down = contact_at_phases(p, np.linspace(0.53, 0.97, 50))
    assert a_down[:, list(TRIPOD_A)].all() and not a_down[:, list(TRIPOD_B)].any()
    assert b_down[:, list(TRIPOD_B)].all() and not b_down[:, list(TRIPOD_A)].any()


def test_duty_0622_has_double_support_after_each_touchdown():
    p = RobotParams(**LEVEL)  # duty 0.6226: both tripods down for 0.1226 t_c after each touchdown
    both = np.r_[np.linspace(0.01, 0.11, 20), np.linspace(0.51, 0.61, 20)]
    assert contact_at_phases(p, both).all()
    only_a = contact_at_phases(p, np.linspace(0.14, 0.48, 30))
    assert only_a[:, list(TRIPOD_A)].all() and not only_a[:, list(TRIPOD_B)].any()
    # The default roll and pitch move each leg's edges by milliseconds; never fewer than 3 legs are down.
    contact = VirtualRobot(RobotParams()).truth(one_cycle(RobotParams())).contact
    assert contact.sum(axis=1).min() >= 3
    assert np.allclose(contact.mean(axis=0), 0.6226, atol=0.02)
    assert 0.1 < np.mean(contact.sum(axis=1) == 6) < 0.25


@pytest.mark.parametrize("params", [RobotParams(), RobotParams(yaw_rate_rad_per_s=0.7, initial_yaw_rad=2.5),
                                    RobotParams.for_speed(0.45, roll_amplitude_rad=0.03, pitch_amplitude_rad=0.03)])
def test_contact_toes_lie_on_the_ground(params):
    tr = VirtualRobot(params).truth(one_cycle(params, 3001, cycles=3.0))
    z = tr.toe_world_m[..., 2]
    assert tr.contact.any() and np.abs(z[tr.contact]).max() < 1e-9
    assert z[~tr.contact].min() > -1e-12  # swinging toes at rest length are above the ground
    assert np.array_equal(tr.contact, tr.compression_m > 0) and tr.compression_m.min() >= 0.0


def test_leg_configuration_stays_on_the_1d_locus():
    p = RobotParams()
    tr = VirtualRobot(p).truth(one_cycle(p))
    x = tr.compression_m
    assert np.allclose(tr.leg_length_m, p.rest_length_m - x, atol=1e-15)
    assert np.allclose(tr.deflection_rad, 5.0 * x + 50.0 * x**2, atol=1e-15)
    # toe_body is the polar point (l, theta + delta) about the hip, in the x-z leg plane.
    rel = tr.toe_body_m - np.array(p.hip_positions_m)
    assert np.allclose(np.linalg.norm(rel, axis=-1), tr.leg_length_m, atol=1e-12)
    assert np.abs(rel[..., 1]).max() == 0.0
    alpha = np.arctan2(-rel[..., 0], -rel[..., 2])
    assert angle_diff(alpha, tr.hip_angle_rad + tr.deflection_rad).max() < 1e-12
    # "10 mm of compression gives a few degrees"
    assert 2.0 < math.degrees(p.deflection_rad(0.010)) < 5.0


def test_compression_follows_the_load_and_vanishes_at_the_clock_edges():
    p = RobotParams(**LEVEL)
    robot = VirtualRobot(p)
    x_load = p.body_mass_kg * 9.80665 / (3 * p.leg_stiffness_n_per_m)
    assert 0.005 < x_load < 0.010  # 7 kg on 3100 N/m legs: 7.4 mm
    mid = robot.truth(np.array([0.5 * p.stance_time_s, 0.5 * p.stance_time_s + 0.5 * p.cycle_time_s]))
    assert np.allclose(mid.compression_m[0, list(TRIPOD_A)], x_load, atol=1e-9)
    assert np.allclose(mid.compression_m[1, list(TRIPOD_B)], x_load, atol=1e-9)
    edges = robot.truth(np.array([0.0, p.stance_time_s]))  # tripod A touchdown and liftoff
    assert edges.compression_m[:, list(TRIPOD_A)].max() < 2e-4
    # Default roll (statics: lone middle leg carries more) keeps the mean tripod load near m g / 3.
    p = RobotParams()
    mid = VirtualRobot(p).truth(np.array([0.5 * p.stance_time_s])).compression_m[0]
    assert mid[4] > mid[0] == pytest.approx(mid[2])
    assert mid[list(TRIPOD_A)].mean() == pytest.approx(x_load, rel=0.05)


def test_strain_peaks_near_1000_microstrain_and_follows_the_gauge_law():
    p = RobotParams()
    tr = VirtualRobot(p).truth(one_cycle(p, 8001))
    assert 900.0 < tr.strain_ue.max() < 1100.0  # seed section 2: ~1000 microstrain while walking
    x = tr.compression_m
    assert np.allclose(tr.strain_ue, 9.5e4 * x * (1 - 5.0 * x), atol=1e-9)
    assert np.all(tr.strain_ue[~tr.contact] == 0.0)


# --- the prescribed pose, checked against an independent rotation --------------------------------------

POSE = RobotParams(yaw_rate_rad_per_s=0.4, initial_yaw_rad=-1.0, roll_amplitude_rad=0.03, roll_phase_rad=0.3,
                   pitch_amplitude_rad=0.02, pitch_phase_rad=-0.7, bob_amplitude_m=0.002)


def test_pose_equals_the_prescribed_motion():
    p = POSE
    t = np.linspace(0.0, 3.0, 1001)
    tr = VirtualRobot(p).truth(t)
    s = t - 0.5 * p.duty_factor * p.cycle_time_s
    w = 2 * math.pi / p.cycle_time_s
    assert np.allclose(tr.rpy_rad[:, 0], 0.03 * np.sin(w * s + 0.3), atol=1e-15)
    assert np.allclose(tr.rpy_rad[:, 1], 0.02 * np.sin(2 * w * s - 0.7), atol=1e-15)
    assert np.allclose(tr.rpy_rad[:, 2], -1.0 + 0.4 * t, atol=1e-15)
    assert np.allclose(tr.body_position_m[:, 2], p.stand_height_m + 0.002 * np.cos(2 * w * s), atol=1e-15)
    # Speed v along the heading: finite-difference velocity has norm v and points along yaw.
    vel = np.gradient(tr.body_position_m[:, :2], t, axis=0)[1:-1]
    assert np.allclose(np.linalg.norm(vel, axis=1), p.speed_mps, rtol=1e-4)
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    assert angle_diff(heading, tr.rpy_rad[1:-1, 2]).max() < 1e-4


def test_world_toes_match_body_toes_through_scipy_rotation():
    tr = VirtualRobot(POSE).truth(np.linspace(0.0, 2.0, 501))
    rot = Rotation.from_euler("ZYX", tr.rpy_rad[:, ::-1])  # intrinsic yaw, pitch, roll
    for leg in range(6):
        expect = tr.body_position_m + rot.apply(tr.toe_body_m[:, leg])
        assert np.allclose(tr.toe_world_m[:, leg], expect, atol=1e-12)


# --- speed and slip --------------------------------------------------------------------------------------

def net_stance_slip_m(tr, leg: int) -> np.ndarray:
    """World x travel of a toe between the first and last sample of each complete contact interval."""
    c = tr.contact[:, leg].astype(int)
    starts, ends = np.flatnonzero(np.diff(c) == 1) + 1, np.flatnonzero(np.diff(c) == -1)
    ends = ends[ends > starts[0]]
    return np.array([tr.toe_world_m[e, leg, 0] - tr.toe_world_m[s, leg, 0] for s, e in zip(starts, ends)])


@pytest.mark.parametrize("speed", [0.2, 0.45])  # the seed's walking speeds (Table 2)
def test_for_speed_walks_at_that_speed_without_net_slip(speed):
    p = RobotParams.for_speed(speed, **LEVEL)
    assert 0.4 < p.cycle_time_s < 1.2  # background.md#rhex: cycle times 0.42-1.2 s were used
    t = one_cycle(p, 20001, cycles=4.0)
    tr = VirtualRobot(p).truth(t)
    mean_speed = (tr.body_position_m[-1, 0] - tr.body_position_m[0, 0]) / (t[-1] - t[0])
    assert mean_speed == pytest.approx(speed, rel=1e-9)
    for leg in range(6):
        assert np.abs(net_stance_slip_m(tr, leg)).max() < 5e-4  # vs a stride of ~116 mm
    # The same gait driven 30 % too fast drags every stance toe forward by centimetres.
    fast = VirtualRobot(dataclasses.replace(p, forward_speed_mps=1.3 * speed)).truth(t)
    assert net_stance_slip_m(fast, 0).min() > 0.2 * 0.116


# --- the sampler -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [RobotParams(), POSE, RobotParams.for_speed(0.2, duty_factor=0.5)])
def test_sampler_matches_truth(params):
    robot = VirtualRobot(params)
    sampler = robot.sampler()
    rng = np.random.default_rng(7)
    # A dense pass over one cycle (through every clock switch and contact edge), then random instants up to
    # 2.8 hours into the run.
    dense = np.arange(0, int(params.cycle_time_s * 1e9), 37_337)
    t_ns = np.r_[dense, rng.integers(0, 10**13, 2000), 10**12].tolist()
    tr = robot.truth(np.array(t_ns) * 1e-9)
    strain = np.array([[sampler.strain_ue(leg, t) for leg in range(6)] for t in t_ns])
    hips = np.array([sampler.hip_angles_rad(t) for t in t_ns])
    assert np.abs(strain - tr.strain_ue).max() < 0.1  # microstrain
    assert angle_diff(hips, tr.hip_angle_rad).max() < 1e-9
    assert tr.contact.any() and (~tr.contact).any()


def test_body_frame_truth_is_periodic_even_while_turning():
    p = POSE
    robot = VirtualRobot(p)
    t = np.linspace(0.0, p.cycle_time_s, 300)
    a, b = robot.truth(t), robot.truth(t + 17 * p.cycle_time_s)
    for field in ("compression_m", "strain_ue", "toe_body_m", "deflection_rad"):
        assert np.allclose(getattr(a, field), getattr(b, field), atol=1e-9), field
    assert angle_diff(a.hip_angle_rad, b.hip_angle_rad).max() < 1e-9
    assert np.abs(a.toe_world_m - b.toe_world_m).max() > 0.1  # the world pose did move


def test_sampler_cache_serves_six_legs_and_refreshes():
    sampler = VirtualRobot().sampler()
    t1, t2 = 123_456_789, 123_456_789 + 3_333_333
    first = [sampler.strain_ue(leg, t1) for leg in range(6)]
    second = sampler.strain_all_ue(t2)
    assert [sampler.strain_ue(leg, t1) for leg in range(6)] == first
    assert first != list(second)
    assert sampler.hip_angles_rad(t1) != sampler.hip_angles_rad(t2)


# --- validation ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("duty_factor", 1.2), ("cycle_time_s", -0.5), ("sweep_rad", 0.0), ("rest_length_m", float("nan")),
    ("body_height_m", 0.3), ("roll_amplitude_rad", -0.1), ("leg_stiffness_n_per_m", 0.0),
    ("deflection_per_compression_rad_per_m", 50.0), ("hip_positions_m", ((0.0, 0.0, 0.0),) * 5),
])
def test_validate_names_the_bad_field(field, value):
    with pytest.raises(ValueError, match=field):
        RobotParams(**{field: value})


def test_for_speed_rejects_a_non_positive_speed():
    with pytest.raises(ValueError, match="speed"):
        RobotParams.for_speed(0.0)
