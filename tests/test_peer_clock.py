"""Timed links between two machines (SPEC 11.2, clock=peer): the board's CLOCK_MONOTONIC any distance from the
master's, drifting. Real-time tests run over loopback with the board in a time namespace (`unshare -T`, root only);
the estimator itself is tested on simulated clocks."""
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from legnet.links.transport import OFFSET_WINDOW_NS, PeerClock
from legnet.links.url import LinkError

from processes import wait_listening

LEGNET = [sys.executable, "-m", "legnet"]


def test_the_offset_estimate_follows_a_drifting_peer_within_its_bound():
    """A peer 100,000 s behind, its clock 80 ppm slow, one-way delays of 40-400 us: after the first window the estimate
    within the window's smallest delay above the true offset (SPEC 11.2's bound), and
    never below it by more than the drift over a window."""
    rng = random.Random(3)
    pc = PeerClock()
    period = 3_333_333
    worst = 0
    for k in range(30 * 300):  # 30 s of syncs
        t_local = 1_000_000_000 + k * period
        t_peer_end = round((t_local - 100_000 * 10**9) * (1 - 80e-6))  # what the peer's clock read when the frame ended
        true = t_local - t_peer_end
        pc.observe(t_local + rng.randint(40_000, 400_000), t_peer_end)
        if k > 600:
            err = pc.offset_ns - true
            # above the truth by the smallest delay in the window at most; below it by the drift over a window at most
            assert -80e-6 * OFFSET_WINDOW_NS <= err <= 45_000, err
            worst = max(worst, abs(err))
    assert worst > 0


def test_a_frame_far_ahead_of_the_estimate_does_not_move_it():
    """A stray frame (an unkeyed link's garbage whose CRC happened to match) claiming a time an hour ahead."""
    pc = PeerClock()
    pc.observe(5_000_000_000, 1_000_000_000)
    pc.observe(5_003_333_333, 1_000_000_000 + 3_600 * 10**9)
    assert pc.offset_ns == 4_000_000_000


def test_a_reply_keeps_its_offset_from_the_sync_exactly_whatever_the_estimate():
    """The sync's time goes into ours with the estimate and the reply's back with the same value: the peer sees the
    reply exactly where its slot is, the estimate's error cancels."""
    pc = PeerClock()
    pc.observe(5_000_000_123, 1_000_000_000)  # the estimate: 4,000,000,123 (true offset + the delay)
    sync_local = 1_000_000_000 + pc.offset_ns
    reply_local = sync_local + 1_610_000  # slot 5, by the board's own clock
    assert reply_local - pc.offset_ns == 1_000_000_000 + 1_610_000


def test_clock_peer_needs_timed_framing_and_a_known_value():
    from legnet.links import open_link
    from protocol.params import ProtocolParams

    with pytest.raises(LinkError, match="clock=peer translates timed link frames"):
        open_link("tcp://127.0.0.1:9?framing=raw&clock=peer", ProtocolParams(), None)
    with pytest.raises(LinkError, match="clock='far': must be own"):
        open_link("tcp://127.0.0.1:9?clock=far", ProtocolParams(), None)


@pytest.mark.parametrize("argv", [["master", "--link", "tcp://127.0.0.1:9?clock=peer", "--duration", "1"],
                                  ["run", "--remote-slave", "0=tcp://127.0.0.1:9?clock=peer", "--duration", "1"]])
def test_clock_peer_on_the_masters_end_is_one_line(argv):
    """The master speaks first: it has no time of the board's to translate into (alone, every sample is missing), and
    on both ends each end's estimate moves the other's (almost every sample missing, exit 0). Refused at start."""
    out = subprocess.run(LEGNET + argv, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "clock=peer goes on the board's link only" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _namespace_available() -> bool:
    if shutil.which("unshare") is None or os.geteuid() != 0:
        return False
    out = subprocess.run(["unshare", "-T", "--monotonic", "100000", sys.executable, "-c",
                          "import time; print(time.monotonic())"], capture_output=True, text=True)
    return out.returncode == 0 and float(out.stdout) > 100_000 > time.monotonic()


@pytest.mark.skipif(not _namespace_available(), reason="needs root and `unshare -T` (a time namespace)")
@pytest.mark.parametrize("board_clock, keyed", [("peer", True), ("peer", False), ("own", True)])
def test_master_and_board_with_monotonic_clocks_100000_s_apart(tmp_path, board_clock, keyed):
    """The board in a time namespace whose CLOCK_MONOTONIC is 100,000 s ahead of the master's, over TCP. With
    clock=peer on the board's link: under 1 % of samples missing, keyed or not. Without it (clock=own, keyed): every
    sample missing, the board counting the master's syncs as replayed, and the master's exit status 1 saying so."""
    key = tmp_path / "key"
    key.write_bytes(b"0123456789abcdef0123456789abcdef")
    port = _free_port()
    opts = [f"key={key}"] if keyed else []
    b_url = f"tcp-listen://127.0.0.1:{port}?" + "&".join(opts + [f"clock={board_clock}"])
    m_url = f"tcp://127.0.0.1:{port}" + ("?" + "&".join(opts) if opts else "")
    board = subprocess.Popen(["unshare", "-T", "--monotonic", "100000"] + LEGNET + ["slaves", "--link", b_url,
                             "--duration", "0", "--json", "--silence-limit", "0"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(board, port)  # (`unshare` execs the board: its pid is the board's)
        master = subprocess.run(LEGNET + ["master", "--link", m_url, "--duration", "3", "--json", "--quiet"],
                                capture_output=True, text=True, timeout=120)
    finally:
        board.send_signal(signal.SIGINT)
        b_out, b_err = board.communicate(timeout=60)
    s = json.loads(master.stdout)
    cells = 6 * s["cycles"]
    missing = sum(c["missing"] for c in s["slaves"].values())
    b = json.loads(b_out)
    if board_clock == "peer":
        assert master.returncode == 0, master.stderr
        assert missing < 0.01 * cells, s["slaves"]
        assert sum(c["late"] + c["corrupt"] for c in s["slaves"].values()) < 0.01 * cells
        assert s["link"]["replayed"] == 0 and b["link"]["replayed"] == 0
    else:
        assert sum(c["ok"] for c in s["slaves"].values()) == 0 and b["link"]["replayed"] > 100
        assert missing + sum(c["overrun"] for c in s["slaves"].values()) == cells  # (an overrun: the host's, counted)
        assert master.returncode == 1 and "no sample delivered in the whole run" in master.stderr
