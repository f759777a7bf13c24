"""`legnet master --firmware avr --link URL`: the C master on its emulated ATmega1284P in front of any slaves on a
transport link (docs/hil.md "The C master on a link"), the host reading its serial line into CycleRecords.

Emulated time t is link time ``T0 + t``, paced on the wall clock: the master never runs ahead of it. Its sync frames
go on the link stamped with their emulated first-bit times (timed link frames keep them, SPEC 11.2), the slaves'
frames come back stamped with theirs and are put on the master's radio receiver at those times. A reply can only
reach the master after the round trip through the link and the slaves, so after each sync the driver holds the
master just before the first slot opens until the cycle's replies are in (all ``n_slaves``, or ``GRACE_NS`` of wall
time after the first, or ``HOLD_LIMIT_NS`` with none): the master falls behind the wall clock by the round trip and
catches up while it waits for nothing (``behind_ms_max`` in the summary; further behind than ``MAX_BEHIND_NS`` it is
not held). A reply that still arrives after its time is counted (``late_replies``) and classified by the master as it
then stands. So it serves slaves that answer a sync when they hear it, stamped with their slot times (`legnet
slaves`, units on a timed link); boards that run behind the wall clock (`legnet slaves --avr`, 3 ms) send their
replies too late for a master that must also send its next sync on time.
"""
from __future__ import annotations

import asyncio
import hashlib
import time

from legnet.boards.avr_master import AvrMaster, build_master
from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.links import open_link
from legnet.links.url import LinkError
from legnet.roles.common import install_stop, require_came_up
from protocol import hostline
from protocol.frames import SampleStatus
from protocol.records import CycleRecord
from protocol.schedule import CycleSchedule

STEP_NS = 100_000  # emulated time per advance at most (a frame put on the radio receiver within a step of its time)
START_LEAD_NS = 20_000_000  # link time of the master's reset after the link is up
GRACE_NS = 1_000_000  # after a cycle's first reply, how long the others may take
HOLD_LIMIT_NS = 20_000_000  # how long a cycle with no reply holds the master
MAX_BEHIND_NS = 10_000_000  # further behind the wall clock than this, the master is not held (it catches up)
LEAD_IN_SYNCS = 5


def run_avr_master_on_link(config: Config, url: str, n_cycles: int | None, log=None, up_timeout_s: float = 30.0) -> dict:
    params = config.protocol
    if params.network_id != 0:
        raise LinkError(f"--firmware avr: network_id {params.network_id}: the C master is built for network 0 "
                        "(a compile-time constant)")
    try:
        build = build_master()
    except RuntimeError as exc:
        raise LinkError(f"--firmware avr: {exc}") from None
    clock = RealtimeClock.for_run(config.run)
    schedule = CycleSchedule(params)
    hold_offset = schedule.slots[0].accept_from_ns - 50_000

    async def main():
        link = open_link(url, params, clock)
        stop = asyncio.Event()
        install_stop(stop)
        await link.start()
        if not await link.wait_up(up_timeout_s):
            await link.aclose()
            require_came_up(link)
            raise LinkError(f"{url}: not up after {up_timeout_s:.0f} s")
        reader = hostline.HostStreamReader(params)
        digest = hashlib.sha256()
        counts = [{s.name.lower(): 0 for s in SampleStatus} for _ in range(params.n_slaves)]
        records = 0
        stats = {"syncs": 0, "replies": 0, "late_replies": 0, "holds_timed_out": 0, "behind_ms_max": 0.0}
        t = 0
        last_sync = None  # emulated first-bit time of the last sync
        hold = None  # [emulated time held at, wall ns the hold began or None, replies, wall ns of the first reply]
        wall0 = time.perf_counter()
        try:
            with AvrMaster(build) as master:
                t0_link = clock.now_ns() + START_LEAD_NS  # the master's reset, once its emulator has started
                while (n_cycles is None or records < n_cycles) and not stop.is_set():
                    now = clock.now_ns()
                    for f in link.take_all():
                        te = f.t_start_ns - t0_link
                        stats["replies"] += 1
                        if te + 170_000 <= t:
                            stats["late_replies"] += 1
                        master.send_frame(max(te, 0), f.data)
                        if hold is not None and last_sync is not None and te > last_sync:
                            hold[2] += 1
                            if hold[3] is None:
                                hold[3] = now
                    target = min(t + STEP_NS, now - t0_link)
                    if hold is not None and target > hold[0]:
                        if hold[1] is None:
                            hold[1] = now
                        done = (hold[2] >= params.n_slaves or (hold[3] is not None and now - hold[3] >= GRACE_NS))
                        if done:
                            hold = None
                        elif now - hold[1] >= HOLD_LIMIT_NS:
                            stats["holds_timed_out"] += 1
                            hold = None
                        else:
                            target = hold[0]
                    if target <= t:
                        await asyncio.sleep(0.0002)
                        continue
                    frames, host = master.advance(target)
                    t = target
                    stats["behind_ms_max"] = max(stats["behind_ms_max"], (now - t0_link - t) / 1e6)
                    for ts, data in frames:
                        link.send(data, t0_link + ts)
                        stats["syncs"] += 1
                        last_sync = ts
                        if reader.epoch_ns == 0 and stats["syncs"] == LEAD_IN_SYNCS + 1:
                            reader.epoch_ns = t0_link + ts
                        # the lead-in's syncs have no replies (SPEC 8.1); a master far behind is not held
                        if stats["syncs"] > LEAD_IN_SYNCS and now - t0_link - t < MAX_BEHIND_NS:
                            hold = [ts + hold_offset, None, 0, None]
                        else:
                            hold = None
                    for e in reader.feed(host):
                        if isinstance(e, CycleRecord):
                            records += 1
                            digest.update(e.canonical_bytes())
                            for c, s in zip(counts, e.status):
                                c[s.name.lower()] += 1
                    await asyncio.sleep(0)  # the link's reads and writes
                master_stats = master.close()
        finally:
            await link.aclose()
        wall = time.perf_counter() - wall0
        return {
            "firmware": "avr",
            "cycles": records,
            "link_seconds": records / params.cycle_hz,
            "wall_seconds": round(wall, 4),
            "clock": "realtime",
            "link": {"url": url, **link.counters},
            "slaves": {str(i): c for i, c in enumerate(counts)},
            "missing": sum(c["missing"] for c in counts),
            "corrupt": sum(c["corrupt"] for c in counts),
            **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in stats.items()},
            "host_line": {"bad_frames": reader.bad_frames, "resets": reader.resets, "gaps": reader.gaps},
            "harness": {"late_inputs": master_stats.get("late_inputs")},
            "stream_digest": digest.hexdigest(),
        }

    return clock.run(main)
