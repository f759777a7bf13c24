"""host.stance (seed 5.2): co-planarity, hysteresis, which tripod is down, calibrated thresholds."""
import math

import numpy as np
import pytest

from host.stance import (TRIPOD_A_LEGS, StanceParams, StanceRefiner, Support, calibrate_thresholds,
                         calibrate_thresholds_unsupervised, detect_support, detection_accuracy, hysteresis_state,
                         otsu_threshold, plane_fit_rms_m, plane_fit_rms_scalar, refine_support, rho_seed_m2,
                         smallest_eigenvalue_sym3, support_intervals, support_labels_from_contact, tripod_down)

HIPS = np.array([[0.2, 0.1, 0.0], [0.0, 0.15, 0.0], [-0.2, 0.1, 0.0], [0.2, -0.1, 0.0], [0.0, -0.15, 0.0],
                 [-0.2, -0.1, 0.0]])


def _toes(lift_a=0.0, lift_b=0.0, h=0.15):
    """Six toes under the hips at height -h; tripod A (0, 2, 4) / B (1, 3, 5) raised by lift_a / lift_b."""
    t = HIPS + [0.0, 0.0, -h]
    t[[0, 2, 4], 2] += lift_a
    t[[1, 3, 5], 2] += lift_b
    return t


def test_seed_rho_as_printed_hand_worked():
    s = _toes()
    s_bar = s.mean(axis=0)
    expect = sum(float(v @ v) for v in s) - float(s_bar @ s_bar)
    assert rho_seed_m2(s) == pytest.approx(expect)
    # its scaling: sum |s_i - s_bar|^2 + 5 |s_bar|^2 (the spread plus five times the mean toe's square)
    scatter = float(np.sum((s - s_bar) ** 2))
    assert rho_seed_m2(s) == pytest.approx(scatter + 5 * float(s_bar @ s_bar))
    # it hardly measures co-planarity: lifting a tripod by 30 mm changes it by a few per cent, and downwards
    lifted = rho_seed_m2(_toes(lift_b=0.03))
    assert 0.9 * rho_seed_m2(s) < lifted < rho_seed_m2(s)
    assert plane_fit_rms_m(_toes(lift_b=0.03)) > 1e3 * plane_fit_rms_m(s)


def test_smallest_eigenvalue_closed_form_against_numpy():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(500, 3, 3))
    c = m @ np.swapaxes(m, 1, 2)
    lam = smallest_eigenvalue_sym3(c[:, 0, 0], c[:, 1, 1], c[:, 2, 2], c[:, 0, 1], c[:, 0, 2], c[:, 1, 2])
    assert np.allclose(lam, np.linalg.eigvalsh(c)[:, 0], atol=1e-10)
    assert smallest_eigenvalue_sym3(2.0, 2.0, 2.0, 0.0, 0.0, 0.0) == pytest.approx(2.0)  # p = 0


def test_plane_fit_rms_hand_worked():
    assert plane_fit_rms_m(_toes()) == pytest.approx(0.0, abs=1e-8)  # closed form: ~10 nm floor  # six toes on a plane
    # tilted but planar
    t = _toes()
    t[:, 2] += 0.3 * t[:, 0] - 0.1 * t[:, 1]
    assert plane_fit_rms_m(t) == pytest.approx(0.0, abs=1e-8)
    # tripod B 30 mm up: the best plane lies halfway (A and B each +-15 mm from it, for this symmetric layout)
    t = _toes(lift_b=0.03)
    rms = plane_fit_rms_m(t)
    d = t[:, 2] - t[:, 2].mean()
    assert rms <= math.sqrt(np.mean(d**2)) + 1e-12 and rms == pytest.approx(0.015, rel=0.05)
    assert plane_fit_rms_scalar([tuple(p) for p in t]) == pytest.approx(rms, abs=1e-12)


def test_plane_fit_uses_only_valid_toes_and_needs_min_toes():
    t = _toes()
    t[5, 2] += 0.05  # a wild toe...
    valid = np.ones(6, bool)
    valid[5] = False  # ...that is invalid this cycle
    assert plane_fit_rms_m(t, valid) == pytest.approx(0.0, abs=1e-8)
    assert plane_fit_rms_m(t) > 0.01
    valid[[1, 3]] = False  # three left
    assert np.isnan(plane_fit_rms_m(t, valid))
    t[0] = np.nan  # NaN toes count as invalid
    assert np.isnan(plane_fit_rms_m(t, np.array([True, True, True, False, True, False]), min_toes=4))


def test_scalar_and_vectorised_plane_fit_agree():
    rng = np.random.default_rng(2)
    t = rng.normal(0.0, 0.1, (200, 6, 3))
    v = plane_fit_rms_m(t)
    s = [plane_fit_rms_scalar([tuple(p) for p in x]) for x in t]
    assert np.allclose(v, s, atol=1e-13)


def test_hysteresis_by_hand():
    rho = np.array([1.5, 3.0, 1.5, 0.9, 1.5, np.nan, 0.2, 1.0, 1.9, 2.1, np.nan, 1.5])
    state = hysteresis_state(rho, 1.0, 2.0)
    assert state.tolist() == [0, 1, 1, -1, -1, -1, -1, -1, -1, 1, 1, 1]
    with pytest.raises(ValueError):
        hysteresis_state(rho, 2.0, 1.0)


def test_which_tripod_is_down():
    assert tripod_down(_toes(lift_b=0.02)) == 0
    assert tripod_down(_toes(lift_a=0.02)) == 1
    valid = np.array([False, True, False, True, False, True])
    assert tripod_down(_toes(lift_b=0.02), valid) == -1  # no valid toe of A
    valid[0] = True
    assert tripod_down(_toes(lift_b=0.02), valid) == 0


def _synthetic_gait(n_cycles=6, noise=0.0002, seed=0):
    """Toe sets for A stance, double support, B stance, double support, ...; swing toes rise and fall."""
    rng = np.random.default_rng(seed)
    toes, labels = [], []
    for _ in range(n_cycles):
        for phase, lifted in (("A", "B"), ("D", None), ("B", "A"), ("D", None)):
            n = 40 if phase != "D" else 12
            for k in range(n):
                lift = 0.06 * math.sin(math.pi * (k + 1) / (n + 1)) if lifted else 0.0
                t = _toes(lift_a=lift if lifted == "A" else 0.0, lift_b=lift if lifted == "B" else 0.0)
                toes.append(t + rng.normal(0.0, noise, t.shape))
                labels.append({"A": Support.TRIPOD_A, "B": Support.TRIPOD_B, "D": Support.DOUBLE}[phase])
    return np.array(toes), np.array(labels, dtype=np.int8)


def test_support_detection_and_intervals_on_synthetic_toes():
    toes, labels = _synthetic_gait()
    rho = plane_fit_rms_m(toes)
    params = calibrate_thresholds(rho, labels)
    lo_class, hi_class = rho[labels == Support.DOUBLE], rho[labels != Support.DOUBLE]
    assert lo_class.max() < params.rho_low_m <= params.rho_high_m
    assert params.rho_low_m < np.percentile(hi_class, 50)
    support, _ = detect_support(toes, None, params)
    acc = detection_accuracy(support, labels)
    assert acc > 0.95  # the first and last cycles of each swing are still near the ground
    iv = support_intervals(support)
    assert len(iv.start) == 12 and iv.support.tolist() == [Support.TRIPOD_A, Support.TRIPOD_B] * 6
    # each detected interval lies inside a true tripod-support interval: the pose is never taken in double support
    for a, b, s in zip(iv.start, iv.stop, iv.support):
        assert np.all(labels[a:b] == s)


def test_threshold_calibration_is_from_data_not_guessed():
    toes, labels = _synthetic_gait(noise=0.001, seed=3)
    rho = plane_fit_rms_m(toes)
    sup = calibrate_thresholds(rho, labels)
    uns = calibrate_thresholds_unsupervised(rho)
    for p in (sup, uns):
        assert isinstance(p, StanceParams) and 0.0 < p.rho_low_m <= p.rho_high_m
    # both split the two clusters: more than the double-support noise, less than the swing heights
    for p in (sup, uns):
        assert np.percentile(rho[labels == Support.DOUBLE], 99) < p.rho_high_m
        assert p.rho_low_m < np.median(rho[labels != Support.DOUBLE])
    # calibration on louder data moves the thresholds up
    toes2, labels2 = _synthetic_gait(noise=0.003, seed=3)
    assert calibrate_thresholds(plane_fit_rms_m(toes2), labels2).rho_low_m > sup.rho_low_m
    with pytest.raises(ValueError):
        calibrate_thresholds(rho, np.full(rho.size, Support.DOUBLE))


def test_otsu_splits_two_clusters():
    rng = np.random.default_rng(1)
    v = np.r_[rng.normal(0.0, 0.1, 300), rng.normal(3.0, 0.1, 100)]
    t = otsu_threshold(v)
    assert 0.4 < t < 2.6


def test_labels_from_contact():
    c = np.array([[1, 0, 1, 0, 1, 0], [1, 1, 1, 1, 1, 1], [0, 1, 0, 1, 0, 1], [1, 1, 1, 0, 1, 0], [0] * 6], bool)
    assert support_labels_from_contact(c).tolist() == [Support.TRIPOD_A, Support.DOUBLE, Support.TRIPOD_B,
                                                       Support.NONE, Support.NONE]


def _synthetic_walk(n_cycles=900, period=300, duty=0.6, sweep=0.7, lag=3, unload_lag=3):
    """A tripod walk on a Buehler clock (slow stance sweep for ``duty`` of the period, fast recirculation after):
    truth support, hip angles, strain bearing that outlasts lift-off by ``unload_lag`` cycles, and a co-planarity
    decision that lags the truth by ``lag`` cycles (what the MuJoCo walks show at both ends of double support)."""
    k = np.arange(n_cycles)
    phase = np.stack([(k / period + (0.0 if i in TRIPOD_A_LEGS else 0.5)) % 1.0 for i in range(6)], axis=1)
    slow = phase < duty
    hips = np.where(slow, -sweep / 2 + sweep * phase / duty,
                    sweep / 2 + (2 * math.pi - sweep) * (phase - duty) / (1 - duty))
    down = slow
    bearing = down.copy()
    for j in range(1, unload_lag + 1):
        bearing[j:] |= down[:-j]
    truth = support_labels_from_contact(down)
    raw = np.r_[np.full(lag, Support.NONE), truth[:-lag]].astype(np.int8)
    return truth, raw, bearing, hips


def test_refiner_catches_touchdown_and_liftoff_the_co_planarity_decision_is_late_for():
    truth, raw, bearing, hips = _synthetic_walk()
    out = refine_support(StanceRefiner(), raw, bearing, hips, np.ones(len(raw), dtype=bool))
    scored = np.arange(len(raw)) >= 300  # after the first period (the hips' mean speed settles)
    miss_raw = np.sum((raw != truth) & scored)
    miss_out = np.sum((out != truth) & scored)
    assert miss_raw >= 4 * 3  # two touch-downs and two lift-offs per period, 3 cycles late each
    assert miss_out <= miss_raw // 4, (miss_raw, miss_out)
    # the first touch-down scored: the raw decision still says the old tripod, the refiner double support
    td = np.flatnonzero(scored[1:] & (truth[1:] == Support.DOUBLE) & (truth[:-1] != Support.DOUBLE))[0] + 1
    assert raw[td] != Support.DOUBLE and out[td] == Support.DOUBLE


def test_refiner_streaming_equals_rows_and_leaves_a_standing_robot_alone():
    truth, raw, bearing, hips = _synthetic_walk(n_cycles=400)
    r = StanceRefiner()
    stream = [r.step(int(s), b.tolist(), h.tolist()) for s, b, h in zip(raw, bearing, hips)]
    assert stream == refine_support(StanceRefiner(), raw, bearing, hips, np.ones(400, dtype=bool)).tolist()
    # no hip motion: the co-planarity decision stands, whatever the strain says
    still = np.zeros((50, 6))
    sup = np.full(50, Support.TRIPOD_A, dtype=np.int8)
    assert refine_support(StanceRefiner(), sup, np.ones((50, 6), dtype=bool), still,
                          np.ones(50, dtype=bool)).tolist() == sup.tolist()
