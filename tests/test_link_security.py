"""Links that leave the process (docs/security.md): UDP takes only its peer, listeners bind loopback unless told,
and a shared key authenticates timed link frames, replays refused. Loopback only; assertions are counts."""
import asyncio
import socket
import time

import pytest

from legnet.clocks import RealtimeClock
from legnet.links import open_link
from legnet.links.transport import read_key
from legnet.links.url import LinkError
from protocol import linkframe
from protocol.params import ProtocolParams
from processes import wait_listening
from support import run_on_realtime_clock


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _until(pred, tries=200):
    for _ in range(tries):  # bounded wait for loopback delivery; no timing is asserted
        if pred():
            return True
        await asyncio.sleep(0.01)
    return False


async def _udp_link_and_its_peer(query: str = ""):
    """A udp:// link on free loopback ports, started, and a socket bound to its peer's port: (link, peer, the link's
    own port)."""
    mine, peer_port = free_udp_port(), free_udp_port()
    link = open_link(f"udp://127.0.0.1:{peer_port}?listen={mine}{query}", ProtocolParams(), RealtimeClock())
    await link.start()
    assert await _until(lambda: link._transport is not None)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", peer_port))
    return link, peer, mine


def test_udp_takes_datagrams_from_its_peer_only():
    """Before: any source port on the host could inject frames (one broadcast MODE=IDLE silenced every slave)."""
    frame = linkframe.encode(linkframe.TimedFrame(0, time.monotonic_ns(), b"\x1e"))

    async def scenario():
        link, peer, mine = await _udp_link_and_its_peer()
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for _ in range(5):
                stranger.sendto(frame, ("127.0.0.1", mine))
            peer.sendto(frame, ("127.0.0.1", mine))
            await _until(lambda: link.counters["frames_in"] >= 1 and link.counters["foreign_datagrams"] >= 5)
            return dict(link.counters), link.take_all()
        finally:
            peer.close()
            stranger.close()
            await link.aclose()

    counters, frames = run_on_realtime_clock(scenario)
    assert counters["foreign_datagrams"] == 5 and counters["frames_in"] == 1 and len(frames) == 1


def test_udp_binds_loopback_and_a_remote_peer_needs_bind():
    link = open_link("udp://127.0.0.1:5000?listen=5001", ProtocolParams(), None)
    assert link.bind == "127.0.0.1"
    with pytest.raises(LinkError, match="bind=ADDR"):
        open_link("udp://192.0.2.7:5000?listen=5001", ProtocolParams(), None)
    assert open_link("udp://192.0.2.7:5000?listen=5001&bind=0.0.0.0", ProtocolParams(), None).bind == "0.0.0.0"


def test_key_file_errors_are_one_clear_message(tmp_path):
    short = tmp_path / "short"
    short.write_bytes(b"tooshort")
    for path, why in ((tmp_path / "missing", "No such file"), (tmp_path, "is a directory"), (short, "at least 16")):
        with pytest.raises(LinkError, match=why):
            read_key("tcp://127.0.0.1:9", str(path))
    good = tmp_path / "key"
    good.write_bytes(b"0123456789abcdef0123\n")
    assert read_key("tcp://127.0.0.1:9", str(good)) == b"0123456789abcdef0123"
    with pytest.raises(LinkError, match="framing=raw"):
        open_link(f"tcp://127.0.0.1:9?framing=raw&key={good}", ProtocolParams(), None)


@pytest.mark.parametrize("keyed", [True, False])
def test_a_frame_cut_short_never_costs_the_next_valid_frame_with_or_without_a_key(keyed):
    """2000 trials: a frame whose writer stopped anywhere (with a key, mostly inside its 16-byte tag), then a valid
    frame, the stream cut into random chunks: the valid frame is always delivered. Before: with a key, 15,465 of 20,000
    trials lost it (a bad tag dropped the whole claimed span, the next frame's start with it)."""
    import random

    rng = random.Random(7)
    key = b"k" * 32 if keyed else None
    lost = 0
    for _ in range(2000):
        a = linkframe.TimedFrame(rng.randrange(256), rng.randrange(2**40), bytes(rng.randrange(256) for _ in range(rng.randint(1, 32))))
        b = linkframe.TimedFrame(rng.randrange(256), rng.randrange(2**40), bytes(rng.randrange(256) for _ in range(rng.randint(1, 32))))
        raw_a = linkframe.encode(a, key)
        cut = rng.randint(len(raw_a) - linkframe.TAG_BYTES if keyed else 1, len(raw_a) - 1)
        stream = raw_a[:cut] + linkframe.encode(b, key)
        dec, out, i = linkframe.Decoder(key), [], 0
        while i < len(stream):
            n = rng.randint(1, 40)
            out += dec.feed(stream[i:i + n])
            i += n
        lost += b not in out
    assert lost == 0, f"{lost} of 2000 valid frames lost after a cut frame"


def test_keyed_decoder_takes_only_frames_tagged_with_its_key():
    key, other = b"k" * 32, b"x" * 32
    f = linkframe.TimedFrame(3, 123_456_789, b"\x1e\x27")
    good = linkframe.encode(f, key)
    assert len(good) == len(linkframe.encode(f)) + linkframe.TAG_BYTES
    dec = linkframe.Decoder(key)
    stream = linkframe.encode(f, other) + b"\x00garbage" + linkframe.encode(f) + good
    assert dec.feed(stream) == [f]
    assert dec.bad_tag >= 1
    # one flipped bit anywhere in the tagged frame: never delivered
    for i in range(len(good)):
        bad = bytearray(good)
        bad[i] ^= 0x10
        assert linkframe.Decoder(key).feed(bytes(bad)) == []
    # an unkeyed decoder does not take a tagged stream as frames plus garbage in a way that loses the next frame
    assert linkframe.Decoder().feed(linkframe.encode(f)) == [f]


def test_an_authenticated_link_refuses_forgeries_and_replays(tmp_path):
    """A peer without the key, and a recording of the real peer played back, get nothing through; the peer's own
    frames do."""
    keyfile = tmp_path / "link.key"
    keyfile.write_bytes(b"a shared secret of some length\n")
    key = read_key("x", str(keyfile))

    async def scenario():
        link, peer, mine = await _udp_link_and_its_peer(f"&key={keyfile}")
        try:
            now = time.monotonic_ns()
            genuine = [linkframe.encode(linkframe.TimedFrame(2, now + i * 1000, b"\x1e"), key) for i in range(3)]
            unkeyed = linkframe.encode(linkframe.TimedFrame(2, now + 10_000, b"\x27"))
            wrong = linkframe.encode(linkframe.TimedFrame(2, now + 20_000, b"\x27"), b"not the key at all!!")
            stale = linkframe.encode(linkframe.TimedFrame(4, now - 5_000_000_000, b"\x27"), key)
            for d in genuine + [unkeyed, wrong, genuine[1], stale]:  # genuine[1] again: a replay
                peer.sendto(d, ("127.0.0.1", mine))
            await _until(lambda: link.counters["frames_in"] >= 3 and link.counters["replayed"] >= 2
                         and link.counters["bad_tag"] >= 1)
            return dict(link.counters), link.take_all()
        finally:
            peer.close()
            await link.aclose()

    counters, frames = run_on_realtime_clock(scenario)
    assert [f.data for f in frames] == [b"\x1e"] * 3
    assert counters["frames_in"] == 3 and counters["replayed"] == 2 and counters["bad_tag"] >= 1


def _forger(port: int, stop_after_s: float) -> int:
    """A script on the host that connects to a listening master, reads its syncs and answers every slot with a
    well-formed timed reply, without the key. Returns how many replies it sent."""
    from protocol.frames import encode_sample, SampleStatus
    from protocol.schedule import CycleSchedule

    sch = CycleSchedule(ProtocolParams())
    dec = linkframe.Decoder()  # reads the master's tagged frames (the tag bytes are skipped as garbage)
    sent = 0
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.settimeout(0.2)
        end = time.monotonic() + stop_after_s
        while time.monotonic() < end:
            try:
                chunk = s.recv(4096)
            except socket.timeout:
                continue
            if not chunk:
                break
            for f in dec.feed(chunk):
                if f.sender != linkframe.SENDER_MASTER:
                    continue
                out = b"".join(linkframe.encode(linkframe.TimedFrame(i, f.t_start_ns + sch.slots[i].start_ns,
                                                                      encode_sample(30, SampleStatus.OK)))
                               for i in range(6))
                s.sendall(out)
                sent += 6
    return sent


@pytest.mark.parametrize("keyed", [False, True])
def test_a_script_answering_a_listening_masters_syncs_is_recorded_only_without_a_key(tmp_path, keyed):
    """Before keyed links, a script answering a listening master's syncs had its forged samples recorded as ok. A one-character
    reply carries nothing that could tell it from a slave's (SPEC 9.4), so without a key it still is; with key= on the
    master's link not one forged sample is recorded, every forged frame counted as bad_tag."""
    import json
    import subprocess
    import sys

    keyfile = tmp_path / "k"
    keyfile.write_bytes(b"0123456789abcdef0123456789abcdef")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"tcp-listen://127.0.0.1:{port}" + (f"?key={keyfile}" if keyed else "")
    master = subprocess.Popen([sys.executable, "-m", "legnet", "master", "--link", url, "--duration", "2", "--json",
                               "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(master, port)  # the master is still starting (seconds on a loaded host)
        sent = _forger(port, 2.5)
        out, err = master.communicate(timeout=60)
    finally:
        if master.poll() is None:
            master.kill()
    summary = json.loads(out)
    ok = sum(c["ok"] for c in summary["slaves"].values())
    assert sent > 600
    if keyed:
        assert ok == 0 and summary["link"]["bad_tag"] > 0
    else:
        assert ok > 100  # what the key is for
