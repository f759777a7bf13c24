"""host.legmodel: seed eq. 1 by OLS, the seed's NRMSE (normalised by d_max), k-fold cross-validation."""
import math

import numpy as np
import pytest

from host.legmodel import (LegModel, cross_validate, fit_leg_model, fit_polynomial, horner, kfold_test_indices,
                           nrmse_percent, polynomial_features)


def test_nrmse_by_the_seeds_definition_hand_worked():
    d = np.array([1.0, 2.0, 4.0])
    d_hat = np.array([1.0, 1.0, 5.0])
    # sqrt((0 + 1 + 1) / (3 * 4^2)) * 100: divided by d_max = 4, not the range (3) and not the std
    assert nrmse_percent(d, d_hat) == pytest.approx(math.sqrt(2.0 / 48.0) * 100.0)
    assert nrmse_percent(d, d) == 0.0
    # d_max is the largest magnitude
    assert nrmse_percent(np.array([-4.0, 1.0]), np.array([-3.0, 1.0])) == pytest.approx(math.sqrt(1 / 32) * 100)


def test_nrmse_rejects_bad_input():
    with pytest.raises(ValueError):
        nrmse_percent(np.zeros(3), np.ones(3))
    with pytest.raises(ValueError):
        nrmse_percent(np.ones(3), np.ones(2))
    with pytest.raises(ValueError):
        nrmse_percent(np.array([]), np.array([]))


def test_horner_and_features_agree():
    c = np.array([0.5, -2.0, 0.25, 3.0])
    z = np.linspace(-1.5, 2.0, 7)
    assert np.allclose(horner(c, z), polynomial_features(z, 3, 1.0) @ c)
    assert np.allclose(polynomial_features(np.array([2.0]), 2, 4.0), [[1.0, 0.5, 0.25]])


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_ols_recovers_a_known_polynomial_in_microstrain(order):
    """Exact data of a polynomial in raw microstrain up to 1200 ue: the scaled fit gives back the seed's n_j."""
    rng = np.random.default_rng(order)
    sigma = rng.uniform(0.0, 1200.0, 300)
    n_l = np.array([0.17, -1.1e-5, 2e-10, -3e-14, 4e-18])[: order + 1]
    n_d = np.array([0.001, 5.3e-5, 1e-8, 2e-12, -1e-15])[: order + 1]
    l = sum(c * sigma**j for j, c in enumerate(n_l))
    d = sum(c * sigma**j for j, c in enumerate(n_d))
    m = fit_leg_model(sigma, l, d, order)
    assert m.strain_scale_ue == pytest.approx(sigma.max())
    got_l, got_d = m.per_ue_coefficients()
    assert np.allclose(got_l, n_l, rtol=1e-6, atol=0.0)
    assert np.allclose(got_d, n_d, rtol=1e-6, atol=0.0)
    l_hat, d_hat = m.predict(sigma)
    assert np.max(np.abs(l_hat - l)) < 1e-12 and np.max(np.abs(d_hat - d)) < 1e-12


def test_ols_is_least_squares_on_noisy_data():
    rng = np.random.default_rng(1)
    sigma = rng.uniform(0, 1000, 500)
    y = 0.17 - 1e-5 * sigma + rng.normal(0, 1e-4, sigma.size)
    c = fit_polynomial(sigma, y, 1, 1000.0)
    # normal equations: the residual is orthogonal to the features
    x = polynomial_features(sigma, 1, 1000.0)
    assert np.allclose(x.T @ (y - x @ c), 0.0, atol=1e-12)
    assert c[1] / 1000.0 == pytest.approx(-1e-5, rel=0.02)


def test_fit_rejects_bad_orders_and_too_few_points():
    with pytest.raises(ValueError):
        fit_polynomial(np.arange(10.0), np.arange(10.0), -1, 1.0)
    with pytest.raises(ValueError):
        fit_polynomial(np.arange(3.0), np.arange(3.0), 4, 1.0)


def test_kfold_partitions_the_samples_reproducibly():
    folds = kfold_test_indices(23, 5, seed=7)
    assert len(folds) == 5
    allidx = np.sort(np.concatenate(folds))
    assert np.array_equal(allidx, np.arange(23))
    assert {len(f) for f in folds} <= {4, 5}
    again = kfold_test_indices(23, 5, seed=7)
    assert all(np.array_equal(a, b) for a, b in zip(folds, again))
    other = kfold_test_indices(23, 5, seed=8)
    assert not all(np.array_equal(a, b) for a, b in zip(folds, other))
    with pytest.raises(ValueError):
        kfold_test_indices(3, 5)


def test_cross_validation_predicts_each_sample_without_its_fold():
    rng = np.random.default_rng(3)
    sigma = rng.uniform(0, 1000, 200)
    l = 0.17 - 1e-5 * sigma + rng.normal(0, 2e-4, sigma.size)
    d = 5e-5 * sigma + rng.normal(0, 2e-3, sigma.size)
    cv = cross_validate(sigma, l, d, 1, folds=10, seed=0)
    # recompute one fold by hand
    test = kfold_test_indices(sigma.size, 10, 0)[3]
    train = np.setdiff1d(np.arange(sigma.size), test)
    m = fit_leg_model(sigma[train], l[train], d[train], 1, float(np.max(sigma)))
    assert np.allclose(cv.length_pred_m[test], m.predict(sigma[test])[0])
    # out-of-fold error is at least the in-sample error, and close to it for a 2-parameter model on 200 points
    m_all = fit_leg_model(sigma, l, d, 1)
    fit_l = nrmse_percent(l, m_all.predict(sigma)[0])
    assert fit_l <= cv.length_nrmse_pct < 1.1 * fit_l
    assert cv.length_nrmse_pct == pytest.approx(nrmse_percent(l, cv.length_pred_m))


def test_cross_validation_is_zero_for_exact_data():
    sigma = np.linspace(0, 1000, 50)
    cv = cross_validate(sigma, 0.17 - 1e-5 * sigma, 5e-5 * sigma + 1e-9 * sigma**2, 2, folds=5)
    assert cv.length_nrmse_pct < 1e-9 and cv.deflection_nrmse_pct < 1e-9


def test_leg_model_predict_any_shape():
    m = LegModel(1, 1000.0, np.array([0.17, -0.01]), np.array([0.0, 0.05]))
    l, d = m.predict(np.full((4, 6), 500.0))
    assert l.shape == (4, 6) and np.allclose(l, 0.165) and np.allclose(d, 0.025)
