"""Links that cannot be used are errors, counters count every event, and a peer that never reads cannot make a board
buffer without limit. Loopback only; real-time assertions are counts, never durations."""
import asyncio
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from legnet.cli import main
from legnet.clocks import RealtimeClock
from legnet.links import open_link
from legnet.links.url import LinkError, parse_link_url
from legnet.roles.master_run import GapTracker
from protocol import linkframe
from protocol.frames import SampleStatus
from protocol.params import ProtocolParams
from protocol.records import CycleRecord
from processes import free_port
from support import run_on_realtime_clock

LEGNET = [sys.executable, "-m", "legnet"]


@pytest.mark.parametrize("url, why", [
    ("tcp://nohost:99999", "outside 1..65535"),
    ("tcp-listen://127.0.0.1:0", "outside 1..65535"),
    ("udp://127.0.0.1:5000?listen=70000", "listen="),
    ("tcp://127.0.0.1:5760?bogus=1", "unknown option bogus"),
    ("serial:///dev/ttyUSB0?baud=50000&latency=2000", "unknown option latency"),
    ("pty://?bogus", "unknown option bogus"),
    ("serial://", "expected serial:///dev/PATH"),
])
def test_link_urls_that_cannot_be_used_are_rejected(url, why):
    with pytest.raises(LinkError, match=why):
        parse_link_url(url)


def test_known_options_still_parse():
    assert parse_link_url("udp://127.0.0.1:5761?listen=5762&bind=127.0.0.1&latency_us=5").options["listen"] == "5762"
    assert parse_link_url("serial:///dev/ttyUSB0?baud=50000&framing=raw").options == {"baud": "50000", "framing": "raw"}


def one_error_line(capsys, argv, expect):
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    # the roles log link state changes as they happen ("legnet: link URL: down ..."); the error is the last line
    assert rc == 2 and lines[-1].startswith("legnet: ") and "link error" not in lines[-1] and expect in lines[-1], err
    assert "Traceback" not in err and not [ln for ln in lines[:-1] if not ln.startswith("legnet: link ")], err
    return lines[-1]


def test_a_master_whose_link_never_comes_up_is_an_error(capsys):
    """Before: exit 0 and 100 % missing samples."""
    one_error_line(capsys, ["master", "--link", "tcp://127.0.0.1:1", "--duration", "1", "--quiet"], "never came up")


@pytest.mark.parametrize("verb, url", [("slaves", "tcp://127.0.0.1:1"), ("slaves", "serial:///dev/nonexistent-legnet"),
                                       ("master", "udp://127.0.0.1:{p}?listen={q}")])
def test_a_role_whose_link_never_came_up_during_the_run_is_an_error(capsys, verb, url):
    url = url.format(p=free_port(), q=free_port())
    one_error_line(capsys, [verb, "--link", url, "--duration", "0.5"] + (["--quiet"] if verb == "master" else []),
                   "never came up")


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(c) for c in f.read().split()]
    except FileNotFoundError:  # ended
        return []


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children"), reason="needs Linux /proc")
def test_conformance_without_a_target_is_one_line_and_honours_sigint():
    """Before: about 60 lines of pytest traceback (nothing listening), a hang of over 100 s ignoring SIGINT (no board)."""
    out = subprocess.run(LEGNET + ["conformance", "tcp://127.0.0.1:1", "--timeout", "1"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "no target answered" in out.stderr, out.stderr
    proc = subprocess.Popen(LEGNET + ["conformance", "can://virtual/bench", "--timeout", "600"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        # Ctrl-C once `legnet conformance` has started its suite (its child process): the signal falls where it is
        # handled, whatever the host's load (a fixed 3 s sleep could fall inside the start-up's imports, or long after)
        deadline = time.monotonic() + 120
        while not _children(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _children(proc.pid), ("no suite process under legnet conformance", proc.poll())
        os.kill(proc.pid, signal.SIGINT)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130


def test_a_target_that_never_answers_times_out():
    """The conformance driver on a bus with no board: a target timeout, not a suite that waits on every test."""
    from legnet.conformance.driver import TargetDriver, TargetError

    with pytest.raises(TargetError, match="can://virtual/bench: no target answered within 0.3 s"):
        TargetDriver("can://virtual/bench", timeout_s=0.3)


def _record(cycle, status):
    return CycleRecord(cycle, cycle, (status,) * 6, (None,) * 6, (0.0,) * 6, 0)


def test_overrun_cycles_inside_an_outage_do_not_split_it():
    """Before: every overrun cycle ended the gap ('resumed'), so one 8 s outage was reported as 7 gaps."""
    gaps = GapTracker(300.0)
    k = 0
    for status in [SampleStatus.OK] * 5 + ([SampleStatus.MISSING] * 300 + [SampleStatus.OVERRUN]) * 7 + [SampleStatus.OK]:
        gaps.on_record(_record(k, status), "up")
        k += 1
    gaps.on_record(_record(k, SampleStatus.OVERRUN), "up")  # an overrun with samples flowing is not a gap either
    gaps.close(k + 1)
    assert len(gaps.gaps) == 1
    assert gaps.gaps[0]["from_cycle"] == 5 and gaps.gaps[0]["to_cycle"] == 5 + 7 * 301 - 1


def test_a_listener_counts_every_peer_and_every_half_written_frame():
    """Before: 2,000 connections counted 18, 1,000 half-written frames 7; back-to-back connects and displaced peers
    went uncounted."""
    port, n = free_port(), 60
    half = linkframe.encode(linkframe.TimedFrame(0, 123, b"\x1e"))[:7]

    async def scenario():
        link = open_link(f"tcp-listen://127.0.0.1:{port}", ProtocolParams(), None)
        link.clock = None
        await link.start()
        while link._server is None:
            await asyncio.sleep(0.01)
        try:
            for _ in range(n):  # each peer writes half a frame and goes away
                _, w = await asyncio.open_connection("127.0.0.1", port)
                w.write(half)
                await w.drain()
                w.close()
                await w.wait_closed()
            writers = []
            for _ in range(n):  # back to back, none closing: each displaces the one before
                _, w = await asyncio.open_connection("127.0.0.1", port)
                w.write(half)
                await w.drain()
                writers.append(w)
            for _ in range(200):  # wait (bounded) until the listener has seen them all
                if link.counters["connects"] >= 2 * n and link.counters["half_frames"] >= 2 * n - 1:
                    break
                await asyncio.sleep(0.02)
            for w in writers:
                w.close()
            return dict(link.counters)
        finally:
            await link.aclose()

    c = run_on_realtime_clock(scenario)
    assert c["connects"] == 2 * n
    assert c["displaced"] >= n - 1
    assert c["half_frames"] >= 2 * n - 1  # the last peer's half frame may still be pending when the link closes


def test_a_peer_that_never_reads_cannot_grow_the_send_buffer():
    """Before: +264 kB/s once the kernel queue filled. Now: bounded, the dropped frames counted."""
    from legnet.links.tcp import MAX_UNSENT_BYTES

    port = free_port()

    async def scenario():
        link = open_link(f"tcp-listen://127.0.0.1:{port}", ProtocolParams(), RealtimeClock())
        await link.start()
        while link._server is None:
            await asyncio.sleep(0.01)
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", port))  # ... and never reads
        try:
            assert await link.wait_up(10)
            # a small kernel queue stands in for one that a non-reading peer has filled (hundreds of kB on Linux)
            link._transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
            peak = 0
            for _ in range(200):
                for _ in range(100):
                    link.send(b"\x1e", time.monotonic_ns(), sender=0)
                peak = max(peak, link._transport.get_write_buffer_size())
                await asyncio.sleep(0)
            return peak, dict(link.counters)
        finally:
            sock.close()
            await link.aclose()

    peak, c = run_on_realtime_clock(scenario)
    assert peak <= MAX_UNSENT_BYTES + 64
    assert c["dropped_unread"] > 10_000 and c["frames_out"] + c["dropped_unread"] == 20_000


def test_a_raw_frame_due_now_is_written_by_send_itself_and_a_paced_one_at_its_time():
    """framing=raw at the protocol's baud (pace=0, a real serial port: the UART takes the airtime): a frame whose start
    has come is written inside send(), at the caller's cycle start, not a loop pass later by the writer task; a paced
    frame (pace=1) still waits for its last bit's time, and frames keep their order."""
    from legnet.links.transport import TransportLink
    from legnet.links.url import parse_link_url

    params = ProtocolParams()

    class Recorder(TransportLink):
        def __init__(self, url, clock):
            super().__init__(parse_link_url(url), params, clock)
            self.written = []

        async def _open(self):
            self._lost = asyncio.Event()

        def _write(self, data, sender):
            self.written.append((data, time.monotonic_ns()))

    async def body(clock):
        raw = Recorder("tcp://127.0.0.1:9?framing=raw&pace=0", clock)
        paced = Recorder("tcp://127.0.0.1:9?framing=raw&pace=1", clock)
        for link in (raw, paced):
            await link.start()
            assert await link.wait_up(2.0)
        now = clock.now_ns()
        raw.send(b"\xf0\xd8\x0f\xe1", now)
        assert [d for d, _ in raw.written] == [b"\xf0\xd8\x0f\xe1"]  # before any await: in send() itself
        raw.send(b"\x01", clock.now_ns() + 5_000_000)  # a start in the future: queued
        raw.send(b"\x02", clock.now_ns())  # due, but behind a queued frame: queued too, in time order
        assert len(raw.written) == 1
        t0 = clock.now_ns()
        paced.send(b"\xf0\xd8\x0f\xe1", t0)
        assert paced.written == []
        await clock.sleep_until(t0 + 10_000_000)
        assert [d for d, _ in raw.written] == [b"\xf0\xd8\x0f\xe1", b"\x02", b"\x01"]
        assert len(paced.written) == 1 and paced.written[0][1] >= t0 + params.airtime_ns(4)
        for link in (raw, paced):
            await link.aclose()

    clock = RealtimeClock()
    try:
        clock.run(lambda: body(clock))
    finally:
        clock.close()
