"""Stance detection from the toe positions (LegNet seed section 5.2): co-planarity, hysteresis, which tripod is down.

Co-planarity measures (toes s_i in the body frame, m)
-----------------------------------------------------
- ``rho_seed_m2``: the seed's rho = sum_i s_i^T s_i - s_bar^T s_bar, s_bar = (1/6) sum_i s_i, over all six toes,
  exactly as printed (m^2). Note its scaling: as printed it subtracts s_bar^T s_bar once, not six times, so it equals
  sum_i |s_i - s_bar|^2 + 5 |s_bar|^2, the toes' spread plus five times the squared mean toe (for the RHex hips
  about 0.25 + 0.11 m^2); with the factor six it would be sum_i |s_i - s_bar|^2, the trace of the toes' scatter
  matrix, i.e. their total spread, large for any spread-out set of toes, coplanar or not. Lifting a tripod by 30 mm
  changes either by a few per cent (the printed form goes down). Neither form measures co-planarity as such; we report the printed one for
  comparison with the seed and do not threshold it.
- ``plane_fit_rms_m`` (used for the decision; background.md#estimation's "RMS form"): the RMS distance of the toes to their
  best-fit (total least squares) plane, sqrt(lambda_min(C) / n), where C = sum_i (s_i - s_bar)(s_i - s_bar)^T over
  the n toes used and lambda_min its smallest eigenvalue (closed form for a symmetric 3x3). It includes every toe
  whose sample is valid that cycle, stance and swing legs alike, and needs at least ``min_toes`` (default 4; a
  plane through three points always fits). All six toes on the ground (double support) give ~0 (sub-millimetre
  with 6-bit strain); tripod support gives the height of the swing toes over the plane (tens of mm).

Decision
--------
- Hysteresis (``hysteresis_state``): the state goes high when the measure exceeds ``rho_high_m`` and low when it
  falls below ``rho_low_m``; in between, and for a cycle with no measure (too few valid toes), it keeps its memory.
  Before the first decision it is undecided.
- Support state per cycle (``Support``): NONE (no measure this cycle, or undecided), DOUBLE (low: all six down),
  TRIPOD_A (legs 0, 2, 4) or TRIPOD_B (legs 1, 3, 5) when high. Which tripod: the one whose valid toes are lower
  along the body z axis on average (``tripod_down``; the swing toes are above the stance toes for a body within a
  few degrees of parallel to level ground, as in the tripod gait).
- Touch-down and lift-off (``StanceRefiner``, an engineering addition to the seed's decision): the co-planarity
  decision lags the contacts by a few cycles at both ends of double support; each leg's strain and the hip speeds
  correct it there (docs/estimation.md "Touch-down and lift-off").

Threshold calibration (not guessed)
-----------------------------------
- ``calibrate_thresholds``: from a labelled calibration run (labels from ground truth contact, e.g.
  ``support_labels_from_contact``), the (low, high) pair, from a grid of candidates between the two classes' values
  of the measure, that maximises the hysteresis detector's accuracy on that run (cycles labelled NONE, i.e. mixed
  contact during touchdown or liftoff, are not scored); ties are broken by taking the tied pair closest, in log
  space, to the centroid of all tied pairs (the middle of the plateau, farthest from both classes).
- ``calibrate_thresholds_unsupervised``: Otsu's two-cluster split of log10 of the measure, with the hysteresis band
  set at a factor sqrt(``hysteresis_ratio``) either side of the split.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple, Sequence

import numpy as np

NUM_LEGS = 6
TRIPOD_A_LEGS = (0, 2, 4)  # LF, LR, RM
TRIPOD_B_LEGS = (1, 3, 5)  # LM, RF, RR
TRIPOD_LEGS = (TRIPOD_A_LEGS, TRIPOD_B_LEGS)
DEFAULT_MIN_TOES = 4


class Support(IntEnum):
    NONE = 0  # no decision this cycle
    DOUBLE = 1  # co-planar: both tripods down
    TRIPOD_A = 2
    TRIPOD_B = 3


class StanceParams(NamedTuple):
    rho_low_m: float  # below: DOUBLE
    rho_high_m: float  # above: TRIPOD_*
    min_toes: int = DEFAULT_MIN_TOES
    method: str = ""  # how the thresholds were found, for the record


# --- co-planarity ---

def rho_seed_m2(toes_m: np.ndarray) -> np.ndarray:
    """The seed's rho = sum s_i^T s_i - s_bar^T s_bar (m^2) of toes (..., 6, 3), as printed (module docstring)."""
    s = np.asarray(toes_m, dtype=float)
    s_bar = s.mean(axis=-2)
    return np.sum(s * s, axis=(-2, -1)) - np.sum(s_bar * s_bar, axis=-1)  # seed 5.2


def smallest_eigenvalue_sym3(c00, c11, c22, c01, c02, c12):
    """Smallest eigenvalue of symmetric 3x3 matrices given by their six entries (arrays broadcast together); the
    trigonometric closed form (Smith 1961). Absolute error ~ 1e-16 of the largest eigenvalue."""
    c00, c11, c22, c01, c02, c12 = (np.asarray(v, dtype=float) for v in (c00, c11, c22, c01, c02, c12))
    q = (c00 + c11 + c22) / 3.0
    p1 = c01 * c01 + c02 * c02 + c12 * c12
    a, b, c = c00 - q, c11 - q, c22 - q
    p2 = a * a + b * b + c * c + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(p > 0.0, 1.0 / p, 0.0)
        a, b, c, d01, d02, d12 = a * inv, b * inv, c * inv, c01 * inv, c02 * inv, c12 * inv
        r = 0.5 * (a * (b * c - d12 * d12) - d01 * (d01 * c - d12 * d02) + d02 * (d01 * d12 - b * d02))
        phi = np.arccos(np.clip(r, -1.0, 1.0)) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * math.pi / 3.0)


def _sum_last(a: np.ndarray) -> np.ndarray:
    """Sum over a short last axis by adding its columns (much faster than a reduce over 6 for millions of rows)."""
    out = a[..., 0].copy()
    for j in range(1, a.shape[-1]):
        out += a[..., j]
    return out


def plane_fit_rms_m(toes_m: np.ndarray, valid: np.ndarray | None = None,
                    min_toes: int = DEFAULT_MIN_TOES) -> np.ndarray:
    """RMS distance (m) of the valid toes (..., 6, 3) to their best-fit plane; NaN where fewer than ``min_toes`` are
    valid (``valid`` (..., 6) bool; None: all, NaN toes count as invalid)."""
    s = np.asarray(toes_m, dtype=float)
    ok = np.isfinite(s[..., 0]) & np.isfinite(s[..., 1]) & np.isfinite(s[..., 2])
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    n = _sum_last(ok.astype(float))
    with np.errstate(invalid="ignore", divide="ignore"):
        inv_n = 1.0 / n
        cols = []
        for k in range(3):
            c = np.where(ok, s[..., k], 0.0)
            mean = _sum_last(c) * inv_n
            cols.append(np.where(ok, c - mean[..., None], 0.0))
        dx, dy, dz = cols
        lam = smallest_eigenvalue_sym3(_sum_last(dx * dx), _sum_last(dy * dy), _sum_last(dz * dz),
                                       _sum_last(dx * dy), _sum_last(dx * dz), _sum_last(dy * dz))
        rms = np.sqrt(np.maximum(lam, 0.0) * inv_n)
    return np.where(n >= min_toes, rms, np.nan)


# --- decision ---

def hysteresis_state(rho: np.ndarray, low: float, high: float) -> np.ndarray:
    """Memory of the two-threshold detector over a sequence rho (N,): +1 high, -1 low, 0 undecided so far. A NaN
    keeps the memory (module docstring). Vectorised: the last crossing, forward-filled."""
    if not low <= high:
        raise ValueError(f"hysteresis needs low <= high, got {low!r} > {high!r}")
    r = np.asarray(rho, dtype=float)
    event = np.where(r > high, 1, np.where(r < low, -1, 0)).astype(np.int8)
    idx = np.where(event != 0, np.arange(r.size), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, event[np.maximum(idx, 0)], 0).astype(np.int8)


def tripod_down(toes_m: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """0 where tripod A's valid toes are lower (body z, mean) than tripod B's, 1 where B's are, -1 where either
    tripod has no valid toe. Toes (..., 6, 3), valid (..., 6)."""
    s = np.asarray(toes_m, dtype=float)
    ok = np.isfinite(s[..., 2]) if valid is None else (np.asarray(valid, dtype=bool) & np.isfinite(s[..., 2]))
    z = np.where(ok, s[..., 2], 0.0)
    a0, a1, a2 = TRIPOD_A_LEGS
    b0, b1, b2 = TRIPOD_B_LEGS
    za, zb = z[..., a0] + z[..., a1] + z[..., a2], z[..., b0] + z[..., b1] + z[..., b2]
    oi = ok.astype(np.int8)
    na, nb = oi[..., a0] + oi[..., a1] + oi[..., a2], oi[..., b0] + oi[..., b1] + oi[..., b2]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(za / na < zb / nb, 0, 1)
    return np.where((na > 0) & (nb > 0), out, -1).astype(np.int8)


def support_from_state(state: np.ndarray, rho: np.ndarray, tripod: np.ndarray) -> np.ndarray:
    """Support (N,) int8 from the hysteresis memory, the measure (NaN: no decision this cycle) and ``tripod_down``."""
    state, tripod = np.asarray(state), np.asarray(tripod)
    sup = np.where(state < 0, Support.DOUBLE,
                   np.where((state > 0) & (tripod >= 0), Support.TRIPOD_A + np.maximum(tripod, 0), Support.NONE))
    return np.where(np.isnan(rho), Support.NONE, sup).astype(np.int8)


def detect_support(toes_m: np.ndarray, valid: np.ndarray | None, params: StanceParams) -> tuple[np.ndarray, np.ndarray]:
    """(support (N,) int8, plane-fit RMS (N,) m) for a sequence of toe sets (N, 6, 3)."""
    rho = plane_fit_rms_m(toes_m, valid, params.min_toes)
    state = hysteresis_state(rho, params.rho_low_m, params.rho_high_m)
    return support_from_state(state, rho, tripod_down(toes_m, valid)), rho


class SupportIntervals(NamedTuple):
    start: np.ndarray  # (K,) first index of each run
    stop: np.ndarray  # (K,) one past its last index
    support: np.ndarray  # (K,) Support of the run


def support_intervals(support: np.ndarray, kinds: Sequence[int] = (Support.TRIPOD_A, Support.TRIPOD_B)) -> SupportIntervals:
    """Maximal runs of one support state among ``kinds`` (default: the tripod-support intervals)."""
    s = np.asarray(support)
    if s.size == 0:
        e = np.zeros(0, dtype=np.int64)
        return SupportIntervals(e, e, e.astype(np.int8))
    edges = np.flatnonzero(np.diff(s)) + 1
    start = np.r_[0, edges]
    stop = np.r_[edges, s.size]
    keep = np.isin(s[start], list(kinds))
    return SupportIntervals(start[keep], stop[keep], s[start][keep])


def support_labels_from_contact(contact: np.ndarray) -> np.ndarray:
    """Truth labels (N,) int8 from contact flags (N, 6): TRIPOD_A / TRIPOD_B where exactly that tripod's three legs
    are down, DOUBLE where all six are, NONE for mixed contact (touchdown and liftoff in progress)."""
    c = np.asarray(contact, dtype=bool)
    a, b = c[:, TRIPOD_A_LEGS], c[:, TRIPOD_B_LEGS]
    out = np.full(c.shape[0], Support.NONE, dtype=np.int8)
    out[a.all(1) & ~b.any(1)] = Support.TRIPOD_A
    out[b.all(1) & ~a.any(1)] = Support.TRIPOD_B
    out[c.all(1)] = Support.DOUBLE
    return out


def detection_accuracy(support: np.ndarray, labels: np.ndarray) -> float:
    """Fraction of the labelled cycles (label != NONE) where the detected support equals the label."""
    lab = np.asarray(labels)
    m = lab != Support.NONE
    if not m.any():
        raise ValueError("no labelled cycles")
    return float(np.mean(np.asarray(support)[m] == lab[m]))


# --- threshold calibration ---

def _hysteresis_accuracy(rho: np.ndarray, high_label: np.ndarray, scored: np.ndarray, low: float, high: float) -> float:
    st = hysteresis_state(rho, low, high)
    return float(np.mean((st[scored] > 0) == high_label[scored]))


def calibrate_thresholds(rho: np.ndarray, labels: np.ndarray, candidates: int = 40,
                         min_toes: int = DEFAULT_MIN_TOES) -> StanceParams:
    """Supervised: the hysteresis pair maximising the detector's accuracy on a labelled run (module docstring).
    ``rho`` (N,) plane-fit RMS in cycle order (NaN allowed), ``labels`` (N,) Support (TRIPOD_* = high)."""
    r = np.asarray(rho, dtype=float)
    lab = np.asarray(labels)
    high_label = (lab == Support.TRIPOD_A) | (lab == Support.TRIPOD_B)
    scored = lab != Support.NONE
    fin = np.isfinite(r) & scored & (r > 0.0)
    lo_vals, hi_vals = r[fin & ~high_label], r[fin & high_label]
    if lo_vals.size == 0 or hi_vals.size == 0:
        raise ValueError("calibrate_thresholds needs labelled cycles of both double and tripod support")
    # Candidates: log-spaced from the low class's 5th percentile to the high class's 95th.
    a, b = np.log(np.percentile(lo_vals, 5)), np.log(np.percentile(hi_vals, 95))
    if not a < b:
        a, b = min(a, b) - 1.0, max(a, b) + 1.0
    grid = np.exp(np.linspace(a, b, candidates))
    acc = np.full((candidates, candidates), -1.0)
    for i in range(candidates):
        for j in range(i, candidates):
            acc[i, j] = _hysteresis_accuracy(r, high_label, scored, grid[i], grid[j])
    best = acc.max()
    ties = np.argwhere(acc >= best)
    centre = ties.mean(axis=0)
    i, j = ties[np.argmin(np.sum((ties - centre) ** 2, axis=1))]
    return StanceParams(float(grid[i]), float(grid[j]), min_toes,
                        f"supervised: max hysteresis accuracy {best:.4f} on {int(scored.sum())} labelled cycles")


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's split of a 1-D sample: the histogram threshold maximising the between-class variance."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2 or v.min() == v.max():
        raise ValueError("Otsu's split needs at least two distinct finite values")
    hist, edges = np.histogram(v, bins=bins)
    mid = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)
    w1 = v.size - w0
    s0 = np.cumsum(hist * mid)
    with np.errstate(invalid="ignore", divide="ignore"):
        m0 = s0 / w0
        m1 = (s0[-1] - s0) / w1
        between = w0 * w1 * (m0 - m1) ** 2
    between = np.nan_to_num(between[:-1], nan=-1.0)
    # an empty gap between the clusters makes a plateau of equal variance: take its middle
    best = np.flatnonzero(between >= between.max() * (1.0 - 1e-12))
    return float(0.5 * (edges[best[0] + 1] + edges[best[-1] + 1]))


def calibrate_thresholds_unsupervised(rho: np.ndarray, hysteresis_ratio: float = 2.0,
                                      min_toes: int = DEFAULT_MIN_TOES) -> StanceParams:
    """Unsupervised: Otsu's split t of log10 rho, low = t / sqrt(ratio), high = t * sqrt(ratio)."""
    r = np.asarray(rho, dtype=float)
    r = r[np.isfinite(r) & (r > 0.0)]
    t = 10.0 ** otsu_threshold(np.log10(r))
    f = math.sqrt(hysteresis_ratio)
    return StanceParams(t / f, t * f, min_toes, f"unsupervised: Otsu split of log10 rho at {t:.3g} m, ratio "
                        f"{hysteresis_ratio:g}")


# --- the same on plain floats, per cycle (streaming path) ---

def plane_fit_rms_scalar(points: Sequence[tuple[float, float, float]]) -> float:
    """``plane_fit_rms_m`` of a few (x, y, z) points (no minimum count here)."""
    inv_n = 1.0 / len(points)
    mx = sum(p[0] for p in points) * inv_n
    my = sum(p[1] for p in points) * inv_n
    mz = sum(p[2] for p in points) * inv_n
    c00 = c11 = c22 = c01 = c02 = c12 = 0.0
    for x, y, z in points:
        dx, dy, dz = x - mx, y - my, z - mz
        c00 += dx * dx
        c11 += dy * dy
        c22 += dz * dz
        c01 += dx * dy
        c02 += dx * dz
        c12 += dy * dz
    q = (c00 + c11 + c22) / 3.0
    a, b, c = c00 - q, c11 - q, c22 - q
    p = math.sqrt((a * a + b * b + c * c + 2.0 * (c01 * c01 + c02 * c02 + c12 * c12)) / 6.0)
    if p > 0.0:
        inv = 1.0 / p
        a, b, c, d01, d02, d12 = a * inv, b * inv, c * inv, c01 * inv, c02 * inv, c12 * inv
        r = 0.5 * (a * (b * c - d12 * d12) - d01 * (d01 * c - d12 * d02) + d02 * (d01 * d12 - b * d02))
        r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
        lam = q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)
    else:
        lam = q
    return math.sqrt(lam * inv_n) if lam > 0.0 else 0.0


# --- touch-down and lift-off from the legs' own signals (extends seed 5.2's co-planarity decision) ---

# A hip is in its fast (recirculation) phase when it turns, this cycle, more than HIP_FAST_FACTOR times its own running
# mean speed (the Buehler clock's slow stance sweep is slower than one turn per cycle time on average, its fast swing
# faster: by the clock settings of the named gaits the slow phase runs at 0.18-0.28 times the mean, the fast one at
# 1.6-2.2 times, ramping up over a few cycles at a lift-off). The factor just above 1 keeps a hip turning evenly, whose
# speed equals its mean up to rounding, from counting as fast; 1.15 or more costs the jog a cycle per lift-off (MuJoCo,
# 20 s: 96.2 -> 95.25 %). The running mean is an exponential average over HIP_MEAN_CYCLES cycles (a plain running mean
# before that many).
HIP_MEAN_CYCLES = 300
HIP_FAST_FACTOR = 1.05


class StanceRefiner:
    """Corrects the co-planarity decision at the two ends of double support, where it lags the contacts by a few
    cycles (module docstring of ``host.stance``; docs/estimation.md "Touch-down and lift-off"), from what the robot
    has: each leg's strain (``bearing``: the load check's strain floor, without its steadiness) and the hip angles the
    master commands. Per leg it keeps a swing state: a leg enters swing when its hip is in its fast
    phase and it bears no load, and leaves it when it bears load again (touch-down).

    - Touch-down: co-planarity says tripod k, but every leg of the other tripod has been in swing since that decision
      began and now bears load out of swing: DOUBLE.
    - Lift-off: co-planarity says DOUBLE after tripod k's support, tripod k's three hips are in their fast phase and
      the other tripod's are not (a jump of every hip, e.g. a corrupt record, is no lift-off): the other tripod alone.

    ``step`` takes one fresh (not stale) cycle; the batch paths call it row by row, so every path gives the same
    states."""

    __slots__ = ("_prev_hip", "_mean", "_n", "_swing", "_seen", "_raw_prev", "_last_tripod")

    def __init__(self) -> None:
        self._prev_hip: list[float | None] = [None] * NUM_LEGS
        self._mean = [0.0] * NUM_LEGS
        self._n = [0] * NUM_LEGS
        self._swing = [False] * NUM_LEGS
        self._seen = [False] * NUM_LEGS
        self._raw_prev = int(Support.NONE)
        self._last_tripod = -1

    def step(self, support: int, bearing: Sequence[bool], hip_angle_rad: Sequence[float]) -> int:
        """The refined support of one cycle from the co-planarity decision ``support``, ``bearing`` (6,) and the hip
        angles (6,) (a non-finite angle: no hip speed this cycle)."""
        fast_leg = [False] * NUM_LEGS
        for i in range(NUM_LEGS):
            th = hip_angle_rad[i]
            if not -1e9 < th < 1e9:
                continue
            prev = self._prev_hip[i]
            self._prev_hip[i] = th
            if prev is None:
                continue
            d = abs(math.remainder(th - prev, 2.0 * math.pi))
            fast_leg[i] = d > HIP_FAST_FACTOR * self._mean[i] > 0.0
            n = self._n[i] = min(self._n[i] + 1, HIP_MEAN_CYCLES)
            self._mean[i] += (d - self._mean[i]) / n
        fast = [all(fast_leg[i] for i in legs) for legs in TRIPOD_LEGS]
        support = int(support)
        if support != self._raw_prev:
            self._seen = [False] * NUM_LEGS
        self._raw_prev = support
        landed = [False] * NUM_LEGS
        for i in range(NUM_LEGS):
            b = bool(bearing[i])
            self._swing[i] = (not b) if self._swing[i] else (fast_leg[i] and not b)
            self._seen[i] = self._seen[i] or self._swing[i]
            landed[i] = b and not self._swing[i] and self._seen[i]
        out = support
        if support >= Support.TRIPOD_A:
            k = support - Support.TRIPOD_A
            self._last_tripod = k
            if all(landed[i] for i in TRIPOD_LEGS[1 - k]):
                out = int(Support.DOUBLE)
        elif support == Support.DOUBLE:
            k = self._last_tripod
            if k >= 0 and fast[k] and not fast[1 - k]:
                out = int(Support.TRIPOD_A) + 1 - k
        return out


def refine_support(refiner: StanceRefiner, support: np.ndarray, bearing: np.ndarray, hip_angle_rad: np.ndarray,
                   fresh: np.ndarray) -> np.ndarray:
    """``StanceRefiner.step`` over rows (N,) of co-planarity support, bearing (N, 6), hip angles (N, 6); rows not
    ``fresh`` (stale records) keep their support and change no state."""
    out = np.asarray(support, dtype=np.int8).copy()
    bear = np.asarray(bearing, dtype=bool).tolist()
    hips = np.asarray(hip_angle_rad, dtype=float).tolist()
    sup = out.tolist()
    step = refiner.step
    for r in np.flatnonzero(fresh).tolist():
        out[r] = step(sup[r], bear[r], hips[r])
    return out
