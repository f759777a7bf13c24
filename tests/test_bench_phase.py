"""The bench board's virtual robot in phase with the master's hips: the board takes the master's cycle count from the
sync frames (legnet/roles/slave_board.py NetworkPhase), so `legnet slaves` and `legnet master` started seconds apart
give the pose `legnet run` gives."""
import json
import socket
import subprocess
import sys
import time

import numpy as np

from legnet.roles.slave_board import NetworkPhase
from protocol.params import ProtocolParams

LEGNET = [sys.executable, "-m", "legnet"]


def test_the_cycle_count_from_seq_lead_in_counting_and_a_late_join():
    p = ProtocolParams()
    period = float(p.period)
    air = p.airtime_ns(p.sync_chars)
    ph = NetworkPhase(p)
    t0 = 5_000_000_000  # the master's cycle 0 deadline in the board's link time
    end = lambda k: t0 + p.cycle_start_ns(k) + air  # noqa: E731  the sync of cycle k ends here
    assert ph.sync(62, end(-2)) == t0 and ph.cycle == -2 and not ph.joined_running  # the lead-in
    for k in (-1, 0, 1, 2, 5, 70, 200):  # syncs lost in between are counted from their spacing
        assert ph.sync(k % 64, end(k)) is None and ph.cycle == k
    assert ph.sync(7, end(201)) is None and ph.cycle == 199  # SEQ out of step (201 has SEQ 9): the nearest k with SEQ 7
    late = NetworkPhase(p)
    assert late.sync(40, end(1000)) is not None and late.cycle == 40 and late.joined_running  # known modulo 64 only
    fresh = NetworkPhase(p)
    assert fresh.sync(0, end(0)) == t0 and fresh.cycle == 0  # a master whose lead-in was skipped starts at SEQ 0
    assert fresh.sync(0, end(0) + int(2e9)) is not None  # a silence ends the stream: a new master is anchored anew


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pose_stats(path):
    from legnet.records.recording import read_recording

    poses = read_recording(path).channels["/legnet/estimate/pose"]
    valid = [m for m in poses if m["valid"]]
    h = np.array([m["height_mm"] for m in valid])
    return {"valid": len(valid), "height_mm": float(np.median(h)) if valid else float("nan"),
            "roll_sd": float(np.std([m["roll_deg"] for m in valid])) if valid else float("nan"),
            "pitch_sd": float(np.std([m["pitch_deg"] for m in valid])) if valid else float("nan"),
            "double_pct": 100 * sum(m["support"] == "double" for m in poses) / len(poses)}


def test_slaves_and_master_started_seconds_apart_over_tcp_give_the_pose_of_a_virtual_run(tmp_path):
    port = _free_port()
    board = subprocess.Popen(LEGNET + ["slaves", "--link", f"tcp-listen://127.0.0.1:{port}", "--duration", "0",
                                       "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)  # the scenario, not a timed assertion: a user starts the master a few seconds later
        bench = tmp_path / "bench.mcap"
        m = subprocess.run(LEGNET + ["master", "--link", f"tcp://127.0.0.1:{port}", "--duration", "5", "--record",
                                     str(bench), "--json", "--quiet"], capture_output=True, text=True, timeout=120)
        assert m.returncode == 0, m.stderr
    finally:
        board.send_signal(2)
        out, err = board.communicate(timeout=60)
    summary = json.loads(out)
    assert summary["phase"]["streams"] == 1 and not summary["phase"]["joined_running"], err
    virtual = tmp_path / "run.mcap"
    r = subprocess.run(LEGNET + ["run", "--clock", "virtual", "--duration", "5", "--record", str(virtual), "--json",
                                 "--quiet"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    b, v = _pose_stats(bench), _pose_stats(virtual)
    assert b["valid"] > 0.4 * v["valid"], (b, v)
    assert abs(b["height_mm"] - v["height_mm"]) < 1.0, (b, v)
    assert abs(b["roll_sd"] - v["roll_sd"]) < 0.25 * v["roll_sd"] and abs(b["pitch_sd"] - v["pitch_sd"]) < 0.25 * v["pitch_sd"]
    assert b["double_pct"] > 0.5 * v["double_pct"] > 5, (b, v)
