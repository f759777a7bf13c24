"""Recordings in bounded memory: the resident set of `legnet run --record` over a long recording (flat, not growing
with the file), the file's size per hour of link time (zstd chunks), and the resident set of the readers on it.

Makes a recording of --minutes of link time with `legnet run --clock virtual --record` (the pose estimator on: every
channel), sampling the recorder's VmRSS every second, then runs each reader on it (`inspect --json`; with --all also
`timing --json`, `timing --plot`, `export --to csv`, `export --to parquet`, `replay --fast`, `plot` of each figure,
`evaluate --recording` and `slip --from-legnet`) and prints each one's peak RSS (getrusage of the child), exit status
and wall time.

    .venv/bin/python benchmarks/bench_recording_memory.py [--minutes 30] [--keep FILE.mcap] [--all]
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="link minutes to record (default 30)")
    ap.add_argument("--keep", metavar="FILE.mcap", help="record to (or, if it exists, reuse) this file")
    ap.add_argument("--all", action="store_true", help="also timing, export, replay --fast, plot, evaluate and slip")
    args = ap.parse_args()
    path = args.keep or os.path.join(tempfile.mkdtemp(), "long.mcap")
    seconds = args.minutes * 60
    if not (args.keep and os.path.exists(path)):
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
            print(f"recording failed (exit {proc.returncode})", file=sys.stderr)
            return 1
        n = len(samples)
        tenth = max(1, n // 10)
        # the second tenth against the last (the first holds the start-up: imports, the calibration, first caches)
        early = sorted(r for _, r in samples[tenth:2 * tenth])[tenth // 2]
        late = sorted(r for _, r in samples[-tenth:])[tenth // 2]
        span_h = (samples[-tenth // 2][0] - samples[tenth + tenth // 2][0]) / samples[-1][0] * seconds / 3600
        print(f"recording {args.minutes:g} link min: RSS second tenth {early:.1f} MB, middle {samples[n // 2][1]:.1f}, "
              f"last tenth {late:.1f}, max {max(r for _, r in samples):.1f} MB; growth "
              f"{(late - early) / span_h:.1f} MB per link hour ({samples[-1][0]:.0f} s wall)")
    size = os.path.getsize(path)
    print(f"file {path}: {size / 1e6:.1f} MB, {size / 1e6 / (seconds / 3600):.0f} MB per link hour")
    verbs = [["inspect", path, "--json"]]
    out = tempfile.mkdtemp()
    if args.all:
        verbs += [["timing", path, "--json"], ["timing", path, "--json", "--plot", os.path.join(out, "t.png")],
                  ["export", path, "--to", "csv", "--out", os.path.join(out, "c.csv")],
                  ["export", path, "--to", "parquet", "--out", os.path.join(out, "p"), "--channels", "cycles", "frames",
                   "pose", "legs", "truth"],
                  ["replay", path, "--fast", "--json"]]
        verbs += [["plot", path, "--figure", f, "--out", os.path.join(out, f"{f}.png"), "--json"]
                  for f in ("leg-states", "pose", "link", "timing")]
        verbs += [["evaluate", "--recording", path, "--json"], ["slip", "--from-legnet", path, "--json",
                                                               "--no-spectrum-check"]]
    for v in verbs:
        rc, rss, wall = run_measured(LEGNET + v)
        what = " ".join(a for a in v[1:] if a != path and not a.startswith(out))
        print(f"legnet {v[0]} {what}: exit {rc}, peak RSS {rss:.1f} MB, {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
