"""Recordings in bounded memory: the resident set of `legnet run --record` over a long recording (flat, not growing
with the file), the file's size per hour of link time (zstd chunks), and the resident set of the readers on it.

Makes a recording of --minutes of link time with `legnet run --clock virtual --record` (the pose estimator on: every
channel), sampling the recorder's VmRSS every second, then runs each reader on it (`inspect --json`; with --all also
`timing --json`, `timing --plot`, `export --to csv`, `export --to parquet`, `replay --fast`, `plot` of each figure,
`evaluate --recording` and `slip --from-legnet`) and prints each one's peak RSS (getrusage of the child), exit status
and wall time.

With two or more --minutes (e.g. ``--minutes 1 20``) it records a run of each length and runs on each inspect,
export --to csv, replay --fast, plot of each figure and evaluate --recording (--all adds timing, Parquet export and
the SLIP fit), and ends with a table of peak RSS per reader and length and the ratio of the longest to the shortest: a reader
whose memory does not grow with the file has a ratio near 1.

    .venv/bin/python benchmarks/bench_recording_memory.py [--minutes 30] [--keep FILE.mcap] [--all]
    .venv/bin/python benchmarks/bench_recording_memory.py --minutes 1 20 [--keep DIR]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

LEGNET = [sys.executable, "-m", "legnet"]


def vmrss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def run_measured(argv: list[str]) -> tuple[int, float, float]:
    """(exit status, peak RSS MB of the child, wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_maxrss / 1024, time.perf_counter() - t0


def record(path: str, minutes: float) -> int:
    """Record ``minutes`` of link time to ``path`` (unless it exists), sampling the recorder's RSS; 0 if it worked."""
    seconds = minutes * 60
    if os.path.exists(path):
        return 0
    proc = subprocess.Popen(LEGNET + ["run", "--clock", "virtual", "--duration", str(seconds), "--record", path,
                                      "--json", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    samples = []
    t0 = time.perf_counter()
    while proc.poll() is None:
        rss = vmrss_mb(proc.pid)
        if rss is not None:
            samples.append((time.perf_counter() - t0, rss))
        time.sleep(1.0)
    if proc.returncode != 0 or len(samples) < 10:
        print(f"recording failed (exit {proc.returncode}, {len(samples)} RSS samples)", file=sys.stderr)
        return 1
    n = len(samples)
    tenth = max(1, n // 10)
    # the second tenth against the last (the first holds the start-up: imports, the calibration, first caches)
    early = sorted(r for _, r in samples[tenth:2 * tenth])[tenth // 2]
    late = sorted(r for _, r in samples[-tenth:])[tenth // 2]
    span_h = (samples[-tenth // 2][0] - samples[tenth + tenth // 2][0]) / samples[-1][0] * seconds / 3600
    print(f"recording {minutes:g} link min: RSS second tenth {early:.1f} MB, middle {samples[n // 2][1]:.1f}, "
          f"last tenth {late:.1f}, max {max(r for _, r in samples):.1f} MB; growth "
          f"{(late - early) / span_h:.1f} MB per link hour ({samples[-1][0]:.0f} s wall)")
    return 0


def readers(path: str, out: str, compare: bool, every: bool) -> list[list[str]]:
    """inspect; with ``compare`` the readers a user runs on a long file (export to CSV, replay, each figure, the
    scores); with ``every`` also timing, timing --plot, Parquet export and the SLIP fit."""
    verbs = [["inspect", path, "--json"]]
    if every:
        verbs += [["timing", path, "--json"], ["timing", path, "--json", "--plot", os.path.join(out, "t.png")]]
    if every or compare:
        verbs += [["export", path, "--to", "csv", "--out", os.path.join(out, "c.csv")]]
    if every:
        verbs += [["export", path, "--to", "parquet", "--out", os.path.join(out, "p"), "--channels", "cycles", "frames",
                   "pose", "legs", "truth"]]
    if every or compare:
        verbs += [["replay", path, "--fast", "--json"]]
        verbs += [["plot", path, "--figure", f, "--out", os.path.join(out, f"{f}.png"), "--json"]
                  for f in ("leg-states", "pose", "link", "timing")]
        verbs += [["evaluate", "--recording", path, "--json"]]
    if every:
        verbs += [["slip", "--from-legnet", path, "--json", "--no-spectrum-check"]]
    return verbs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[30.0],
                    help="link minutes to record (default 30); two or more: a recording of each, compared")
    ap.add_argument("--keep", metavar="PATH", help="record to (or, if it exists, reuse) this file; with several "
                    "--minutes a folder, one file per length")
    ap.add_argument("--all", action="store_true", help="also timing, export, replay --fast, plot, evaluate and slip")
    args = ap.parse_args()
    compare = len(args.minutes) > 1
    if compare:
        folder = args.keep or tempfile.mkdtemp()
        os.makedirs(folder, exist_ok=True)
        paths = [os.path.join(folder, f"run-{m:g}min.mcap") for m in args.minutes]
    else:
        paths = [args.keep or os.path.join(tempfile.mkdtemp(), "long.mcap")]
    table: dict[str, list[float]] = {}
    for minutes, path in zip(args.minutes, paths):
        if record(path, minutes):
            return 1
        size = os.path.getsize(path)
        print(f"file {path}: {size / 1e6:.1f} MB, {size / 1e6 / (minutes / 60):.0f} MB per link hour")
        out = tempfile.mkdtemp()
        for v in readers(path, out, compare, args.all):
            rc, rss, wall = run_measured(LEGNET + v)
            what = " ".join(a for a in v[1:] if a != path and not a.startswith(out))
            print(f"legnet {v[0]} {what}: exit {rc}, peak RSS {rss:.1f} MB, {wall:.1f} s")
            table.setdefault(f"{v[0]} {what}", []).append(rss if rc == 0 else float("nan"))
    if compare:
        heads = [f"{m:g} min" for m in args.minutes]
        print(f"\npeak RSS (MB) per reader and recording length; ratio: {heads[-1]} / {heads[0]}")
        print(f"{'reader':58s}" + "".join(f"{h:>10s}" for h in heads) + f"{'ratio':>8s}")
        for what, rss in table.items():
            print(f"{what:58s}" + "".join(f"{r:10.1f}" for r in rss) + f"{rss[-1] / rss[0]:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
