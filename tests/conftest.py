"""Fixtures shared by test modules."""
import json
import subprocess
import sys

import pytest


@pytest.fixture(scope="session")
def recorded_run(tmp_path_factory):
    """A 2 s virtual run with bit errors, recorded (replay, export, plots, the monitor): (path, summary)."""
    f = tmp_path_factory.mktemp("recorded_run") / "run.mcap"
    out = subprocess.run([sys.executable, "-m", "legnet", "run", "--clock", "virtual", "--duration", "2", "--ber", "2e-3",
                          "--json", "--quiet", "--record", str(f)], capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    return f, json.loads(out.stdout)
