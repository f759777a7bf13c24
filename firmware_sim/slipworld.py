"""An exact SLIP runner: the ground truth that the SLIP analysis (host/slip.py) must recover exactly.

A point mass m on a massless spring leg (stiffness kappa, rest length q_r0) runs on flat ground: symmetric stance
phases about mid-stance (leg vertical, COM at its lowest) and ballistic flights between them, which makes the gait
periodic by construction (liftoff is the mirror image of touchdown, and a flight returns to the touchdown height
with the vertical speed reversed). Each step is one tripod's stance of a hexapod running as a SLIP (SLIP seed
section 3.1: "three legs function as a single virtual leg spring"), two steps a cycle.

Shares no code with the analysis (docs/decisions.md#the-ground-truth-shares-no-code-with-the-estimators): the stance is integrated in polar coordinates (leg length q and
angle theta from the vertical, Lagrange's equations) where the analysis uses Cartesian ones, and the forces come
from the spring law here, not from a fit. Sagittal frame as in the SLIP seed: y forward, z up.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.integrate import solve_ivp

GRAVITY_MPS2 = 9.80665


class SlipGait(NamedTuple):
    """A sampled run of the exact SLIP: arrays (N,) at ``rate_hz``."""

    t_s: np.ndarray
    f_y_n: np.ndarray  # ground reaction force on the body, fore/aft
    f_z_n: np.ndarray  # vertical
    y_m: np.ndarray  # COM position (world; y = 0 at the first sample)
    z_m: np.ndarray
    vy_mps: np.ndarray
    vz_mps: np.ndarray
    rate_hz: float
    cycle_time_s: float  # two steps
    stance_time_s: float
    mean_speed_mps: float
    mass_kg: float
    kappa_n_per_m: float
    q_r0_m: float


def _stance_half(mass_kg: float, kappa: float, q_r0: float, q_mid: float, speed_mid: float):
    """Mid-stance (theta = 0, q = q_mid, q' = 0, theta' = speed / q) to liftoff (q = q_r0), polar coordinates:
    q'' = q theta'^2 - g cos theta + (kappa / m)(q_r0 - q);  theta'' = (g sin theta - 2 q' theta') / q."""

    def rhs(_t, s):
        q, th, dq, dth = s
        return (dq, dth, q * dth * dth - GRAVITY_MPS2 * math.cos(th) + kappa / mass_kg * (q_r0 - q),
                (GRAVITY_MPS2 * math.sin(th) - 2.0 * dq * dth) / q)

    def liftoff(_t, s):
        return s[0] - q_r0

    liftoff.terminal, liftoff.direction = True, 1.0
    sol = solve_ivp(rhs, (0.0, 5.0), (q_mid, 0.0, 0.0, speed_mid / q_mid), method="DOP853", rtol=1e-12, atol=1e-14,
                    dense_output=True, events=liftoff)
    if not sol.t_events[0].size:
        raise ValueError("the SLIP does not lift off within 5 s")
    return sol, float(sol.t_events[0][0])


def slip_cycle_time_s(mass_kg: float, kappa_n_per_m: float, q_r0_m: float, q_mid_m: float,
                      speed_mid_mps: float) -> float:
    """The cycle (two steps: stance and flight each) of the gait ``slip_running_gait`` would make, without sampling
    it. Raises ValueError as it does."""
    sol, t_half = _stance_half(mass_kg, kappa_n_per_m, q_r0_m, q_mid_m, speed_mid_mps)
    q, th, dq, dth = sol.y[:, -1]
    vz_lo = dq * math.cos(th) - q * dth * math.sin(th)
    if vz_lo <= 0:
        raise ValueError("the SLIP leaves the ground moving down: not a running gait")
    return 2.0 * (2.0 * t_half + 2.0 * vz_lo / GRAVITY_MPS2)


def slip_running_gait(mass_kg: float = 11.94, kappa_n_per_m: float = 6100.0, q_r0_m: float = 0.171,
                      q_mid_m: float = 0.135, speed_mid_mps: float = 0.6, cycles: int = 6,
                      rate_hz: float = 1000.0, start_at_midstance: bool = False) -> SlipGait:
    """``cycles`` cycles of periodic SLIP running sampled at ``rate_hz``, starting at the apex of a flight (or, with
    ``start_at_midstance``, at the first mid-stance, so that one sample is exactly there).
    Defaults: the SLIP seed's fitted tripod (kappa 6100 N/m, q_r0 0.171 m, m 11.94 kg, section 3.4.2). Raises
    ValueError when the mid-stance state does not give a running gait (no liftoff, or liftoff moving down)."""
    sol, t_half = _stance_half(mass_kg, kappa_n_per_m, q_r0_m, q_mid_m, speed_mid_mps)
    q, th, dq, dth = sol.y[:, -1]
    # theta grows with forward motion: the COM is at y = q sin(theta), z = q cos(theta) from the toe
    vy_lo = dq * math.sin(th) + q * dth * math.cos(th)
    vz_lo = dq * math.cos(th) - q * dth * math.sin(th)
    if vz_lo <= 0:
        raise ValueError("the SLIP leaves the ground moving down: not a running gait")
    t_flight = 2.0 * vz_lo / GRAVITY_MPS2
    step = 2.0 * t_half + t_flight
    y_lo = q * math.sin(th)  # COM ahead of the toe at liftoff
    step_length = 2.0 * y_lo + vy_lo * t_flight
    n = int(round(2 * cycles * step * rate_hz))
    t = np.arange(n) / rate_hz
    # phase 0 = apex, flight half, stance, flight half
    fl_half = 0.5 * t_flight
    t_gait = t + (fl_half + t_half if start_at_midstance else 0.0)
    phase = np.mod(t_gait, step)
    k = np.floor(t_gait / step)
    f_y, f_z, y, z, vy, vz = (np.zeros(n) for _ in range(6))
    apex_z = q * math.cos(th) + vz_lo**2 / (2 * GRAVITY_MPS2)
    # flight before the stance: apex at phase 0, touchdown at fl_half
    pre = phase < fl_half
    stance = (phase >= fl_half) & (phase <= fl_half + 2 * t_half)
    post = phase > fl_half + 2 * t_half
    toe = (k + 0.5) * step_length  # the toe of step k; the apex of step k is half a step length behind it
    for mask, tau in ((pre, phase), (post, phase - step)):
        tt = tau[mask]  # time since the (this or next) apex
        y[mask] = toe[mask] - 0.5 * step_length + np.where(tau[mask] < 0, step_length, 0.0) + vy_lo * tt
        z[mask] = apex_z - 0.5 * GRAVITY_MPS2 * tt**2
        vy[mask] = vy_lo
        vz[mask] = -GRAVITY_MPS2 * tt
    s = phase[stance] - fl_half - t_half  # time since mid-stance, in [-t_half, t_half]
    st = sol.sol(np.abs(s))
    sign = np.sign(s)
    q_s, th_s, dq_s, dth_s = st[0], sign * st[1], sign * st[2], st[3]  # time reversal mirrors theta and q'
    y[stance] = toe[stance] + q_s * np.sin(th_s)
    z[stance] = q_s * np.cos(th_s)
    vy[stance] = dq_s * np.sin(th_s) + q_s * dth_s * np.cos(th_s)
    vz[stance] = dq_s * np.cos(th_s) - q_s * dth_s * np.sin(th_s)
    spring = kappa_n_per_m * (q_r0_m - q_s)  # along the leg, toe -> COM
    f_y[stance] = spring * np.sin(th_s)
    f_z[stance] = spring * np.cos(th_s)
    y -= y[0]
    return SlipGait(t, f_y, f_z, y, z, vy, vz, rate_hz, 2.0 * step, 2.0 * t_half, step_length / step, mass_kg,
                    kappa_n_per_m, q_r0_m)
