"""The master over the virtual radio, on the virtual clock (SPEC section 8)."""
import asyncio

import pytest

from firmware_sim.slave import SlaveFaults
from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.master import ManagementError
from legnet.network import VirtualNetwork
from protocol.frames import SampleStatus, pattern_mode_value
from protocol.identity import LOCK_SYNCS
from protocol.mgmt import BROADCAST, Mode, Reg, Status


def _net(overrides=None, **kw):
    cfg = from_dict({"run": {"clock": "virtual"}, **(overrides or {})})
    clock = VirtualClock()
    return VirtualNetwork(cfg, clock), clock


def _run(net, clock, body=None, n_cycles=300):
    """Run the network for n_cycles and, concurrently, the coroutine body(net) if given."""

    async def main():
        async with asyncio.TaskGroup() as tg:
            m = tg.create_task(net.master.run(n_cycles, start_ns=net.epoch_ns))
            result = await body(net) if body else None
            await m
        return result

    return clock.run(main)


def test_clean_link_every_sample_valid_and_equal_to_the_latched_value():
    """SPEC 8.3: on a clean link every record is complete, valid, and is exactly what each slave latched."""
    net, clock = _net()
    records = []
    net.master.on_record.append(records.append)
    _run(net, clock)
    assert len(records) == 300
    assert all(s is SampleStatus.OK for r in records for s in r.status)
    assert net.undetected_errors == 0
    # the sampling instant is the SYNC stop bit (SPEC 5.2), on the absolute cycle grid (SPEC 5.1)
    p = net.config.protocol
    assert [r.sample_time_ns for r in records[:3]] == [
        net.epoch_ns + p.cycle_start_ns(k) + net.schedule.latch_offset_ns for k in range(3)
    ]
    assert len({r.value for r in records}) > 10  # the robot walks: values change
    assert all(len(r.hip_angle_rad) == 6 for r in records)


def test_dead_slave_is_missing_and_never_stalls_the_others():
    """A slave that stops answering costs only its own slot (SPEC 8.3 MISSING)."""
    net, clock = _net()
    net.slaves[2].faults = SlaveFaults(drop_p=1.0)
    _run(net, clock)
    c = net.master.counters
    assert c[2]["missing"] == 300 and c[2]["ok"] == 0
    assert all(c[i]["ok"] == 300 for i in (0, 1, 3, 4, 5))
    assert net.master.cycles == 300


def test_late_and_drifting_slaves():
    """SPEC 5.4-5.5: drift inside the tolerance is on time; a reply outside its window is LATE, never valid."""
    tol = None
    net, clock = _net({"slaves": {"unit": {"1": {"clock_ppm": 5000.0}, "4": {"clock_ppm": -5000.0}}}})
    tol = net.schedule.tolerated_drift_ppm
    assert tol > 5000
    _run(net, clock, n_cycles=100)
    assert net.master.counters[1]["ok"] == 100 and net.master.counters[4]["ok"] == 100
    net, clock = _net()
    net.slaves[3].faults = SlaveFaults(late_reply_ns=20_000)  # 20 us: outside +-15 us, still inside the slot
    _run(net, clock, n_cycles=100)
    assert net.master.counters[3]["late"] == 100
    assert net.master.counters[2]["ok"] == 100


def test_late_reply_into_the_next_slot_corrupts_both():
    """A babbling/late slave collides with its neighbour: both are CORRUPT, the rest are fine."""
    net, clock = _net()
    net.slaves[1].faults = SlaveFaults(late_reply_ns=120_000)  # overlaps slot 2's reply
    _run(net, clock, n_cycles=50)
    c = net.master.counters
    assert c[2]["corrupt"] == 50
    assert c[1]["missing"] + c[1]["late"] + c[1]["corrupt"] == 50 and c[1]["ok"] == 0
    assert c[0]["ok"] == 50 and c[5]["ok"] == 50
    assert net.radio.collisions == 50


def test_slow_subscriber_loses_oldest_records_counted_and_never_stalls():
    """A subscriber that does not read loses its oldest records, counted; the cycle keeps its pace."""
    net, clock = _net()

    async def body(net):
        slow = net.master.subscribe(maxlen=10)
        fast = net.master.subscribe(maxlen=1000)
        got = []

        async def read_fast():
            async for r in fast:
                got.append(r.cycle)

        reader = asyncio.ensure_future(read_fast())
        await clock.sleep_until(net.epoch_ns + 10**9)  # 300 cycles pass while slow reads nothing
        slow_first = await slow.__anext__()
        return slow, got, slow_first, reader

    slow, got, slow_first, reader = _run(net, clock, body, n_cycles=400)
    assert got == list(range(400))  # the fast one saw everything, in order
    assert slow.dropped >= 290
    assert slow_first.cycle >= 290  # oldest were dropped, newest kept
    assert net.master.cycles == 400
    reader.cancel()


def test_management_read_write_through_the_master():
    """SPEC 6: reads and writes travel the slow path while samples keep flowing."""
    net, clock = _net()

    async def body(net):
        m = net.master
        version = await m.read_register(0, Reg.PROTOCOL_VERSION)
        fw = await m.read_register(5, Reg.FIRMWARE_ID)
        w = await m.write_register(3, Reg.CAL_0 + 2, 0xBEEF)
        back = await m.read_register(3, Reg.CAL_0 + 2)
        ro = await m.write_register(1, Reg.FIRMWARE_ID, 1)
        bad = await m.read_register(1, 0x3F)
        await m.write_register(BROADCAST, Reg.MODE, Mode.TEST_PATTERN)
        return version, fw, w, back, ro, bad

    version, fw, w, back, ro, bad = _run(net, clock, body, n_cycles=600)
    assert version.value == 0x0101 and version.status is Status.OK
    assert fw.value == 0x4C01 and fw.address == 5
    assert w.value == 0xBEEF and back.value == 0xBEEF
    assert ro.status is Status.READ_ONLY
    assert bad.status is Status.BAD_REGISTER
    assert all(c["ok"] == 600 for c in net.master.counters)  # management never cost a sample
    assert all(fw.mode is Mode.TEST_PATTERN for fw in net.slaves)


def test_test_pattern_end_to_end_and_simultaneous_latching():
    """SPEC 7.5: after a broadcast MODE write every slave sends the pattern for the sync it latched."""
    net, clock = _net()
    records = []
    net.master.on_record.append(records.append)

    async def body(net):
        await net.master.write_register(BROADCAST, Reg.MODE, Mode.TEST_PATTERN)

    _run(net, clock, body, n_cycles=100)
    tail = records[-50:]
    for r in tail:
        assert r.value == tuple(pattern_mode_value(r.cycle % 64, a) for a in range(6))


def test_management_to_a_dead_slave_fails_after_retries_and_costs_no_samples():
    net, clock = _net()
    net.slaves[4].faults = SlaveFaults(ignore_commands=True)

    async def body(net):
        with pytest.raises(ManagementError):
            await net.master.read_register(4, Reg.PROTOCOL_VERSION)
        return await net.master.read_register(0, Reg.PROTOCOL_VERSION)

    ok = _run(net, clock, body, n_cycles=200)
    assert ok.value == 0x0101
    assert all(c["ok"] == 200 for c in net.master.counters)


def test_management_survives_bit_errors_by_retrying():
    net, clock = _net({"link": {"ber": 3e-3}, "run": {"seed": 7}})

    async def body(net):
        results = []
        for reg in (Reg.PROTOCOL_VERSION, Reg.SLOT, Reg.ADC_GAIN):
            try:
                results.append((await net.master.read_register(2, reg)).value)
            except ManagementError:
                results.append(None)
        return results

    results = _run(net, clock, body, n_cycles=400)
    assert results[0] in (0x0101, None) and results[1] in (2, None) and results[2] in (4096, None)
    assert results.count(None) <= 1


class _LateClock(VirtualClock):
    """A virtual clock whose precise wake-ups are late by a scripted amount (a loaded host)."""

    def __init__(self, late_ns_by_call):
        super().__init__()
        self.late = late_ns_by_call
        self.calls = 0

    def quiet_until_ns(self):
        return self.now_ns()  # its waits may be late: no promise that cycles run on time, so no batches (clocks.py)

    async def sleep_until(self, t_ns, precise=False):
        if precise:
            self.calls += 1
            t_ns += self.late.get(self.calls, 0)
        return await super().sleep_until(t_ns, precise)


def test_overrun_is_counted_reported_and_the_cycle_skipped():
    """SPEC 8.1: a sync later than the slack would push replies into the next cycle: skip it, count it, record it."""
    net, _ = _net()
    # calls 1-2 are the lead-in syncs (SPEC 8.1); call 3 + k is cycle k's sync
    lead = LOCK_SYNCS - 1
    clock = _LateClock({lead + 5: 900_000, lead + 9: 100_000, lead + 20: 7_000_000})  # 0.9 ms > slack 0.86 ms; 0.1 ms fine; 7 ms: two cycles lost
    net.clock = clock
    net.master.clock = clock
    records = []
    net.master.on_record.append(records.append)
    _run(net, clock, n_cycles=40)
    statuses = [r.status[0] for r in records]
    assert [r.cycle for r in records] == list(range(40))  # every cycle accounted for
    overrun_cycles = [r.cycle for r in records if r.status[0] is SampleStatus.OVERRUN]
    assert 4 in overrun_cycles and 8 not in overrun_cycles
    assert net.master.overruns == len(overrun_cycles) >= 3
    assert statuses.count(SampleStatus.OK) == 40 - len(overrun_cycles)
    assert net.master.lateness.max >= 7_000_000


def test_stop_ends_cleanly_and_closes_subscriptions():
    net, clock = _net()

    async def body(net):
        sub = net.master.subscribe()
        await clock.sleep_until(net.epoch_ns + 100_000_000)
        net.master.stop()
        return [r async for r in sub]

    got = _run(net, clock, body, n_cycles=None)
    assert 25 <= net.master.cycles <= 40
    assert len(got) == net.master.cycles


def test_not_calibrated_and_idle_mode_statuses():
    net, clock = _net({"slaves": {"unit": {"0": {"calibrated": False}}}})

    async def body(net):
        await net.master.write_register(5, Reg.MODE, Mode.IDLE)

    _run(net, clock, body, n_cycles=60)
    assert net.master.counters[0]["not_calibrated"] == 60
    assert net.master.counters[5]["missing"] > 40


def test_same_seed_same_stream_any_speed():
    """The lock-step test: the stream does not depend on how fast the host runs (no wall clock anywhere): a run
    slowed down by a subscriber that blocks the host gives the same digest as a free-running one."""
    import time

    digests = []
    for seed, slow in ((1, False), (1, True), (2, False)):
        net, clock = _net({"link": {"ber": 1e-3}, "run": {"seed": seed}})

        async def body(net, slow=slow):
            if slow:
                async for _ in net.master.subscribe(maxlen=4):
                    time.sleep(0.0005)  # a host busy elsewhere: wall time passes, link time does not

        _run(net, clock, body, n_cycles=300)
        digests.append(net.digest.hexdigest())
    assert digests[0] == digests[1] != digests[2]
