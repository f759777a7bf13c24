"""Bench roles over real links: the emulated master (`legnet master`), a board of emulated slaves (`legnet slaves`) and a
bridge between two links (`legnet bridge`). Each survives its peer going away: the link reports down, reconnects with
bounded back-off, and the master keeps its cycle clock and marks samples missing meanwhile.
"""
from __future__ import annotations

import asyncio
import hashlib
import signal
import time

import numpy as np

from firmware_sim.robot import VirtualRobot
from firmware_sim.slave import SlaveFaults, SlaveFirmware
from protocol.frames import SampleStatus

from legnet.clocks import RealtimeClock
from legnet.config import Config
from legnet.master import START_LEAD_NS, Master
from legnet.links.transports import LinkError, TransportLink, open_link


def parse_ids(text: str, n_max: int = 15) -> list[int]:
    """``0-5``, ``1,3,5``, ``0-2,4``."""
    ids: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise LinkError(f"--ids {text!r}: expected numbers like 0-5 or 1,3,5") from None
        if not 0 <= a <= b < n_max:
            raise LinkError(f"--ids {text!r}: slave ids must be 0..{n_max - 1}")
        ids.extend(range(a, b + 1))
    if not ids:
        raise LinkError(f"--ids {text!r}: no slave ids")
    return sorted(set(ids))


def parse_faults(items: list[str]) -> SlaveFaults:
    """``late-reply-us=N``, ``drop=P``, ``corrupt=P``, ``ignore-commands``, ``stuck-sample``."""
    f = SlaveFaults()
    for item in items or []:
        name, _, value = item.partition("=")
        try:
            if name == "late-reply-us":
                f.late_reply_ns = int(float(value) * 1000)
            elif name == "drop":
                f.drop_p = float(value)
            elif name == "corrupt":
                f.corrupt_p = float(value)
            elif name == "ignore-commands" and not value:
                f.ignore_commands = True
            elif name == "stuck-sample" and not value:
                f.stuck_sample = True
            else:
                raise ValueError
        except ValueError:
            raise LinkError(
                f"--fault {item!r}: expected late-reply-us=N, drop=P, corrupt=P, ignore-commands or stuck-sample"
            ) from None
        if not (0.0 <= f.drop_p <= 1.0 and 0.0 <= f.corrupt_p <= 1.0 and f.late_reply_ns >= 0):
            raise LinkError(f"--fault {item!r}: probabilities must be 0..1 and delays positive")
    return f


def make_slaves(config: Config, ids: list[int], faults: SlaveFaults, epoch_ns: int) -> list[SlaveFirmware]:
    """Slave firmware models with the same strain sources as `legnet run` (network.build_slaves)."""
    from legnet.network import build_slaves

    return build_slaves(config, ids, epoch_ns, VirtualRobot(config.robot).sampler(), faults)


async def arrivals(link: TransportLink, stop: asyncio.Event):
    """Batches of frames as they arrive on ``link``, until ``stop`` is set."""
    while not stop.is_set():
        waiter = asyncio.ensure_future(link.rx_event.wait())
        stopper = asyncio.ensure_future(stop.wait())
        await asyncio.wait({waiter, stopper}, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        stopper.cancel()
        frames = link.take_all()
        if frames:
            yield frames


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


def _install_stop(stop: asyncio.Event, on_stop=None) -> None:
    loop = asyncio.get_running_loop()

    def fire():
        stop.set()
        if on_stop is not None:
            on_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, fire)
        except (NotImplementedError, RuntimeError):
            pass


async def _sleep_or_stop(stop: asyncio.Event, seconds: float | None, stop_flag=None) -> None:
    if stop_flag is not None:  # an outside stop (another thread): poll it
        deadline = None if seconds is None else time.monotonic() + seconds
        while not stop.is_set() and not stop_flag() and (deadline is None or time.monotonic() < deadline):
            await asyncio.sleep(0.05)
        return
    if seconds is None:
        await stop.wait()
        return
    try:
        await asyncio.wait_for(stop.wait(), seconds)
    except asyncio.TimeoutError:
        pass


def run_slaves(config: Config, url: str, ids: list[int], faults: SlaveFaults, duration_s: float | None,
               log=None, stop_flag=None) -> dict:
    """`legnet slaves`: returns a summary (frames received, replies sent, link counters)."""
    clock = RealtimeClock(config.run.spin_us)

    async def main():
        link = open_link(url, config.protocol, clock, node=ids[0])
        slaves = make_slaves(config, ids, faults, clock.now_ns())
        board = SlaveBoard(link, slaves)
        stop = asyncio.Event()
        _install_stop(stop)
        await link.start()
        if log is not None and link.spec.scheme == "pty":
            log(f"pty at {link.path}" + (f" (symlink {link.symlink})" if link.symlink else ""))
        try:
            async with asyncio.TaskGroup() as tg:
                task = tg.create_task(board.run(stop))
                if log is not None:
                    tg.create_task(_link_watch(link, stop, log))
                await _sleep_or_stop(stop, duration_s, stop_flag)
                stop.set()
                await task
        finally:
            await link.aclose()
        return {
            "ids": ids,
            "frames_in": board.frames_in,
            "replies": {str(fw.address): fw.counters["replies"] for fw in slaves},
            "syncs": {str(fw.address): fw.counters["syncs"] for fw in slaves},
            "rx_errors": {str(fw.address): fw.counters["rx_errors"] for fw in slaves},
            "link": dict(link.counters),
        }

    return clock.run(main)


async def _link_watch(link: TransportLink, stop: asyncio.Event, log) -> None:
    """Report link state changes (connecting, up, down) as they happen."""
    last = None
    while not stop.is_set():
        if link.state != last:
            last = link.state
            log(f"link {link.spec.url}: {link.state}" + (f" ({link.last_error})" if link.state == "down" and link.last_error else ""))
        await asyncio.sleep(0.05)


class MasterRun:
    """`legnet master`: the emulated master on a transport link, with gap accounting for link outages."""

    def __init__(self, config: Config, url: str, recorder=None):
        self.config = config
        self.clock = RealtimeClock(config.run.spin_us)
        self.url = url
        self.recorder = recorder
        self.gaps: list[dict] = []  # link outages: start and end cycle

    async def _health(self, master, interval_s: float, stop: asyncio.Event, log) -> None:
        """Read every slave's SYNCS_MISSED and RX_ERRORS now and then over the management path (SPEC 6.7)."""
        from protocol.mgmt import Reg

        from legnet.master import ManagementError

        while not stop.is_set():
            await asyncio.sleep(interval_s)
            for address in range(self.config.protocol.n_slaves):
                if stop.is_set():
                    return
                entry = self.health.setdefault(str(address), {"reads": 0, "failed": 0})
                for reg, name in ((Reg.SYNCS_MISSED, "syncs_missed"), (Reg.RX_ERRORS, "rx_errors")):
                    try:
                        r = await master.read_register(address, reg)
                    except ManagementError:
                        entry["failed"] += 1
                        continue
                    entry["reads"] += 1
                    if log is not None and entry.get(name) not in (None, r.value):
                        log(f"slave {address}: {name} {entry[name]} -> {r.value}")
                    entry[name] = r.value

    def run(self, n_cycles: int | None, status=None, log=None, health_interval_s: float = 0.0) -> dict:
        config, clock = self.config, self.clock
        self.health: dict = {}

        async def main():
            link = open_link(self.url, config.protocol, clock)
            epoch = clock.now_ns() + START_LEAD_NS
            self.epoch_ns = epoch
            hips = VirtualRobot(config.robot).sampler().hip_angles_rad
            master = Master(config.protocol, link, clock, hip_angles=lambda t: hips(t - self.epoch_ns))
            self.master, self.link = master, link
            digest = hashlib.sha256()
            gap = {"open": None}

            def on_record(rec):
                digest.update(rec.canonical_bytes())
                if link.state != "up" or all(s is SampleStatus.MISSING for s in rec.status):
                    if gap["open"] is None:
                        gap["open"] = {"from_cycle": rec.cycle, "link_state": link.state}
                elif gap["open"] is not None:
                    gap["open"]["to_cycle"] = rec.cycle - 1
                    gap["open"]["seconds"] = (rec.cycle - gap["open"]["from_cycle"]) / config.protocol.cycle_hz
                    self.gaps.append(gap["open"])
                    if log is not None:
                        log(f"samples resumed at cycle {rec.cycle} after a gap of {gap['open']['seconds']:.3f} s")
                    gap["open"] = None

            master.on_record.append(on_record)
            if self.recorder is not None:
                master.on_record.append(self.recorder.cycle)
                link_receive = link.receive

                def recording_rx(until_ns):
                    frames = link_receive(until_ns)
                    for f in frames:
                        self.recorder.frame("slave" if f.sender is None else f.sender, f.t_start_ns, f.t_end_ns, f.data,
                                            ["master"], [])
                    return frames

                link.receive = recording_rx
                link_send = link.send

                def recording_tx(data, t_start, sender=None):
                    link_send(data, t_start, sender)
                    self.recorder.frame("master", t_start, t_start + config.protocol.airtime_ns(len(data)), data, [], [])

                link.send = recording_tx
            stop = asyncio.Event()
            _install_stop(stop, master.stop)
            await link.start()
            if log is not None and getattr(link, "path", None) and link.spec.scheme == "pty":
                log(f"pty at {link.path}" + (f" (symlink {link.symlink})" if link.symlink else ""))
            await link.wait_up(2.0)
            wall = time.perf_counter()
            try:
                async with asyncio.TaskGroup() as tg:
                    if log is not None:
                        tg.create_task(_link_watch(link, stop, log))
                    st = tg.create_task(status(self)) if status is not None else None
                    hl = tg.create_task(self._health(master, health_interval_s, stop, log)) if health_interval_s > 0 else None
                    self.epoch_ns = max(epoch, clock.now_ns() + START_LEAD_NS)
                    await master.run(n_cycles, start_ns=self.epoch_ns)
                    stop.set()
                    if hl is not None:
                        hl.cancel()
                    if st is not None:
                        st.cancel()
            finally:
                await link.aclose()
            if gap["open"] is not None:
                gap["open"]["to_cycle"] = master.cycles - 1
                gap["open"]["seconds"] = (master.cycles - gap["open"]["from_cycle"]) / config.protocol.cycle_hz
                self.gaps.append(gap["open"])
            lat = np.frombuffer(master.lateness_ns, dtype=np.int64) if len(master.lateness_ns) else np.zeros(1, np.int64)
            p50, p99 = np.percentile(lat, [50, 99])
            return {
                "cycles": master.cycles,
                "link_seconds": master.cycles / config.protocol.cycle_hz,
                "wall_seconds": round(time.perf_counter() - wall, 4),
                "clock": "realtime",
                "link": {"url": self.url, **link.counters, "allowance_us": link.allowance_ns / 1e3,
                         "latency_us": link.latency_ns / 1e3, "measured_round_trip_us": master.link_latency_ns / 1e3},
                "slaves": {str(i): dict(c) for i, c in enumerate(master.counters)},
                "lateness_us": {"p50": float(p50) / 1e3, "p99": float(p99) / 1e3, "max": float(lat.max()) / 1e3},
                "overruns": master.overruns,
                "gaps": self.gaps,
                "health": self.health,
                "stray_frames": master.stray_frames,
                "stream_digest": digest.hexdigest(),
            }

        return clock.run(main)


def run_bridge(config: Config, url_a: str, url_b: str, duration_s: float | None, recorder=None, log=None) -> dict:
    """`legnet bridge A B`: every frame received on one link is sent on the other with its timing (its first bit's
    time is kept; the link paces it)."""
    clock = RealtimeClock(config.run.spin_us)

    async def main():
        a = open_link(url_a, config.protocol, clock)
        b = open_link(url_b, config.protocol, clock, node=0)
        stop = asyncio.Event()
        _install_stop(stop)
        counts = {"a_to_b": 0, "b_to_a": 0}

        async def pump(src: TransportLink, dst: TransportLink, key: str, name: str):
            async for frames in arrivals(src, stop):
                for f in frames:
                    counts[key] += 1
                    if recorder is not None:
                        recorder.frame(name, f.t_start_ns, f.t_end_ns, f.data, [], [])
                    # keep the frame's own first-bit time: a timed link carries it on, a raw link writes it at once
                    dst.send(f.data, f.t_start_ns)

        await a.start()
        await b.start()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(pump(a, b, "a_to_b", url_a))
                tg.create_task(pump(b, a, "b_to_a", url_b))
                if log is not None:
                    tg.create_task(_link_watch(a, stop, log))
                    tg.create_task(_link_watch(b, stop, log))
                await _sleep_or_stop(stop, duration_s)
                stop.set()
        finally:
            await a.aclose()
            await b.aclose()
        return {"frames": counts, "a": dict(a.counters), "b": dict(b.counters)}

    return clock.run(main)
