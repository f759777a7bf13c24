"""The real-time master's waiting: one timer wake-up per cycle on the virtual radio, and the clock's direct
wait. Behaviour only: the one-wake cycle is run on the virtual clock against the two-wake one (same stream, same
records), and the direct wait is checked for what it must never do (wake early, starve the loop, miss a signal, I/O or
an earlier timer). No timing figure is asserted: those come from benchmarks/bench_realtime.py."""
from __future__ import annotations

import asyncio
import os
import signal
import socket
import sys
import threading
import time

import pytest

from legnet.clocks import RealtimeClock, VirtualClock
from legnet.config import from_dict
from legnet.master import HANDED_PER_CYCLE, HOLD_CYCLES, HOLD_ROOM_EXTRA, Master
from legnet.network import VirtualNetwork
from protocol.frames import SampleStatus
from protocol.identity import LOCK_SYNCS

sys.path.insert(0, os.path.dirname(__file__))
import test_stream_pins as pins  # noqa: E402

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd and epoll are Linux's")


@pytest.fixture
def one_wake(monkeypatch):
    """Every VirtualNetwork's master runs the one-wake cycle, here on the virtual clock."""
    init = VirtualNetwork.__init__

    def patched(self, *a, **kw):
        init(self, *a, **kw)
        self.master.one_wake = True
        self.master.batch_cycles = 0  # the virtual clock's batches off: this tests the one-wake cycle itself

    monkeypatch.setattr(VirtualNetwork, "__init__", patched)


@pytest.mark.parametrize("name", list(pins.SCENARIOS))
def test_one_wake_cycle_gives_the_pinned_stream(one_wake, name):
    """Taking a cycle's replies at the next cycle's wake (right after its sync, or at collect time while a management
    transaction is in flight) gives the stream of the two-wake cycle: the pinned digests, counters, management results
    (reads, writes, broadcast, retries, a collision), bit errors and faulty slaves."""
    assert pins.run_scenario(name) == pins.PINS[name]


class _LateClock(VirtualClock):
    """Precise wake-ups late by a scripted amount (a loaded host), as in test_master."""

    def __init__(self, late_ns_by_call):
        super().__init__()
        self.late, self.calls = late_ns_by_call, 0

    async def sleep_until(self, t_ns, precise=False):
        if precise:
            self.calls += 1
            t_ns += self.late.get(self.calls, 0)
        return await super().sleep_until(t_ns, precise)


def _records(one: bool, late: dict, n_cycles: int = 40, stop_at: int | None = None):
    cfg = from_dict({"run": {"clock": "virtual"}, "link": {"ber": 1e-3}})
    clock = _LateClock(late)
    net = VirtualNetwork(cfg, clock)
    net.master.one_wake = one
    net.master.batch_cycles = 0  # both ways cycle by cycle (batches are tested in test_batch_cycles)
    records = []
    net.master.on_record.append(records.append)
    if stop_at is not None:
        net.master.on_record.append(lambda r: r.cycle == stop_at and net.master.stop())

    async def main():
        await net.master.run(n_cycles, start_ns=net.epoch_ns)

    clock.run(main)
    return records, net


def test_one_wake_overruns_are_counted_and_every_cycle_is_published_in_order():
    """A late wake-up beyond the slack skips its cycle (SPEC 8.1) with the previous cycle still published first; the
    records are the two-wake cycle's, in cycle order, every cycle accounted for, and the last cycle is not lost."""
    lead = LOCK_SYNCS - 1
    late = {lead + 5: 900_000, lead + 9: 100_000, lead + 20: 7_000_000, lead + 40: 2_000_000}
    two, net2 = _records(False, late)
    one, net1 = _records(True, late)
    assert [r.cycle for r in one] == list(range(40))
    assert one == two
    assert net1.master.overruns == net2.master.overruns >= 4
    assert one[-1].status[0] is SampleStatus.OVERRUN  # the last cycle's wake-up was the late one
    assert sum(r.status[0] is SampleStatus.OVERRUN for r in one) == net1.master.overruns
    assert net1.digest.hexdigest() == net2.digest.hexdigest() and net1.undetected_errors == 0


def test_one_wake_stop_publishes_the_cycle_in_flight():
    one, net = _records(True, {}, n_cycles=None, stop_at=20)
    assert [r.cycle for r in one] == list(range(22))  # stop() at cycle 20's record (taken at cycle 21's wake)
    assert net.master.cycles == 22


def test_one_wake_is_the_real_time_default_on_the_virtual_radio_only():
    cfg = from_dict({})
    virtual = VirtualNetwork(cfg, VirtualClock())
    assert not virtual.master.one_wake  # virtual time: the two-wake cycle (its own fast paths)
    clock = RealtimeClock()
    real = VirtualNetwork(cfg, clock)
    assert real.master.one_wake

    class TimedLink:  # a transport whose frames carry their own time: deferred publishing, two wake-ups
        timed = True

        def send(self, data, t):
            pass

        def receive(self, t):
            return []

    assert not Master(cfg.protocol, TimedLink(), clock).one_wake


# ---------------------------------------------------------------- held cycles (real time on a clean virtual radio)


@pytest.fixture
def held_cycles(monkeypatch):
    """Every VirtualNetwork's master runs the one-wake cycle with its syncs held back (as on the real-time clock),
    here on the virtual clock."""
    init = VirtualNetwork.__init__
    masters = []

    def patched(self, *a, **kw):
        init(self, *a, **kw)
        self.master.one_wake = True
        self.master.batch_cycles = 0  # the virtual clock's own batches off: this tests the held cycles
        self.master.hold_cycles = HOLD_CYCLES
        masters.append(self.master)

    monkeypatch.setattr(VirtualNetwork, "__init__", patched)
    return masters


@pytest.mark.parametrize("name", list(pins.SCENARIOS))
def test_held_cycles_give_the_pinned_stream(held_cycles, name):
    """Holding the syncs back and planning the held cycles at once gives the pinned stream; on the clean link nearly
    every cycle is planned (cycle 0, whose sync locks the slaves, runs one by one), and where bit errors are drawn
    (the other scenarios) nothing is held."""
    assert pins.run_scenario(name) == pins.PINS[name]
    m = held_cycles[-1]
    if name == "ber0":
        assert m.held_planned >= m.cycles - HOLD_CYCLES
    else:
        assert m.held_planned == 0


def _held_run(hold: int, late: dict, n_cycles: int | None = 400, stop_at: int | None = None, body=None,
              cfg_dict: dict | None = None, group_cost_ns: int | None = None):
    """A clean virtual network on the virtual clock with scripted late wake-ups: held cycles (``hold``) or the two-wake
    cycle (0); its records, summary, slave state and what ``body`` found. ``group_cost_ns``: what a held group's
    planning is taken to cost (a virtual clock measures none), so a group waits where a late wake-up leaves less room."""
    cfg = from_dict({"run": {"clock": "virtual", "seed": 6}, **(cfg_dict or {})})
    clock = _LateClock(late)
    net = VirtualNetwork(cfg, clock)
    net.master.one_wake = bool(hold)
    net.master.batch_cycles = 0
    net.master.hold_cycles = hold
    if group_cost_ns is not None:
        net.master._group_cost_ns.extend([group_cost_ns] * 2)
    records = []
    net.master.on_record.append(records.append)
    sub = net.master.subscribe(maxlen=100_000)
    small = net.master.subscribe(maxlen=HOLD_CYCLES // 2)  # a whole group handed on at once would overflow it
    if stop_at is not None:
        net.master.on_record.append(lambda r: r.cycle == stop_at and net.master.stop())
    out = {}

    async def main():
        async def drain(name, subscription):
            out[name] = [r async for r in subscription]

        async with asyncio.TaskGroup() as tg:
            tg.create_task(drain("subscribed", sub))
            tg.create_task(drain("small queue", small))
            if body is not None:
                tg.create_task(body(net, out))
            await net.master.run(n_cycles, start_ns=net.epoch_ns)

    clock.run(main)
    out["small queue dropped"] = small.dropped
    s = net.summary(0.0)
    fw = [(dict(f.counters), dict(f.registers), f._last_seq, f._last_sync_t, f.deaf_until_ns, list(f.latch_log),
           len(f.adc._noise)) for f in net.slaves]
    return records, {k: v for k, v in s.items() if k != "wall_seconds"}, fw, out, net


def test_held_cycles_with_late_wake_ups_and_overruns_give_the_two_wake_records():
    """Syncs stamped late by a loaded host (within the slack and beyond it: overruns) are planned from their own link
    times: the same records, counters, slave state and radio figures as the two-wake cycle, every cycle published once
    and in order, to hooks and subscribers alike."""
    lead = LOCK_SYNCS - 1
    late = {lead + j: (37_000 * j) % 410_000 for j in range(1, 400, 3)}  # up to 0.4 ms: inside the slack
    late.update({lead + 50: 900_000, lead + 51: 7_000_000, lead + 200: 2_000_000, lead + 333: 5_000_000})
    two = _held_run(0, late)
    held = _held_run(HOLD_CYCLES, late)
    assert [r.cycle for r in held[0]] == list(range(400))
    assert held[0] == two[0] and held[3]["subscribed"] == held[0]
    # a held group reaches subscribers a few records a cycle: a drained queue shorter than a group loses none
    assert HANDED_PER_CYCLE <= HOLD_CYCLES // 2
    assert held[3]["small queue"] == held[0] and held[3]["small queue dropped"] == 0
    assert held[1] == two[1] and held[2] == two[2]
    assert held[1]["overruns"] >= 3 and held[1]["undetected_errors"] == 0
    assert len({r.lateness_ns for r in held[0]}) > 50  # the syncs really went out at many offsets from the grid
    assert held[4].master.held_planned > 300


def test_a_held_group_waits_for_room_before_the_next_wake_up_and_gives_the_same_records(monkeypatch):
    """A group is planned at a cycle's wake-up only with HOLD_ROOM_MARGIN x its cost left before the next cycle's
    wake-up: after a late wake-up it waits a cycle (counted), at most HOLD_ROOM_EXTRA cycles beyond hold_cycles; the
    records and slave state are the two-wake cycle's all the same."""
    groups = []
    take = Master._take_withheld

    def counted(self, idle_syncs):
        groups.append(len(self._withheld))
        take(self, idle_syncs)

    monkeypatch.setattr(Master, "_take_withheld", counted)
    lead = LOCK_SYNCS - 1
    # a cost of 2.5 ms leaves room (3.125 ms of the 3.33 ms cycle) only for wake-ups at most ~0.2 ms late
    late = {lead + j: 600_000 for j in range(40, 400, 3)}  # a late one every 3rd cycle: some groups wait
    late.update({lead + j: 300_000 for j in range(120, 150)})  # 30 late in a row: a group waits its longest
    two = _held_run(0, late)
    groups.clear()
    held = _held_run(HOLD_CYCLES, late, group_cost_ns=2_500_000)
    assert held[0] == two[0] and held[1] == two[1] and held[2] == two[2]
    m = held[4].master
    assert m.held_postponed > 0 and max(groups) == HOLD_CYCLES + HOLD_ROOM_EXTRA
    assert sum(g > HOLD_CYCLES for g in groups) >= 3 and m.held_planned > 300
    groups.clear()
    _held_run(HOLD_CYCLES, late)  # nothing measured (a virtual clock): no group waits
    assert max(groups) == HOLD_CYCLES


def test_held_cycles_make_way_for_management_and_give_the_same_results():
    """Management mid-run (reads, writes, a broadcast, a mode change to the test pattern and back, a slot moved onto
    another's: a collision) takes the held cycles first and runs its cycles one by one; the records, the answers and
    the slaves' state are the two-wake cycle's."""
    async def body(net, out):
        out["mgmt"] = await pins._management(net)

    two = _held_run(0, {}, n_cycles=900, body=body)
    held = _held_run(HOLD_CYCLES, {}, n_cycles=900, body=body)
    assert held[3]["mgmt"] == two[3]["mgmt"] and "failed" not in held[3]["mgmt"]
    assert held[0] == two[0] and held[1] == two[1] and held[2] == two[2]
    assert 0 < held[4].master.held_planned < 900


def test_held_cycles_stop_publishes_every_cycle_that_went_out():
    """stop() from a record's hook ends the run after the cycles already held: every cycle whose sync went out has its
    record, in order, none twice, the same records as the two-wake cycle."""
    held, s, _, _, net = _held_run(HOLD_CYCLES, {}, n_cycles=None, stop_at=100)
    assert [r.cycle for r in held] == list(range(len(held))) and 101 < len(held) <= 101 + HOLD_CYCLES + 1
    two, *_ = _held_run(0, {}, n_cycles=len(held))
    assert held == two


def test_cycles_are_held_only_where_the_medium_can_plan_them():
    """The real-time default on the clean virtual radio; not with bit errors, the bit-level medium, a frame recorder
    (the radio's on_frame hook), a real slave on the radio (not an in-process model) or a slave whose strain source
    samples one instant at a time."""
    clock = RealtimeClock()
    net = VirtualNetwork(from_dict({}), clock)
    assert net.master.hold_cycles == HOLD_CYCLES > 1 and net.port.can_plan()
    assert not VirtualNetwork(from_dict({"link": {"ber": 1e-5}}), clock).port.can_plan()
    assert not VirtualNetwork(from_dict({"link": {"phy": "bits"}}), clock).port.can_plan()
    net.radio.on_frame = lambda *a: None
    assert not net.port.can_plan()

    class Peer:  # a real slave's node on the radio (network.RemoteSlaveNode): it plans nothing
        deaf_until_ns = 0

        def deliver(self, *a):
            return None

    net = VirtualNetwork(from_dict({}), clock)
    net.radio.attach(14, Peer())
    assert not net.port.can_plan()
    net = VirtualNetwork(from_dict({}), clock)
    net.slaves[3].strain.strain_many = None  # a strain source that samples one instant at a time (the MuJoCo world)
    assert not net.port.can_plan()
    assert VirtualNetwork(from_dict({}), VirtualClock()).master.hold_cycles == 0  # virtual time: its own batches


# ---------------------------------------------------------------- the direct wait


def _run_real(main, **kw):
    clock = RealtimeClock(**kw)
    return clock, clock.run(lambda: main(clock))


@linux_only
def test_direct_wait_is_taken_when_nothing_else_is_due_and_is_never_early():
    async def main(clock):
        woke = []
        for _ in range(20):
            t = time.monotonic_ns() + 1_000_000
            woke.append((t, await clock.sleep_until(t)))
        return woke

    clock, woke = _run_real(main)
    assert all(w >= t for t, w in woke)
    assert clock.direct_waits > 0
    clock, woke = _run_real(main, direct=False)
    assert all(w >= t for t, w in woke) and clock.direct_waits == 0


@linux_only
def test_direct_wait_after_one_cut_short_by_io_is_never_early():
    """A direct wait that I/O ended early leaves its timer armed; that timer's expiry, which no direct wait read, must
    not end a later wait before its own time."""
    async def main(clock):
        loop = asyncio.get_running_loop()
        a, b = socket.socketpair()
        loop.add_reader(a.fileno(), a.recv, 16)
        threading.Timer(0.005, b.send, (b"x",)).start()
        t1 = time.monotonic_ns() + 30_000_000
        woke = [(t1, await clock.sleep_until(t1))]  # the socket ends the direct wait; the loop waits for t1
        loop.remove_reader(a.fileno())
        time.sleep(0.01)  # the first direct timer (armed for t1) has expired by now, unread
        for _ in range(5):
            t = time.monotonic_ns() + 2_000_000
            woke.append((t, await clock.sleep_until(t)))
        a.close(), b.close()
        return woke

    clock, woke = _run_real(main)
    assert all(w >= t for t, w in woke)
    assert clock.direct_waits >= 5


@linux_only
def test_direct_wait_lets_ready_tasks_and_earlier_loop_timers_run_first():
    """A task woken just before the wait runs before the sleeper resumes; a loop timer due before the wake fires
    before it (the loop keeps its order: the direct wait only stands in for the loop's own blocking)."""
    events = []

    async def main(clock):
        go = asyncio.get_running_loop().create_future()

        async def other():
            await go
            events.append("ready task")

        task = asyncio.create_task(other())
        await asyncio.sleep(0)
        asyncio.get_running_loop().call_later(0.02, events.append, "loop timer")
        go.set_result(None)
        await clock.sleep_until(time.monotonic_ns() + 200_000_000, precise=True)
        events.append("woke")
        await task

    _run_real(main)
    assert events == ["ready task", "loop timer", "woke"]


@linux_only
def test_direct_wait_serves_io_threads_and_signals_during_the_wait():
    """What becomes ready during a direct wait (a socket, a thread's call_soon_threadsafe, a signal handler) is
    served before the wait ends: the wait hands over to the loop the moment the loop's epoll fd is readable."""
    events = []

    async def main(clock):
        loop = asyncio.get_running_loop()
        a, b = socket.socketpair()
        loop.add_reader(a.fileno(), lambda: events.append(("socket", a.recv(16))))
        loop.add_signal_handler(signal.SIGUSR1, events.append, "signal")
        threading.Timer(0.02, b.send, (b"x",)).start()
        threading.Timer(0.04, loop.call_soon_threadsafe, (events.append, "thread")).start()
        threading.Timer(0.06, os.kill, (os.getpid(), signal.SIGUSR1)).start()
        await clock.sleep_until(time.monotonic_ns() + 2_000_000_000)
        events.append("woke")
        loop.remove_reader(a.fileno())
        loop.remove_signal_handler(signal.SIGUSR1)
        a.close(), b.close()

    _run_real(main)
    assert events[-1] == "woke"
    assert sorted(map(str, events[:-1])) == sorted(map(str, [("socket", b"x"), "thread", "signal"]))


def test_spin_budget_reports_the_lateness_it_was_sized_from():
    from legnet.clocks import SpinBudget

    b = SpinBudget(300_000, allowed_late_ns=0)
    assert b.lateness_quantiles_ns() is None
    for i in range(1024):
        b.add(1_000 * (i % 100))  # 0..99 us, evenly; only the last WINDOW count
    window = sorted(1_000 * (i % 100) for i in range(1024 - b.WINDOW, 1024))
    p50, p99, p995 = b.lateness_quantiles_ns()
    assert (p50, p99, p995) == (window[256], window[506], window[509])
    assert 45_000 <= p50 <= 55_000 and p995 == 99_000
    assert b.spin_ns == p99 + b.MARGIN_NS  # the budget follows what it reports


@linux_only
def test_run_summary_says_how_the_real_time_clock_waited():
    """`legnet run` on the real-time clock reports the spin, the timer lateness that sized it and its wake-ups: one per
    cycle on the virtual radio (plus the lead-in), however late each was."""
    from legnet.network import run_virtual_network

    cfg = from_dict({"run": {"clock": "realtime"}})
    _, s = run_virtual_network(cfg, RealtimeClock(), 60)
    spin = s["spin"]
    assert set(spin) >= {"us", "cpu_pct", "timer_late_us", "wakeups", "direct_waits"}
    assert s["cycles"] == 60 and s["undetected_errors"] == 0
    assert spin["wakeups"] <= 60 + LOCK_SYNCS  # one per cycle (the last cycle's collect) and the lead-in syncs
    assert 0 <= spin["direct_waits"] <= spin["wakeups"]
    # how the loop's thread was scheduled: SCHED_FIFO 10 where this user may (clocks.RealtimePriority), else why not
    assert spin["scheduling"] == {"policy": "SCHED_FIFO", "priority": 10} or (
        spin["scheduling"]["policy"] == "normal" and spin["scheduling"]["why"].startswith("not permitted"))


def test_run_hold_cycles_setting_turns_held_cycles_off_and_the_summary_says_how_many_were_held(tmp_path):
    """`[run] hold_cycles` (docs/config.md): the default holds and plans cycles in groups on the real-time clock; 0
    runs every cycle's replies at its own wake-up; the summary's `held` says which happened. Behaviour, not timing:
    a loaded machine may overrun cycles (they are taken first), but a 1 s run holds some group by default."""
    import json
    import subprocess
    import sys

    held = {}
    for hold in (None, 0):
        cmd = [sys.executable, "-m", "legnet", "run", "--duration", "1", "--json", "--quiet", "--no-pose"]
        if hold is not None:
            cfg = tmp_path / "hold.toml"
            cfg.write_text(f"[run]\nhold_cycles = {hold}\n")
            cmd += ["--config", str(cfg)]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        held[hold] = json.loads(out.stdout)["held"]
    assert held[None]["hold_cycles"] == HOLD_CYCLES and held[None]["planned"] > 0
    assert held[0] == {"hold_cycles": 0, "planned": 0, "postponed": 0}
    assert 0 <= held[None]["postponed"] <= held[None]["planned"]


def test_replies_for_a_cycle_already_published_are_counted_stray_not_lost():
    """Deferred publishing (a timed link): replies that arrive after their cycle was published (an overrun flushed
    it, or the peer stalled past a cycle) have no open cycle to go to; they are counted in stray_frames, which the
    HIL tests use to tell a stalled host from a defect (tests/test_master_run.py)."""
    cfg = from_dict({})

    class TimedLink:
        timed = True

        def send(self, data, t):
            pass

        def receive(self, t):
            return []

    m = Master(cfg.protocol, TimedLink(), VirtualClock())
    assert m._held is None
    m._flush_held(10_000_000, late=[object(), object()])
    assert m.stray_frames == 2 and m.cycles == 0
