"""host.sysid (seed 4.1, Table 1) and host.calibration (the calibration file)."""
import json

import numpy as np
import pytest

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.benchtop import run_benchtop, run_benchtop_legs, write_csv, BenchtopParams
from firmware_sim.robot import RobotParams
from host.calibration import (AdcConversion, Calibration, CalibrationError, calibration_from_sysid, load_calibration,
                              save_calibration)
from host.legmodel import LegModel
from host.stance import StanceParams
from host.sysid import (BenchtopFormatError, OrderFit, choose_order, format_table1, identify, identify_leg,
                        physically_relevant, read_benchtop_csv, resample_configuration_space, BenchData)

P = RobotParams()

# The seed's Table 1 (benchtop, percentage NRMSE normalised by d_max).
SEED_TABLE_1 = (OrderFit(1, 1.12, 4.87, 1.20, 5.44), OrderFit(2, 1.11, 4.79, 1.16, 5.51),
                OrderFit(3, 1.05, 4.53, 1.11, 5.19), OrderFit(4, 1.05, 4.43, 1.11, 5.26))


@pytest.fixture(scope="module")
def bench_result():
    d = run_benchtop(P, 0, seed=0)
    return d, identify_leg(d.strain_ue, d.length_m, d.deflection_rad, d.force_normal_n, d.force_shear_n, leg=0)


def test_filter_keeps_exactly_contact_without_slip():
    f_n = np.array([1.0, 0.0, -1.0, 2.0, 2.0, 2.0, 2.0])
    f_s = np.array([0.0, 0.0, 0.0, 0.99, 1.0, -0.99, -1.5])
    assert physically_relevant(f_n, f_s).tolist() == [True, False, False, True, False, True, False]
    assert physically_relevant(f_n, f_s, 0.8).tolist() == [True, False, False, True, True, True, True]


def test_resampling_averages_within_cells_and_counts_each_once():
    # three samples in one 1 mm cell near the rest toe, one far away
    l = np.array([0.1703, 0.1705, 0.1704, 0.1600])
    d = np.array([0.0, 0.0, 0.0, 0.05])
    sigma = np.array([10.0, 20.0, 30.0, 900.0])
    r = resample_configuration_space(sigma, l, d, cell_m=0.001)
    assert sorted(r.count.tolist()) == [1, 3]
    i = int(np.argmax(r.count))
    assert r.strain_ue[i] == pytest.approx(20.0) and r.length_m[i] == pytest.approx(0.1704)
    j = 1 - i
    assert r.strain_ue[j] == 900.0 and r.deflection_rad[j] == 0.05


def test_resampling_evens_out_an_operators_dwell():
    d = run_benchtop(P, 0, seed=3)
    keep = physically_relevant(d.force_normal_n, d.force_shear_n)
    r = resample_configuration_space(d.strain_ue[keep], d.length_m[keep], d.deflection_rad[keep])
    raw_hist, edges = np.histogram(d.compression_m[keep], bins=10, range=(0.0, 0.013))
    x_cells = P.rest_length_m - r.length_m
    cell_hist, _ = np.histogram(x_cells, bins=edges)
    # the raw samples are crowded; the cells are spread far more evenly along the locus
    assert raw_hist.max() / raw_hist.min() > 2.0 * cell_hist.max() / cell_hist.min()


def test_table1_shape_and_plausibility(bench_result):
    d, r = bench_result
    assert [row.order for row in r.table] == [1, 2, 3, 4]
    assert r.n_raw == d.strain_ue.size > r.n_physical > r.n_resampled > 200
    for row in r.table:
        # leg length: around 1 % or below; deflection: a few per cent (seed: 1.1 % and 4.9 %)
        assert 0.01 < row.fit_length_pct < 1.2 and 0.01 < row.cv_length_pct < 1.2
        assert 1.0 < row.fit_deflection_pct < 6.0 and 1.0 < row.cv_deflection_pct < 6.0
        # cross-validation cannot beat the in-sample fit by much
        assert row.cv_length_pct > 0.98 * row.fit_length_pct
        assert row.cv_deflection_pct > 0.98 * row.fit_deflection_pct
    fits = [row.fit_deflection_pct for row in r.table]
    assert all(a >= b - 1e-9 for a, b in zip(fits, fits[1:]))  # nested models: the fit never gets worse
    text = format_table1(r)
    assert "d_max" in text and text.count("%") >= 16 and "chosen" in text


def test_the_fitted_model_matches_the_robots_locus(bench_result):
    _, r = bench_result
    x = np.linspace(0.0, 0.012, 50)
    l, d = r.model.predict(P.strain_ue(x))
    assert np.max(np.abs(l - (P.rest_length_m - x))) < 0.3e-3  # m
    assert np.max(np.abs(d - P.deflection_rad(x))) < 4e-3  # rad


def test_order_rule_reproduces_the_seeds_choice_and_is_stated():
    assert choose_order(SEED_TABLE_1) == 1  # the seed chose linear
    # a real gain in delta (20 %) is worth an order
    table = (OrderFit(1, 0.1, 3.0, 0.1, 3.0), OrderFit(2, 0.1, 2.5, 0.1, 2.5), OrderFit(3, 0.1, 2.49, 0.1, 2.49))
    assert choose_order(table) == 2
    assert choose_order(table, rel_tol=0.25) == 1
    with pytest.raises(ValueError):
        choose_order(())


def test_identify_runs_per_leg_and_the_virtual_leg_picks_a_low_order():
    data = run_benchtop_legs(P, legs=(1, 4), seed=10)
    results = identify(BenchData(data.leg, data.strain_ue, data.length_m, data.deflection_rad, data.force_normal_n,
                                 data.force_shear_n))
    assert sorted(results) == [1, 4]
    for leg, r in results.items():
        assert r.leg == leg and r.chosen_order in (1, 2)
        assert r.model is r.models[r.chosen_order]


def test_reader_names_line_and_column(tmp_path):
    p = tmp_path / "b.csv"
    good = "leg,time_s,strain_ue,length_m,deflection_rad,force_normal_n,force_shear_n\n0,0.0,10.0,0.17,0.001,1.0,0.0\n"
    p.write_text("# comment\n" + good + "\n")
    assert read_benchtop_csv(p).strain_ue.tolist() == [10.0]
    cases = {
        good + "0,0.01,abc,0.17,0.0,1.0,0.0\n": ("line 3", "strain_ue", "abc"),
        good + "0,0.01,1.0,0.17\n": ("line 3", "4 fields"),
        good + "7,0.01,1.0,0.17,0.0,1.0,0.0\n": ("line 3", "leg"),
        good + "0,0.01,1.0,nan,0.0,1.0,0.0\n": ("line 3", "length_m", "not finite"),
        "leg,strain_ue,length_m\n0,1,2\n": ("line 1", "deflection_rad", "force_normal_n"),
        "": ("no header",),
        good.splitlines()[0] + "\n": ("no data rows",),
    }
    for text, words in cases.items():
        p.write_text(text)
        with pytest.raises(BenchtopFormatError) as e:
            read_benchtop_csv(p)
        for w in words:
            assert w in str(e.value), (text, str(e.value))
        assert str(p) in str(e.value)


def test_csv_to_table1_end_to_end(tmp_path):
    path = tmp_path / "bench.csv"
    write_csv(path, run_benchtop(P, 5, BenchtopParams(strokes=40), seed=4))
    results = identify(read_benchtop_csv(path))
    assert list(results) == [5] and len(results[5].table) == 4


# --- calibration ---

def _calibration():
    models = [LegModel(2, 1200.0 + i, np.array([0.17, -0.013, -0.001 * i]), np.array([1e-6, 0.06, 0.016]))
              for i in range(6)]
    adcs = [AdcConversion(6, 1536.0, 4096 + 10 * i, 64 - 3 * i) for i in range(6)]
    return Calibration.from_models(models, adcs, stance=StanceParams(0.0003, 0.0008, 4, "test"), source="unit test")


def test_counts_to_strain_matches_the_slave_adc_model():
    """The host's inverse agrees with firmware_sim/adc.py's map for the registers it was given."""
    import random
    adc_model = AdcModel(AdcParams(noise_ue_rms=0.0), 6, random.Random(0))
    for gain, offset in ((4096, adc_model.factory_offset_register()), (5000, 0x10000 - 40), (3000, 200)):
        conv = AdcConversion(6, 1536.0, gain, offset - 0x10000 if offset & 0x8000 else offset)
        strains = np.linspace(-50.0, 1300.0, 300)
        counts = [adc_model.convert(float(s), gain, offset) for s in strains]
        for s, (st, c) in zip(strains, counts):
            if c is None:
                continue
            assert abs(conv.counts_to_strain_ue(c) - s) <= 0.5 / conv.counts_per_ue + 1e-9
            assert conv.counts_to_strain_ue(c) == pytest.approx(adc_model.counts_to_ue(c, gain, offset))
            assert conv.strain_ue_to_counts(s) == c


def test_counts_to_strain_is_vectorised_per_leg():
    cal = _calibration()
    counts = np.arange(60).reshape(10, 6)
    s = cal.counts_to_strain_ue(counts)
    for leg in range(6):
        adc = cal.legs[leg].adc
        expect = (counts[:, leg] - adc.offset_q4 / 16) / ((adc.gain_q12 / 4096) * 64 / adc.full_scale_ue)
        assert np.allclose(s[:, leg], expect)
        assert np.allclose(cal.counts_to_strain_ue(counts[:, leg], leg), expect)
    with pytest.raises(ValueError):
        cal.counts_to_strain_ue(np.zeros((3, 5)))


def test_calibration_round_trip(tmp_path):
    cal = _calibration()
    path = tmp_path / "cal.json"
    save_calibration(path, cal)
    back = load_calibration(path)
    assert back.source == "unit test" and back.stance == cal.stance
    for a, b in zip(cal.legs, back.legs):
        assert a.leg == b.leg and a.adc == b.adc and a.model.order == b.model.order
        assert a.model.strain_scale_ue == b.model.strain_scale_ue
        assert np.array_equal(a.model.length_coef, b.model.length_coef)
        assert np.array_equal(a.model.deflection_coef, b.model.deflection_coef)
    doc = json.loads(path.read_text())
    assert doc["format"] == "legnet-calibration" and doc["version"] == 1


def test_calibration_from_sysid_keeps_the_report(tmp_path, bench_result):
    _, r = bench_result
    cal = calibration_from_sysid({0: r}, missing_legs_from=0)
    assert all(lc.model.order == r.chosen_order for lc in cal.legs)
    assert cal.legs[3].fit["bench_leg"] == 0 and len(cal.legs[3].fit["table"]) == 4
    path = tmp_path / "c.json"
    save_calibration(path, cal)
    assert load_calibration(path).legs[0].fit["table"][0]["order"] == 1
    with pytest.raises(ValueError):
        calibration_from_sysid({0: r})


def _mutate(doc, path, value):
    obj = doc
    for k in path[:-1]:
        obj = obj[k]
    if value is KeyError:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value


@pytest.mark.parametrize("path,value,words", [
    (("format",), "other", "format"),
    (("version",), 2, "version 2"),
    (("legs",), [], "6"),
    (("legs", 2, "model", "order"), KeyError, "legs[2].model.order is missing"),
    (("legs", 1, "model", "length_coef"), [0.17], "legs[1].model.length_coef has 1"),
    (("legs", 0, "model", "deflection_coef", 1), "x", "legs[0].model.deflection_coef[1]"),
    (("legs", 4, "adc", "gain_q12"), 0, "legs[4].adc.gain_q12"),
    (("legs", 4, "adc", "offset_q4"), 40000, "legs[4].adc.offset_q4"),
    (("legs", 3, "adc", "bits"), 6.5, "legs[3].adc.bits"),
    (("legs", 5, "leg"), 0, "appears twice"),
    (("legs", 0, "model", "strain_scale_ue"), -1.0, "strain_scale_ue"),
    (("stance", "rho_high_m"), 0.0001, "stance"),
])
def test_bad_calibration_files_are_named(tmp_path, path, value, words):
    cal_path = tmp_path / "cal.json"
    save_calibration(cal_path, _calibration())
    doc = json.loads(cal_path.read_text())
    _mutate(doc, path, value)
    cal_path.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError) as e:
        load_calibration(cal_path)
    assert words in str(e.value) and str(cal_path) in str(e.value)


def test_truncated_and_non_json_calibration_files(tmp_path):
    p = tmp_path / "cal.json"
    save_calibration(p, _calibration())
    text = p.read_text()
    p.write_text(text[: len(text) // 2])
    with pytest.raises(CalibrationError, match="truncated"):
        load_calibration(p)
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(CalibrationError):
        load_calibration(p)
    p.write_text("[1, 2]")
    with pytest.raises(CalibrationError, match="object"):
        load_calibration(p)
    with pytest.raises(OSError):
        load_calibration(tmp_path / "missing.json")
