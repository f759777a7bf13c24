"""Serve emulated slaves to a master under test and capture every frame it sends (master conformance)."""
from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from firmware_sim.slave import SlaveFaults
from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.links import open_link
from legnet.roles.slave_board import SlaveBoard
from legnet.slaves import make_slaves
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule


@dataclass
class MasterCapture:
    params: ProtocolParams
    seconds: float
    syncs: list[tuple[int, bytes]] = field(default_factory=list)  # (first bit, frame) of every master frame

    @property
    def schedule(self) -> CycleSchedule:
        return CycleSchedule(self.params)

    @property
    def period_ns(self) -> float:
        return self.schedule.period_ns


def capture_master(url: str, seconds: float, config: Config | None = None) -> MasterCapture:
    """Six emulated slaves on ``url``: slave 1 dead (never answers), slave 3 babbling 120 us late, into slot 4."""
    config = config or Config()
    clock = RealtimeClock.for_run(config.run)
    cap = MasterCapture(config.protocol, seconds)

    async def main():
        link = open_link(url, config.protocol, clock, node=0)
        slaves = make_slaves(config, list(range(config.protocol.n_slaves)), SlaveFaults(), clock.now_ns())
        slaves[1].faults = SlaveFaults(drop_p=1.0)
        slaves[3].faults = SlaveFaults(late_reply_ns=120_000)
        board = SlaveBoard(link, slaves)
        original = link.take_all

        def take_all():
            frames = original()
            cap.syncs.extend((f.t_start_ns, f.data) for f in frames)
            return frames

        link.take_all = take_all
        stop = asyncio.Event()
        await link.start()
        if not await link.wait_up(20.0):
            raise ConnectionError(f"master at {url} never connected")
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(board.run(stop))
            await asyncio.sleep(seconds)
            stop.set()
            await task
        await link.aclose()

    clock.run(main)
    return cap
