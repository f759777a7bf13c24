"""Coverage-guided fuzzing of the decoders, link readers and config loader with atheris (docs/testing.md).

    .venv/bin/pip install -e '.[fuzz]'
    .venv/bin/python tools/fuzz.py                     # every target, 150 000 inputs each (1.95 M in all)
    .venv/bin/python tools/fuzz.py frames mgmt --runs 1000000
    .venv/bin/python tools/fuzz.py --list

The targets are tests/fuzz_targets.py (the same ones the test suite runs under hypothesis). Each target runs in its own
process (libFuzzer runs once per process), with protocol/, firmware_sim/ and legnet/ instrumented for coverage. An
input that makes a target raise anything but a clean return is a crash: the first input of each distinct crash (exception
type and the line it came from) is written to tests/corpus/TARGET/crash-SHA1 and the run goes on, so one run finds every
distinct crash. tests/test_fuzz.py replays that corpus as a normal test: commit a crash file with the fix that makes it
pass. libFuzzer's working corpus (the inputs that reached new code) stays in --work, outside the repository.

Prints one line per target: inputs run, seconds, distinct crashes, new corpus files; and a total.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
CORPUS = TESTS / "corpus"


def _targets() -> dict:
    sys.path.insert(0, str(TESTS))
    from fuzz_targets import TARGETS

    return TARGETS


def _crash_key(exc: BaseException) -> str:
    """Exception type and the innermost frame of our code: the same bug found twice is one crash."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if str(ROOT) in f.filename]
    where = f"{Path(frames[-1].filename).relative_to(ROOT)}:{frames[-1].lineno}" if frames else "?"
    return f"{type(exc).__name__} at {where}"


def run_one(name: str, runs: int, work: Path, report: Path) -> None:
    """In a child process: fuzz one target under atheris for ``runs`` inputs."""
    import atheris

    sys.path.insert(0, str(TESTS))
    sys.path.insert(0, str(ROOT))
    with atheris.instrument_imports(include=["protocol", "firmware_sim", "legnet", "fuzz_targets"]):
        import fuzz_targets
    target = fuzz_targets.TARGETS[name]
    crashes: dict[str, str] = {}
    count = [0]
    out_dir = CORPUS / name

    def one_input(data: bytes) -> None:
        count[0] += 1
        try:
            target(data)
        except Exception as exc:  # a crash or a broken property: keep the first input of each distinct one, go on
            key = _crash_key(exc)
            if key not in crashes:
                out_dir.mkdir(parents=True, exist_ok=True)
                path = out_dir / f"crash-{hashlib.sha1(data).hexdigest()}"
                path.write_bytes(data)
                crashes[key] = str(path.relative_to(ROOT))
                print(f"{name}: {key}: {str(exc)[:200]!r} -> {crashes[key]}", file=sys.stderr, flush=True)
        if count[0] % 10_000 == 0 or count[0] == runs:
            report.write_text(json.dumps({"inputs": count[0], "crashes": crashes}))

    corpus_dir = work / name
    corpus_dir.mkdir(parents=True, exist_ok=True)
    argv = [sys.argv[0], f"-runs={runs}", "-max_len=1024", "-print_final_stats=0", str(corpus_dir)]
    atheris.Setup(argv, one_input)
    atheris.Fuzz()


def main() -> int:
    targets = _targets()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("targets", nargs="*", help=f"targets to fuzz (default: all of {', '.join(targets)})")
    ap.add_argument("--runs", type=int, default=150_000, help="inputs per target (default 150000)")
    ap.add_argument("--work", default="/tmp/legnet-fuzz", help="libFuzzer's working corpus folder (default /tmp/legnet-fuzz)")
    ap.add_argument("--list", action="store_true", help="list the targets and exit")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--report", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.list:
        for name, fn in targets.items():
            print(f"{name:18} {(fn.__doc__ or '').split(chr(10))[0]}")
        return 0
    if args.child:
        run_one(args.child, args.runs, Path(args.work), Path(args.report))
        return 0
    try:
        import atheris  # noqa: F401
    except ImportError:
        print("tools/fuzz.py: atheris is not installed: .venv/bin/pip install -e '.[fuzz]'", file=sys.stderr)
        return 2
    unknown = [t for t in args.targets if t not in targets]
    if unknown:
        print(f"tools/fuzz.py: unknown target {', '.join(unknown)}; known: {', '.join(targets)}", file=sys.stderr)
        return 2
    total_inputs = total_crashes = 0
    for name in args.targets or list(targets):
        report = Path(args.work) / f"{name}.report.json"
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(json.dumps({"inputs": 0, "crashes": {}}))
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, __file__, "--child", name, "--runs", str(args.runs), "--work", args.work,
                               "--report", str(report)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        seconds = time.monotonic() - t0
        result = json.loads(report.read_text())
        for line in proc.stderr.splitlines():
            if line.startswith(f"{name}: "):
                print(line, file=sys.stderr)
        if proc.returncode != 0:  # libFuzzer itself stopped (out of memory, a timeout, an uncaught signal)
            print(f"{name}: libFuzzer exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        total_inputs += result["inputs"]
        total_crashes += len(result["crashes"])
        print(f"{name:18} {result['inputs']:>9} inputs {seconds:7.1f} s {result['inputs'] / max(seconds, 1e-9):8.0f}/s  "
              f"{len(result['crashes'])} distinct crashes", flush=True)
    print(f"total: {total_inputs} inputs, {total_crashes} distinct crashes (inputs kept in tests/corpus/)")
    return 1 if total_crashes else 0


if __name__ == "__main__":
    sys.exit(main())
