"""The status line of `legnet run` with --json or piped: plain lines on stderr, one per wall second."""
import io
import json
import subprocess
import sys

import legnet.cli.common as common
from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import VirtualNetwork


def test_wall_paced_status_lines_cover_the_link_time_since_the_previous_line(monkeypatch):
    wall = iter(0.4 * i for i in range(10_000))  # every reading of the wall clock 0.4 s later than the one before
    monkeypatch.setattr(common.time, "perf_counter", lambda: next(wall))
    out = io.StringIO()
    clock = VirtualClock()
    net = VirtualNetwork(from_dict({"run": {"clock": "virtual", "status_interval_s": 0.5}}), clock)
    status = common.status_reporter(out, False, lambda: "pose: -", wall_interval_s=1.0)

    async def main():
        await net.run(3000, status=status)  # 10 link seconds, a status tick every 0.5 of them

    clock.run(main)
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and 4 <= len(lines) <= 12  # 20 ticks; a line only once 1 s of wall time passed
    times = [float(ln.split("s", 1)[0].removeprefix("t=")) for ln in lines]
    assert times == sorted(times) and times[1] - times[0] >= 1.0  # ticks were skipped between lines
    assert all(" 300.0 Hz" in ln and "pose: -" in ln for ln in lines)  # the rate over the whole span since the last


def test_json_run_on_a_pipe_still_reports_each_wall_second():
    out = subprocess.run([sys.executable, "-m", "legnet", "run", "--duration", "2.5", "--json", "--no-pose"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("t=")]
    assert 1 <= len(lines) <= 3 and "Hz" in lines[0]
    assert json.loads(out.stdout)["cycles"] == 750 and out.stdout.count("\n") == 1  # stdout: one JSON object


def test_the_terminal_status_line_fits_an_80_column_terminal(monkeypatch):
    """On a terminal the line is rewritten in place: wider than the terminal, it would wrap and leave debris."""
    import os

    monkeypatch.setattr(common.shutil, "get_terminal_size", lambda fallback=(80, 24): os.terminal_size((80, 24)))
    out = io.StringIO()
    clock = VirtualClock()
    net = VirtualNetwork(from_dict({"run": {"clock": "virtual", "status_interval_s": 0.5}}), clock)
    status = common.status_reporter(out, True, lambda: "pose: roll 0.1 pitch 0.2 yaw 3.0 deg height 164.0 mm ok")

    async def main():
        await net.run(900, status=status)

    clock.run(main)
    rows = [r.removesuffix("\x1b[K") for r in out.getvalue().split("\r") if r]
    assert len(rows) >= 5 and "\n" not in out.getvalue()
    assert all(len(r) <= 79 for r in rows), max(rows, key=len)
    assert all(r.startswith("t=") and " Hz ok% " in r for r in rows)
