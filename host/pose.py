"""Body pose from a tripod of stance toes (LegNet seed section 5.1, eqs. 2-5), made robust where the seed's formulas
are not (background.md#estimation): arctan2 instead of arctan, the support normal forced towards the body, yaw and horizontal
position chained stride to stride through world-fixed support frames.

Frames and conventions
----------------------
- Body frame B (REP-103): x forward, y left, z up, origin at the hip plane (host.kinematics).
- World frame W: z up, level ground z = 0 (the seed's "a priori information about the ground").
- Orientation R_WB = Rz(yaw) Ry(pitch) Rx(roll): intrinsic Z-Y'-X'', scipy ``Rotation.from_euler("ZYX", [yaw,
  pitch, roll])``; a world vector is R_WB @ body vector. Positive roll lifts the left side, positive pitch lowers
  the nose (as firmware_sim/robot.py's truth ``rpy_rad``). Recovered from a matrix with arctan2:
  roll = atan2(R21, R22), pitch = atan2(-R20, hypot(R21, R22)), yaw = atan2(R10, R00).

The support frame Q (seed eqs. 2-3), for stance toes s0, s1, s2 in B:
    e1 = (s1 - s0) / |s1 - s0|,  e2 = (s2 - s0) / |s2 - s0|
    q1 = e1,  q2 = (e2 - (q1.e2) q1) / |...|,  q3 = q1 x q2                                        (eq. 2)
    r(b) = A b - A s0,  A = [q1 q2 q3]^T                                                            (eq. 3)
The sign of q3 depends on the order of the toes: if q3 points away from the body (q3 . (0 - s0) < 0) we negate q2
and q3, which keeps Q right-handed and puts the body on its +z side. A maps body vectors to Q coordinates, so
R_QB = A: the body's orientation relative to the ground plane.
    u = -A s0                                                                                       (eq. 4)
is the body origin in Q; its z component is the height of the hip plane above the ground.

Rotations (seed eq. 5). With b1 = A e_x, b2 = A e_y, b3 = A e_z (the body axes in Q):
    pitch = atan2(-pi3(b1), hypot(pi3(b2), pi3(b3))),  roll = atan2(pi3(b2), pi3(b3))
i.e. the ZYX angles of R_QB from its third row (= q3 in body coordinates); they need no yaw. The seed's
alpha = arctan(pi3 b1 / |(pi1 b1, pi2 b1)|) equals -pitch here (its sign convention), its gamma =
arcsin(pi3 b2) equals this roll only to first order (= roll exactly when pitch = 0), and its beta is not a yaw
angle of ZYX; we use arctan2 throughout so that no quadrant is lost.

Yaw and horizontal position (seed 5.1, last paragraph): during a stride the toes are world-fixed, so Q is rigidly
attached to W. With level ground, Q's z axis is W's and its origin (the toe s0) is on z = 0, so the tie is a yaw
psi_Q and a horizontal origin p_Q: R_WB = Rz(psi_Q) A, p_WB = p_Q + Rz(psi_Q) u. Then the body's world yaw is
psi_Q + yaw_Q (yaw_Q = atan2(A10, A00), the ZYX yaw of A) exactly, since rotations about z compose additively.
- ``anchor_support_frame``: tie Q to a known body pose (the first stride, or a stride whose start was missed).
- ``support_frame_link``: where the next tripod's Q lies in the current one, from one instant at which all six toes
  are down (double support): the relative yaw dpsi = atan2(M10 - M01, M00 + M11) of M = A_old A_new^T (the best
  rotation about the common normal) and the new origin in the old frame d = A_old (s0_new - s0_old), z dropped.
- ``chain_support_frame``: psi_new = psi_old + dpsi, p_new = p_old + Rz(psi_old) d_xy. Chained stride to stride,
  psi_Q is a real number that is never wrapped; the output yaw is unwrapped against the previous estimate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class TripodPose(NamedTuple):
    """The pose of the body relative to a tripod's support frame Q; arrays of shape (...) unless noted."""

    frame: np.ndarray  # (..., 3, 3) A = [q1 q2 q3]^T (eq. 3), = R_QB
    origin_m: np.ndarray  # (..., 3) s0, the origin of Q, in the body frame
    com_m: np.ndarray  # (..., 3) u = -A s0 (eq. 4): the body origin in Q
    roll_rad: np.ndarray  # relative to the ground plane
    pitch_rad: np.ndarray
    yaw_in_support_rad: np.ndarray  # ZYX yaw of A in (-pi, pi]; meaningful only with Q's tie to the world
    height_m: np.ndarray  # u_z > 0: hip-plane origin above the ground plane


def rpy_from_matrix(rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) (rad) of rotation matrices (..., 3, 3) as R = Rz(yaw) Ry(pitch) Rx(roll), by arctan2."""
    r = np.asarray(rot, dtype=float)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 2, 1], r[..., 2, 2]))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return roll, pitch, yaw


def support_frame(s0: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """A = [q1 q2 q3]^T (..., 3, 3) of toes (..., 3) in the body frame (seed eqs. 2-3), q3 towards the body.
    NaN for coincident or collinear toes."""
    s0, s1, s2 = (np.asarray(s, dtype=float) for s in (s0, s1, s2))
    with np.errstate(invalid="ignore", divide="ignore"):
        e1 = s1 - s0
        e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
        e2 = s2 - s0
        e2 = e2 / np.linalg.norm(e2, axis=-1, keepdims=True)
        q1 = e1  # eq. 2
        q2 = e2 - np.sum(q1 * e2, axis=-1, keepdims=True) * q1
        q2 = q2 / np.linalg.norm(q2, axis=-1, keepdims=True)
        q3 = np.cross(q1, q2)
        # background.md#estimation: the sign of q3 follows the toe order; make it point towards the body (origin of B).
        flip = np.where(np.sum(q3 * s0, axis=-1, keepdims=True) > 0.0, -1.0, 1.0)
    return np.stack([q1, q2 * flip, q3 * flip], axis=-2)  # eq. 3: rows q1, q2, q3


def tripod_pose(s0: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> TripodPose:
    """Pose of the body in the support frame of three stance toes (..., 3) given in the body frame (eqs. 2-5)."""
    s0 = np.asarray(s0, dtype=float)
    a = support_frame(s0, s1, s2)
    u = -np.einsum("...ij,...j->...i", a, s0)  # eq. 4
    roll, pitch, yaw = rpy_from_matrix(a)  # eq. 5, by arctan2 (module docstring)
    return TripodPose(a, s0, u, roll, pitch, yaw, u[..., 2])


def anchor_support_frame(pose: TripodPose, body_yaw_rad, body_xy_m) -> tuple[np.ndarray, np.ndarray]:
    """(psi_Q, p_Q (..., 2)): the tie of Q to the world that puts the body at world yaw ``body_yaw_rad`` and
    horizontal position ``body_xy_m`` (..., 2) at the instant of ``pose``."""
    psi = np.asarray(body_yaw_rad, dtype=float) - pose.yaw_in_support_rad
    c, s = np.cos(psi), np.sin(psi)
    u = pose.com_m
    xy = np.asarray(body_xy_m, dtype=float)
    return psi, np.stack([xy[..., 0] - (c * u[..., 0] - s * u[..., 1]), xy[..., 1] - (s * u[..., 0] + c * u[..., 1])],
                         axis=-1)


def support_frame_link(old: TripodPose, new: TripodPose) -> tuple[np.ndarray, np.ndarray]:
    """(dpsi, d_xy (..., 2)): the new support frame in the old one, from one instant with all six toes down."""
    m = np.einsum("...ij,...kj->...ik", old.frame, new.frame)  # A_old A_new^T: Q_new coordinates -> Q_old
    dpsi = np.arctan2(m[..., 1, 0] - m[..., 0, 1], m[..., 0, 0] + m[..., 1, 1])
    d = np.einsum("...ij,...j->...i", old.frame, new.origin_m - old.origin_m)
    return dpsi, d[..., :2]


def chain_support_frame(psi_old, p_old, dpsi, d_xy) -> tuple[np.ndarray, np.ndarray]:
    """psi_new = psi_old + dpsi, p_new = p_old + Rz(psi_old) d_xy (module docstring)."""
    psi_old = np.asarray(psi_old, dtype=float)
    c, s = np.cos(psi_old), np.sin(psi_old)
    d = np.asarray(d_xy, dtype=float)
    p = np.asarray(p_old, dtype=float)
    return psi_old + dpsi, np.stack([p[..., 0] + c * d[..., 0] - s * d[..., 1], p[..., 1] + s * d[..., 0] + c * d[..., 1]],
                                    axis=-1)


def body_world_pose(pose: TripodPose, psi_q, p_q) -> tuple[np.ndarray, np.ndarray]:
    """(yaw (rad, not unwrapped), position (..., 3) m) of the body in the world, for Q tied by (psi_Q, p_Q)."""
    psi = np.asarray(psi_q, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    u = pose.com_m
    p = np.asarray(p_q, dtype=float)
    pos = np.stack([p[..., 0] + c * u[..., 0] - s * u[..., 1], p[..., 1] + s * u[..., 0] + c * u[..., 1], u[..., 2]],
                   axis=-1)
    return psi + pose.yaw_in_support_rad, pos


def wrap_angle_rad(a):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


# --- the same formulas on plain floats, for the per-cycle streaming path (a few microseconds instead of numpy's
# per-call overhead); tests hold them to the vectorised functions above ---

_PI, _TWO_PI = math.pi, 2.0 * math.pi


def wrap_angle_scalar(a: float) -> float:
    """Wrap one angle to (-pi, pi]."""
    return _PI - (_PI - a) % _TWO_PI


def tripod_pose_scalar(s0, s1, s2):
    """``tripod_pose`` for three toes given as (x, y, z) float triples. Returns (A as a 9-tuple row-major, s0, u
    (3-tuple), roll, pitch, yaw_in_support, height), or None for coincident or collinear toes."""
    x0, y0, z0 = s0
    ax, ay, az = s1[0] - x0, s1[1] - y0, s1[2] - z0
    bx, by, bz = s2[0] - x0, s2[1] - y0, s2[2] - z0
    na = math.sqrt(ax * ax + ay * ay + az * az)
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    if not (na > 0.0 and nb > 0.0):
        return None
    ax, ay, az = ax / na, ay / na, az / na  # q1 = e1 (eq. 2)
    bx, by, bz = bx / nb, by / nb, bz / nb  # e2
    dot = ax * bx + ay * by + az * bz
    cx, cy, cz = bx - dot * ax, by - dot * ay, bz - dot * az
    nc = math.sqrt(cx * cx + cy * cy + cz * cz)
    if not nc > 0.0:
        return None
    cx, cy, cz = cx / nc, cy / nc, cz / nc  # q2
    nx, ny, nz = ay * cz - az * cy, az * cx - ax * cz, ax * cy - ay * cx  # q3 = q1 x q2
    if nx * x0 + ny * y0 + nz * z0 > 0.0:  # q3 away from the body: flip q2 and q3 (background.md#estimation)
        cx, cy, cz, nx, ny, nz = -cx, -cy, -cz, -nx, -ny, -nz
    u = (-(ax * x0 + ay * y0 + az * z0), -(cx * x0 + cy * y0 + cz * z0), -(nx * x0 + ny * y0 + nz * z0))  # eq. 4
    roll = math.atan2(ny, nz)  # eq. 5 by arctan2: third row of A = q3
    pitch = math.atan2(-nx, math.hypot(ny, nz))
    yaw = math.atan2(cx, ax)  # atan2(A10, A00)
    return (ax, ay, az, cx, cy, cz, nx, ny, nz), (x0, y0, z0), u, roll, pitch, yaw, u[2]


def support_frame_link_scalar(a_old, s0_old, a_new, s0_new) -> tuple[float, float, float]:
    """``support_frame_link`` on 9-tuples A and triples s0: (dpsi, d_x, d_y)."""
    o, n = a_old, a_new
    m00 = o[0] * n[0] + o[1] * n[1] + o[2] * n[2]
    m01 = o[0] * n[3] + o[1] * n[4] + o[2] * n[5]
    m10 = o[3] * n[0] + o[4] * n[1] + o[5] * n[2]
    m11 = o[3] * n[3] + o[4] * n[4] + o[5] * n[5]
    dx, dy, dz = s0_new[0] - s0_old[0], s0_new[1] - s0_old[1], s0_new[2] - s0_old[2]
    return (math.atan2(m10 - m01, m00 + m11), o[0] * dx + o[1] * dy + o[2] * dz, o[3] * dx + o[4] * dy + o[5] * dz)
