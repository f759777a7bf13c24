"""The whole virtual network: strain sources -> six slave firmware models -> virtual radio -> master -> CycleRecords.

``VirtualNetwork`` wires the data path from a Config and runs it on a clock; ``run_summary`` is what ``legnet run``
prints. Because the emulator holds both ends, it counts ``undetected_errors``: samples the master delivered as valid whose
value differs from what the slave latched.
"""
from __future__ import annotations

import asyncio
import hashlib
import random
import time

import numpy as np

from firmware_sim.adc import AdcModel
from firmware_sim.robot import VirtualRobot
from firmware_sim.slave import SlaveFirmware
from firmware_sim.sources import strain_source_from_spec
from protocol.coding import undetected_symbol_error_probability
from protocol.frames import SampleStatus
from protocol.schedule import CycleSchedule

from .clocks import Clock
from .config import Config
from .link import MASTER_NODE, SlaveRadioNode, VirtualRadioPort
from .master import START_LEAD_NS, Master
from .radio import VirtualRadio


class _Shifted:
    """A strain source in run time (ns since cycle 0's deadline) seen from link time."""

    __slots__ = ("source", "epoch_ns")

    def __init__(self, source, epoch_ns: int):
        self.source, self.epoch_ns = source, epoch_ns

    def strain_ue(self, t_ns: int) -> float:
        return self.source.strain_ue(t_ns - self.epoch_ns)


class _ShiftedRobotLeg:
    """One leg of the robot sampler seen from link time (the per-sample path: one call, not three)."""

    __slots__ = ("sampler_strain", "leg", "epoch_ns")

    def __init__(self, sampler, leg: int, epoch_ns: int):
        self.sampler_strain, self.leg, self.epoch_ns = sampler.strain_ue, leg, epoch_ns

    def strain_ue(self, t_ns: int) -> float:
        return self.sampler_strain(self.leg, t_ns - self.epoch_ns)


class VirtualNetwork:
    def __init__(self, config: Config, clock: Clock, recorder=None):
        self.config = config
        self.clock = clock
        params = config.protocol
        seed = config.run.seed
        self.schedule = CycleSchedule(params)
        self.epoch_ns = clock.now_ns() + START_LEAD_NS
        self.robot = VirtualRobot(config.robot)
        self.sampler = self.robot.sampler()
        self.radio = VirtualRadio(params, config.link, seed)
        self.port = VirtualRadioPort(self.radio)
        self.slaves: list[SlaveFirmware] = []
        for address, sp in enumerate(config.slaves):
            if sp.source.get("kind") == "robot":
                # the robot has six legs; slaves beyond six (budget what-ifs) reuse them in turn
                strain = _ShiftedRobotLeg(self.sampler, sp.source.get("leg", address % 6), self.epoch_ns)
            else:
                strain = _Shifted(strain_source_from_spec(sp.source, self.sampler), self.epoch_ns)
            adc = AdcModel(config.adc, params.sample_bits, random.Random(f"{seed}/adc{address}"))
            fw = SlaveFirmware(
                address, params, strain, adc,
                clock_ppm=sp.clock_ppm, calibrated=sp.calibrated, rng=random.Random(f"{seed}/fault{address}"),
            )
            self.slaves.append(fw)
            self.radio.attach(address, SlaveRadioNode(fw))
        hips = self.sampler.hip_angles_rad
        self._shifted = [fw.strain for fw in self.slaves]
        self.master = Master(params, self.port, clock, hip_angles=lambda t: hips(t - self.epoch_ns))
        self.digest = hashlib.sha256()
        self.undetected_errors = 0
        self.master.on_record.append(self._check_record)
        self.recorder = recorder
        if recorder is not None:
            names = {MASTER_NODE: "master"}

            def on_frame(sender, t_start, t_end, data, heard, faults):
                recorder.frame(names.get(sender, sender), t_start, t_end, data, [names.get(n, n) for n in heard],
                               [(names.get(n, n), f, r) for n, f, r in faults])

            self.radio.on_frame = on_frame
            self.master.on_record.append(recorder.cycle)

    def _check_record(self, record) -> None:
        self.digest.update(record.canonical_bytes())
        t = record.sample_time_ns
        for slot, status in enumerate(record.status):
            if status is not SampleStatus.OK:
                continue
            fw = self.slaves[slot] if slot < len(self.slaves) and self.slaves[slot].registers[3] == slot else self._slave_in_slot(slot)
            truth = fw.latch_log[-1] if fw is not None and fw.latch_log else None
            if truth is None or truth[0] != t or truth[2] != record.value[slot]:
                self.undetected_errors += 1

    def _slave_in_slot(self, slot: int):
        for fw in self.slaves:
            if fw.registers[3] == slot:
                return fw
        return None

    async def run(self, n_cycles: int | None = None, *, status=None, consumers=()) -> None:
        """Run the master, a status reporter (an async callable taking the network) and record consumers (callables
        taking the network and returning a coroutine; they subscribe before the first cycle) in one TaskGroup."""
        # cycle 0 starts a lead after *now*: building the network took time on a real clock (never earlier than planned)
        self.epoch_ns = max(self.epoch_ns, self.clock.now_ns() + START_LEAD_NS)
        for s in self._shifted:
            s.epoch_ns = self.epoch_ns
        async with asyncio.TaskGroup() as tg:
            for make in consumers:
                tg.create_task(make(self))
            master_task = tg.create_task(self.master.run(n_cycles, start_ns=self.epoch_ns))
            status_task = tg.create_task(status(self)) if status is not None else None
            await master_task
            if status_task is not None:
                status_task.cancel()

    def summary(self, wall_seconds: float) -> dict:
        m = self.master
        lat = np.frombuffer(m.lateness_ns, dtype=np.int64) if len(m.lateness_ns) else np.zeros(1, dtype=np.int64)
        p50, p99 = np.percentile(lat, [50, 99])
        # replies that reached the master's decoder in their slot (lost syncs and missing replies excluded)
        received = sum(c["ok"] + c["corrupt"] + c["late"] + c["sat_low"] + c["sat_high"] + c["adc_fault"] + c["not_calibrated"] for c in m.counters)
        p_wrong = undetected_symbol_error_probability(self.config.link.ber)["to_data"] if self.config.protocol.reply_symbols == 1 else None
        return {
            "cycles": m.cycles,
            "link_seconds": m.cycles / self.config.protocol.cycle_hz,
            "wall_seconds": round(wall_seconds, 4),
            "clock": "virtual" if self.clock.virtual else "realtime",
            "seed": self.config.run.seed,
            "ber": self.config.link.ber,
            "slaves": {str(i): dict(c) for i, c in enumerate(m.counters)},
            "lateness_us": {"p50": float(p50) / 1e3, "p99": float(p99) / 1e3, "max": float(lat.max()) / 1e3},
            "overruns": m.overruns,
            "undetected_errors": self.undetected_errors,
            # SPEC 3.6: expected wrong-but-valid samples = replies received x P(a data symbol turns into another data symbol)
            "undetected_expected": None if p_wrong is None else received * p_wrong,
            "stray_frames": m.stray_frames,
            "radio": {"frames": self.radio.frames_sent, "collisions": self.radio.collisions, "bit_errors": self.radio.bit_errors},
            "slack_fraction": round(self.schedule.slack_ns / self.schedule.period_ns, 4),
            "stream_digest": self.digest.hexdigest(),
        }


def run_virtual_network(config: Config, clock: Clock, n_cycles: int | None, status=None, recorder=None,
                        consumers=()) -> tuple["VirtualNetwork", dict]:
    """Build and run a network on its clock; returns the network and its summary."""
    holder = {}

    async def main():
        net = VirtualNetwork(config, clock, recorder)
        holder["net"] = net
        wall = time.perf_counter()
        loop = asyncio.get_running_loop()
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, net.master.stop)
            except (NotImplementedError, RuntimeError):
                pass
        try:
            await net.run(n_cycles, status=status, consumers=consumers)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.remove_signal_handler(sig)
                except (NotImplementedError, RuntimeError):
                    pass
        return net.summary(time.perf_counter() - wall)

    summary = clock.run(main)
    return holder["net"], summary
