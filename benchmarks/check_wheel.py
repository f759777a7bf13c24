"""A plain, non-editable install from a built wheel works, and `legnet run` runs from it.

Builds the wheel (pip wheel, in its own build environment as any installer does), lists what it holds, makes a fresh
virtual environment in a temporary folder, installs the wheel there (its runtime dependencies from the package index,
or pip's cache), and runs `legnet run --clock virtual --duration 1 --json` and `legnet --version` from that environment,
in a folder away from the source tree. Prints each step with its time; exit status 0 when all passed. Slow (minutes:
the dependencies are installed), so it is a script, not a test; tests/test_packaging.py checks the build configuration
in milliseconds.

    .venv/bin/python benchmarks/check_wheel.py [--keep]
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def step(name, cmd, cwd=None, timeout=1800):
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=timeout)
    dt = time.perf_counter() - t0
    print(f"{name}: exit {out.returncode} in {dt:.1f} s", flush=True)
    if out.returncode != 0:
        print(out.stdout[-3000:], out.stderr[-3000:], sep="\n")
        sys.exit(1)
    return out


def main() -> int:
    keep = "--keep" in sys.argv
    tmp = Path(tempfile.mkdtemp(prefix="legnet-wheel-"))
    step("build wheel", [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                         str(tmp / "dist"), str(ROOT)])
    wheel = next((tmp / "dist").glob("legnet-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    tops = sorted({n.split("/")[0] for n in names if not n.startswith("legnet-")})
    print(f"wheel {wheel.name}: {len(names)} files, {wheel.stat().st_size / 1e3:.0f} kB, top-level {tops}")
    for required in ("protocol/SPEC.md", "legnet/records/foxglove_layout.json", "legnet/cli/main.py",
                     "firmware_sim/physics/__init__.py", "host/estimator.py"):
        if required not in names:
            print(f"MISSING from the wheel: {required}")
            return 1
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("METADATA"))).decode()
    runtime = [ln for ln in meta.splitlines() if ln.startswith("Requires-Dist:") and "extra ==" not in ln]
    print("runtime requirements:", ", ".join(ln.split(":", 1)[1].strip() for ln in runtime))
    if any(x in ln for ln in runtime for x in ("pytest", "hypothesis")):
        print("a test-only package is a runtime requirement")
        return 1
    step("venv", [sys.executable, "-m", "venv", str(tmp / "venv")])
    py = tmp / "venv" / "bin" / "python"
    step("pip install wheel (non-editable, runtime dependencies only)", [str(py), "-m", "pip", "install", "-q", str(wheel)])
    work = tmp / "elsewhere"
    work.mkdir()
    where = step("import location", [str(py), "-c", "import legnet, protocol; print(legnet.__file__, protocol.__file__)"],
                 cwd=work).stdout.split()
    if any(str(ROOT) in w for w in where):
        print(f"imported from the source tree: {where}")
        return 1
    print("imported from", where[0])
    legnet = tmp / "venv" / "bin" / "legnet"
    step("legnet --version", [str(legnet), "--version"], cwd=work)
    out = step("legnet run --clock virtual --duration 1 --json", [str(legnet), "run", "--clock", "virtual", "--duration",
                                                                   "1", "--json"], cwd=work, timeout=600)
    s = json.loads(out.stdout)
    print(f"run from the wheel: {s['cycles']} cycles, stream digest {s['stream_digest'][:16]}..., "
          f"pose estimates {s.get('pose', {}).get('estimates')}")
    if not keep:
        import shutil

        shutil.rmtree(tmp)
    else:
        print(f"kept {tmp}")
    print("wheel check: pass")
    return 0


if __name__ == "__main__":
    sys.exit(main())
