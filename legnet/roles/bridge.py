"""`legnet bridge A B`: two links joined, every frame carried with its timing."""
from __future__ import annotations

import asyncio

from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.links import open_link
from legnet.links.transport import TransportLink, arrivals
from legnet.roles.common import (
    SILENCE_LIMIT_S,
    delivery_verdict,
    install_stop,
    link_watch,
    require_came_up,
    sleep_or_stop,
)


def recorded_sender(frame, sync_chars: int) -> str:
    """Who sent a bridged frame, as recordings name senders (docs/recording.md): ``master`` for a sync, the slave's
    node id where the link says it (timed frames), else ``slave``. Naming the link URL instead made `legnet timing`
    find no sync at all."""
    if frame.sender is not None:
        return str(frame.sender)
    return "master" if len(frame.data) == sync_chars else "slave"


def run_bridge(config: Config, url_a: str, url_b: str, duration_s: float | None, recorder=None, log=None,
               silence_limit_s: float = SILENCE_LIMIT_S) -> dict:
    """`legnet bridge A B`: every frame received on one link is sent on the other with its timing (its first bit's
    time is kept; the link paces it). The summary's ``verdict`` fails a bridge that carried no frame in the whole run
    or in its last ``silence_limit_s`` seconds (roles/common.py)."""
    clock = RealtimeClock.for_run(config.run)

    async def main():
        a = open_link(url_a, config.protocol, clock)
        b = open_link(url_b, config.protocol, clock, node=0)
        stop = asyncio.Event()
        install_stop(stop)
        counts = {"a_to_b": 0, "b_to_a": 0}
        last = [None]

        async def pump(src: TransportLink, dst: TransportLink, key: str):
            async for frames in arrivals(src, stop):
                for f in frames:
                    counts[key] += 1
                    last[0] = clock.now_ns()
                    if recorder is not None:
                        sender = recorded_sender(f, config.protocol.sync_chars)
                        recorder.frame(sender, f.t_start_ns, f.t_end_ns, f.data, ["slaves" if sender == "master" else "master"], [])
                    # keep the frame's own first-bit time: a timed link carries it on, a raw link writes it at once
                    dst.send(f.data, f.t_start_ns)

        await a.start()
        await b.start()
        t_start = clock.now_ns()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(pump(a, b, "a_to_b"))
                tg.create_task(pump(b, a, "b_to_a"))
                if log is not None:
                    tg.create_task(link_watch(a, stop, log))
                    tg.create_task(link_watch(b, stop, log))
                await sleep_or_stop(stop, duration_s)
                stop.set()
        finally:
            await a.aclose()
            await b.aclose()
        require_came_up(a, b)
        t_end = clock.now_ns()
        verdict = delivery_verdict("frame", counts["a_to_b"] + counts["b_to_a"], (t_end - t_start) / 1e9,
                                   None if last[0] is None else (last[0] - t_start) / 1e9, silence_limit_s=silence_limit_s)
        return {"frames": counts, "a": dict(a.counters), "b": dict(b.counters), "verdict": verdict}

    return clock.run(main)
