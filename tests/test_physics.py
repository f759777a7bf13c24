"""The MuJoCo RHex (firmware_sim/physics/): a world that walks, whose truth is MuJoCo's own, deterministic."""
import dataclasses
import math

import mujoco
import numpy as np
import pytest

from firmware_sim.physics import MujocoRobot, MujocoSampler, PhysicsParams, gait, simulate
from firmware_sim.physics.gaits import for_speed
from firmware_sim.robot import RobotParams

FAST = PhysicsParams(warmup_s=1.0)
WALK = gait("walk_0.2")
WEIGHT_N = (RobotParams().body_mass_kg + 6 * FAST.leg_mass_kg) * 9.80665


@pytest.fixture(scope="module")
def walk():
    return simulate(WALK, FAST, duration_s=3.0, sample_hz=500.0)


def test_the_slow_walk_walks_on_its_tripods_and_carries_its_weight(walk):
    tr = walk.truth
    assert 0.15 < walk.speed_mps < 0.25  # the seed's slow walk is 0.2 m/s
    assert walk.aerial_fraction == 0.0
    # three whole strides: the ground carries the robot's weight on average (background.md#mujoco: to 0.1 %)
    assert abs(walk.ground_force_n[:, 2].mean() / WEIGHT_N - 1.0) < 0.02
    down = tr.contact.sum(axis=1)
    assert np.mean(down >= 3) > 0.9 and 3.0 < down.mean() < 4.5  # duty 0.62: a tripod or both
    # the compliant leg compresses under load and the toe swings forward on its circle: delta falls with l
    stance = tr.contact
    assert 0.150 < tr.leg_length_m[stance].min() < 0.162 < 0.1695 < tr.leg_length_m.max() <= 0.1706
    slope = np.polyfit(tr.leg_length_m[stance], tr.deflection_rad[stance], 1)[0]
    assert 4.0 < slope < 7.0  # background.md#mujoco: d(delta)/dl = +5.72 rad/m
    assert np.degrees(np.abs(tr.rpy_rad[:, :2])).max() < 3.0


def test_the_gauge_reads_the_load_and_the_swing_reads_almost_nothing(walk):
    tr = walk.truth
    loaded = tr.toe_force_n[..., 2] > 20.0
    swing = ~tr.contact
    assert np.median(tr.strain_ue[loaded]) > 300.0
    assert abs(np.median(tr.strain_ue[swing])) < 40.0
    # strain rises with compression on every leg (a physics gauge, not a lookup of the locus)
    for leg in range(6):
        s = tr.strain_ue[:, leg]
        x = 0.17 - tr.leg_length_m[:, leg]
        assert np.corrcoef(s, x)[0, 1] > 0.95


def test_contact_sensor_force_equals_mj_contact_force_and_truth_is_pre_step():
    world = MujocoRobot(WALK, FAST, seed=0)
    world.advance_to(0.3)
    m, d = world.model, world.data
    q_before = d.qpos.copy()
    world.step()
    # per-toe forces of the step just taken, from the contact list (background.md#estimation's recipe) ...
    expected = np.zeros((6, 3))
    f = np.zeros(6)
    toes = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"toe{i}"): i for i in range(6)}
    for j in range(d.ncon):
        c = d.contact[j]
        mujoco.mj_contactForce(m, d, j, f)
        world_f = c.frame.reshape(3, 3).T @ f[:3]
        if c.geom2 in toes:
            expected[toes[c.geom2]] += world_f
        elif c.geom1 in toes:
            expected[toes[c.geom1]] -= world_f
    assert np.abs(expected[:, 2]).max() > 10.0
    np.testing.assert_allclose(world.toe_forces_n(), expected, atol=1e-9)
    # ... and the toe positions filed under the step's start are the kinematics of the state before mj_step
    probe = mujoco.MjData(m)
    probe.qpos[:] = q_before
    mujoco.mj_kinematics(m, probe)
    t = world.last_step_s
    truth = world.truth_at(t)
    toe_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"toe{i}") for i in range(6)]
    np.testing.assert_allclose(truth.toe_world_m[0], probe.site_xpos[toe_ids], atol=1e-12)


def test_hip_encoders_are_quantised_late_and_offset_per_leg():
    phys = dataclasses.replace(FAST, encoder_latency_s=0.004, hip_zero_error_rad_rms=0.0)
    world = MujocoRobot(WALK, phys, seed=0)
    quantum = 2 * math.pi / (phys.encoder_counts_per_rev * phys.gear_ratio)
    t = 0.5
    got = np.array(world.hip_angles_rad(t))
    late = world.truth_at(t - 0.004).hip_angle_rad[0]
    now = world.truth_at(t).hip_angle_rad[0]
    assert np.all(np.abs(got - late) <= quantum + 1e-12)
    assert np.abs(got - now).max() > 5 * quantum  # the swing legs moved on meanwhile
    k = np.array(got) / quantum
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)  # whole counts (wrapped by whole turns)


def test_same_seed_same_world_other_seed_other_noise_same_build():
    a, b, c = (MujocoRobot(WALK, FAST, seed=s) for s in (5, 5, 6))
    ts = np.arange(0.0, 0.5, 1 / 300)
    sa = [a.strain_ue(leg, t) for t in ts for leg in range(6)]
    sb = [b.strain_ue(leg, t) for t in ts for leg in range(6)]
    sc = [c.strain_ue(leg, t) for t in ts for leg in range(6)]
    assert sa == sb
    assert sa != sc and np.abs(np.subtract(sa, sc)).max() < 30.0  # noise differs, the walk does not
    np.testing.assert_array_equal(a.spread.gauge_gain, c.spread.gauge_gain)  # the build is not the run
    other_build = MujocoRobot(WALK, dataclasses.replace(FAST, build_seed=2), seed=5)
    assert not np.array_equal(a.spread.gauge_gain, other_build.spread.gauge_gain)


def test_queries_older_than_the_ring_are_refused_and_the_sampler_speaks_nanoseconds():
    world = MujocoRobot(WALK, FAST, seed=0)
    sampler = MujocoSampler(world)
    assert sampler.strain_ue(2, 100_000_000) == world.strain_ue(2, 0.1)
    world.advance_to(3.0)
    with pytest.raises(ValueError, match="older than the ring"):
        world.strain_ue(0, 0.5)


def test_gaits_for_the_seed_speeds_and_a_jog_with_an_aerial_phase():
    assert for_speed(0.2).cycle_time_s == pytest.approx(0.917, rel=0.01)
    jog = simulate(gait("jog"), FAST, duration_s=2.1, sample_hz=500.0)
    assert jog.aerial_fraction > 0.05 and jog.speed_mps > 0.4
    assert abs(jog.ground_force_n[:, 2].mean() / WEIGHT_N - 1.0) < 0.05


def test_terrains_build_and_a_walk_on_a_slope_climbs():
    up = simulate(WALK, dataclasses.replace(FAST, terrain="tilted", slope_rad=0.05), duration_s=2.0, sample_hz=100.0)
    climbed = up.truth.com_m[-1, 2] - up.truth.com_m[0, 2]
    ran = up.truth.com_m[-1, 0] - up.truth.com_m[0, 0]
    assert ran > 0.2 and climbed == pytest.approx(ran * math.tan(0.05), abs=0.004)  # uphill along +x
    bumps = MujocoRobot(WALK, dataclasses.replace(FAST, terrain="bumps", warmup_s=0.0))
    assert bumps.model.nhfield == 1 and bumps.model.hfield_data.max() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="terrain"):
        PhysicsParams(terrain="ice")
