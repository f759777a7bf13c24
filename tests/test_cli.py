"""`legnet run` end to end, as a user runs it (subprocesses; virtual clock except the Ctrl-C test)."""
import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

LEGNET = [sys.executable, "-m", "legnet"]


def run_json(*args, timeout=120):
    out = subprocess.run(LEGNET + ["run", "--clock", "virtual", "--json", "--quiet", *args],
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_sixty_virtual_seconds_clean_link():
    """Done-when: 18000 cycles, no missing or corrupt sample at BER 0."""
    s = run_json("--duration", "60")
    assert s["cycles"] == 18000 and s["link_seconds"] == 60.0
    for c in s["slaves"].values():
        assert c["ok"] == 18000 and c["missing"] == 0 and c["corrupt"] == 0 and c["late"] == 0
    assert s["undetected_errors"] == 0 and s["overruns"] == 0
    assert set(s["lateness_us"]) == {"p50", "p99", "max"}
    assert len(s["stream_digest"]) == 64


def _poisson_upper(mean, z=4.0):
    return mean + z * math.sqrt(max(mean, 1.0)) + 3


def test_bit_errors_are_counted_and_undetected_errors_match_the_spec_formula():
    """Done-when: at BER 1e-3 corrupt frames are counted and undetected errors are within the SPEC 3.6 prediction."""
    s = run_json("--duration", "20", "--ber", "1e-3", "--no-pose")  # 20 s give ~340 corrupt replies: plenty for > 100
    corrupt = sum(c["corrupt"] for c in s["slaves"].values())
    assert corrupt > 100
    assert s["undetected_errors"] <= _poisson_upper(s["undetected_expected"])
    # at BER 1e-2 the count is large enough to test the formula from both sides
    s = run_json("--duration", "30", "--ber", "1e-2", "--seed", "4", "--no-pose")  # the pose is not what this checks
    mean = s["undetected_expected"]
    assert mean > 50
    assert abs(s["undetected_errors"] - mean) <= 4.5 * math.sqrt(mean)


def test_same_seed_same_digest_different_seed_different_digest():
    a = run_json("--duration", "5", "--seed", "11", "--ber", "1e-4")
    b = run_json("--duration", "5", "--seed", "11", "--ber", "1e-4")
    c = run_json("--duration", "5", "--seed", "12", "--ber", "1e-4")
    assert a["stream_digest"] == b["stream_digest"] != c["stream_digest"]


def test_bad_config_is_rejected_before_anything_runs(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[protocol]\ncycle_hz = 99999\n")
    out = subprocess.run(LEGNET + ["run", "--config", str(f), "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "protocol.cycle_hz" in out.stderr and "5000" in out.stderr
    assert "Traceback" not in out.stderr


def test_status_lines_when_not_a_terminal():
    out = subprocess.run(LEGNET + ["run", "--clock", "virtual", "--duration", "3", "--status-interval", "1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("t=")]
    assert len(lines) >= 2 and "Hz" in lines[0] and "ok%" in lines[0]
    assert "stream digest" in out.stdout and "cycles 900" in out.stdout


@pytest.mark.skipif(os.name != "posix", reason="signals")
def test_ctrl_c_ends_a_realtime_run_cleanly_with_its_summary():
    proc = subprocess.Popen(LEGNET + ["run", "--json", "--status-interval", "0.2"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline and not line.startswith("t="):
            line = proc.stderr.readline()
        assert line.startswith("t="), "no status line within 60 s"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    s = json.loads(stdout)
    assert s["clock"] == "realtime" and s["cycles"] > 0
    assert s["wall_seconds"] > 0
