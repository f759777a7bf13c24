"""The whole virtual network: strain sources -> six slave firmware models -> virtual radio -> master -> CycleRecords.

``VirtualNetwork`` wires the data path from a Config and runs it on a clock; ``run_summary`` is what ``legnet run``
prints. Because the emulator holds both ends, it counts ``undetected_errors``: samples the master delivered as valid whose
value differs from what the slave latched.
"""
from __future__ import annotations

import asyncio
import hashlib
import time

import numpy as np

from firmware_sim.robot import VirtualRobot
from legnet.cache import cached_robot_sampler
from legnet.clocks import Clock
from legnet.config import Config
from legnet.links.base import MASTER_NODE, VirtualRadioPort
from legnet.links.radio import VirtualRadio
from legnet.master import START_LEAD_NS, Master, lead_in_ns
from legnet.slaves import build_slaves
from protocol.coding import undetected_symbol_error_probability
from protocol.frames import SampleStatus
from protocol.mgmt import Reg
from protocol.schedule import CycleSchedule

_SLOT_REGISTER = int(Reg.SLOT)  # where a slave answers (SPEC 6.7): the truth check finds the slave of a slot by it


class RemoteSlaveNode:
    """A slave that is not emulated: a real unit (or another process) on a transport link, joined to the virtual radio
    (a real slave on serial inside a virtual network of emulated ones). Sync frames the radio delivers to it
    go out on the link; what comes back is put on the radio as this node's transmission, at its own first-bit time."""

    def __init__(self, node_id: int, link, radio: VirtualRadio, sync_chars: int):
        self.node_id, self.link, self.radio, self.sync_chars = node_id, link, radio, sync_chars
        self.deaf_until_ns = 0
        self.forwarded = 0
        self.injected = 0
        self.too_late = 0

    def deliver(self, data: bytes, t_start: int, t_end: int, fault: str):
        if len(data) == self.sync_chars:  # the master's frames; other slaves' replies stay on the radio
            self.link.send(data, t_start)
            self.forwarded += 1
        return None

    async def pump(self, stop) -> None:
        from legnet.links.transport import arrivals  # (only with a remote slave: a run without one needs no transport)

        async for frames in arrivals(self.link, stop):
            for f in frames:
                if f.t_end_ns < self.radio.now_ns:  # already past its end on the medium: delivered at the next advance
                    self.too_late += 1
                self.radio.transmit(self.node_id, f.data, f.t_start_ns, late=True)
                self.injected += 1


def build_robot(config: Config):
    """The robot that makes the strain and the truth, and its per-sample view (``strain_ue(leg, t_ns)``,
    ``hip_angles_rad(t_ns)`` in run nanoseconds): the kinematic robot (firmware_sim/robot.py) or, with [robot] model
    = "mujoco", the MuJoCo world (firmware_sim/physics/), its gauge noise seeded by the run seed."""
    if config.robot.model == "mujoco":
        from firmware_sim.physics import MujocoRobot, MujocoSampler

        world = MujocoRobot(config.robot, config.physics, config.run.seed)
        return world, MujocoSampler(world)
    robot = VirtualRobot(config.robot)
    return robot, cached_robot_sampler(robot)  # its tables solved once, then read back (legnet/cache.py)


class VirtualNetwork:
    def __init__(self, config: Config, clock: Clock, recorder=None, remote_slaves: dict | None = None):
        self.config = config
        self.clock = clock
        params = config.protocol
        seed = config.run.seed
        self.schedule = CycleSchedule(params)
        self.epoch_ns = clock.now_ns() + START_LEAD_NS + lead_in_ns(params)  # lead-in syncs before cycle 0 (SPEC 8.1)
        self.robot, self.sampler = build_robot(config)
        if config.link.phy == "bits":  # the bit-level radio ([link] phy, SPEC 10), imported only for it: start-up time
            from legnet.links.bitphy import make_radio

            self.radio = make_radio(params, config.link, seed)
        else:
            self.radio = VirtualRadio(params, config.link, seed)
        self.port = VirtualRadioPort(self.radio)
        self.slaves = build_slaves(config, range(len(config.slaves)), self.epoch_ns, self.sampler)
        for address, fw in enumerate(self.slaves):
            if address in (remote_slaves or {}):
                continue  # a real slave takes this address (attached below); the model stays for the slot map only
            self.radio.attach(address, fw)  # the firmware is its own radio node (deliver, deaf_until_ns)
        self.remotes = []
        for address, link in (remote_slaves or {}).items():
            node = RemoteSlaveNode(address, link, self.radio, params.sync_chars)
            self.radio.attach(address, node)
            self.remotes.append(node)
        hips = self.sampler.hip_angles_rad
        self._shifted = [fw.strain for fw in self.slaves]
        many = getattr(self.sampler, "hip_angles_many", None)
        self.master = Master(params, self.port, clock, hip_angles=lambda t: hips(t - self.epoch_ns),
                             hip_angles_many=None if many is None else (lambda t: many(t - self.epoch_ns)))
        if self.master.hold_cycles:
            self.master.hold_cycles = config.run.hold_cycles
        span = getattr(self.sampler, "batch_span_s", None)
        if span is not None:  # a world that keeps only a ring of its past (MuJoCo): batches that fit it
            self.master.batch_cycles = min(self.master.batch_cycles, max(0, int(span * params.cycle_hz)))
        self.digest = hashlib.sha256()
        self._remote_slots = set(remote_slaves or ())
        self.undetected_errors = 0
        self.master.record_sinks.append(self)  # record() and batch(): the digest and the undetected-error check
        self.recorder = recorder
        if recorder is not None:
            names = {MASTER_NODE: "master"}

            def on_frame(sender, t_start, t_end, data, heard, faults):
                recorder.frame(names.get(sender, sender), t_start, t_end, data, [names.get(n, n) for n in heard],
                               [(names.get(n, n), f, r) for n, f, r in faults])

            self.radio.on_frame = on_frame
            self.master.on_record.append(recorder.cycle)

    def record(self, record) -> None:
        self._check_record(record)

    def batch(self, batch) -> None:
        """A batch of ordinary cycles (Master._run_batch): the digest of its records, and the same check as
        ``_check_record`` against what every slave latched in those cycles (the radio's last planned cycles)."""
        self.digest.update(batch.canonical_bytes())
        planned = self.radio.last_planned
        n = batch.status.shape[1]
        ok = batch.status == int(SampleStatus.OK)
        checked = np.zeros(n, dtype=bool)
        for plan in planned.plans:
            slot = plan.firmware.registers[_SLOT_REGISTER]
            if slot >= n or slot in self._remote_slots or checked[slot]:
                continue
            checked[slot] = True
            right = ((plan.t_latch == batch.sample_time_ns) & (plan.status == int(SampleStatus.OK))
                     & (plan.counts == batch.value[:, slot]))
            self.undetected_errors += int(np.count_nonzero(ok[:, slot] & ~right))
        for slot in range(n):  # an OK sample in a slot no slave of ours sends in: wrong by definition
            if not checked[slot] and slot not in self._remote_slots:
                self.undetected_errors += int(np.count_nonzero(ok[:, slot]))

    def _check_record(self, record) -> None:
        self.digest.update(record.canonical_bytes())
        t = record.sample_time_ns
        remote = self._remote_slots
        for slot, status in enumerate(record.status):
            if status is not SampleStatus.OK or slot in remote:  # a real slave's latched value is not known here
                continue
            fw = self.slaves[slot] if slot < len(self.slaves) and self.slaves[slot].registers[_SLOT_REGISTER] == slot else self._slave_in_slot(slot)
            truth = fw.latch_log[-1] if fw is not None and fw.latch_log else None
            if truth is None or truth[0] != t or truth[2] != record.value[slot]:
                self.undetected_errors += 1

    async def _medium_in_real_time(self, stop) -> None:
        """With a real slave attached, the medium cannot wait for the master's collect to deliver the sync: advance
        it once the sync frame has ended, every cycle, so the real slave hears it in time to answer in its slot."""
        p, k = self.config.protocol, 0
        while not stop.is_set():
            t = self.epoch_ns + p.cycle_start_ns(k) + self.schedule.sync_end_ns
            await self.clock.sleep_until(t)
            self.radio.advance(self.clock.now_ns())
            k += 1

    def _slave_in_slot(self, slot: int):
        for fw in self.slaves:
            if fw.registers[_SLOT_REGISTER] == slot:
                return fw
        return None

    async def run(self, n_cycles: int | None = None, *, status=None, consumers=()) -> None:
        """Run the master, a status reporter (an async callable taking the network) and record consumers (callables
        taking the network and returning a coroutine; they subscribe before the first cycle) in one TaskGroup."""
        stop = asyncio.Event()
        for node in self.remotes:
            await node.link.start()
            await node.link.wait_up(5.0)
        # cycle 0 starts a lead after *now*: building the network (and connecting real slaves) took time on a real
        # clock; never earlier than planned
        self.epoch_ns = max(self.epoch_ns, self.clock.now_ns() + START_LEAD_NS + lead_in_ns(self.config.protocol))
        for sh in self._shifted:
            sh.epoch_ns = self.epoch_ns
        try:
            async with asyncio.TaskGroup() as tg:
                for make in consumers:
                    tg.create_task(make(self))
                for node in self.remotes:
                    tg.create_task(node.pump(stop))
                if self.remotes:
                    tg.create_task(self._medium_in_real_time(stop))
                master_task = tg.create_task(self.master.run(n_cycles, start_ns=self.epoch_ns))
                status_task = tg.create_task(status(self)) if status is not None else None
                await master_task
                stop.set()
                if status_task is not None:
                    status_task.cancel()
        finally:
            for node in self.remotes:
                await node.link.aclose()

    def summary(self, wall_seconds: float) -> dict:
        m = self.master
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
            "lateness_us": m.lateness.summary_us(),
            "overruns": m.overruns,
            **({} if self.clock.virtual else {"held": {"hold_cycles": m.hold_cycles, "planned": m.held_planned,
                                                           "postponed": m.held_postponed}}),
            **({} if self.clock.virtual or not hasattr(self.clock, "spin_summary") else {"spin": self.clock.spin_summary(wall_seconds)}),
            "undetected_errors": self.undetected_errors,
            # SPEC 3.6: expected wrong-but-valid samples = replies received x P(a data symbol turns into another data symbol)
            "undetected_expected": None if p_wrong is None else received * p_wrong,
            "stray_frames": m.stray_frames,
            "radio": {"frames": self.radio.frames_sent, "collisions": self.radio.collisions, "bit_errors": self.radio.bit_errors},
            "slack_fraction": round(self.schedule.slack_ns / self.schedule.period_ns, 4),
            "remote_slaves": {str(n.node_id): {"url": n.link.spec.url, "forwarded": n.forwarded, "injected": n.injected,
                                               "too_late": n.too_late, **n.link.counters} for n in self.remotes},
            "stream_digest": self.digest.hexdigest(),
        }


def run_virtual_network(config: Config, clock: Clock, n_cycles: int | None, status=None, recorder=None,
                        consumers=(), remote_slaves: dict[int, str] | None = None) -> tuple["VirtualNetwork", dict]:
    """Build and run a network on its clock; returns the network and its summary."""
    holder = {}

    async def main():
        links = {}
        if remote_slaves:
            from legnet.links import open_link

            links = {a: open_link(url, config.protocol, clock) for a, url in remote_slaves.items()}  # we are its master
        net = VirtualNetwork(config, clock, recorder, links)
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
        if links:  # a remote slave whose link never came up: an error, not a run of its slot 100 % missing
            from legnet.roles.common import require_came_up

            require_came_up(*links.values())
        return net.summary(time.perf_counter() - wall)

    summary = clock.run(main)
    return holder["net"], summary
