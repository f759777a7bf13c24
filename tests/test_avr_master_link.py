"""`legnet master --firmware avr --link URL`: the C master on its emulated MCU in front of `legnet slaves` over TCP."""
from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest

from processes import require_avr_tools

LEGNET = [sys.executable, "-m", "legnet"]


@pytest.fixture(scope="module")
def master_build():
    from legnet.boards.avr_master import build_master

    require_avr_tools()
    return build_master()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_c_master_runs_python_slaves_over_tcp(master_build):
    """One second in real time: the host gets every cycle off the master's serial line (none lost, no bad frame),
    every sync reaches the slaves and every reply the master; a sample is anything but OK only where its reply came
    back after its time (counted), or a cycle's hold gave up waiting (counted)."""
    port = _free_port()
    board = subprocess.Popen(LEGNET + ["slaves", "--link", f"tcp-listen://127.0.0.1:{port}", "--duration", "0",
                                       "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out = subprocess.run(LEGNET + ["master", "--firmware", "avr", "--link", f"tcp://127.0.0.1:{port}",
                                       "--duration", "1", "--json", "--quiet"],
                             capture_output=True, text=True, timeout=120)
    finally:
        board.terminate()
        b_out, _ = board.communicate(timeout=30)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["cycles"] == 300 and s["host_line"] == {"bad_frames": 0, "resets": 0, "gaps": 0}
    assert 305 <= s["syncs"] <= 307  # five lead-in syncs, then one a cycle (the next may be out before the end)
    slaves = json.loads(b_out)
    # every sync reached the slaves; every reply the link brought reached the master (but for the last cycle's,
    # which may arrive after its last step)
    assert slaves["frames_in"] == s["syncs"] and s["replies"] <= s["link"]["frames_in"] <= s["replies"] + 6
    assert s["replies"] >= 6 * 300
    samples = [c for c in s["slaves"].values()]
    assert sum(c["ok"] + c["missing"] + c["corrupt"] + c["late"] for c in samples) == 1800
    not_ok = 1800 - sum(c["ok"] for c in samples)
    assert not_ok <= 2 * s["late_replies"] + 6 * s["holds_timed_out"]


def test_the_c_master_on_a_link_refuses_what_it_cannot_do(tmp_path):
    out = subprocess.run(LEGNET + ["master", "--firmware", "avr", "--link", "tcp://127.0.0.1:1", "--duration", "1",
                                   "--record", str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert out.stderr.strip().startswith("legnet: --firmware avr: --record")
