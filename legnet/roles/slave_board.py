"""`legnet slaves`: emulated slave units behind one link, as a bench board presents them."""
from __future__ import annotations

import asyncio

from firmware_sim.slave import SlaveFaults, SlaveFirmware
from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.links import open_link
from legnet.links.transport import TransportLink, arrivals
from legnet.roles.common import install_stop, serve_board
from legnet.slaves import make_slaves


class SlaveBoard:
    """Emulated slaves behind one link, as a radio module's UART presents them: every received chunk goes to every
    slave model with its arrival time; what they answer is written at its slot time (paced by the link)."""

    def __init__(self, link: TransportLink, slaves: list[SlaveFirmware]):
        self.link = link
        self.slaves = slaves
        self.frames_in = 0

    async def run(self, stop: asyncio.Event) -> None:
        link = self.link
        async for frames in arrivals(link, stop):
            for frame in frames:
                self.frames_in += 1
                for fw in self.slaves:
                    for tx in fw.receive(frame.data, frame.t_end_ns):
                        link.send(tx.data, tx.t_start_ns, sender=fw.address)


def run_slaves(config: Config, url: str, ids: list[int], faults: SlaveFaults, duration_s: float | None,
               log=None, stop_flag=None) -> dict:
    """`legnet slaves`: returns a summary (frames received, replies sent, link counters)."""
    clock = RealtimeClock.for_run(config.run)

    async def main():
        link = open_link(url, config.protocol, clock, node=ids[0])
        slaves = make_slaves(config, ids, faults, clock.now_ns())
        board = SlaveBoard(link, slaves)
        stop = asyncio.Event()
        install_stop(stop)
        await link.start()
        await serve_board(link, board.run, stop, duration_s, stop_flag, log)
        return {
            "ids": ids,
            "frames_in": board.frames_in,
            "replies": {str(fw.address): fw.counters["replies"] for fw in slaves},
            "syncs": {str(fw.address): fw.counters["syncs"] for fw in slaves},
            "rx_errors": {str(fw.address): fw.counters["rx_errors"] for fw in slaves},
            "link": dict(link.counters),
        }

    return clock.run(main)
