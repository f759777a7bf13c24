"""legnet.analysis.sweep (SLIP seed 3.5) on a 2-worker Dask LocalCluster shared by the module: rows for every point
(failures with their reason), the same result on any worker, resume after an interrupt, the Fig. 5 summary, the CLI."""
import json

import numpy as np
import pytest

from legnet.analysis import sweep as sw
from legnet.cli.main import main

pytest.importorskip("distributed")

FIXED = {"robot.body_mass_kg": 11.9, "robot.duty_factor": 0.6, "robot.sweep_rad": 0.44}
# 0.42 s has no running exact SLIP at this speed (unstable); offset -0.5 with this sweep breaks RobotParams (failed)
AXES = {"robot.cycle_time_s": (0.42, 0.48), "robot.leg_offset_rad": (0.0, -0.5)}
OPTIONS = {"duration_s": 2.0, "spectrum_check": False}


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    cluster = sw.local_cluster(2)
    c = Client(cluster)
    c.wait_for_workers(2, timeout=60)
    yield c
    c.close()
    cluster.close()


def _header(axes=AXES, seed=0):
    return {"format": sw.RESULTS_FORMAT, "world": "slip", "axes": {k: list(v) for k, v in axes.items()},
            "fixed": FIXED, "options": OPTIONS, "seed": seed}


def test_small_sweep_records_every_point_with_its_status(client, tmp_path):
    points = sw.grid(AXES, 0, FIXED)
    results = sw.ResultsFile(tmp_path / "r.jsonl", _header())
    rows = sw.run_sweep(points, "slip", OPTIONS, results, client)
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    by = {(r["params"]["robot.cycle_time_s"], r["params"]["robot.leg_offset_rad"]): r for r in rows}
    assert by[(0.42, 0.0)]["status"] == "unstable" and "no running SLIP" in by[(0.42, 0.0)]["reason"]
    assert by[(0.42, -0.5)]["status"] == "failed" and "leg_offset_rad" in by[(0.42, -0.5)]["reason"]
    ok = by[(0.48, 0.0)]
    assert ok["status"] == "ok" and ok["metrics"]["steps"] >= 4
    assert ok["metrics"]["L2_avg"] < 2.0 and abs(ok["metrics"]["kappa_N_per_m"] / 9300 - 1) < 0.05
    lines = (tmp_path / "r.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["format"] == sw.RESULTS_FORMAT and len(lines) == 5


def test_the_same_point_gives_the_same_result_on_any_worker(client):
    """A MuJoCo point (a jog of the heavy robot, where its steps look like a SLIP) run on each worker: identical rows
    but for the worker; another sweep seed changes the plate noise and so the result."""
    pytest.importorskip("mujoco")
    fixed = {"robot.body_mass_kg": 11.9, "robot.duty_factor": 0.45, "robot.sweep_rad": 0.8, "physics.warmup_s": 0.7}
    point = sw.grid({"robot.cycle_time_s": (0.32,)}, 7, fixed)[0]
    workers = sorted(client.scheduler_info()["workers"])
    assert len(workers) == 2
    options = {"duration_s": 1.3, "spectrum_check": False}
    rows = client.gather([client.submit(sw.evaluate_point, "mujoco", point, options, workers=[w], pure=False)
                          for w in workers])
    assert rows[0]["worker"] != rows[1]["worker"]
    assert rows[0]["status"] == "ok", rows[0]["reason"]
    assert rows[0]["metrics"] == rows[1]["metrics"] and 2.0 < rows[0]["metrics"]["L2_avg"] < 20.0
    other = sw.grid({"robot.cycle_time_s": (0.32,)}, 8, fixed)[0]
    assert other.seed != point.seed
    again = client.submit(sw.evaluate_point, "mujoco", other, options, workers=[workers[0]], pure=False).result()
    assert again["metrics"]["L2_avg"] != rows[0]["metrics"]["L2_avg"]  # the plate noise is seeded per point


class _InterruptAfterFirst(sw.Progress):
    def update(self, row):
        super().update(row)
        raise KeyboardInterrupt


def test_interrupted_sweep_resumes_from_its_results_file(client, tmp_path):
    axes = {"robot.cycle_time_s": (0.46, 0.48, 0.5)}
    points = sw.grid(axes, 0, FIXED)
    path = tmp_path / "r.jsonl"
    with pytest.raises(KeyboardInterrupt):
        sw.run_sweep(points, "slip", OPTIONS, sw.ResultsFile(path, _header(axes)), client,
                     _InterruptAfterFirst(3, 0, False))
    with open(path, "a") as f:
        f.write('{"key": "torn')  # a row cut by a kill mid-write
    results = sw.ResultsFile(path, _header(axes))
    assert len(results.rows) == 1 and path.read_text().endswith("\n")
    progress = sw.Progress(3, 1, False)
    rows = sw.run_sweep(points, "slip", OPTIONS, results, client, progress)
    assert progress.new == 2 and [r["index"] for r in rows] == [0, 1, 2]
    lines = path.read_text().splitlines()
    assert len(lines) == 4 and len({json.loads(x)["key"] for x in lines[1:]}) == 3
    with pytest.raises(sw.SweepError, match="another sweep"):
        sw.ResultsFile(path, _header(axes, seed=1))


def test_exponential_fit_and_quadratic_surface():
    rng = np.random.default_rng(0)
    x = 2.0 + rng.exponential(3.0, 4000)
    counts, edges, fit = sw.exponential_fit(x, bins=40)
    assert counts.sum() == 4000
    assert fit.location == pytest.approx(2.0, abs=0.15) and fit.scale == pytest.approx(3, rel=0.1)
    t, s = (a.ravel() for a in np.meshgrid(np.linspace(0.42, 0.54, 4), np.linspace(0.44, 0.76, 4)))
    e = 5 + 10 * (t - 0.48) ** 2 * 100 - 3 * s + 2 * s * s
    surf = sw.quadratic_surface(t, s, e + np.where(t > 0.5, 0.1, -0.1) * np.where(s > 0.6, 1, 0))
    assert surf.rms_residual < 0.1
    exact = sw.quadratic_surface(t, s, e)
    assert exact.coefficients[3] == pytest.approx(1000.0) and exact.rms_residual < 1e-9
    spreads = {(c["cycle_time_s"] > 0.5, c["sweep_rad"] > 0.6): c["spread"] for c in surf.corners}
    assert spreads[(False, False)] < spreads[(True, True)]  # the noisy corner shows its spread
    assert sw.quadratic_surface(t[:5], s[:5], e[:5]) is None


def test_legnet_sweep_cli_on_an_existing_scheduler(client, tmp_path, capsys):
    addr = client.scheduler.address
    results, png, summ = tmp_path / "s.jsonl", tmp_path / "s.png", tmp_path / "s.json"
    args = ["sweep", "--world", "slip", "--cycle-time", "0.46,0.5", "--duration", "2", "--set", "sweep_rad=0.44",
            "--scheduler", addr, "--results", str(results), "--plot", str(png), "--summary", str(summ)]
    assert main([*args, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["points"] == 2 and out["by_status"]["ok"] == 2 and len(out["table"]) == 2
    assert json.loads(summ.read_text())["points"] == 2 and png.stat().st_size > 10_000
    before = results.read_text()
    assert main(args) == 0  # resumed: nothing left to run, the same table
    assert results.read_text() == before and "2 points: 2 ok" in capsys.readouterr().out


def test_legnet_sweep_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["sweep", "--world", "slip", "--axis", "robot.no_such_key=1,2", "--results",
                 str(tmp_path / "r.jsonl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_key" in err[0]
    assert main(["sweep", "--world", "slip", "--cycle-time", "0.4:0.5", "--results", str(tmp_path / "r.jsonl")]) == 2
    assert "LO:HI:N" in capsys.readouterr().err
    assert main(["sweep", "--world", "slip", "--results", str(tmp_path / "missing" / "r.jsonl")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["sweep", "--world", "slip", "--scheduler", "nonsense", "--results", str(tmp_path / "s.jsonl")]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
    (tmp_path / "junk.jsonl").write_text("not a sweep\n")
    assert main(["sweep", "--world", "slip", "--results", str(tmp_path / "junk.jsonl")]) == 2
    assert "not a legnet.sweep/1 file" in capsys.readouterr().err
