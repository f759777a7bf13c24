"""The conformance suite over python-can's virtual bus, its emulated board in the suite's own process, next to an
older revision, idle and with both cores busy.

`pytest --pyargs legnet.conformance --legnet-target can://virtual/bench --legnet-board can://virtual/bench` is what
tests/test_hil.py runs. The board shares the tester's process (the virtual bus reaches no further), so a loaded host
stalls tester and board together; this prints, per revision and load, how many of the runs passed all 12 clauses, the
clauses that failed (summed over the runs), the median wall time of a run and its CPU time (wait4). ``--load N`` keeps
N busy processes (`python -c 'while 1: pass'`) beside every run; the default compares 0 and 2 (both cores of a 2-core
machine). Old and new runs are interleaved so both see the same load. Each old revision is unpacked with `git archive`
and run on this checkout's virtual environment (its own tree first on sys.path).

    .venv/bin/python benchmarks/bench_conformance.py [--runs 3] [--baseline REV] [--load 0 --load 2]
"""
from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_realtime import busy, load_text, unpack  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BASELINE = "ae7224f"  # main before the tester stamped its syncs on the grid for the in-process board
SUITE = ["-m", "pytest", "-q", "-p", "no:cacheprovider", "--pyargs", "legnet.conformance",
         "--legnet-target", "can://virtual/bench", "--legnet-board", "can://virtual/bench"]



def run_suite(tree: Path) -> tuple[bool, int, float, float]:
    """(all 12 passed, failed clauses, wall s, cpu s) of one suite run with ``tree`` first on the import path."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    with tempfile.TemporaryFile() as out:
        t = time.perf_counter()
        p = subprocess.Popen([sys.executable, *SUITE], cwd=tree, env=env, stdout=out, stderr=subprocess.STDOUT)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        out.seek(0)
        text = out.read().decode(errors="replace")
    m = re.search(r"(\d+) failed", text)
    return "12 passed" in text and os.waitstatus_to_exitcode(status) == 0, int(m.group(1)) if m else 0, wall, \
        ru.ru_utime + ru.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE, help=f"older revision to compare with (default {BASELINE})")
    ap.add_argument("--load", type=int, action="append", help="busy processes beside the runs (repeatable; default 0 and 2)")
    args = ap.parse_args()
    if args.runs < 1 or any(n < 0 for n in args.load or []):
        raise SystemExit("bench_conformance: --runs must be >= 1 and --load >= 0")
    with tempfile.TemporaryDirectory(prefix="legnet-bench-") as tmp:
        trees = {f"old {args.baseline}": unpack(args.baseline, Path(tmp)), "new": ROOT}
        print(f"python-can conformance with the board in process, {args.runs} runs each; {load_text()}")
        for n in args.load or [0, 2]:
            res: dict[str, list] = {k: [] for k in trees}
            with busy(n):
                for _ in range(args.runs):
                    for name, tree in trees.items():
                        res[name].append(run_suite(tree))
                end_load = load_text()
            for name, rs in res.items():
                print(f"  --load {n}  {name:14s} passed {sum(r[0] for r in rs)}/{len(rs)}, failed clauses "
                      f"{sum(r[1] for r in rs):2d}, wall {statistics.median(r[2] for r in rs):6.1f} s, "
                      f"cpu {statistics.median(r[3] for r in rs):5.1f} s (medians)")
            print(f"  ({end_load} at the end of --load {n})")


if __name__ == "__main__":
    main()
