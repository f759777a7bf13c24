"""The replay of a recording made on the real-time clock gives the live run's estimates bit for bit: the live run
estimated each record as it came (the streaming estimator), and so does its replay, fast or paced (the chunked batch
estimator of a virtual-clock run agrees with it only to rounding, which the digest would show)."""
import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.realtime, pytest.mark.slow]

LEGNET = [sys.executable, "-m", "legnet"]


def legnet(*args):
    out = subprocess.run(LEGNET + list(args), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    f = tmp_path_factory.mktemp("realtime_run") / "rt.mcap"
    live = legnet("run", "--clock", "realtime", "--duration", "2", "--record", str(f), "--json", "--quiet")
    assert live["pose"]["estimates"] == live["cycles"] > 0 and live["pose"]["valid"] > 0, live["pose"]
    return f, live


@pytest.mark.parametrize("pace", [["--fast"], ["--speed", "4"]], ids=["fast", "speed4"])
def test_replay_of_a_realtime_recording_gives_the_live_estimate_digest(realtime_run, pace):
    f, live = realtime_run
    rep = legnet("replay", str(f), *pace, "--json", "--quiet")
    assert rep["stream_digest"] == live["stream_digest"]  # the same records ...
    assert rep["pose"]["estimates"] == live["pose"]["estimates"]
    assert rep["pose"]["estimate_digest"] == live["pose"]["estimate_digest"]  # ... give the same estimates, bit for bit
