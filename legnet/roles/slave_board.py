"""`legnet slaves`: emulated slave units behind one link, as a bench board presents them."""
from __future__ import annotations

import asyncio

from firmware_sim.slave import SlaveFaults, SlaveFirmware
from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.links import open_link
from legnet.links.transport import TransportLink, arrivals
from legnet.roles.common import SILENCE_LIMIT_S, delivery_verdict, install_stop, serve_board
from legnet.slaves import make_slaves


class SlaveBoard:
    """Emulated slaves behind one link, as a radio module's UART presents them: every received chunk goes to every
    slave model with its arrival time; what they answer is written at its slot time (paced by the link)."""

    def __init__(self, link: TransportLink, slaves: list[SlaveFirmware]):
        self.link = link
        self.slaves = slaves
        self.frames_in = 0
        self.replies = 0
        self.last_reply_ns: int | None = None  # link time of the last reply sent

    async def run(self, stop: asyncio.Event) -> None:
        link = self.link
        async for frames in arrivals(link, stop):
            for frame in frames:
                self.frames_in += 1
                for fw in self.slaves:
                    for tx in fw.receive(frame.data, frame.t_end_ns):
                        link.send(tx.data, tx.t_start_ns, sender=fw.address)
                        self.replies += 1
                        self.last_reply_ns = tx.t_start_ns


def run_slaves(config: Config, url: str, ids: list[int], faults: SlaveFaults, duration_s: float | None,
               log=None, stop_flag=None, silence_limit_s: float = SILENCE_LIMIT_S) -> dict:
    """`legnet slaves`: returns a summary (frames received, replies sent, link counters, and the ``verdict``: failed
    when the board sent no reply in the whole run or in its last ``silence_limit_s`` seconds, roles/common.py)."""
    clock = RealtimeClock.for_run(config.run)

    async def main():
        link = open_link(url, config.protocol, clock, node=ids[0])
        slaves = make_slaves(config, ids, faults, clock.now_ns())
        board = SlaveBoard(link, slaves)
        stop = asyncio.Event()
        install_stop(stop)
        await link.start()
        t_start = clock.now_ns()
        await serve_board(link, board.run, stop, duration_s, stop_flag, log)
        t_end = clock.now_ns()
        last = None if board.last_reply_ns is None else min(board.last_reply_ns, t_end) - t_start
        verdict = delivery_verdict("reply", board.replies, (t_end - t_start) / 1e9, None if last is None else last / 1e9,
                                   silence_limit_s=silence_limit_s)
        return {
            "ids": ids,
            "frames_in": board.frames_in,
            "replies": {str(fw.address): fw.counters["replies"] for fw in slaves},
            "syncs": {str(fw.address): fw.counters["syncs"] for fw in slaves},
            "rx_errors": {str(fw.address): fw.counters["rx_errors"] for fw in slaves},
            "link": dict(link.counters),
            "verdict": verdict,
        }

    return clock.run(main)
