"""`legnet run --firmware avr`: the C master, six C slave boards and one radio medium in lock-step
(legnet/boards/avr_network.py), the host reading the master's serial line into CycleRecords for the same consumers
as the Python master's (recording, live pose, Foxglove; docs/cli.md "run --firmware avr").

``AvrNetwork`` offers what those consumers take of a network: ``config``, ``clock``, ``robot``, ``epoch_ns`` and a
``master`` that is a record source (legnet/master.py RecordSource: sinks, hooks, subscriptions). Its records come from
protocol/hostline.py, not from legnet/master.py.
"""
from __future__ import annotations

import asyncio
import hashlib
import random
import time

from legnet.boards import avr
from legnet.boards.avr_master import build_master
from legnet.boards.avr_network import LEAD_IN_SYNCS, MASTER_NODE, NetworkDriver, SlaveGroup
from legnet.config import Config
from legnet.master import RecordSource
from protocol.frames import SampleStatus

STRAIN_AHEAD_NS = 2_000_000  # lock-step: the boards never run ahead of the driver, 2 ms of points is plenty


class HostRecords(RecordSource):
    """The records the host read off the C master's serial line, handed to consumers as the Python master hands its
    own (sinks, then hooks, then subscriptions), with the master's per-slot counters."""

    def __init__(self, clock, n_slaves: int):
        self.clock = clock
        self.record_sinks: list = []
        self.on_record: list = []
        self.on_mgmt: list = []  # the C master's management results are not routed here (not built)
        self._subscribers = []
        self._stop = False
        self.cycles = 0
        self.counts = [{s.name.lower(): 0 for s in SampleStatus} for _ in range(n_slaves)]

    def publish(self, record) -> None:
        self.cycles += 1
        for c, s in zip(self.counts, record.status):
            c[s.name.lower()] += 1
        self._deliver(record)

    def end(self) -> None:
        self._end_stream()


class AvrNetwork:
    def __init__(self, config: Config, clock, recorder=None, step_ns: int = 100_000):
        from firmware_sim.adc import factory_offset_q4
        from legnet.network import build_robot
        from legnet.slaves import build_slaves

        self.config = config
        self.clock = clock
        p = config.protocol
        if p.n_slaves != 6:
            raise avr.LinkError(f"--firmware avr runs six C slaves: the protocol has {p.n_slaves}")
        self.robot, sampler = build_robot(config)
        self.epoch_ns = 0  # set from the C master's first sync (cycle 0 is LEAD_IN_SYNCS cycles later)
        ids = list(range(p.n_slaves))
        self.models = build_slaves(config, ids, 0, sampler)  # their strain sources only (the same as `legnet run`)
        self.noise = random.Random(f"{config.run.seed}/avr-noise")
        eeproms = []
        for a in ids:
            sp = config.slaves[a] if a < len(config.slaves) else config.slaves[-1]
            eeproms.append(avr.eeprom_image(a, sp.calibrated, factory_offset_q4(config.adc, p.sample_bits),
                                            p.network_id))
        self.slave_build = avr.build()
        self.master_build = build_master()
        self.harness = avr.LockstepHarness(self.slave_build, eeproms)
        self.master = HostRecords(clock, p.n_slaves)
        self.digest = hashlib.sha256()
        hips = sampler.hip_angles_rad
        self.recorder = recorder
        self.driver = NetworkDriver([SlaveGroup(self.harness, ids)], p, channel=config.link, seed=config.run.seed,
                                    build=self.master_build, strain=self._strain, on_record=self._record,
                                    step_ns=step_ns,
                                    hip_angles=lambda t: hips(t - self.epoch_ns), strain_ahead_ns=STRAIN_AHEAD_NS)
        self.driver.strain_next = None  # no strain before the epoch is known
        if recorder is not None:
            self.driver.medium.reports = []  # every transmission as each receiver got it, for the frame channel
            self.master.on_record.append(recorder.cycle)

    def _strain(self, address: int, t_ns: int) -> int:
        ue = self.models[address].strain.strain_ue(t_ns)
        rms = self.config.adc.noise_ue_rms
        return avr.front_end_uv(ue + (self.noise.gauss(0.0, rms) if rms else 0.0))

    def _frames_to_recording(self) -> None:
        """The medium's reports of the transmissions decided so far, on the recording's frame channel."""
        reports = self.driver.medium.reports
        if not reports:
            return
        names = {MASTER_NODE: "master"}
        for r in reports:
            self.recorder.frame(names.get(r.sender, r.sender), r.t_start_ns, r.t_end_ns, r.sent,
                                [names.get(n, n) for n in r.receivers],
                                [(names.get(n, n), kind, got) for n, kind, got in r.faults])
        reports.clear()

    def _record(self, record) -> None:
        self.digest.update(record.canonical_bytes())
        self.master.publish(record)

    def _epoch_from_first_sync(self) -> None:
        syncs = self.driver.run.syncs
        if self.epoch_ns == 0 and syncs:
            self.epoch_ns = syncs[0][0] + self.config.protocol.cycle_start_ns(LEAD_IN_SYNCS)
            for m in self.models:
                m.strain.epoch_ns = self.epoch_ns
            self.driver.strain_next = max(0, syncs[0][0] - 1_000_000)

    async def run(self, n_cycles: int | None, consumers=(), status=None, stop_flag=None) -> None:
        tasks = [asyncio.ensure_future(make(self)) for make in consumers]
        await asyncio.sleep(0)  # every consumer subscribes before the first cycle
        realtime = not getattr(self.clock, "virtual", False)
        wall0 = time.perf_counter()
        driver = self.driver
        driver.start()
        try:
            while n_cycles is None or self.master.cycles < n_cycles:
                if stop_flag is not None and stop_flag():
                    break
                new = driver.step()
                self._epoch_from_first_sync()
                if self.recorder is not None:
                    self._frames_to_recording()
                if new:
                    if status is not None:
                        status(self)
                    await asyncio.sleep(0)
                if realtime:  # real time where the host allows: never ahead of the wall clock
                    ahead = driver.t / 1e9 - (time.perf_counter() - wall0)
                    if ahead > 0.002:
                        await asyncio.sleep(ahead)
        finally:
            self.wall_seconds = time.perf_counter() - wall0
            self.result = driver.close()
            if self.recorder is not None:
                driver.medium.deliveries(driver.t + 1_000_000_000)  # decide what is left on air: its reports
                self._frames_to_recording()
            self.slave_stats = self.harness.close() or {}
            self.master.end()
            for t in tasks:
                try:
                    await asyncio.wait_for(t, 30)
                except asyncio.TimeoutError:
                    t.cancel()

    def summary(self) -> dict:
        r = self.result
        records = r.records
        n = len(records)
        cycles_in_order = [rec.cycle for rec in records] == list(range(n))
        missing = sum(1 for rec in records for s in rec.status if s is SampleStatus.MISSING)
        corrupt = sum(1 for rec in records for s in rec.status if s is SampleStatus.CORRUPT)
        link_s = n / self.config.protocol.cycle_hz
        return {
            "firmware": "avr",
            "cycles": n,
            "cycles_in_order": cycles_in_order,
            "link_seconds": link_s,
            "wall_seconds": round(self.wall_seconds, 4),
            "x_real_time": round(r.emulated_ns / 1e9 / max(self.wall_seconds, 1e-9), 3),
            "clock": "virtual" if getattr(self.clock, "virtual", False) else "realtime",
            "step_us": self.driver.step_ns // 1000,
            "seed": self.config.run.seed,
            "ber": self.config.link.ber,
            "slaves": {str(i): dict(c) for i, c in enumerate(self.master.counts)},
            "missing": missing,
            "corrupt": corrupt,
            "undetected_errors": r.undetected_errors,
            "undetected_expected": _expected(self.config, self.master.counts),
            "radio": r.medium,
            "host_line": {"bad_frames": r.reader.bad_frames if r.reader else None},
            "harness": {"master_late_inputs": r.master_stats.get("late_inputs"),
                        "slave_late_inputs": self.slave_stats.get("late_inputs")},
            "boards": {"master": self.master_build.firmware.name, "slaves": self.slave_build.firmware.name},
            "stream_digest": self.digest.hexdigest(),
        }


def _expected(config: Config, counts) -> float | None:
    """SPEC 3.6: replies received x P(a data symbol turns into another data symbol) at the configured BER."""
    from protocol.coding import undetected_symbol_error_probability

    if config.protocol.reply_symbols != 1:
        return None
    received = sum(c[k] for c in counts for k in ("ok", "corrupt", "late", "sat_low", "sat_high", "adc_fault",
                                                  "not_calibrated"))
    return received * undetected_symbol_error_probability(config.link.ber)["to_data"]


def run_avr_network(config: Config, clock, n_cycles: int | None, recorder=None, consumers=(), log=None,
                    step_ns: int = 100_000):
    """Build and run it; returns the network and its summary. ``log`` (str): one status line a wall second."""
    try:
        net = AvrNetwork(config, clock, recorder, step_ns)
    except RuntimeError as exc:  # a failed build or a harness that did not start: one line
        raise avr.LinkError(f"--firmware avr: {exc}") from None
    last = [time.perf_counter()]

    def status(n):
        now = time.perf_counter()
        if log is not None and now - last[0] >= 1.0:
            last[0] = now
            log(f"t={n.master.cycles / config.protocol.cycle_hz:.1f}s ok% " + " ".join(
                f"{100.0 * c['ok'] / max(1, n.master.cycles):.0f}" for c in n.master.counts))

    from legnet.roles.common import install_stop

    stop = asyncio.Event()

    async def main():
        install_stop(stop)
        await net.run(n_cycles, consumers, status, stop.is_set)

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
    except RuntimeError as exc:  # an emulated MCU stopped (crashed firmware, a harness that died): one line
        raise avr.LinkError(f"--firmware avr: {exc}") from None
    return net, net.summary()
