"""host.kinematics (seed 5.1) and host.pose (seed eqs. 2-5): hand-worked cases, scipy rotations, the robot's truth."""
import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim.robot import RobotParams, VirtualRobot
from host.kinematics import RHEX_HIP_POSITIONS_M, toe_positions_body
from host.pose import (anchor_support_frame, body_world_pose, chain_support_frame, rpy_from_matrix,
                       support_frame_link, support_frame_link_scalar, tripod_pose, tripod_pose_scalar, wrap_angle_rad,
                       wrap_angle_scalar)

# --- kinematics ---


def test_toe_position_hand_worked():
    hips = RHEX_HIP_POSITIONS_M
    l = np.full(6, 0.17)
    toes = toe_positions_body(np.zeros(6), l, np.zeros(6))
    assert np.allclose(toes, hips + [0.0, 0.0, -0.17])  # theta = 0: straight down
    toes = toe_positions_body(np.full(6, math.pi / 2), l, np.zeros(6))
    assert np.allclose(toes, hips + [-0.17, 0.0, 0.0])  # a quarter turn in the walking sense: toe behind the hip
    toes = toe_positions_body(np.full(6, 0.3), l, np.full(6, -0.1))  # theta + delta = 0.2
    assert np.allclose(toes, hips + [-0.17 * math.sin(0.2), 0.0, -0.17 * math.cos(0.2)])
    # wrapped and unwrapped hip angles give the same toe
    assert np.allclose(toe_positions_body(np.full(6, 3.0), l, np.zeros(6)),
                       toe_positions_body(np.full(6, 3.0 - 2 * math.pi), l, np.zeros(6)))


def test_toe_positions_match_the_robots_truth():
    """Independent code, same conventions: the host's kinematics on the truth's (theta, l, delta) gives its toes."""
    p = RobotParams()
    tr = VirtualRobot(p).truth(np.linspace(0.0, p.cycle_time_s, 400))
    toes = toe_positions_body(tr.hip_angle_rad, tr.leg_length_m, tr.deflection_rad, p.hip_positions_m)
    assert toes.shape == (400, 6, 3)
    assert np.max(np.abs(toes - tr.toe_body_m)) < 1e-12


def test_kinematics_rejects_bad_shapes_and_propagates_nan():
    with pytest.raises(ValueError):
        toe_positions_body(np.zeros(5), np.zeros(5), np.zeros(5))
    with pytest.raises(ValueError):
        toe_positions_body(np.zeros(6), np.zeros(6), np.zeros(6), np.zeros((5, 3)))
    l = np.full(6, 0.17)
    l[2] = np.nan
    toes = toe_positions_body(np.zeros(6), l, np.zeros(6))
    assert np.all(np.isnan(toes[2, [0, 2]])) and np.all(np.isfinite(toes[[0, 1, 3, 4, 5]]))


# --- pose: hand-worked ---


def test_level_tripod_hand_worked():
    h = 0.15
    s0, s1, s2 = np.array([0.0, 0.0, -h]), np.array([1.0, 0.0, -h]), np.array([0.0, 1.0, -h])
    p = tripod_pose(s0, s1, s2)
    assert np.allclose(p.frame, np.eye(3))  # eq. 2: q1 = x, q2 = y, q3 = z (up, towards the body)
    assert np.allclose(p.com_m, [0.0, 0.0, h])  # eq. 4: u = -A s0
    assert p.roll_rad == pytest.approx(0.0) and p.pitch_rad == pytest.approx(0.0) and p.height_m == pytest.approx(h)
    assert p.yaw_in_support_rad == pytest.approx(0.0)
    # the other toe order: q3 = q1 x q2 would point down; it is flipped up, keeping a right-handed frame
    p = tripod_pose(s0, s2, s1)
    assert np.allclose(p.frame, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    assert np.linalg.det(p.frame) == pytest.approx(1.0)
    assert p.height_m == pytest.approx(h) and p.yaw_in_support_rad == pytest.approx(-math.pi / 2)


def test_tilted_plane_hand_worked():
    # ground tilted so that the toes in front are lower: the body, seen from the ground, is pitched nose up
    a = 0.1  # rad
    pts = [np.array([x, y, -0.15 - x * math.tan(a)]) for x, y in ((0.0, 0.0), (0.2, 0.1), (-0.2, 0.1))]
    p = tripod_pose(*pts)
    assert p.pitch_rad == pytest.approx(-a)  # positive pitch lowers the nose; here the nose is raised
    assert p.roll_rad == pytest.approx(0.0, abs=1e-12)
    assert p.height_m == pytest.approx(0.15 * math.cos(a))  # distance of the origin from the plane


def test_degenerate_tripods_are_nan():
    s = np.zeros(3)
    p = tripod_pose(s, s, np.array([1.0, 0, 0]))
    assert np.isnan(p.height_m)
    p = tripod_pose(np.array([0.0, 0, -1]), np.array([1.0, 0, -1]), np.array([2.0, 0, -1]))  # collinear
    assert np.isnan(p.roll_rad)
    assert tripod_pose_scalar((0.0, 0, -1), (1.0, 0, -1), (2.0, 0, -1)) is None


# --- pose: against scipy rotations ---

YAWS_DEG = [0.0, 30.0, 89.0, 90.0, 91.0, 135.0, 179.0, 180.0, -179.0, -135.0, -91.0, -90.0, -89.0, 250.0, -300.0]


def _scene(yaw, pitch, roll, pos, toes_world):
    """Body-frame toes of world-fixed toes, for a body at (yaw, pitch, roll) (rad) and position pos (world)."""
    r = Rotation.from_euler("ZYX", [yaw, pitch, roll])  # R = Rz(yaw) Ry(pitch) Rx(roll), intrinsic
    return r.inv().apply(toes_world - pos), r


def test_rpy_from_matrix_matches_scipy():
    rng = np.random.default_rng(0)
    ang = np.c_[rng.uniform(-math.pi, math.pi, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(-math.pi, math.pi, 200)]
    mats = Rotation.from_euler("ZYX", ang).as_matrix()
    roll, pitch, yaw = rpy_from_matrix(mats)
    assert np.allclose(np.c_[yaw, pitch, roll], ang, atol=1e-12)
    # and the robot's own matrices (its truth rpy_rad convention)
    from firmware_sim.robot import VirtualRobot as VR
    rpy = ang[:, ::-1]
    assert np.allclose(VR.rotation_matrices(rpy), mats, atol=1e-12)


@pytest.mark.parametrize("yaw_deg", YAWS_DEG)
def test_tripod_pose_against_scipy_for_any_yaw_and_toe_order(yaw_deg):
    rng = np.random.default_rng(int(yaw_deg) % 997)
    yaw, pitch, roll = math.radians(yaw_deg), 0.04, -0.03
    pos = np.array([1.5, -2.0, 0.16])
    toes_world = np.array([[1.7, -1.9, 0.0], [1.3, -1.85, 0.0], [1.5, -2.2, 0.0]])
    toes_world[:, :2] += rng.normal(0.0, 0.01, (3, 2))
    body, r = _scene(yaw, pitch, roll, pos, toes_world)
    for order in itertools.permutations(range(3)):
        p = tripod_pose(*(body[i] for i in order))
        assert p.roll_rad == pytest.approx(roll, abs=1e-12)
        assert p.pitch_rad == pytest.approx(pitch, abs=1e-12)
        assert p.height_m == pytest.approx(pos[2], abs=1e-12)
        assert p.frame[2] @ (-body[order[0]]) > 0.0  # q3 towards the body
        # tie Q to the world from the world positions of the toes (yaw of the first edge), then recover the pose
        e = toes_world[order[1]] - toes_world[order[0]]
        psi = math.atan2(e[1], e[0])
        yaw_raw, position = body_world_pose(p, psi, toes_world[order[0], :2])
        assert wrap_angle_rad(yaw_raw - yaw) == pytest.approx(0.0, abs=1e-12)
        assert np.allclose(position, pos, atol=1e-12)
        # the seed's plain arctan form of the yaw would lose the quadrant beyond +-90 deg; arctan2 does not
        b1 = r.apply([1.0, 0.0, 0.0])
        assert math.atan2(b1[1], b1[0]) == pytest.approx(wrap_angle_scalar(yaw), abs=1e-12)


def test_scalar_pose_equals_vectorised():
    rng = np.random.default_rng(4)
    for _ in range(50):
        pts = rng.normal(0.0, 0.2, (3, 3)) + [0.0, 0.0, -0.15]
        v = tripod_pose(*pts)
        a, s0, u, roll, pitch, yaw, h = tripod_pose_scalar(*(tuple(p) for p in pts))
        assert np.allclose(np.reshape(a, (3, 3)), v.frame, atol=1e-14)
        assert np.allclose(u, v.com_m, atol=1e-14)
        assert np.allclose([roll, pitch, yaw, h], [v.roll_rad, v.pitch_rad, v.yaw_in_support_rad, v.height_m],
                           atol=1e-14)
        q = tripod_pose(*(rng.normal(0.0, 0.2, (3, 3)) + [0.0, 0.0, -0.15]))
        dpsi, dxy = support_frame_link(v, q)
        qa = tuple(q.frame.ravel())
        assert np.allclose(support_frame_link_scalar(a, s0, qa, tuple(q.origin_m)), [dpsi, *dxy], atol=1e-14)


def test_anchor_then_world_pose_returns_the_anchor():
    body, _ = _scene(2.0, 0.01, 0.02, np.array([0.3, 0.4, 0.15]),
                     np.array([[0.5, 0.5, 0.0], [0.1, 0.6, 0.0], [0.3, 0.2, 0.0]]))
    p = tripod_pose(*body)
    psi, pq = anchor_support_frame(p, 2.0, np.array([0.3, 0.4]))
    yaw, pos = body_world_pose(p, psi, pq)
    assert yaw == pytest.approx(2.0) and np.allclose(pos, [0.3, 0.4, 0.15])


def test_chained_strides_follow_a_turning_body_past_180_degrees():
    """Strides of alternating tripods whose toes are world-fixed while down; the body turns 40 deg a stride. The
    chain (link in double support, then the next tripod alone) recovers the world pose with the yaw unwrapped."""
    rng = np.random.default_rng(9)
    tripod_local = np.array([[0.2, 0.12, 0.0], [-0.2, 0.12, 0.0], [0.0, -0.16, 0.0]])
    other_local = np.array([[0.0, 0.16, 0.0], [0.2, -0.12, 0.0], [-0.2, -0.12, 0.0]])
    yaw, pos = 0.3, np.array([0.0, 0.0, 0.15])

    def place(local, yaw, pos):
        r = Rotation.from_euler("Z", yaw)
        w = pos + r.apply(local)
        w[:, 2] = 0.0
        return w

    down = place(tripod_local, yaw, pos)
    body, _ = _scene(yaw, 0.01, -0.02, pos, down)
    p = tripod_pose(*body)
    psi, pq = anchor_support_frame(p, yaw, pos[:2])
    yaws = []
    for stride in range(12):
        # move and turn during the stride (the toes stay put)
        yaw_mid, pos_mid = yaw + 0.2, pos + [0.05 * math.cos(yaw), 0.05 * math.sin(yaw), 0.002]
        body, _ = _scene(yaw_mid, 0.02, 0.01, pos_mid, down)
        got_yaw, got_pos = body_world_pose(tripod_pose(*body), psi, pq)
        yaws.append(float(got_yaw))
        assert wrap_angle_rad(got_yaw - yaw_mid) == pytest.approx(0.0, abs=1e-10)
        assert np.allclose(got_pos, pos_mid, atol=1e-10)
        # double support: the next tripod touches down (placed by the body pose, with a little scatter)
        yaw, pos = yaw + 0.4, pos + [0.1 * math.cos(yaw), 0.1 * math.sin(yaw), 0.0]
        local = (other_local if stride % 2 == 0 else tripod_local) + np.c_[rng.normal(0, 0.01, (3, 2)), np.zeros(3)]
        new_down = place(local, yaw, pos)
        body_old, _ = _scene(yaw, -0.01, 0.0, pos, down)
        body_new, _ = _scene(yaw, -0.01, 0.0, pos, new_down)
        dpsi, dxy = support_frame_link(tripod_pose(*body_old), tripod_pose(*body_new))
        psi, pq = chain_support_frame(psi, pq, dpsi, dxy)
        down = new_down
    unwrapped = np.unwrap(yaws)
    assert unwrapped[-1] - unwrapped[0] == pytest.approx(11 * 0.4, abs=1e-9)  # 4.4 rad: well past 180 deg
