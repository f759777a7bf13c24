"""Is it a spring-loaded inverted pendulum? The SLIP analysis of running (SLIP seed, Altendorfer et al., sections
3.3-3.4, Table 1, Figs. 3-4), each stage its own function of arrays.

Conventions (the seed's, section 3.4.1 footnote 4): sagittal plane, ``y`` fore/aft (positive forward), ``z``
vertical (positive up); gravity g = (0, -g). Forces are the summed ground reaction forces on the robot (N), ``f_z``
vertical, ``f_y`` fore/aft. Times in seconds, positions in metres, stiffness in N/m. Arrays are 1-D of one length N
(samples of a uniformly sampled record, rate ``fs_hz``) unless a docstring says otherwise.

The pipeline (``analyze_running`` runs it all):

1. ``lowpass_forces``: 2nd-order Butterworth at 50 Hz (seed 3.3), zero phase. ``filtfilt`` runs the filter twice,
   which squares the magnitude (4th-order roll-off, -6 dB at the design cutoff; background.md#estimation): the design cutoff is
   raised by Winter's two-pass correction so the combined response is -3 dB at 50 Hz, as a 50 Hz filter should be.
2. ``force_minima``: the minima of the vertical force isolate strides; a stride (two steps, one per tripod) runs from
   one minimum to the second next (seed 3.3, footnote 2). A flight's "minimum" is its middle (the apex), found from
   the flanks of the stance peaks on either side, never a filter ripple next to touchdown or lift-off.
3. ``spectrum_criterion``: running only if the power spectrum of the vertical force peaks at twice the cycle
   frequency and the power within +-epsilon of that peak is more than 0.8 of the total (seed 3.3, after [16]).
4. ``integrate_stride``: velocities and positions by integrating (F - m g) / m over each stride with the seed's
   integration constants (3.3): initial vertical speed from periodicity (back to the initial height after one
   stride), initial forward speed so the stride's mean forward speed equals the measured average speed, initial
   height the neutral height 0.164 m, initial fore/aft position irrelevant (0).
5. ``fitting_populations``: per step, from the vertical minimum of the COM (mid-stance; the pivot, i.e. the centre
   of pressure, is assumed below it, footnote 4) to the next zero crossing of the vertical COM force F_z - m g
   (seed 3.4.1).
6. ``fit_hooke``: b/|b| (kappa_1 - kappa_2 |b|) = m (b'' - g), linear least squares in (kappa_1, kappa_2);
   kappa = kappa_2, q_r0 = kappa_1 / kappa_2 (seed 3.4.1, the displayed equation).
7. ``simulate_slip``: the SLIP stance (then ballistic flight if the leg reaches its rest length) with scipy's
   ``solve_ivp`` and events, over the same time as the data, from the data's state at the minimum (seed 3.4.1).
8. ``percent_errors``: Delta X_L1 = 100 ||X - X_SLIP||_1 / Range(X), Delta X_L2 = 100 ||X - X_SLIP||_2 / ||X||_2 for
   X in {z, y, z', y'} and their average Delta_Lp (seed 3.4.1). The seed's ||.||_1 is an integral over time, which
   leaves Delta_L1 in seconds; we use the time average (1/T) integral |.| dt so that it is a percentage of the range.
   Norms are sums over the samples times the sample spacing.
9. ``cross_validate``: r = floor(N / 20) interleaved, evenly spaced fitting populations of length floor(N / r), each
   fitted alone and scored on itself and on its complement (seed 3.4.1); r = 2 for populations of 10-39 samples.
10. ``noise_floor``: delta X / Range(X) from a 1 % force error (delta F = 0.01 F, seed 3.4.1) and the uncertainty of
    the forward-speed integration constant, propagated through the same integration and averaged over the stride.
    Position offsets (initial height and fore/aft position) are left out "because it is an offset" (seed 3.4.1).

``analyze_kinematics`` is the same fit from positions alone (no force plate): accelerations by differentiating, for
LegNet's own estimate of the body's path.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from scipy import integrate, signal

STANDARD_GRAVITY_MPS2 = 9.80665
NEUTRAL_HEIGHT_M = 0.164  # seed 3.3: RHex's height with all legs vertical, the initial height of every stride
BUTTERWORTH_ORDER = 2  # seed 3.3
BUTTERWORTH_CUTOFF_HZ = 50.0  # seed 3.3
SPECTRUM_RATIO_MIN = 0.8  # seed 3.3: integrated power around the maximum / total > 0.8
CROSS_VALIDATION_SAMPLES = 20  # seed 3.4.1: r = floor(N / 20) fitting populations
FORCE_RELATIVE_ERROR = 0.01  # seed 3.4.1: delta F_ground ~ 0.01 F_ground
# Forward-speed integration constant: the seed matched the stride's mean speed to the average over both plates; its
# uncertainty is not given. 1 % of the speed, the same relative size as the force error, unless the caller knows better.
FORWARD_SPEED_RELATIVE_ERROR = 0.01
X_NAMES = ("y", "z", "vy", "vz")  # Table 1's order: y, z, y', z'


class SlipError(ValueError):
    """The data cannot be analysed as asked (too short, no strides, no population); the message says why."""


# ---------------------------------------------------------------------------------------------------------------
# 1. filter


def two_pass_cutoff_hz(cutoff_hz: float, fs_hz: float, order: int = BUTTERWORTH_ORDER) -> float:
    """Design cutoff (Hz) of a Butterworth low-pass that, run forward and backward (``sosfiltfilt``), is -3 dB at
    ``cutoff_hz``. Two passes square |H|: |H(f)|^2 = 1/2 needs (f/f_d)^(2n) = sqrt(2) - 1 in the analogue prototype
    (Winter, Biomechanics and Motor Control of Human Movement, 2009, sec. 3.4.4.3, correction factor
    C = (2^(1/2) - 1)^(1/(2n)), 0.802 for n = 2), then pre-warped for the bilinear transform."""
    correction = (math.sqrt(2.0) - 1.0) ** (1.0 / (2 * order))
    warped = math.tan(math.pi * cutoff_hz / fs_hz) / correction
    design = fs_hz / math.pi * math.atan(warped)
    if not 0 < design < fs_hz / 2:
        raise SlipError(f"cutoff {cutoff_hz} Hz is not below the Nyquist frequency of {fs_hz} Hz")
    return design


def lowpass_forces(force: np.ndarray, fs_hz: float, cutoff_hz: float = BUTTERWORTH_CUTOFF_HZ,
                   order: int = BUTTERWORTH_ORDER) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``force`` (N,), seed 3.3: order 2, -3 dB at 50 Hz after both passes
    (``two_pass_cutoff_hz``). Second-order sections; the ends are padded by odd reflection over three time
    constants of the cutoff (``sosfiltfilt``'s default padding is a few samples only, background.md#estimation)."""
    force = np.asarray(force, dtype=float)
    sos = signal.butter(order, two_pass_cutoff_hz(cutoff_hz, fs_hz, order), btype="low", fs=fs_hz, output="sos")
    padlen = min(force.size - 1, int(math.ceil(3.0 * fs_hz / cutoff_hz)))
    return signal.sosfiltfilt(sos, force, padtype="odd", padlen=padlen)


# ---------------------------------------------------------------------------------------------------------------
# 2. strides


VALLEY_LEVEL = 0.25  # a valley's edges: where the force is a quarter of the way from the valley's floor to its peak
VALLEY_CUTOFF_HZ = 20.0  # zero-phase low-pass of the force whose crossings place the valleys' middles
EDGE_PEAK_RATIO = 0.95  # a stance peak at the record's first or last sample counts if this close to the other side's


def _crossing(f: np.ndarray, i: int, level: float) -> float:
    """Where the straight line between samples i and i + 1 of ``f`` crosses ``level`` (fractional index)."""
    d = f[i + 1] - f[i]
    return i + ((level - f[i]) / d if d != 0 else 0.5)


def force_minima(f_z: np.ndarray, fs_hz: float, cycle_time_s: float) -> np.ndarray:
    """Indices of the vertical force's minima, one per step (two per stride, seed 3.3 and footnote 2): the middle of
    each valley between two stance peaks. A flight's force is zero throughout (and a low-pass filter puts ripples
    next to touchdown and lift-off): its "minimum" is the middle of the flight, which for a symmetric gait is the
    apex, where the COM's height is stationary and the neutral height belongs; without a flight it is the force's
    minimum.

    Found in two passes. (1) The valleys: the minima of the force smoothed by a zero-phase low-pass at the step
    frequency 2 / t_c (two steps a cycle), which leaves one smooth dip per step, with no flat part or filter ripple
    to land on; at most one per 0.6 of a step. (2) Each valley's middle, on the force low-passed again at
    ``VALLEY_CUTOFF_HZ`` (zero phase, so that mains hum at 50 or 60 Hz, which the seed's 50 Hz filter passes at
    -3 to -5 dB, is gone; a symmetric filter keeps a symmetric valley's middle where it is): in the step around it,
    the stance peak on either side (the largest force of each half), the floor (the smallest force between them), and
    the two instants the force crosses ``VALLEY_LEVEL`` of the way from the floor to each peak, falling after the left
    peak and rising before the right one (linear interpolation); the valley's middle is half way between them,
    rounded to a sample.
    The crossings lie on the flanks of the stance peaks, where the force is steep, so noise and mains hum well below
    a quarter of the peak move them little, and by symmetry the middle is exact for a symmetric gait whatever the
    filter. A valley whose step is cut by either end of the record is left out unless the record ends on a stance peak
    (``EDGE_PEAK_RATIO``): a cut flank would move that side's crossing."""
    f_z = np.asarray(f_z, dtype=float)
    n = f_z.size
    step = 0.5 * cycle_time_s * fs_hz  # samples
    if n < 3 or not np.ptp(f_z) > 0:
        return np.zeros(0, dtype=int)
    step_hz = 2.0 / cycle_time_s
    if step_hz < 0.45 * fs_hz:
        sos = signal.butter(BUTTERWORTH_ORDER, step_hz, btype="low", fs=fs_hz, output="sos")
        smooth = signal.sosfiltfilt(sos, f_z, padtype="odd", padlen=min(n - 1, int(math.ceil(2 * step))))
    else:
        smooth = f_z
    coarse, _ = signal.find_peaks(-smooth, distance=max(1, int(0.6 * step)))
    if VALLEY_CUTOFF_HZ < 0.45 * fs_hz:  # the crossings on a copy without mains hum (50 or 60 Hz pass the 50 Hz filter)
        sos = signal.butter(BUTTERWORTH_ORDER, VALLEY_CUTOFF_HZ, btype="low", fs=fs_hz, output="sos")
        pad = min(n - 1, int(math.ceil(3 * fs_hz / VALLEY_CUTOFF_HZ)))
        f_z = signal.sosfiltfilt(sos, f_z, padtype="odd", padlen=pad)
    half = int(round(0.5 * step))
    out = []
    for v in coarse:
        lo, hi = max(0, v - half), min(n - 1, v + half)
        pl = lo + int(np.argmax(f_z[lo:v + 1]))
        pr = v + int(np.argmax(f_z[v:hi + 1]))
        if pr - pl < 2:
            continue
        # a step cut by the record's end has its peak there only if the record ends on it: a peak at the edge lower
        # than the other side's is a flank, which would move the crossing; such a valley is left out
        if (pl == 0 and f_z[pl] < EDGE_PEAK_RATIO * f_z[pr]) or (pr == n - 1 and f_z[pr] < EDGE_PEAK_RATIO * f_z[pl]):
            continue
        floor = float(np.min(f_z[pl:pr + 1]))
        level_l = floor + VALLEY_LEVEL * (f_z[pl] - floor)
        level_r = floor + VALLEY_LEVEL * (f_z[pr] - floor)
        below_l = np.flatnonzero(f_z[pl:pr + 1] < level_l)
        below_r = np.flatnonzero(f_z[pl:pr + 1] < level_r)
        if not below_l.size or not below_r.size:  # a plateau: no valley between these peaks
            out.append(v)
            continue
        t_l = _crossing(f_z, pl + int(below_l[0]) - 1, level_l)
        t_r = _crossing(f_z, pl + int(below_r[-1]), level_r)
        out.append(int(round(0.5 * (t_l + t_r))))
    return np.asarray(sorted(set(out)), dtype=int)


def strides_from_minima(minima: np.ndarray) -> list[tuple[int, int, int]]:
    """Strides as (start, middle, end) indices of consecutive vertical-force minima: a stride holds two steps,
    start..middle and middle..end (seed 3.3). Strides follow each other without overlap."""
    minima = np.asarray(minima)
    return [(int(minima[i]), int(minima[i + 1]), int(minima[i + 2])) for i in range(0, minima.size - 2, 2)]


# ---------------------------------------------------------------------------------------------------------------
# 3. power-spectrum criterion


class SpectrumCheck(NamedTuple):
    peak_hz: float  # frequency of the global maximum of P(f) (the mean removed)
    expected_hz: float  # 2 f_c = 2 / T_c
    epsilon_hz: float
    ratio: float  # integral of P over 2 f_c +- epsilon / integral over all f
    running: bool
    reason: str  # empty when running


def spectrum_criterion(f_z: np.ndarray, fs_hz: float, cycle_time_s: float, ratio_min: float = SPECTRUM_RATIO_MIN,
                       epsilon_hz: float | None = None) -> SpectrumCheck:
    """Seed 3.3: running only if the maximum of the power spectrum P(f) of the vertical force is at twice the cycle
    frequency f_c = 1/T_c (two steps a cycle) and the integrated P(f) over [2 f_c - eps, 2 f_c + eps] over the total
    exceeds 0.8. The mean (the robot's weight) is removed first: at f = 0 it would dominate any total. eps defaults
    to f_c / 2, half way to the neighbouring harmonics f_c and 3 f_c, which "includes the global maximum alone". The
    peak is at 2 f_c if it is within one frequency bin or 5 % of it, whichever is wider."""
    f_z = np.asarray(f_z, dtype=float)
    fc = 1.0 / cycle_time_s
    expected = 2.0 * fc
    eps = 0.5 * fc if epsilon_hz is None else epsilon_hz
    freqs, power = signal.periodogram(f_z - f_z.mean(), fs=fs_hz, window="hann", detrend=False)
    total = integrate.trapezoid(power, freqs)
    if f_z.size < 2 or not total > 0:
        return SpectrumCheck(float("nan"), expected, eps, 0.0, False, "the vertical force is constant")
    peak = float(freqs[int(np.argmax(power))])
    band = (freqs >= expected - eps) & (freqs <= expected + eps)
    ratio = float(integrate.trapezoid(power[band], freqs[band]) / total) if band.sum() > 1 else 0.0
    tolerance = max(freqs[1] - freqs[0], 0.05 * expected)
    if abs(peak - expected) > tolerance:
        reason = f"power spectrum peaks at {peak:.2f} Hz, not at 2 f_c = {expected:.2f} Hz (seed 3.3: not running)"
    elif ratio <= ratio_min:
        reason = f"power within {eps:.2f} Hz of 2 f_c is {ratio:.2f} of the total, not above {ratio_min} (seed 3.3)"
    else:
        reason = ""
    return SpectrumCheck(peak, expected, eps, ratio, not reason, reason)


# ---------------------------------------------------------------------------------------------------------------
# 4. integration


class StrideKinematics(NamedTuple):
    """COM trajectory over one stride (arrays (M,)), from the forces by integration (seed 3.3)."""

    t_s: np.ndarray  # time since the stride's first sample
    y_m: np.ndarray
    z_m: np.ndarray
    vy_mps: np.ndarray
    vz_mps: np.ndarray
    f_y_n: np.ndarray  # the ground reaction force the trajectory came from
    f_z_n: np.ndarray


def integrate_stride(f_y: np.ndarray, f_z: np.ndarray, fs_hz: float, mass_kg: float, forward_speed_mps: float,
                     neutral_height_m: float = NEUTRAL_HEIGHT_M) -> StrideKinematics:
    """Integrate one stride's forces (M,) (or stacks of strides (..., M)) to velocities and positions with the
    seed's integration constants (3.3):
    m y'' = F_y, m z'' = F_z - m g (trapezoidal rule); z(0) = neutral height; z'(0) from periodicity, z(T) = z(0);
    y'(0) so that the stride's mean y' is ``forward_speed_mps``; y(0) = 0 (irrelevant)."""
    f_y = np.asarray(f_y, dtype=float)
    f_z = np.asarray(f_z, dtype=float)
    if f_z.shape[-1] < 3:
        raise SlipError("a stride needs at least 3 samples")
    t = np.arange(f_z.shape[-1]) / fs_hz
    duration = t[-1]
    a_y = f_y / mass_kg
    a_z = f_z / mass_kg - STANDARD_GRAVITY_MPS2
    dv_y = integrate.cumulative_trapezoid(a_y, t, initial=0.0, axis=-1)
    dv_z = integrate.cumulative_trapezoid(a_z, t, initial=0.0, axis=-1)
    dz = integrate.cumulative_trapezoid(dv_z, t, initial=0.0, axis=-1)
    vz0 = -dz[..., -1:] / duration  # periodicity: z(T) = z0 + vz0 T + dz(T) = z0
    vy0 = forward_speed_mps - integrate.trapezoid(dv_y, t, axis=-1)[..., None] / duration  # mean speed matched
    v_y = vy0 + dv_y
    v_z = vz0 + dv_z
    y = integrate.cumulative_trapezoid(v_y, t, initial=0.0, axis=-1)
    z = neutral_height_m + vz0 * t + dz
    return StrideKinematics(t, y, z, v_y, v_z, f_y, f_z)


# ---------------------------------------------------------------------------------------------------------------
# 5. fitting populations


def fitting_population(z: np.ndarray, f_z: np.ndarray, mass_kg: float, step_start: int, step_end: int
                       ) -> tuple[int, int] | None:
    """The population of one step (seed 3.4.1): from the COM's vertical minimum within [step_start, step_end) to the
    next zero crossing of the vertical COM force F_z - m g (inclusive, the first sample at or below zero). None if
    the force does not cross zero before the step's end."""
    z = np.asarray(z)
    net = np.asarray(f_z) - mass_kg * STANDARD_GRAVITY_MPS2
    i0 = step_start + int(np.argmin(z[step_start:step_end]))
    after = np.flatnonzero(net[i0 + 1:step_end + 1] <= 0.0)
    if net[i0] <= 0.0 or after.size == 0:
        return None
    return i0, i0 + 1 + int(after[0])


# ---------------------------------------------------------------------------------------------------------------
# 6. Hooke-law fit


class HookeFit(NamedTuple):
    kappa_n_per_m: float  # kappa = kappa_2
    q_r0_m: float  # q_r0 = kappa_1 / kappa_2
    kappa1_n: float
    residual_rms_n: float


def fit_hooke(b_y: np.ndarray, b_z: np.ndarray, f_y: np.ndarray, f_z: np.ndarray) -> HookeFit:
    """Seed 3.4.1: b/|b| (kappa_1 - kappa_2 |b|) = m (b'' - g) = F (the ground reaction force), with b = (y, z) the
    COM relative to the pivot. Two linear equations per sample in (kappa_1, kappa_2), solved by least squares."""
    b_y, b_z, f_y, f_z = (np.asarray(a, dtype=float) for a in (b_y, b_z, f_y, f_z))
    norm = np.hypot(b_y, b_z)
    u_y, u_z = b_y / norm, b_z / norm
    design = np.concatenate([np.column_stack([u_y, -u_y * norm]), np.column_stack([u_z, -u_z * norm])])
    rhs = np.concatenate([f_y, f_z])
    (k1, k2), *_ = np.linalg.lstsq(design, rhs, rcond=None)
    resid = rhs - design @ np.array([k1, k2])
    q_r0 = k1 / k2 if k2 != 0 else float("nan")
    return HookeFit(float(k2), float(q_r0), float(k1), float(np.sqrt(np.mean(resid**2))))


# ---------------------------------------------------------------------------------------------------------------
# 7. SLIP simulation


class SlipTrajectory(NamedTuple):
    t_s: np.ndarray  # the requested times
    y_m: np.ndarray  # relative to the pivot
    z_m: np.ndarray
    vy_mps: np.ndarray
    vz_mps: np.ndarray
    liftoff_s: float  # when the leg reached q_r0 (then ballistic flight); NaN if it stayed in stance
    fell: bool  # the COM reached the ground: the values after it are NaN


def slip_acceleration(b_y, b_z, kappa_n_per_m: float, q_r0_m: float, mass_kg: float):
    """SLIP stance dynamics with the pivot at the origin: m b'' = kappa (q_r0 - |b|) b/|b| + m g (seed 3.4.1)."""
    q = np.hypot(b_y, b_z)
    s = kappa_n_per_m * (q_r0_m - q) / (mass_kg * q)
    return s * b_y, s * b_z - STANDARD_GRAVITY_MPS2


def simulate_slip(t_s: np.ndarray, state0: Sequence[float], kappa_n_per_m: float, q_r0_m: float, mass_kg: float,
                  rtol: float = 1e-10, atol: float = 1e-12) -> SlipTrajectory:
    """The SLIP from ``state0`` = (y, z, y', z') at ``t_s[0]`` (pivot at y = 0, z = 0) evaluated at ``t_s`` (M,)
    increasing. Stance until the leg reaches its rest length q_r0 (event, terminal), then ballistic flight to the
    end; a fall (z = 0, event) ends the trajectory, NaN after it."""
    t_s = np.asarray(t_s, dtype=float)
    out = np.full((4, t_s.size), np.nan)

    def rhs(_t, s):
        ay, az = slip_acceleration(s[0], s[1], kappa_n_per_m, q_r0_m, mass_kg)
        return (s[2], s[3], ay, az)

    def liftoff(_t, s):
        return math.hypot(s[0], s[1]) - q_r0_m

    liftoff.terminal, liftoff.direction = True, 1.0

    def fall(_t, s):
        return s[1]

    fall.terminal, fall.direction = True, -1.0

    events = [fall]
    if math.hypot(state0[0], state0[1]) < q_r0_m:  # the leg is compressed: it can lift off
        events.append(liftoff)
    else:  # a leg at or beyond rest length with a positive kappa pulls: no liftoff event from the start
        pass
    sol = integrate.solve_ivp(rhs, (t_s[0], t_s[-1]), np.asarray(state0, dtype=float), method="DOP853",
                              dense_output=True, events=events, rtol=rtol, atol=atol)
    t_end = sol.t[-1]
    inside = t_s <= t_end
    out[:, inside] = sol.sol(t_s[inside])
    liftoff_s, fell = float("nan"), False
    if sol.status == 1:
        if sol.t_events[0].size:
            fell = True
        elif len(events) > 1 and sol.t_events[1].size:
            liftoff_s = float(sol.t_events[1][0])
            y0, z0, vy0, vz0 = sol.y_events[1][0]
            dt = t_s[~inside] - liftoff_s
            z = z0 + vz0 * dt - 0.5 * STANDARD_GRAVITY_MPS2 * dt**2
            flight = np.vstack([y0 + vy0 * dt, z, np.full_like(dt, vy0), vz0 - STANDARD_GRAVITY_MPS2 * dt])
            flight[:, z < 0] = np.nan  # the ground ends the flight: a fall
            fell = bool((z < 0).any())
            out[:, ~inside] = flight
    return SlipTrajectory(t_s, out[0], out[1], out[2], out[3], liftoff_s, fell)


# ---------------------------------------------------------------------------------------------------------------
# 8. errors


class PercentErrors(NamedTuple):
    """Percentages per X in X_NAMES and their average Delta_Lp (seed 3.4.1)."""

    l1: dict
    l2: dict
    l1_avg: float
    l2_avg: float


def percent_errors(data: dict, slip: dict, dt_s: float, mask: np.ndarray | None = None,
                   range_of: dict | None = None) -> PercentErrors:
    """Delta X_L1 = 100 mean|X - X_SLIP| / Range(X) and Delta X_L2 = 100 ||X - X_SLIP||_2 / ||X||_2 for X in
    ``X_NAMES`` (``data`` and ``slip`` map names to arrays (M,)); ``mask`` selects the samples scored (a
    cross-validation population); ``range_of`` gives Range(X) if not of the scored samples. NaN in the SLIP (a fall)
    makes the error NaN."""
    l1, l2 = {}, {}
    for name in X_NAMES:
        x = np.asarray(data[name], dtype=float)
        s = np.asarray(slip[name], dtype=float)
        if mask is not None:
            x, s = x[mask], s[mask]
        e = x - s
        rng = range_of[name] if range_of is not None else float(np.ptp(x))
        norm_x = math.sqrt(np.sum(x * x) * dt_s)
        l1[name] = 100.0 * float(np.mean(np.abs(e))) / rng if rng > 0 else float("nan")
        l2[name] = 100.0 * math.sqrt(np.sum(e * e) * dt_s) / norm_x if norm_x > 0 else float("nan")
    return PercentErrors(l1, l2, float(np.mean(list(l1.values()))), float(np.mean(list(l2.values()))))


# ---------------------------------------------------------------------------------------------------------------
# 9. cross-validation


class CrossValidation(NamedTuple):
    r: int  # number of fitting populations, floor(N / 20)
    l1_fit: float  # means over the r populations (percent)
    l1_cross: float
    l1_cross_std: float
    l2_fit: float
    l2_cross: float
    l2_cross_std: float


def cross_validation_populations(n: int, samples: int = CROSS_VALIDATION_SAMPLES) -> list[np.ndarray]:
    """Seed 3.4.1: r = floor(N / 20) evenly spaced fitting populations of length floor(N / r): population i takes
    samples i, i + r, i + 2 r, ... (index arrays). Short populations (a fast gait, a 300 Hz stream: N < 40, where the
    seed's rule gives r = 1 and no complement) get r = 2 while each half keeps at least 5 samples (N >= 10), our
    extension; below that there is no cross-validation ([])."""
    r = n // samples
    if r < 2:
        r = 2 if n >= 10 else 0
    if r < 2:
        return []
    n_fit = n // r
    return [np.arange(i, n, r)[:n_fit] for i in range(r)]


def cross_validate(population: dict, pivot_y_m: float, mass_kg: float, dt_s: float) -> CrossValidation:
    """Fit each cross-validation population alone (``fit_hooke``), simulate the SLIP from the data's state at the
    minimum, and score it on that population and on its complement (seed 3.4.1). ``population`` maps y, z, vy, vz,
    f_y, f_z, t to arrays (N,); y is absolute, ``pivot_y_m`` the pivot. NaN everywhere if N < 10."""
    n = len(population["t"])
    pops = cross_validation_populations(n)
    nan = float("nan")
    if not pops:
        return CrossValidation(0, nan, nan, nan, nan, nan, nan)
    rel = dict(population, y=population["y"] - pivot_y_m)
    state0 = (rel["y"][0], rel["z"][0], rel["vy"][0], rel["vz"][0])
    ranges = {k: float(np.ptp(rel[k])) for k in X_NAMES}
    l1f, l1c, l2f, l2c = [], [], [], []
    r = len(pops)
    for idx in pops:
        fit = fit_hooke(rel["y"][idx], rel["z"][idx], rel["f_y"][idx], rel["f_z"][idx])
        sim = simulate_slip(rel["t"], state0, fit.kappa_n_per_m, fit.q_r0_m, mass_kg)
        slip = {"y": sim.y_m, "z": sim.z_m, "vy": sim.vy_mps, "vz": sim.vz_mps}
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        ef = percent_errors(rel, slip, dt_s * r, mask, ranges)
        ec = percent_errors(rel, slip, dt_s * r / (r - 1), ~mask, ranges)
        l1f.append(ef.l1_avg), l1c.append(ec.l1_avg), l2f.append(ef.l2_avg), l2c.append(ec.l2_avg)
    return CrossValidation(r, float(np.mean(l1f)), float(np.mean(l1c)), float(np.std(l1c)),
                           float(np.mean(l2f)), float(np.mean(l2c)), float(np.std(l2c)))


# ---------------------------------------------------------------------------------------------------------------
# 10. noise floor


NOISE_FLOOR_DRAWS = 32  # Monte Carlo draws of the force error; seeded, so the floor is the same on every run


def noise_floor(f_y: np.ndarray, f_z: np.ndarray, fs_hz: float, mass_kg: float, forward_speed_mps: float,
                neutral_height_m: float, ranges: dict, force_error: float = FORCE_RELATIVE_ERROR,
                speed_error_mps: float | None = None, draws: int = NOISE_FLOOR_DRAWS) -> dict:
    """Seed 3.4.1: the noise floor delta X / Range(X) per X in X_NAMES (percent) over one stride's forces (M,).
    Two sources, each propagated through ``integrate_stride`` (so the periodicity and mean-speed constants are
    re-solved, as they would be from the erroneous data): a measurement error delta F = 0.01 F per sample (white,
    then low-passed like the data; the RMS deviation over ``draws`` seeded draws) and the forward-speed constant's
    uncertainty (default 1 % of the speed). Added in quadrature, averaged over the stride and divided by
    ``ranges`` (Range(X) of the step's population). The initial height and fore/aft position are offsets and are
    left out (seed: "because it is an offset")."""
    f_y = np.asarray(f_y, dtype=float)
    f_z = np.asarray(f_z, dtype=float)
    fields = ("y_m", "z_m", "vy_mps", "vz_mps")
    base = integrate_stride(f_y, f_z, fs_hz, mass_kg, forward_speed_mps, neutral_height_m)
    rng = np.random.default_rng(0)
    noise = [force_error * np.abs(f) * rng.standard_normal((draws, f.size)) for f in (f_y, f_z)]
    if f_z.size > 12:  # lowpass_forces pads; a stub of a stride is left unfiltered
        sos = signal.butter(BUTTERWORTH_ORDER, two_pass_cutoff_hz(BUTTERWORTH_CUTOFF_HZ, fs_hz), fs=fs_hz,
                            output="sos")
        pad = min(f_z.size - 1, int(math.ceil(3.0 * fs_hz / BUTTERWORTH_CUTOFF_HZ)))
        noise = [signal.sosfiltfilt(sos, n, axis=-1, padtype="odd", padlen=pad) for n in noise]
    k = integrate_stride(f_y + noise[0], f_z + noise[1], fs_hz, mass_kg, forward_speed_mps, neutral_height_m)
    sq = {f: np.mean((getattr(k, f) - getattr(base, f)) ** 2, axis=0) for f in fields}
    dv = FORWARD_SPEED_RELATIVE_ERROR * abs(forward_speed_mps) if speed_error_mps is None else speed_error_mps
    sped = integrate_stride(f_y, f_z, fs_hz, mass_kg, forward_speed_mps + dv, neutral_height_m)
    floor = {}
    for name, f in zip(X_NAMES, fields):
        d = np.sqrt(sq[f] + (getattr(sped, f) - getattr(base, f)) ** 2)
        floor[name] = 100.0 * float(np.mean(d)) / ranges[name] if ranges[name] > 0 else float("nan")
    return floor


# ---------------------------------------------------------------------------------------------------------------
# a step, a run


class StepFit(NamedTuple):
    """One step's SLIP fit (seed 3.4.1, Figs. 3-4). ``data`` and ``slip`` map t, y, z, vy, vz (and for data also
    ay, az, f_y, f_z) to the population's arrays (N,); y relative to the pivot."""

    stride: int
    minimum: int  # 1 or 2: which minimum of the stride (seed Fig. 3 caption)
    start_index: int  # population in the whole record (samples)
    end_index: int
    kappa_n_per_m: float
    q_r0_m: float
    q_rl_m: float  # leg length at the zero crossing of the vertical force (seed Fig. 3, footnote 5)
    errors: PercentErrors
    cross: CrossValidation
    noise_floor: dict  # percent per X
    liftoff_s: float
    fell: bool
    data: dict
    slip: dict

    def summary(self) -> dict:
        """Plain data for JSON."""
        return {"stride": self.stride, "minimum": self.minimum, "start_index": self.start_index,
                "end_index": self.end_index, "kappa_N_per_m": self.kappa_n_per_m, "q_r0_m": self.q_r0_m,
                "q_rl_m": self.q_rl_m, "q_rl_over_q_r0": self.q_rl_m / self.q_r0_m,
                "L1_percent": dict(self.errors.l1, avg=self.errors.l1_avg),
                "L2_percent": dict(self.errors.l2, avg=self.errors.l2_avg),
                "cross_validation": self.cross._asdict(), "noise_floor_percent": self.noise_floor,
                "fell": self.fell}


def minimum_pivot(y: np.ndarray, vz: np.ndarray, i0: int) -> float:
    """The fore/aft position of the COM at its vertical minimum near sample ``i0`` (the sample of least height),
    between samples: where z' crosses zero upwards in [i0 - 1, i0 + 1], y linearly interpolated there (y[i0] if it
    does not). The pivot is below it (seed 3.4.1, footnote 4); taking the sample instead would put the pivot up to
    half a sample's travel (0.5 mm at 1 m/s and 1 kHz) off, which biases kappa by up to 0.5 %."""
    for j in (i0 - 1, i0):
        if 0 <= j and j + 1 < len(vz) and vz[j] <= 0.0 < vz[j + 1]:
            u = -vz[j] / (vz[j + 1] - vz[j])
            return float(y[j] + u * (y[j + 1] - y[j]))
    return float(y[i0])


def fit_population(t_s: np.ndarray, y: np.ndarray, z: np.ndarray, vy: np.ndarray, vz: np.ndarray, f_y: np.ndarray,
                   f_z: np.ndarray, mass_kg: float, dt_s: float, pivot_y_m: float | None = None):
    """Fit and score one population (arrays (N,), y absolute; the pivot at ``pivot_y_m``, default y[0], under the
    vertical minimum): Hooke fit, SLIP simulation from the state at the minimum, L1/L2 errors, cross-validation.
    Returns (HookeFit, SlipTrajectory, PercentErrors, CrossValidation, data dict, slip dict)."""
    pivot = float(y[0]) if pivot_y_m is None else float(pivot_y_m)
    data = {"t": np.asarray(t_s) - t_s[0], "y": np.asarray(y) - pivot, "z": np.asarray(z), "vy": np.asarray(vy),
            "vz": np.asarray(vz), "f_y": np.asarray(f_y), "f_z": np.asarray(f_z)}
    fit = fit_hooke(data["y"], data["z"], data["f_y"], data["f_z"])
    sim = simulate_slip(data["t"], (data["y"][0], data["z"][0], data["vy"][0], data["vz"][0]), fit.kappa_n_per_m,
                        fit.q_r0_m, mass_kg)
    slip = {"t": data["t"], "y": sim.y_m, "z": sim.z_m, "vy": sim.vy_mps, "vz": sim.vz_mps}
    errors = percent_errors(data, slip, dt_s)
    cross = cross_validate(dict(data, y=data["y"] + pivot), pivot, mass_kg, dt_s)
    return fit, sim, errors, cross, data, slip


class RunningAnalysis(NamedTuple):
    spectrum: SpectrumCheck
    strides: list  # (start, middle, end) sample indices
    steps: list  # StepFit
    skipped: list  # (stride, minimum, reason) for steps without a population or whose fit failed
    fs_hz: float
    mass_kg: float


def _population_or_why(z, f_z, mass_kg: float, s0: int, s1: int, skipped: list, stride: int, which: int):
    """The step's fitting population (i0, i1) of at least 4 samples, or None with the reason added to ``skipped``."""
    pop = fitting_population(z, f_z, mass_kg, s0, s1)
    if pop is None:
        skipped.append((stride, which, "the vertical COM force does not cross zero after the minimum"))
        return None
    if pop[1] - pop[0] < 3:
        skipped.append((stride, which, f"population of {pop[1] - pop[0] + 1} samples is too short to fit"))
        return None
    return pop


def _filtered_strides(f_z: np.ndarray, f_y: np.ndarray, fs_hz: float, cycle_time_s: float, filter_forces: bool):
    """(f_z, f_y, spectrum, strides): the forces filtered as in 3.3 (when asked), the running criterion on f_z and
    the strides between its minima; at least two cycles of data."""
    if f_z.size < 2 * cycle_time_s * fs_hz:
        raise SlipError(f"{f_z.size / fs_hz:.3f} s of data is less than two cycles of {cycle_time_s} s")
    if filter_forces:
        f_z = lowpass_forces(f_z, fs_hz)
        f_y = lowpass_forces(f_y, fs_hz)
    return f_z, f_y, spectrum_criterion(f_z, fs_hz, cycle_time_s), strides_from_minima(force_minima(f_z, fs_hz,
                                                                                                  cycle_time_s))


def analyze_running(f_z: np.ndarray, f_y: np.ndarray, fs_hz: float, mass_kg: float, cycle_time_s: float,
                    forward_speed_mps: float, neutral_height_m: float = NEUTRAL_HEIGHT_M, filter_forces: bool = True,
                    require_running: bool = True) -> RunningAnalysis:
    """The whole pipeline over a force record (N,) (module docstring). With ``require_running`` a record failing the
    spectrum criterion yields no steps (the seed drops such trials); the check is still reported."""
    f_z = np.asarray(f_z, dtype=float)
    f_y = np.asarray(f_y, dtype=float)
    if f_z.size != f_y.size:
        raise SlipError("f_z and f_y differ in length")
    f_z, f_y, spectrum, strides = _filtered_strides(f_z, f_y, fs_hz, cycle_time_s, filter_forces)
    steps, skipped = [], []
    if require_running and not spectrum.running:
        return RunningAnalysis(spectrum, strides, steps, skipped, fs_hz, mass_kg)
    dt = 1.0 / fs_hz
    for k, (a, m, b) in enumerate(strides):
        sl = slice(a, b + 1)
        kin = integrate_stride(f_y[sl], f_z[sl], fs_hz, mass_kg, forward_speed_mps, neutral_height_m)
        for which, (s0, s1) in enumerate(((0, m - a), (m - a, b - a)), start=1):
            pop = _population_or_why(kin.z_m, kin.f_z_n, mass_kg, s0, s1, skipped, k, which)
            if pop is None:
                continue
            i0, i1 = pop
            p = slice(i0, i1 + 1)
            fit, sim, errors, cross, data, slip = fit_population(
                kin.t_s[p], kin.y_m[p], kin.z_m[p], kin.vy_mps[p], kin.vz_mps[p], kin.f_y_n[p], kin.f_z_n[p],
                mass_kg, dt, minimum_pivot(kin.y_m, kin.vz_mps, i0))
            if not (fit.kappa_n_per_m > 0 and fit.q_r0_m > 0):
                skipped.append((k, which, f"fit gives kappa {fit.kappa_n_per_m:.4g} N/m, q_r0 {fit.q_r0_m:.4g} m"))
                continue
            data["ay"] = data["f_y"] / mass_kg
            data["az"] = data["f_z"] / mass_kg - STANDARD_GRAVITY_MPS2
            ranges = {x: float(np.ptp(data[x])) for x in X_NAMES}
            floor = noise_floor(kin.f_y_n, kin.f_z_n, fs_hz, mass_kg, forward_speed_mps, neutral_height_m, ranges)
            q_rl = float(math.hypot(data["y"][-1], data["z"][-1]))
            steps.append(StepFit(k, which, a + i0, a + i1, fit.kappa_n_per_m, fit.q_r0_m, q_rl, errors, cross, floor,
                                 sim.liftoff_s, sim.fell, data, slip))
    return RunningAnalysis(spectrum, strides, steps, skipped, fs_hz, mass_kg)


def analyze_simulation(f_z: np.ndarray, f_y: np.ndarray, fs_hz: float, mass_kg: float, cycle_time_s: float,
                       y_m: np.ndarray, z_m: np.ndarray, vy_mps: np.ndarray, vz_mps: np.ndarray,
                       filter_forces: bool = True) -> RunningAnalysis:
    """The pipeline over a simulation's own data (seed 3.5.1: SimSect's fits were made "with force, velocity, and
    position data from SimSect simulations"): the summed ground force (N,) as a plate would give it, and the COM's
    fore/aft and vertical position and velocity (N,) at the same instants, uniformly sampled at ``fs_hz``. Strides
    from the force's minima and populations as in ``analyze_running`` (the force filtered as in 3.3), but the
    vertical minimum is the COM's true one and no integration constant is assumed. No noise floor (NaN): it is
    defined for force-plate errors. The spectrum check is reported, never applied."""
    f_z, f_y = (np.asarray(f, dtype=float) for f in (f_z, f_y))
    y, z, vy, vz = (np.asarray(a, dtype=float) for a in (y_m, z_m, vy_mps, vz_mps))
    if not (f_z.size == f_y.size == y.size == z.size == vy.size == vz.size):
        raise SlipError("forces and COM path differ in length")
    f_z, f_y, spectrum, strides = _filtered_strides(f_z, f_y, fs_hz, cycle_time_s, filter_forces)
    t_s = np.arange(f_z.size) / fs_hz
    dt = 1.0 / fs_hz
    steps, skipped = [], []
    nan_floor = {x: float("nan") for x in X_NAMES}
    for k, (a, m, b) in enumerate(strides):
        for which, (s0, s1) in enumerate(((a, m), (m, b)), start=1):
            pop = _population_or_why(z, f_z, mass_kg, s0, s1, skipped, k, which)
            if pop is None:
                continue
            i0, i1 = pop
            p = slice(i0, i1 + 1)
            fit, sim, errors, cross, data, slip = fit_population(t_s[p], y[p], z[p], vy[p], vz[p], f_y[p], f_z[p],
                                                                 mass_kg, dt, minimum_pivot(y, vz, i0))
            if not (fit.kappa_n_per_m > 0 and fit.q_r0_m > 0):
                skipped.append((k, which, f"fit gives kappa {fit.kappa_n_per_m:.4g} N/m, q_r0 {fit.q_r0_m:.4g} m"))
                continue
            data["ay"] = data["f_y"] / mass_kg
            data["az"] = data["f_z"] / mass_kg - STANDARD_GRAVITY_MPS2
            steps.append(StepFit(k, which, i0, i1, fit.kappa_n_per_m, fit.q_r0_m,
                                 float(math.hypot(data["y"][-1], data["z"][-1])), errors, cross, nan_floor,
                                 sim.liftoff_s, sim.fell, data, slip))
    return RunningAnalysis(spectrum, strides, steps, skipped, fs_hz, mass_kg)


def analyze_kinematics(t_s: np.ndarray, y_m: np.ndarray, z_m: np.ndarray, mass_kg: float, cycle_time_s: float,
                       window_s: float = 0.05) -> RunningAnalysis:
    """The SLIP fit from a measured COM path alone (no force plate): y (fore/aft) and z (height above the ground)
    sampled uniformly at times ``t_s`` (N,), e.g. LegNet's tripod pose. Velocities and accelerations by a
    Savitzky-Golay filter (cubic, ``window_s`` long), the "force" F = m (b'' - g), then steps between the minima of
    that force and the seed's populations, fit and errors as for force-plate data. The spectrum check is made on
    that force. No noise floor (NaN): it is defined for force-plate errors."""
    t_s = np.asarray(t_s, dtype=float)
    dt = float(np.median(np.diff(t_s)))
    fs = 1.0 / dt
    win = max(5, int(round(window_s * fs)) | 1)
    if t_s.size < max(win, 2 * cycle_time_s * fs):
        raise SlipError("the path is shorter than two cycles")
    y, vy, ay = (signal.savgol_filter(np.asarray(y_m, float), win, 3, deriv=d, delta=dt) for d in (0, 1, 2))
    z, vz, az = (signal.savgol_filter(np.asarray(z_m, float), win, 3, deriv=d, delta=dt) for d in (0, 1, 2))
    f_y = mass_kg * ay
    f_z = mass_kg * (az + STANDARD_GRAVITY_MPS2)
    spectrum = spectrum_criterion(f_z, fs, cycle_time_s)
    strides = strides_from_minima(force_minima(f_z, fs, cycle_time_s))
    steps, skipped = [], []
    nan_floor = {x: float("nan") for x in X_NAMES}
    for k, (a, m, b) in enumerate(strides):
        for which, (s0, s1) in enumerate(((a, m), (m, b)), start=1):
            pop = fitting_population(z, f_z, mass_kg, s0, s1)
            if pop is None or pop[1] - pop[0] < 3:
                skipped.append((k, which, "no population (the vertical COM force does not cross zero)"))
                continue
            p = slice(pop[0], pop[1] + 1)
            fit, sim, errors, cross, data, slip = fit_population(t_s[p], y[p], z[p], vy[p], vz[p], f_y[p], f_z[p],
                                                                 mass_kg, dt, minimum_pivot(y, vz, pop[0]))
            if not (fit.kappa_n_per_m > 0 and fit.q_r0_m > 0):
                skipped.append((k, which, f"fit gives kappa {fit.kappa_n_per_m:.4g} N/m, q_r0 {fit.q_r0_m:.4g} m"))
                continue
            data["ay"], data["az"] = ay[p], az[p]
            steps.append(StepFit(k, which, pop[0], pop[1], fit.kappa_n_per_m, fit.q_r0_m,
                                 float(math.hypot(data["y"][-1], data["z"][-1])), errors, cross, nan_floor,
                                 sim.liftoff_s, sim.fell, data, slip))
    return RunningAnalysis(spectrum, strides, steps, skipped, fs, mass_kg)


# ---------------------------------------------------------------------------------------------------------------
# Table 1


NOISE_FLOOR_RATIO_MAX = 0.5  # "well below": the seed's own Table 1 has noise floor / L1 error of 0.22-0.45 per X
MIN_STEPS = 4  # fewer fitted steps than two strides make a mean and a standard deviation of little worth
_CROSS_WHY = "no step's population has the 10 samples a cross-validation needs"
_ERROR_WHY = "no step gave a finite error (every SLIP fell, or X has no range)"
_FLOOR_WHY = "no step has a noise floor (it is defined for force-plate forces, not for a measured path)"


def _mean_std(values) -> list[float]:
    """[mean, std] of the finite values; the std of a single value is NaN (it has none: the cell says "n=1")."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return [float("nan"), float("nan")]
    return [float(v.mean()), float(v.std()) if v.size > 1 else float("nan")]


_ONE_WHY = "n=1: a single value has no standard deviation"


def table1(steps: Sequence[StepFit]) -> dict:
    """The seed's Table 1: mean and standard deviation over the steps of Delta_Lp, Delta_Lp,fit / Delta_Lp,cross,
    Delta_Lp,cross, std(Delta_Lp,cross) and the per-X errors, for p = 1, 2, with the mean noise floor; and the mean
    and std of kappa and q_r0 (seed 3.4.2). Percentages ([mean, std] pairs). ``missing`` maps each cell without data
    ("L2.cross", "noise_floor.vy", ...) to the reason."""
    out: dict = {"steps": len(steps), "kappa_N_per_m": _mean_std(s.kappa_n_per_m for s in steps),
                 "q_r0_m": _mean_std(s.q_r0_m for s in steps)}
    missing = {}
    for p in ("L2", "L1"):
        e = [getattr(s.errors, f"l{p[1]}_avg") for s in steps]
        fit = [getattr(s.cross, f"l{p[1]}_fit") for s in steps]
        cross = [getattr(s.cross, f"l{p[1]}_cross") for s in steps]
        cstd = [getattr(s.cross, f"l{p[1]}_cross_std") for s in steps]
        out[p] = {"avg": _mean_std(e), "fit_over_cross": _mean_std(f / c for f, c in zip(fit, cross)),
                  "cross": _mean_std(cross), "cross_std": _mean_std(cstd)}
        for x in X_NAMES:
            out[p][x] = _mean_std(getattr(s.errors, f"l{p[1]}")[x] for s in steps)
        for cell, v in out[p].items():
            if not np.isfinite(v[0]):
                missing[f"{p}.{cell}"] = _CROSS_WHY if cell in ("fit_over_cross", "cross", "cross_std") else _ERROR_WHY
            elif not np.isfinite(v[1]):
                missing[f"{p}.{cell}.std"] = _ONE_WHY
    for cell in ("kappa_N_per_m", "q_r0_m"):
        if np.isfinite(out[cell][0]) and not np.isfinite(out[cell][1]):
            missing[f"{cell}.std"] = _ONE_WHY
    floors = {x: np.array([s.noise_floor[x] for s in steps], dtype=float) for x in X_NAMES}
    out["noise_floor"] = {x: float(np.mean(f[np.isfinite(f)])) if np.isfinite(f).any() else float("nan")
                          for x, f in floors.items()}
    missing.update({f"noise_floor.{x}": _FLOOR_WHY for x, v in out["noise_floor"].items() if not np.isfinite(v)})
    if not steps:
        missing = {"all": "no step was fitted"}
    out["missing"] = missing
    return out


def analysis_warnings(analysis: "RunningAnalysis", table: dict | None = None) -> list[str]:
    """What makes a result weak, one sentence each: a trial that is not running (seed 3.3: such trials were dropped),
    fewer than ``MIN_STEPS`` fitted steps, and a noise floor not well below the L1 errors (seed 3.4.1: "one would like
    the noise floor to be well below the L1 fitting errors"; here: below ``NOISE_FLOOR_RATIO_MAX`` of the mean L1 error
    of that X, the seed's own ratios being 0.22-0.45)."""
    table = table1(analysis.steps) if table is None else table
    out = []
    sp = analysis.spectrum
    if not sp.running:
        out.append(f"the trial is not running ({sp.reason}): the seed fits running trials only")
    n = len(analysis.steps)
    if n < MIN_STEPS:
        out.append(f"{n} step{'s' if n != 1 else ''} fitted, fewer than {MIN_STEPS} (two strides): the means and "
                   f"standard deviations say little")
    high = []
    for x in X_NAMES:
        floor, l1 = table["noise_floor"][x], table["L1"][x][0]
        if np.isfinite(floor) and np.isfinite(l1) and floor >= NOISE_FLOOR_RATIO_MAX * l1:
            high.append(f"{x} {floor:.3f} % vs {l1:.3f} %")
    if high:
        out.append(f"the noise floor is not well below the L1 errors (below {NOISE_FLOOR_RATIO_MAX} of them, "
                   f"seed 3.4.1): "
                   + ", ".join(high) + "; the fit cannot tell these errors from the force plate's noise")
    return out


def format_table1(table: dict) -> str:
    """Table 1 as text, the seed's layout (percent; the seed's table prints fractions under a "(%)" header). A cell
    without data reads "n/a [k]", note k below the table saying why."""
    notes: list[str] = []
    missing = table.get("missing", {})

    def note(key):
        why = missing.get(key) or missing.get("all", "no data")
        if why not in notes:
            notes.append(why)
        return f"n/a [{notes.index(why) + 1}]"

    def pm(v, key):
        if not np.isfinite(v[0]):
            return f"{note(key):^18}"
        return f"{v[0]:8.3f} ± {v[1]:<7.3f}" if np.isfinite(v[1]) else f"{v[0]:8.3f} ± {note(key + '.std'):<7}"

    def one(v, key):
        return f"{v:.3f}" if np.isfinite(v) else note(key)

    k, q = table["kappa_N_per_m"], table["q_r0_m"]
    def sd(v, key, f):
        return format(v[1], f) if np.isfinite(v[1]) else note(key + ".std")

    head = (f"kappa = {k[0]:.0f} ± {sd(k, 'kappa_N_per_m', '.0f')} N/m, q_r0 = {q[0]:.4f} ± "
            f"{sd(q, 'q_r0_m', '.4f')} m" if np.isfinite(k[0]) else f"kappa and q_r0: {note('all')}")
    lines = [f"SLIP fits to {table['steps']} steps: {head}", "",
             f"{'(%)':<12}{'ΔLp':>18}{'ΔLp,fit/ΔLp,cross':>20}{'ΔLp,cross':>20}{'std(ΔLp,cross)':>20}"]
    for p in ("L2", "L1"):
        t = table[p]
        lines.append(f"{p:<12}{pm(t['avg'], p + '.avg'):>18}{pm(t['fit_over_cross'], p + '.fit_over_cross'):>20}"
                     f"{pm(t['cross'], p + '.cross'):>20}{pm(t['cross_std'], p + '.cross_std'):>20}")
    lines += ["", f"{'(%)':<12}{'ΔyLp':>18}{'ΔzLp':>20}{'ΔẏLp':>20}{'ΔżLp':>20}"]
    for p in ("L2", "L1"):
        lines.append(f"{p:<12}" + "".join(f"{pm(table[p][x], f'{p}.{x}'):>{18 if i == 0 else 20}}"
                                          for i, x in enumerate(X_NAMES)))
    nf = table["noise_floor"]
    lines.append(f"{'noise floor':<12}" + "".join(f"{one(nf[x], f'noise_floor.{x}'):>{18 if i == 0 else 20}}"
                                                  for i, x in enumerate(X_NAMES)))
    lines += [f"[{i}] {why}" for i, why in enumerate(notes, start=1)]
    return "\n".join(lines)
