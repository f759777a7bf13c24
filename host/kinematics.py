"""Toe positions in the body frame (LegNet seed section 5.1): s_i(theta_i, sigma_i) = h_i^theta_i o m(sigma_i).

Conventions (the same as firmware_sim/robot.py's docstring, written out again here because host/ must not share
code with the truth):

- Body frame REP-103: x forward, y left, z up, origin at the hip plane. Legs 0..5 = LF, LM, LR, RF, RM, RR.
- Hip angle theta (rad) about the body's lateral (y) axis: 0 = leg straight down, increasing in the direction the
  legs recirculate when walking forward (the stance toe moves backward). Any real value (wrapped or not).
- Leg configuration (seed section 3): polar coordinates (l, delta) of the toe in the hip clamp frame C_i, delta in
  the same sense as theta; the clamp frame's rest direction is straight down the leg.
- h_i^theta (seed 5.1) rotates C_i by theta about y and moves it to hip_i: with u(a) = (-sin a, 0, -cos a),

      s_i = hip_i + l_i u(theta_i + delta_i).

Hip positions are configuration; ``RHEX_HIP_POSITIONS_M`` holds background.md#rhex's SimSect values (there y forward: corner
legs (+-0.10, +-0.20, 0), middle legs (+-0.15, 0, 0)) in the REP-103 body frame.
"""

from __future__ import annotations

import numpy as np

NUM_LEGS = 6
LEG_NAMES = ("LF", "LM", "LR", "RF", "RM", "RR")

RHEX_HIP_POSITIONS_M = np.array([
    [0.20, 0.10, 0.0],  # LF
    [0.00, 0.15, 0.0],  # LM
    [-0.20, 0.10, 0.0],  # LR
    [0.20, -0.10, 0.0],  # RF
    [0.00, -0.15, 0.0],  # RM
    [-0.20, -0.10, 0.0],  # RR
])
RHEX_HIP_POSITIONS_M.setflags(write=False)


def check_hip_positions(hip_positions_m) -> np.ndarray:
    """(6, 3) float array of hip positions (m) in the body frame, or ValueError."""
    h = np.array(hip_positions_m, dtype=float)
    if h.shape != (NUM_LEGS, 3) or not np.all(np.isfinite(h)):
        raise ValueError(f"hip positions must be {NUM_LEGS} finite (x, y, z) triples in metres, got shape {h.shape}")
    return h


def toe_positions_body(hip_angle_rad: np.ndarray, length_m: np.ndarray, deflection_rad: np.ndarray,
                       hip_positions_m=RHEX_HIP_POSITIONS_M) -> np.ndarray:
    """Toe positions s_i (m) in the body frame, shape (..., 6, 3), from hip angles, lengths and deflections of shape
    (..., 6) (broadcast together) and hip positions (6, 3). NaN in, NaN out (invalid legs stay invalid)."""
    hips = check_hip_positions(hip_positions_m)
    theta, l, d = np.broadcast_arrays(np.asarray(hip_angle_rad, dtype=float), np.asarray(length_m, dtype=float),
                                      np.asarray(deflection_rad, dtype=float))
    if theta.shape[-1:] != (NUM_LEGS,):
        raise ValueError(f"leg arrays must have a last axis of {NUM_LEGS}, got shape {theta.shape}")
    alpha = theta + d  # seed 5.1: h_i^theta rotates the clamp frame by theta; the toe sits at delta in it
    out = np.empty(theta.shape + (3,))
    out[..., 0] = hips[:, 0] - l * np.sin(alpha)  # s_i = hip_i + l u(theta + delta)
    out[..., 1] = hips[:, 1] + 0.0 * l  # NaN where l is NaN: an invalid leg has no toe at all
    out[..., 2] = hips[:, 2] - l * np.cos(alpha)
    return out
