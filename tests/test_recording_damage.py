"""A recording with a damaged chunk: the chunk is skipped and reported, everything after it recovered."""
import json
import subprocess
import sys

from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import VirtualNetwork
from legnet.records.recording import CYCLES_TOPIC, Recorder, _chunk_records, _record_at, read_recording
from mcap.records import Chunk, Message


def _record_run(path, seconds=5):
    cfg = from_dict({"run": {"clock": "virtual"}})
    rec = Recorder(path, config=cfg.to_dict(), seed=0)
    clock = VirtualClock()
    net = VirtualNetwork(cfg, clock, rec)
    clock.run(lambda: net.master.run(round(seconds * cfg.protocol.cycle_hz), start_ns=net.epoch_ns))
    rec.close()


def _chunks_with_cycles(data: bytes):
    """(offset, end, cycle messages) of every chunk, walking the file's top-level records."""
    pos, out, cycles_channel = 8, [], None
    while pos < len(data):
        record, end = _record_at(data, pos)
        if isinstance(record, Chunk):
            inner = _chunk_records(record)
            cycles_channel = next((r.id for r in inner if getattr(r, "topic", None) == CYCLES_TOPIC), cycles_channel)
            out.append((pos, end, sum(isinstance(r, Message) and r.channel_id == cycles_channel for r in inner)))
        if record is not None and type(record).__name__ == "Footer":
            break
        pos = end
    return out


def test_one_damaged_chunk_costs_its_own_messages_only(tmp_path):
    """Before: reading stopped at the damaged chunk (594 of 18,000 cycles recovered after 20 flipped bytes)."""
    f = tmp_path / "run.mcap"
    _record_run(f)
    data = bytearray(f.read_bytes())
    chunks = [c for c in _chunks_with_cycles(bytes(data)) if c[2]]
    start, end, lost = chunks[len(chunks) // 3]
    for i in range(20):  # 20 flipped bytes inside one chunk's compressed data
        data[start + 60 + (i * 37) % (end - start - 80)] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = read_recording(bad)
    assert len(rec.damaged_chunks) == 1 and rec.damaged_chunks[0]["from_byte"] == start
    assert len(rec.cycles) == 1500 - lost  # every cycle outside the damaged chunk
    cycles = [c["cycle"] for c in rec.cycles]
    assert cycles == sorted(cycles) and cycles[-1] == 1499
    assert not rec.complete and "damaged chunk" in rec.error
    out = subprocess.run([sys.executable, "-m", "legnet", "inspect", str(bad), "--json"], capture_output=True, text=True,
                         timeout=60)
    info = json.loads(out.stdout)
    assert out.returncode == 3 and info["integrity"] == "damaged" and info["channels"]["/legnet/cycles"] == 1500 - lost


def test_bridge_recordings_name_master_and_slaves_and_have_a_duration(tmp_path):
    """Before: a bridge recorded its link URLs as senders, so `timing` put every frame before the first sync, and
    `inspect` (which took the duration from cycle records, which a bridge has none of) said 0 s."""
    from legnet.links.base import RxFrame
    from legnet.roles.bridge import recorded_sender

    sync_chars = 4
    assert recorded_sender(RxFrame(0, 1, b"\x55\xd8\x01\x02", sender=None), sync_chars) == "master"  # timed: master
    assert recorded_sender(RxFrame(0, 1, b"\x1e", sender=3), sync_chars) == "3"  # timed: the slave's node id
    assert recorded_sender(RxFrame(0, 1, b"\x1e"), sync_chars) == "slave"  # raw: a reply, sender unknown
    f = tmp_path / "bridge.mcap"
    rec = Recorder(f, config=from_dict({}).to_dict(), seed=0)
    for k in range(300):  # one second of syncs and one reply each, as a bridge records them
        t = k * 3_333_333
        rec.frame("master", t, t + 800_000, b"\x55\xd8\x01\x02", ["slaves"], [])
        rec.frame("0", t + 1_000_000, t + 1_200_000, b"\x1e", ["master"], [])
    rec.close()
    out = subprocess.run([sys.executable, "-m", "legnet", "inspect", str(f), "--json"], capture_output=True, text=True,
                         timeout=60)
    assert abs(json.loads(out.stdout)["duration_s"] - (299 * 3_333_333 + 1_200_000) / 1e9) < 1e-6


def test_a_memory_error_while_reading_is_never_reported_as_damage(tmp_path, monkeypatch, capsys):
    """Before: `legnet inspect` caught a MemoryError on a 442 MB file as damage and called the intact file truncated
    (exit 3). Now it propagates from the reader, and the CLI says one line that names the host's limit (status 2)."""
    import pytest

    import legnet.records.recording as recording
    from legnet.cli import main

    f = tmp_path / "run.mcap"
    _record_run(f, seconds=1)

    def no_memory(chunk):
        raise MemoryError

    monkeypatch.setattr(recording, "_chunk_records", no_memory)
    with pytest.raises(MemoryError):
        read_recording(f)
    assert main(["inspect", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "out of memory" in err and "truncated" not in err and "damaged" not in err


def test_streamed_reading_gives_the_same_messages_and_keeps_none(tmp_path):
    """read_recording(on_message=...) and iter_messages see every message read_recording keeps, in the same order,
    and keep none themselves (bounded memory)."""
    from legnet.records.recording import FRAMES_TOPIC, iter_messages

    f = tmp_path / "run.mcap"
    _record_run(f, seconds=1)
    whole = read_recording(f)
    seen = []
    streamed = read_recording(f, on_message=lambda t, m: seen.append((t, m)))
    assert not streamed.frames and not streamed.cycles and streamed.complete and streamed.counts == whole.counts
    assert [m for t, m in seen if t == CYCLES_TOPIC] == whole.cycles
    assert [m for t, m in seen if t == FRAMES_TOPIC] == whole.frames
    assert [m for _, m in iter_messages(f, topics={CYCLES_TOPIC})] == whole.cycles


def test_streamed_timing_gives_analyse_timings_report(tmp_path):
    """`legnet timing` streams (StreamingTiming, memory not growing with the file): the same report as analyse_timing
    over the whole lists, here on a run with late replies and a slow oscillator (violations, offsets off nominal)."""
    import json as _json

    from legnet.analysis.timing import StreamingTiming, analyse_timing

    cfg = from_dict({"run": {"clock": "virtual"}, "slaves": {"unit": {"1": {"clock_ppm": 3000.0}}}})
    f = tmp_path / "run.mcap"
    rec = Recorder(f, config=cfg.to_dict(), seed=0)
    clock = VirtualClock()
    from firmware_sim.slave import SlaveFaults

    net = VirtualNetwork(cfg, clock, rec)
    net.slaves[2].faults = SlaveFaults(late_reply_ns=40_000)
    clock.run(lambda: net.master.run(600, start_ns=net.epoch_ns))
    rec.close()
    whole = read_recording(f)
    a = analyse_timing(whole.config, whole.frames, whole.cycles)
    st = StreamingTiming(whole.config)
    for m in whole.frames:
        st.frame(m)
    for c in whole.cycles:
        st.cycle(c)
    b = st.result()
    assert a["violation_count"] > 0
    assert _json.dumps(a, sort_keys=True) == _json.dumps(b, sort_keys=True)
    out = subprocess.run([sys.executable, "-m", "legnet", "timing", str(f), "--json"], capture_output=True, text=True,
                         timeout=60)
    c = _json.loads(out.stdout)
    assert out.returncode == 1 and c["per_slot"] == a["per_slot"] and c["violation_count"] == a["violation_count"]
