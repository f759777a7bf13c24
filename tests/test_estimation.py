"""The estimators on the stream: `legnet bench`, `legnet sysid`, `legnet evaluate`, and the live pose of `legnet run`."""
import json
import subprocess
import sys

import pytest

from host.calibration import load_calibration

LEGNET = [sys.executable, "-m", "legnet"]


def legnet(*args, timeout=300):
    return subprocess.run(LEGNET + list(args), capture_output=True, text=True, timeout=timeout)


def test_bench_sysid_calibration_and_figure_4(tmp_path):
    bench, cal, png = tmp_path / "bench.csv", tmp_path / "cal.json", tmp_path / "fig4.png"
    assert legnet("bench", "--out", str(bench), "--legs", "0-5").returncode == 0
    out = legnet("sysid", str(bench), "--out", str(cal), "--plot", str(png), "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert set(report["legs"]) == {str(i) for i in range(6)} and report["copied_legs"] == []
    c = load_calibration(cal)
    assert c.stance is not None and c.stance.rho_low_m < c.stance.rho_high_m
    assert png.read_bytes()[:4] == b"\x89PNG"
    text = legnet("sysid", str(bench), "--out", str(tmp_path / "c2.json"), "--no-stance").stdout
    assert "Order" in text and "<- chosen" in text and text.count("Leg ") == 6  # the seed's Table 1, per leg


def test_sysid_rejects_bad_benchtop_files(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("leg,time_s,strain_ue,length_m,deflection_rad,force_normal_n,force_shear_n\n0,0,abc,0.17,0,1,0\n")
    out = legnet("sysid", str(bad), "--out", str(tmp_path / "c.json"))
    assert out.returncode == 2 and "line 2" in out.stderr and "Traceback" not in out.stderr
    out = legnet("sysid", str(tmp_path / "none.csv"))
    assert out.returncode == 2 and "not found" in out.stderr


def test_evaluate_meets_the_targets_through_the_whole_chain():
    """6-bit quantisation, BER 1e-4, calibration from the virtual benchtop, the streaming estimator."""
    out = legnet("evaluate", "--runs", "1", "--duration", "8", "--json")
    report = json.loads(out.stdout)
    assert sorted(r["walked_speed_mps"] for r in report["runs"]) == pytest.approx([0.2, 0.35, 0.45], abs=0.01)
    assert report["robot"] == "kinematic" and [r["scenario"] for r in report["runs"]] == [
        "walk 0.2 m/s", "walk 0.45 m/s", "default walk"]
    assert all(report["met"]["walk 0.2 m/s"].values()), report["worst"]
    w = report["worst"]["walk 0.2 m/s"]
    assert w["l_nrmse_pct"] <= 1.1 and w["delta_nrmse_pct"] <= 5.0
    assert w["roll_rms_deg"] <= 0.5 and w["pitch_rms_deg"] <= 0.5 and w["height_rms_mm"] <= 2.0
    assert w["stance_accuracy_pct"] >= 98.0
    for r in report["runs"]:
        assert r["valid_but_wrong_pct"] == 0.0 and r["roll_skill"] > 0.8 and r["pitch_skill"] > 0.8
        assert r["delta_nrmse_pct_worst_leg"] <= 5.0 and r["stance_accuracy_pct"] >= 98.0
        # the load check keeps the poses of steadily loaded stance legs only: at 0.45 m/s the kinematic robot's
        # legs load and unload through the whole stance, so fewer are valid than in the slow walk
        assert r["valid_pose_pct"] > 25


def test_evaluate_with_a_noisy_link_still_never_estimates_from_bad_samples(tmp_path):
    out = legnet("evaluate", "--runs", "1", "--duration", "5", "--ber", "3e-3", "--speeds", "0.45", "--json",
                 "--plot", str(tmp_path / "fig57.png"))
    report = json.loads(out.stdout)
    r = report["runs"][0]
    assert r["samples_lost_pct"] > 0.5  # the link lost samples ...
    assert r["l_nrmse_pct"] <= 1.1 and r["roll_rms_deg"] <= 0.5  # ... and no bad one became an estimate
    assert (tmp_path / "fig57.png").read_bytes()[:4] == b"\x89PNG"


def test_run_shows_the_pose_live():
    out = legnet("run", "--clock", "virtual", "--duration", "4", "--status-interval", "1")
    assert out.returncode == 0
    status = [ln for ln in out.stderr.splitlines() if ln.startswith("t=")]
    assert status and "pose roll" in status[-1]
    s = json.loads(legnet("run", "--clock", "virtual", "--duration", "4", "--json", "--quiet").stdout)
    assert s["pose"]["estimates"] == 1200 and s["pose"]["valid"] > 400  # load check: steadily loaded tripods only
    assert abs(s["pose"]["last_valid"]["height_mm"] - 161) < 5
