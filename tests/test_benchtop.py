"""firmware_sim.benchtop: the virtual rig of seed 4.1 / Fig. 4 (thin locus, forces, non-physical configurations, CSV)."""
import numpy as np
import pytest

from firmware_sim.benchtop import (CSV_COLUMNS, BenchtopParams, locus_frame, run_benchtop, run_benchtop_legs,
                                   toe_configuration, toe_force_n, write_csv)
from firmware_sim.robot import RobotParams
from host.sysid import physically_relevant, read_benchtop_csv

P = RobotParams()


def test_on_the_locus_the_rig_reports_the_robots_leg():
    x = np.linspace(-0.003, 0.014, 50)
    l, d = toe_configuration(P, x, np.zeros_like(x))
    assert np.allclose(l, P.rest_length_m - x, atol=1e-12)
    assert np.allclose(d, P.deflection_rad(x), atol=1e-12)


def test_locus_frame_is_orthonormal_and_tangent():
    x = np.linspace(0.0, 0.014, 20)
    (pa, pb), (ta, tb), (na, nb) = locus_frame(P, x)
    assert np.allclose(ta**2 + tb**2, 1.0) and np.allclose(ta * na + tb * nb, 0.0)
    (qa, qb), _, _ = locus_frame(P, x + 1e-7)
    step = np.hypot(qa - pa, qb - pb)
    assert np.allclose((qa - pa) / step, ta, atol=1e-5) and np.allclose((qb - pb) / step, tb, atol=1e-5)
    # a perpendicular offset moves the toe by |p| along N
    l, d = toe_configuration(P, x, np.full_like(x, 1e-3))
    toe_a, toe_b = -l * np.sin(d), -l * np.cos(d)
    assert np.allclose(np.hypot(toe_a - pa, toe_b - pb), 1e-3)


def test_forces_radial_on_the_locus_pulling_and_slipping_off_it():
    x = np.array([0.005, 0.01])
    f_n, f_s = toe_force_n(P, x, np.zeros(2), 15.0)
    assert np.allclose(f_n, P.leg_stiffness_n_per_m * x * np.cos(P.deflection_rad(x)))
    assert np.all(np.abs(f_s) < 0.1 * f_n)  # radial: tan(delta), physically relevant
    f_n, _ = toe_force_n(P, np.array([-0.002]), np.zeros(1), 15.0)
    assert f_n[0] < 0.0  # pulling the toe
    # a perpendicular push of 20 % of the compression slips (|F_s| > 0.5 F_n), either way
    for sign in (1.0, -1.0):
        f_n, f_s = toe_force_n(P, x, sign * 0.2 * x, 15.0)
        assert np.all(np.abs(f_s) > 0.5 * f_n)


def test_session_is_seeded_uneven_and_contains_non_physical_points():
    a = run_benchtop(P, 2, seed=5)
    b = run_benchtop(P, 2, seed=5)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    c = run_benchtop(P, 2, seed=6)
    assert a.strain_ue.size != c.strain_ue.size or not np.array_equal(a.strain_ue, c.strain_ue)
    assert np.all(a.leg == 2)
    keep = physically_relevant(a.force_normal_n, a.force_shear_n)
    pulled = a.force_normal_n <= 0.0
    slipping = ~pulled & (np.abs(a.force_shear_n) >= 0.5 * a.force_normal_n)
    assert pulled.mean() > 0.05 and slipping.mean() > 0.1 and keep.mean() > 0.2
    assert np.array_equal(keep, ~pulled & ~slipping)
    # uneven: the samples crowd in places (an operator's dwell), far from uniform over the compression range
    hist, _ = np.histogram(a.compression_m[keep], bins=14, range=(0.0, 0.014))
    assert hist.max() > 3 * np.median(hist)


def test_physically_relevant_points_form_a_thin_band_around_the_locus():
    d = run_benchtop(P, 0, seed=1)
    keep = physically_relevant(d.force_normal_n, d.force_shear_n)
    x, p = d.compression_m[keep], d.perpendicular_m[keep]
    deep = x > 0.004
    assert np.all(np.abs(p[deep]) < 0.1 * x[deep])  # within the friction band
    assert np.max(np.abs(p)) < 1.5e-3  # a thickened curve: ~1 mm across, 14 mm along
    # the gauge: the locus strain plus a small sensitivity to p, plus 2 ue of noise
    resid = d.strain_ue - P.strain_ue(d.compression_m) - 0.1 * P.strain_per_compression_ue_per_m * d.perpendicular_m
    assert 1.0 < np.std(resid) < 3.0


def test_several_legs_and_csv_round_trip(tmp_path):
    data = run_benchtop_legs(P, legs=(0, 3), params=BenchtopParams(strokes=5), seed=2)
    assert set(np.unique(data.leg)) == {0, 3}
    path = tmp_path / "bench.csv"
    write_csv(path, data)
    header = path.read_text().splitlines()[0]
    assert header.split(",") == list(CSV_COLUMNS)
    back = read_benchtop_csv(path)
    assert np.array_equal(back.leg, data.leg)
    assert np.allclose(back.strain_ue, data.strain_ue, atol=1e-4)
    assert np.allclose(back.length_m, data.length_m, atol=1e-8)
    assert np.allclose(back.deflection_rad, data.deflection_rad, atol=1e-8)
    assert np.allclose(back.force_normal_n, data.force_normal_n, atol=1e-5)
    assert np.allclose(back.force_shear_n, data.force_shear_n, atol=1e-5)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError):
        run_benchtop(P, 6)
    with pytest.raises(ValueError):
        run_benchtop(P, 0, BenchtopParams(strokes=0))
    with pytest.raises(ValueError):
        run_benchtop(P, 0, BenchtopParams(perpendicular_ratio_lo=0.2, perpendicular_ratio_hi=0.1))
