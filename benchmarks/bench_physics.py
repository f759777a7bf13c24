"""The MuJoCo world: evaluation targets, speed with the world on, determinism, real-time keeping up.

Prints, in one run:
1. `legnet evaluate --robot mujoco` figures (3 runs x 20 s per scenario by default): per scenario the medians, the worst
   at 0.2 m/s against the targets, and whether the errors grow with speed;
2. speed: a whole `legnet run --robot mujoco --clock virtual` process (network + world + live estimator), link seconds
   per wall second, median of --repeats; and the in-process time split (world steps, estimator, the rest);
3. determinism: the same seed twice gives the same stream digest with the world on, another seed another digest;
4. the real-time clock: a `legnet run --robot mujoco` of --realtime seconds, its lateness and overruns.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LEGNET = [sys.executable, "-m", "legnet"]


def section_targets(runs: int, seconds: float) -> None:
    from legnet.analysis.evaluation import evaluate
    from legnet.config import from_dict

    cfg = from_dict({"robot": {"model": "mujoco"}, "run": {"clock": "virtual"}})
    t = time.perf_counter()
    report, _ = evaluate(cfg, runs=runs, seconds=seconds)
    wall = time.perf_counter() - t
    print(f"== evaluate --robot mujoco: {runs} runs x {seconds:g} s per scenario, BER {report['ber']}, "
          f"{wall:.0f} s wall\n   calibration: {report['calibration']}")
    keys = ("walked_speed_mps", "l_nrmse_pct", "delta_nrmse_pct", "delta_nrmse_pct_worst_leg", "roll_rms_deg",
            "pitch_rms_deg", "height_rms_mm", "roll_skill", "pitch_skill", "height_skill", "valid_but_wrong_pct",
            "stance_accuracy_pct", "valid_pose_pct", "yaw_drift_deg_per_m")
    print("   scenario        " + " ".join(f"{k[:12]:>12}" for k in keys) + "   (medians)")
    for name, med in report["median_by_scenario"].items():
        print(f"   {name:<15} " + " ".join(f"{med[k]:12.3f}" for k in keys))
    extra = ("l_nrmse_stance_pct", "delta_nrmse_stance_pct", "roll_rms_deg_tripod", "pitch_rms_deg_tripod",
             "height_rms_mm_tripod", "valid_pose_on_true_tripod_pct", "stance_accuracy_labelled_pct",
             "position_drift_pct_of_distance")
    for name in report["median_by_scenario"]:
        rs = [r for r in report["runs"] if r["scenario"] == name]
        print(f"   {name:<15} " + ", ".join(f"{k} {statistics.median(r[k] for r in rs):.3f}" for k in extra))
    for name in report["median_by_scenario"]:
        r = next(r for r in report["runs"] if r["scenario"] == name)
        print(f"   {name} run 0 stance confusion (truth: detected counts): {json.dumps(r['stance_confusion'])}")
        print(f"   {name} run 0 truth classes %: { {k: round(v, 1) for k, v in r['truth_class_pct'].items()} }")
        print(f"   {name} run 0 host flags (cycles per leg): {r['host_flags_cycles_per_leg']}")
    for name, targets in report["targets"].items():
        for k, (cmp, target) in targets.items():
            print(f"   [{'met' if report['met'][name][k] else 'NOT MET'}] {k} at {name}: worst "
                  f"{report['worst'][name][k]:.3f} (target {cmp} {target})")
    meds = report["median_by_scenario"]
    names = list(meds)
    for k in ("l_nrmse_pct", "delta_nrmse_pct"):
        seq = [meds[n][k] for n in names]
        trend = "grows" if all(b > a for a, b in zip(seq, seq[1:])) else "does not grow monotonically"
        print(f"   {k} over {names}: {[round(v, 3) for v in seq]}: {trend} with speed")


def section_speed(seconds: float, repeats: int, cal_path: Path) -> None:
    walls = []
    out = {}
    for _ in range(repeats):
        t = time.perf_counter()
        p = subprocess.run(LEGNET + ["run", "--robot", "mujoco", "--clock", "virtual", "--duration", str(seconds),
                                     "--json", "--quiet", "--calibration", str(cal_path)],
                           capture_output=True, text=True, timeout=3600)
        walls.append(time.perf_counter() - t)
        if p.returncode != 0:
            sys.exit(f"legnet run failed: {p.stderr.strip()}")
        out = json.loads(p.stdout)
    med = statistics.median(walls)
    print(f"== speed: legnet run --robot mujoco --clock virtual --duration {seconds:g} (network + world + live "
          f"estimator), whole process, {repeats} runs: median {med:.2f} s wall = {seconds / med:.1f}x real time "
          f"(min {min(walls):.2f}, max {max(walls):.2f}); pose estimates {out['pose']['estimates']}")

    # the split, in process: time spent in world steps and in the estimator, the rest is network + asyncio
    from firmware_sim.physics import world as world_mod
    from host import estimator as est_mod
    from host.calibration import load_calibration
    from legnet.analysis.estimation import LivePose, foot_arc_of
    from legnet.clocks import VirtualClock
    from legnet.config import from_dict
    from legnet.network import run_virtual_network

    spent = {"world": 0.0, "estimator": 0.0}
    depth = {"world": 0, "estimator": 0}

    def timed(cls, name, key):
        inner = getattr(cls, name)

        def wrapper(self, *a, **k):  # the outermost timed call of a key counts (the world's calls nest)
            t0 = time.perf_counter()
            depth[key] += 1
            try:
                return inner(self, *a, **k)
            finally:
                depth[key] -= 1
                if depth[key] == 0:
                    spent[key] += time.perf_counter() - t0
        setattr(cls, name, wrapper)
        return inner

    cfg = from_dict({"robot": {"model": "mujoco"}, "run": {"clock": "virtual"}})
    cal = load_calibration(cal_path)
    live = LivePose(cal, cfg.robot.hip_positions_m, foot_arc_of(cfg))
    originals = [(world_mod.MujocoRobot, "step", timed(world_mod.MujocoRobot, "step", "world")),
                 (world_mod.MujocoRobot, "_fill_strain", timed(world_mod.MujocoRobot, "_fill_strain", "world")),
                 (est_mod.PoseEstimator, "update", timed(est_mod.PoseEstimator, "update", "estimator")),
                 (est_mod.PoseEstimator, "update_batch", timed(est_mod.PoseEstimator, "update_batch", "estimator"))]
    t = time.perf_counter()
    _, summary = run_virtual_network(cfg, VirtualClock(), round(seconds * 300),
                                     consumers=[lambda net: live.attach(net, cfg.run.queue_length)])
    total = time.perf_counter() - t
    for cls, name, inner in originals:
        setattr(cls, name, inner)
    rest = total - spent["world"] - spent["estimator"]
    print(f"   split (in process, {seconds:g} link s incl. the world's 2 s warm-up, timing wrappers included): total "
          f"{total:.2f} s = {seconds / total:.1f}x; world steps {spent['world']:.2f} s "
          f"({100 * spent['world'] / total:.0f} %), estimator {spent['estimator']:.2f} s "
          f"({100 * spent['estimator'] / total:.0f} %), network + slaves + asyncio + strain/encoder queries "
          f"{rest:.2f} s ({100 * rest / total:.0f} %)")


def section_determinism(cal_path: Path) -> None:
    digests = []
    for seed in (5, 5, 6):
        p = subprocess.run(LEGNET + ["run", "--robot", "mujoco", "--clock", "virtual", "--duration", "5", "--json",
                                     "--quiet", "--seed", str(seed), "--calibration", str(cal_path)],
                           capture_output=True, text=True, timeout=600)
        digests.append(json.loads(p.stdout)["stream_digest"])
    print(f"== determinism (5 s, world on): seed 5 {digests[0][:16]}, seed 5 again {digests[1][:16]}, seed 6 "
          f"{digests[2][:16]}: {'same' if digests[0] == digests[1] else 'DIFFERENT'} for the same seed, "
          f"{'different' if digests[0] != digests[2] else 'SAME'} for another")


def section_realtime(seconds: float, cal_path: Path) -> None:
    p = subprocess.run(LEGNET + ["run", "--robot", "mujoco", "--duration", str(seconds), "--json", "--quiet",
                                 "--calibration", str(cal_path)], capture_output=True, text=True, timeout=600)
    s = json.loads(p.stdout)
    lat = s["lateness_us"]
    ok = sum(c["ok"] for c in s["slaves"].values()) / (6 * s["cycles"])
    print(f"== real-time clock, {seconds:g} s with the world and the live pose: lateness p50 {lat['p50']:.0f} us, "
          f"p99 {lat['p99']:.0f} us, max {lat['max']:.0f} us, overruns {s['overruns']}, samples ok {100 * ok:.2f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0, help="link seconds per evaluation run")
    ap.add_argument("--speed-seconds", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--realtime", type=float, default=20.0)
    ap.add_argument("--skip-targets", action="store_true")
    args = ap.parse_args()
    from host.calibration import save_calibration
    from legnet.analysis.estimation import virtual_calibration
    from legnet.config import from_dict

    with tempfile.TemporaryDirectory() as tmp:
        cal_path = Path(tmp) / "cal.json"
        save_calibration(cal_path, virtual_calibration(from_dict({"robot": {"model": "mujoco"}}))[0])
        if not args.skip_targets:
            section_targets(args.runs, args.seconds)
        section_speed(args.speed_seconds, args.repeats, cal_path)
        section_determinism(cal_path)
        section_realtime(args.realtime, cal_path)


if __name__ == "__main__":
    main()
