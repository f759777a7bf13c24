"""`legnet master` (MasterRun) against a `legnet slaves` board process: its lead-in and what its run reports.

Real-time tests over loopback: the assertions are on link time and counts, never on durations."""
import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from legnet.config import load
from legnet.roles.master_run import MasterRun
from protocol.frames import SampleStatus

LEGNET = [sys.executable, "-m", "legnet"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def board(link: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(LEGNET + ["slaves", "--link", link, "--duration", "0", "--json", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate()


def wait_listening(port: int, proto: str) -> None:
    """Until the board's socket is bound (TCP: accepts; UDP: the port is taken)."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proto == "tcp":
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return
            except OSError:
                pass
        else:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    return
        time.sleep(0.05)
    raise AssertionError(f"board never bound port {port}")


@pytest.mark.parametrize("proto", ["tcp", "udp"])
def test_master_sends_its_lead_in_so_cycles_0_and_1_are_answered_and_no_gap_is_reported(proto):
    """The lead-in syncs (SPEC 8.1) lie ahead of cycle 0 when the schedule starts: the slaves lock on them and answer
    from cycle 0. (Before, the schedule began 1 ms ahead, both lead-in syncs were skipped as past, cycles 0-1 were all
    missing and every run over TCP or UDP reported a gap at its start.)"""
    p_board, p_master = free_port(), free_port()
    if proto == "tcp":
        b_url, m_url = f"tcp-listen://127.0.0.1:{p_board}", f"tcp://127.0.0.1:{p_board}"
    else:
        b_url, m_url = f"udp://127.0.0.1:{p_master}?listen={p_board}", f"udp://127.0.0.1:{p_board}?listen={p_master}"
    proc = board(b_url)
    try:
        if proto == "tcp":
            time.sleep(1.0)  # the board's listen socket: a probe connection would be a (harmless) extra connect
        else:
            wait_listening(p_board, "udp")
        cfg = load(None)
        first: list = []

        async def keep_first(run):
            run.master.on_record.append(lambda r: first.append(r) if len(first) < 4 else None)

        summary = MasterRun(cfg, m_url).run(3 * 300, consumers=[keep_first])
    finally:
        stop(proc)
    assert summary["cycles"] == 900
    assert [r.cycle for r in first] == [0, 1, 2, 3]
    for r in first[:2]:
        assert SampleStatus.MISSING not in r.status, (r.cycle, r.status)
    assert summary["gaps"] == [], summary["gaps"]
