"""A camera's view of the truth (``legnet evaluate --truth camera``): what a lab would have scored against.

The seed's Table 2 (LegNet seed 4.2) compared the leg model with a "ground truth visual test station": a high-speed
camera (RadLake HR-1000) at 125 Hz, processed off-line; its body pose (seed 5.2, Fig. 6) came from tracked markers on
the body. Here the perfect truth at the sampling instants (estimation.TruthLog) is turned into that measurement:

- Frames at ``rate_hz`` (125 Hz), their phase against the LegNet cycles drawn at random (the camera is not
  synchronised with the network). Each frame sees the truth at its own instant (linear interpolation of the 300 Hz
  truth) and is compared with the estimate of the cycle nearest in time (up to half a cycle, 1.7 ms, apart): the
  off-line join a lab would make.
- Leg configuration: the toe marker's position in the leg's plane with ``noise_m`` (1 mm) of Gaussian noise per
  axis: l gets noise_m along the leg, delta noise_m / l across it.
- Body pose: three markers at hips 0, 3 and 4 (front left, front right, right middle: a triangle spanning the body,
  as seed Fig. 6's three markers), each with ``noise_m`` per axis in the world; the pose is their least-squares rigid
  fit (Kabsch). Roll, pitch, yaw and position come from that fit.
- Contact is not something a camera sees: the stance scoring keeps the world's contact at the nearest cycle.
The seed's body tracker had "a 5 mm mean accuracy" (seed 5.2): ``--camera-noise-mm 5`` models that one.
"""
from __future__ import annotations

import numpy as np

SEED_TABLE2 = {  # LegNet seed Table 2: NRMSE % of (l, delta) of one leg, five runs per speed
    "walk 0.2 m/s": [(1.29, 10.34), (1.19, 7.77), (1.29, 8.77), (1.14, 6.38), (1.29, 8.89)],
    "walk 0.45 m/s": [(1.25, 15.00), (1.11, 16.95), (1.12, 12.01), (1.11, 12.97), (1.23, 9.61)],
}
CAMERA_HZ = 125.0  # seed 4.2
MARKER_HIPS = (0, 3, 4)


def _rot(rpy: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), (N, 3, 3)."""
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                     np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                     np.stack([-sp, cp * sr, cp * cr], -1)], -2)


def _kabsch(body: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rigid motion (R (N, 3, 3), x (N, 3)) with world ~ R body + x, markers body (M, 3), world (N, M, 3)."""
    cb = body.mean(0)
    cw = world.mean(1)
    h = np.einsum("mi,nmj->nij", body - cb, world - cw[:, None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", vt.transpose(0, 2, 1), u.transpose(0, 2, 1))))
    fix = np.ones((len(d), 3))
    fix[:, 2] = d
    rot = np.einsum("nji,nj,nkj->nik", vt, fix, u)
    return rot, cw - np.einsum("nij,j->ni", rot, cb)


def camera_view(est: dict, truth: dict, hip_positions_m, rate_hz: float = CAMERA_HZ, noise_m: float = 1e-3,
                seed: int = 0) -> tuple[dict, dict]:
    """(estimate rows, camera truth rows), one per camera frame (module docstring), to be scored like the perfect
    truth (evaluation.score)."""
    rng = np.random.default_rng(seed)
    t = np.asarray(truth["t_s"], dtype=float)
    period = 1.0 / rate_hz
    tf = np.arange(t[0] + rng.uniform(0.0, period), t[-1], period)
    if tf.size < 2:
        raise ValueError("the run is too short for two camera frames")
    k = np.clip(np.searchsorted(t, tf), 1, len(t) - 1)
    idx = np.where(np.abs(t[k - 1] - tf) <= np.abs(t[k] - tf), k - 1, k)

    def at(a):
        a = np.asarray(a, dtype=float)
        flat = a.reshape(len(t), -1)
        return np.stack([np.interp(tf, t, flat[:, j]) for j in range(flat.shape[1])], -1).reshape((len(tf),) + a.shape[1:])

    n = len(tf)
    l = at(truth["leg_length_m"])
    d = at(truth["deflection_rad"])
    cam = {"t_s": tf, "leg_length_m": l + rng.normal(0.0, noise_m, l.shape),
           "deflection_rad": d + rng.normal(0.0, noise_m, d.shape) / np.maximum(l, 1e-3),
           "hip_angle_rad": np.asarray(truth["hip_angle_rad"])[idx], "contact": np.asarray(truth["contact"])[idx]}
    if "ground_height_m" in truth:
        cam["ground_height_m"] = np.asarray(truth["ground_height_m"])[idx]
    pos, rpy = at(truth["body_position_m"]), at(truth["rpy_rad"])
    markers = np.asarray(hip_positions_m, dtype=float)[list(MARKER_HIPS)]
    world = np.einsum("nij,mj->nmi", _rot(rpy), markers) + pos[:, None, :] + rng.normal(0.0, noise_m, (n, len(markers), 3))
    rot, x = _kabsch(markers, world)
    roll = np.arctan2(rot[:, 2, 1], rot[:, 2, 2])
    pitch = np.arctan2(-rot[:, 2, 0], np.hypot(rot[:, 2, 1], rot[:, 2, 2]))
    yaw = np.unwrap(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))
    yaw += np.round((rpy[0, 2] - yaw[0]) / (2 * np.pi)) * 2 * np.pi  # on the truth's unwrapped branch
    cam["body_position_m"] = x
    cam["rpy_rad"] = np.stack([roll, pitch, yaw], -1)
    rows = {key: (np.asarray(v)[idx] if np.ndim(v) >= 1 and len(v) == len(t) else v) for key, v in est.items()}
    return rows, cam
