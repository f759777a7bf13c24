"""The leg model of the LegNet seed (section 3, eq. 1): gauge strain -> leg configuration (l, delta).

m(sigma) = [sum_j n^l_j sigma^j, sum_j n^delta_j sigma^j], j = 0..N              (seed eq. 1)

maps the strain ``sigma`` (microstrain) of the rear compliant member to the toe's polar coordinates in the hip
clamp frame: effective length ``l`` (m) and deflection ``delta`` (rad, same sense as the hip angle). The
coefficients are found by ordinary least squares (seed 4.1) with ``numpy.linalg.lstsq(..., rcond=None)``.

Scaling: the polynomial features are built from ``sigma / strain_scale_ue`` (background.md#estimation: scale the strain before
building features of order 3-4; raw microstrain to the 4th power reaches 1e12 and the Vandermonde matrix loses
about 12 of 16 digits). ``LegModel`` therefore stores coefficients of the *scaled* strain; ``per_ue_coefficients``
gives the seed's n_j (per microstrain^j), n_j = c_j / scale^j.

Error measure (seed 4.1, used for every number this module returns):

    p(d, d_hat) = sqrt(||d - d_hat||_2^2 / (M d_max^2)) * 100   [%]

with M the number of samples and d_max the largest value of the data; we take d_max = max |d| (the same for the
positive l and delta of a compressed leg, and well defined if some delta is negative). Not the range and not the
standard deviation (background.md#estimation: say which normalisation every number uses).

Cross-validation: k folds of a seeded random permutation; every sample is predicted by the model fitted without its
fold, and the pooled out-of-fold predictions are scored with the same p(d, d_hat) against the whole data's d_max.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

MAX_ORDER = 8  # far beyond the seed's 1..4; a guard against a typo, not a physical limit


def nrmse_percent(d: np.ndarray, d_hat: np.ndarray) -> float:
    """The seed's percentage NRMSE p(d, d_hat) (section 4.1), normalised by d_max = max |d| (not the range).

    ``d``, ``d_hat``: same shape, any units (the ratio is unitless). Raises ValueError for empty or mismatched
    input or an all-zero ``d`` (d_max = 0 leaves p undefined)."""
    d = np.asarray(d, dtype=float).ravel()
    d_hat = np.asarray(d_hat, dtype=float).ravel()
    if d.shape != d_hat.shape or d.size == 0:
        raise ValueError(f"nrmse_percent needs two non-empty arrays of one shape, got {d.shape} and {d_hat.shape}")
    d_max = float(np.max(np.abs(d)))
    if d_max == 0.0:
        raise ValueError("nrmse_percent: d is all zero, so d_max = 0 and the seed's NRMSE is undefined")
    return float(np.sqrt(np.sum((d - d_hat) ** 2) / (d.size * d_max * d_max)) * 100.0)


def polynomial_features(strain_ue: np.ndarray, order: int, strain_scale_ue: float) -> np.ndarray:
    """Vandermonde matrix (M, order + 1) of the scaled strain sigma / scale, ascending powers 0..order."""
    z = np.asarray(strain_ue, dtype=float).ravel() / strain_scale_ue
    return z[:, None] ** np.arange(order + 1)


def horner(coefficients: np.ndarray, z: np.ndarray) -> np.ndarray:
    """sum_j c_j z^j (ascending coefficients), by Horner's rule; any shape of z."""
    z = np.asarray(z, dtype=float)
    out = np.full(z.shape, float(coefficients[-1]))
    for c in coefficients[-2::-1]:
        out = out * z + float(c)
    return out


def fit_polynomial(strain_ue: np.ndarray, target: np.ndarray, order: int, strain_scale_ue: float) -> np.ndarray:
    """Ordinary least squares (seed 4.1): ascending coefficients (order + 1,) of the scaled strain."""
    if not (isinstance(order, (int, np.integer)) and 0 <= order <= MAX_ORDER):
        raise ValueError(f"polynomial order {order!r} must be an integer in 0..{MAX_ORDER}")
    x = polynomial_features(strain_ue, int(order), strain_scale_ue)
    y = np.asarray(target, dtype=float).ravel()
    if y.shape[0] != x.shape[0]:
        raise ValueError(f"{x.shape[0]} strains but {y.shape[0]} targets")
    if x.shape[0] < order + 1:
        raise ValueError(f"an order-{order} fit needs at least {order + 1} samples, got {x.shape[0]}")
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    return coef


class LegModel(NamedTuple):
    """Seed eq. 1 for one leg. Coefficients are ascending powers of z = strain_ue / strain_scale_ue."""

    order: int
    strain_scale_ue: float  # z = sigma / strain_scale_ue; 1.0 means the coefficients are the seed's n_j directly
    length_coef: np.ndarray  # (order + 1,) -> l (m)
    deflection_coef: np.ndarray  # (order + 1,) -> delta (rad)

    def predict(self, strain_ue: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(l (m), delta (rad)) of the strain (microstrain), any shape; seed eq. 1."""
        z = np.asarray(strain_ue, dtype=float) / self.strain_scale_ue
        return horner(self.length_coef, z), horner(self.deflection_coef, z)  # seed eq. 1

    def per_ue_coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """The seed's n^l_j (m / ue^j) and n^delta_j (rad / ue^j), j = 0..order: c_j / scale^j."""
        s = self.strain_scale_ue ** -np.arange(self.order + 1, dtype=float)
        return np.asarray(self.length_coef) * s, np.asarray(self.deflection_coef) * s


def default_strain_scale_ue(strain_ue: np.ndarray) -> float:
    """The scale used when none is given: max |sigma| of the fit data (features then lie in [-1, 1])."""
    s = float(np.max(np.abs(np.asarray(strain_ue, dtype=float)))) if np.size(strain_ue) else 0.0
    return s if s > 0.0 and np.isfinite(s) else 1.0


def fit_leg_model(strain_ue: np.ndarray, length_m: np.ndarray, deflection_rad: np.ndarray, order: int,
                  strain_scale_ue: float | None = None) -> LegModel:
    """Fit seed eq. 1 of ``order`` by OLS. Arrays (M,): strain (microstrain), l (m), delta (rad)."""
    scale = default_strain_scale_ue(strain_ue) if strain_scale_ue is None else float(strain_scale_ue)
    if not (scale > 0.0 and np.isfinite(scale)):
        raise ValueError(f"strain_scale_ue = {strain_scale_ue!r} must be positive and finite")
    return LegModel(int(order), scale, fit_polynomial(strain_ue, length_m, order, scale),
                    fit_polynomial(strain_ue, deflection_rad, order, scale))


def kfold_test_indices(n_samples: int, folds: int, seed: int = 0) -> list[np.ndarray]:
    """Test-index arrays of ``folds`` near-equal folds of a permutation drawn with ``numpy.random.default_rng(seed)``.
    Together they partition 0..n_samples-1."""
    if not (2 <= folds <= n_samples):
        raise ValueError(f"k-fold cross-validation needs 2 <= folds <= samples, got folds={folds}, samples={n_samples}")
    perm = np.random.default_rng(seed).permutation(n_samples)
    return [np.sort(f) for f in np.array_split(perm, folds)]


class CrossValidation(NamedTuple):
    length_nrmse_pct: float  # seed p(l, l_hat) of the pooled out-of-fold predictions, d_max = max |l| of all data
    deflection_nrmse_pct: float  # the same for delta
    length_pred_m: np.ndarray  # (M,) out-of-fold predictions
    deflection_pred_rad: np.ndarray  # (M,)


def cross_validate(strain_ue: np.ndarray, length_m: np.ndarray, deflection_rad: np.ndarray, order: int,
                   folds: int = 10, seed: int = 0, strain_scale_ue: float | None = None) -> CrossValidation:
    """k-fold cross-validation of seed eq. 1 (the seed's Table 1, right half). The strain scale is fixed from the
    whole data set (a scale is a conditioning choice, not a fitted parameter, and this keeps folds comparable)."""
    sigma = np.asarray(strain_ue, dtype=float).ravel()
    l = np.asarray(length_m, dtype=float).ravel()
    d = np.asarray(deflection_rad, dtype=float).ravel()
    scale = default_strain_scale_ue(sigma) if strain_scale_ue is None else float(strain_scale_ue)
    l_hat, d_hat = np.empty_like(l), np.empty_like(d)
    train = np.ones(sigma.size, dtype=bool)
    for test in kfold_test_indices(sigma.size, folds, seed):
        train[:] = True
        train[test] = False
        m = fit_leg_model(sigma[train], l[train], d[train], order, scale)
        l_hat[test], d_hat[test] = m.predict(sigma[test])
    return CrossValidation(nrmse_percent(l, l_hat), nrmse_percent(d, d_hat), l_hat, d_hat)
