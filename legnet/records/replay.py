"""Replay: a recording drives the estimators and any record subscriber exactly as the live master did.

``recorded_records`` gives the CycleRecords of a recording: those of its ``/legnet/cycles`` channel (recordings of
``legnet run`` and ``legnet master``), or, for a recording that holds only frames (``legnet bridge``), the records the
master would have assembled from them: each sync frame opens a cycle and the other frames up to the next sync are
classified by the master's own code (``Master._assemble``: the same windows, decoder and latency tracking); the
lead-in syncs before cycle 0 (SPEC 8.1) open none. Such a
rebuilt record carries lateness 0 (a bridge does not know the master's deadlines) and the virtual robot's hip angles
taken from the first sync, as `legnet master` takes them from its first cycle.

``RecordPlayer`` publishes records on a clock with the master's interface (``on_record`` hooks first, then bounded
subscriptions, ``subscribe``, ``stop``): on a VirtualClock each record is published at its own link time as fast as
the host allows (``--fast``; subscribers see the same sequence as in a virtual-clock run), on a RealtimeClock at
``speed`` times the recorded pace. Either way a subscriber gets the records in the recorded order with nothing
dropped that the live one did not drop, so the estimators give the same estimates (``estimate_digest``).
"""
from __future__ import annotations

import asyncio
import hashlib

from legnet.cache import cached_robot_sampler
from legnet.config import Config, ConfigError, from_dict
from legnet.master import STATUS_KEYS, Master, RecordSource, RecordSubscription
from legnet.records.recording import MASTER, Recording
from protocol.errors import ProtocolError
from protocol.frames import SEQ_MODULUS, decode_sync
from protocol.identity import LOCK_SYNCS
from protocol.records import CycleRecord

_CONFIG_SECTIONS = ("protocol", "link", "adc", "slaves", "robot", "run")


def recording_config(rec: Recording) -> Config:
    """The configuration a recording was made with (its metadata), as a Config."""
    raw = {k: v for k, v in rec.config.items() if k in _CONFIG_SECTIONS}
    if isinstance(raw.get("slaves"), list):  # Config.to_dict lists every slave; the TOML form is common + units
        units = raw.pop("slaves")
        raw["slaves"] = {**(units[0] if units else {}), "unit": {str(i): u for i, u in enumerate(units)}}
    try:
        return from_dict(raw)
    except (ConfigError, ValueError, TypeError) as exc:
        raise ConfigError(f"{rec.path}: the recorded configuration is not usable: {exc}") from None


class _NoLink:
    """The master's classifier needs a link only for its timing attributes; a recording has none to offer."""

    allowance_ns = 0
    latency_ns = 0
    timed = False

    def send(self, data, t_start_ns):  # pragma: no cover - never called
        raise RuntimeError("a replayed master sends nothing")


def _master_view(frame: dict) -> bytes | None:
    """The bytes the master received of a recorded frame: what the link gave it if it was hit by a fault, nothing if
    it did not hear the frame, the frame as sent otherwise (recordings of real links list no receivers)."""
    receivers = frame.get("receivers") or []
    if receivers and MASTER not in receivers:
        return None
    for f in frame.get("faults") or []:
        if f.get("node") == MASTER:
            return bytes.fromhex(f.get("received", ""))
    return bytes.fromhex(frame["data"])


def records_from_frames(frames, config: Config) -> list[CycleRecord]:
    """The records a master would have assembled from recorded frames (module docstring). ``frames``: any iterable
    of frame messages, taken once (records/recording.py: iter_messages streams them): each is reduced as it comes to
    a sync's times and SEQ or the bytes the master received, never kept as a message."""
    from firmware_sim.robot import VirtualRobot
    from legnet.clocks import VirtualClock
    from legnet.links.base import RxFrame

    params = config.protocol
    master = Master(params, _NoLink(), VirtualClock())
    sync_frames, others = [], []
    for fr in frames:
        data = bytes.fromhex(fr["data"])
        try:
            sync_frames.append((fr["t_start_ns"], fr["t_end_ns"],
                                decode_sync(data, params.preamble_chars, params.network_id).seq))
            continue
        except ProtocolError:
            pass
        seen = _master_view(fr)
        if seen is not None:
            others.append(RxFrame(fr["t_start_ns"], fr["t_end_ns"], seen))
    sync_frames.sort(key=lambda s: (s[0], s[1]))  # (stable, as the frames' sort by start and end was)
    others.sort(key=lambda f: (f.t_start_ns, f.t_end_ns))
    seqs = [q for _, _, q in sync_frames]
    syncs = [t for t, _, _ in sync_frames]
    del sync_frames
    # the master's lead-in syncs (SPEC 8.1: SEQ 62 and 63 before cycle 0) open no cycle: a recording from the start
    # begins with them, one that starts later with some cycle
    lead = next((i for i, q in enumerate(seqs[:LOCK_SYNCS]) if q == 0), 0)
    if any(q != SEQ_MODULUS - lead + i for i, q in enumerate(seqs[:lead])):
        lead = 0
    syncs = syncs[lead:]
    if not syncs:
        return []
    epoch = syncs[0]
    hips = cached_robot_sampler(VirtualRobot(config.robot)).hip_angles_rad
    master.hip_angles = lambda t: hips(t - epoch)
    out: list[CycleRecord] = []
    j = 0
    for k, t_sync in enumerate(syncs):
        t_next = syncs[k + 1] if k + 1 < len(syncs) else 1 << 62
        while j < len(others) and others[j].t_start_ns < t_sync:
            j += 1  # before the first sync, or between two syncs too close together: stray
        batch = []
        while j < len(others) and others[j].t_start_ns < t_next:
            batch.append(others[j])
            j += 1
        out.append(master._assemble(k, t_sync, 0, batch))
    return out


def recorded_records(rec: Recording, config: Config | None = None) -> tuple[list[CycleRecord], str]:
    """(records, source): source ``cycles`` (the recorded CycleRecords) or ``frames`` (rebuilt, module docstring)."""
    if rec.cycles:
        return rec.records(), "cycles"
    if rec.frames:
        return records_from_frames(rec.frames, config or recording_config(rec)), "frames"
    return [], "empty"


class RecordPlayer(RecordSource):
    """Publishes recorded CycleRecords on a clock with the master's subscriber interface (module docstring)."""

    def __init__(self, records: list[CycleRecord], clock, speed: float | None = None, n_slots: int = 6):
        if speed is not None and not speed > 0:
            raise ValueError(f"replay speed {speed}: must be above 0")
        self.records = records
        self.clock = clock
        self.speed = speed
        self.record_sinks: list = []  # as Master.record_sinks: record(r), and end() when the stream ends
        self.on_record: list = []
        self._subscribers: list[RecordSubscription] = []
        self._stop = False
        self.cycles = 0
        self.counters = [dict.fromkeys(STATUS_KEYS, 0) for _ in range(n_slots)]
        self.overruns = 0
        self.digest = hashlib.sha256()

    def _publish(self, record: CycleRecord) -> None:
        self.cycles += 1
        self.digest.update(record.canonical_bytes())
        for i, s in enumerate(record.status[:len(self.counters)]):
            self.counters[i][STATUS_KEYS[s]] += 1
        self._deliver(record)

    async def run(self) -> None:
        """``records`` may be any iterable (a list, or a generator reading the file as it goes: bounded memory)."""
        clock, recs = self.clock, self.records
        try:
            t_rec0 = t_play0 = None
            scale = 1.0 if self.speed is None else 1.0 / self.speed
            for r in recs:
                if self._stop:
                    break
                if t_rec0 is None:
                    t_rec0, t_play0 = r.sample_time_ns, clock.now_ns()
                # virtual clock: the record's own pace, as fast as the host allows; real time: speed x the recorded pace
                await clock.sleep_until(t_play0 + int((r.sample_time_ns - t_rec0) * scale))
                self._publish(r)
                await asyncio.sleep(0)  # let subscribers run between records, as they do between live cycles
        finally:
            self._end_stream()


def replay(records: list[CycleRecord], clock, speed: float | None = None, consumers=(), status=None,
           n_slots: int = 6) -> RecordPlayer:
    """Run a RecordPlayer with consumers (callables taking the player and returning a coroutine; they subscribe
    before the first record) and an optional status task, all in one TaskGroup, on ``clock``."""
    player = RecordPlayer(records, clock, speed, n_slots)
    player.stopped_by = None  # the signal that ended the replay before the recording's end, if one did

    def stop(sig):
        player.stopped_by = sig
        player.stop()

    async def main():
        import signal

        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C ends the replay after the current record
            try:
                loop.add_signal_handler(sig, stop, sig)
            except (NotImplementedError, RuntimeError):
                pass
        async with asyncio.TaskGroup() as tg:
            for make in consumers:
                tg.create_task(make(player))
            st = tg.create_task(status(player)) if status is not None else None
            await player.run()
            if st is not None:
                st.cancel()

    clock.run(main)
    return player
