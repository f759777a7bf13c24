"""Real-time clock: CPU and cycle-start lateness of `legnet run` at 300 Hz, whole process, next to an older revision.

Targets (issue 12), on an idle machine: the whole process (`legnet run --duration 40 --json --quiet`, live pose on)
at most 10 % of one core over 40 s, with cycle-start lateness p99 at most 50 us. Each figure is the median of --runs
runs; old (--baseline, default the commit before the performance work, unpacked with `git archive`) and new (this
checkout) are interleaved so both see the same load. CPU is the child's user + system time (wait4) over its wall time,
start-up included. ``--curve`` then runs this checkout with fixed spins and with the adaptive one: the trade-off of
spin budget against lateness p99 and CPU. Prints the load average: figures on a loaded machine are what they are
(under load the timer wakes late; the master counts the cycles it had to skip as overruns and never mislabels a sample).

    .venv/bin/python benchmarks/bench_realtime.py [--duration 40] [--runs 5] [--curve] [--curve-only] [--no-pose]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASELINE = "9894d2a"


def one_run(tree: Path, duration: float, env: dict, pose: bool = True, extra_config: str | None = None) -> dict:
    cmd = [sys.executable, "-m", "legnet", "run", "--duration", str(duration), "--json", "--quiet"]
    if not pose:
        cmd.append("--no-pose")
    with tempfile.TemporaryDirectory() as tmp:
        if extra_config:
            cfg = Path(tmp) / "run.toml"
            cfg.write_text(extra_config)
            cmd += ["--config", str(cfg)]
        with tempfile.TemporaryFile() as out:
            t = time.perf_counter()
            p = subprocess.Popen(cmd, cwd=tree, env=env, stdout=out, stderr=subprocess.DEVNULL)
            _, status, ru = os.wait4(p.pid, 0)
            wall = time.perf_counter() - t
            if os.waitstatus_to_exitcode(status) != 0:
                raise SystemExit(f"{tree}: {' '.join(cmd)} failed")
            out.seek(0)
            s = json.loads(out.read())
    bad = sum(c["missing"] + c["corrupt"] + c["late"] for c in s["slaves"].values())
    spin = s.get("spin", {})
    return {**s["lateness_us"], "overruns": s["overruns"], "cycles": s["cycles"], "bad_samples": bad,
            "undetected": s["undetected_errors"],
            "cpu_pct": 100 * (ru.ru_utime + ru.ru_stime) / wall, "spin_us": spin.get("us"), "spin_cpu_pct": spin.get("cpu_pct")}


def unpack(rev: str, into: Path) -> Path:
    tree = into / f"legnet-{rev}"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def line(r: dict) -> str:
    spin = f"  spin {r['spin_us']:.0f} us ({r['spin_cpu_pct']:.1f} % cpu)" if r.get("spin_us") is not None else ""
    return (f"lateness p50 {r['p50']:.1f} us  p99 {r['p99']:.1f} us  max {r['max']:.1f} us  overruns "
            f"{r['overruns']}/{r['cycles']}  bad samples {r['bad_samples']}  mislabelled {r['undetected']}  cpu {r['cpu_pct']:.1f} %{spin}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--no-pose", action="store_true", help="without the live pose estimator")
    ap.add_argument("--curve", action="store_true", help="also the spin trade-off curve of this checkout")
    ap.add_argument("--curve-only", action="store_true", help="only the curve")
    ap.add_argument("--spins", default="0,50,100,150,200,300", help="fixed spins (us) for the curve")
    args = ap.parse_args()
    pose = not args.no_pose
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    with tempfile.TemporaryDirectory(prefix="legnet-bench-") as tmp:
        tmp = Path(tmp)
        env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
        env["LEGNET_CACHE_DIR"] = str(tmp / "cache")
        if not args.curve_only:
            trees = {"old": unpack(args.baseline, tmp), "new": ROOT}
            for tree in trees.values():
                one_run(tree, 0.05, env, pose)  # warm-up: bytecode, calibration cache
            load = os.getloadavg()
            print(f"real-time clock, `legnet run --duration {args.duration:g} --json --quiet{'' if pose else ' --no-pose'}`, "
                  f"whole process, median of {args.runs}, old = {args.baseline}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
            runs = {"old": [], "new": []}
            for i in range(args.runs):
                for which, tree in trees.items():
                    r = one_run(tree, args.duration, env, pose)
                    runs[which].append(r)
                    print(f"  run {i} {which}: {line(r)}", flush=True)
            for which, rs in runs.items():
                med = {k: statistics.median(r[k] for r in rs) for k in ("p50", "p99", "max", "cpu_pct", "overruns", "bad_samples", "undetected", "cycles")}
                sp = [r["spin_us"] for r in rs if r["spin_us"] is not None]
                med["spin_us"] = statistics.median(sp) if sp else None
                med["spin_cpu_pct"] = statistics.median(r["spin_cpu_pct"] for r in rs) if sp else None
                print(f"  median {which}: {line(med)}")
            print("  targets: cpu <= 10 % of one core, lateness p99 <= 50 us (idle machine)")
        if args.curve or args.curve_only:
            one_run(ROOT, 0.05, env, pose)
            load = os.getloadavg()
            print(f"spin trade-off, this checkout, {args.duration:g} s each; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
            from legnet.clocks import SpinBudget  # noqa: E402  (this checkout's)

            for spin in [float(x) for x in args.spins.split(",")]:
                r = one_run(ROOT, args.duration, env, pose, f"[run]\nspin_us = {spin}\nspin_adaptive = false\n")
                print(f"  fixed {spin:5.0f} us: {line(r)}", flush=True)
            r = one_run(ROOT, args.duration, env, pose)
            print(f"  adaptive (q{SpinBudget.QUANTILE} + {SpinBudget.MARGIN_NS // 1000} us, at most 300 us): {line(r)}")


if __name__ == "__main__":
    main()
