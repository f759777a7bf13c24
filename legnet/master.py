"""The asyncio master: absolute-deadline 300 Hz cycles, one sync per cycle, time-slotted replies (SPEC.md section 8).

Each cycle: wait (precisely) for the cycle's deadline, send the sync frame, wait until the cycle's last window has closed,
classify what arrived by its first bit against the schedule's windows, and publish one CycleRecord. Subscribers read
records through bounded queues; a slow subscriber loses its oldest records, counted, and never holds up a cycle.
"""
from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from legnet.clocks import Clock
from legnet.links.base import Link, RxFrame, VirtualRadioPort
from legnet.stats import LatencyHistogram
from protocol.errors import ProtocolError
from protocol.frames import (
    SEQ_MODULUS,
    SampleStatus,
    decode_mgmt_reply,
    decode_sample,
    encode_sync,
)
from protocol.mgmt import (
    BROADCAST,
    RESPONSE_LENGTH,
    Op,
    Request,
    Response,
    cycle_announcement,
    parse_response,
)
from protocol.identity import LOCK_SYNCS
from protocol.params import ProtocolParams
from protocol.records import CycleRecord, RecordBatch
from protocol.schedule import CycleSchedule

STATUS_KEYS = tuple(s.name.lower() for s in SampleStatus)
_MISSING, _CORRUPT, _LATE = SampleStatus.MISSING, SampleStatus.CORRUPT, SampleStatus.LATE  # hot path: no Enum lookups
BATCH_CYCLES = 4096  # ordinary cycles the master runs at once on a virtual clock; 0 turns batches off
# real time on a clean virtual radio: at most this many cycles' syncs (107 ms) are held back and their replies computed at
# once, from the syncs' own link times, when the cycles have ended (Master.run); 0 or 1 turns it off
HOLD_CYCLES = 32
# and the held groups' records reach subscribers at most this many a cycle (then the records behind them): a subscriber
# that estimates each (the live pose) is not handed a whole group in one cycle's gap, where it could delay the next
# cycle's wake-up
HANDED_PER_CYCLE = 8
# a held group's planning (~1.3 ms of CPU, more when cold or on a loaded machine) starts only where it ends before the
# next cycle's wake-up: with less room than HOLD_ROOM_MARGIN x the recent cost of a group (Master._room_for_group), the
# group waits a cycle, at most HOLD_ROOM_EXTRA cycles beyond hold_cycles (then it runs whatever the room)
HOLD_ROOM_MARGIN = 1.25
HOLD_ROOM_EXTRA = 8
HOLD_RETRY_CYCLES = 256  # held cycles that fell back (not ordinary) hold none for 1, 2, 4 ... up to this many cycles
START_LEAD_NS = 1_000_000  # the first cycle starts 1 ms after run() is called (after the lead-in syncs, SPEC 8.1)


def lead_in_ns(params: ProtocolParams) -> int:
    """Time the master's lead-in syncs take before cycle 0: LOCK_SYNCS - 1 cycles (SPEC 5.9, 8.1)."""
    return params.cycle_start_ns(LOCK_SYNCS - 1)


class ManagementError(RuntimeError):
    """A management transaction that failed after its retries (no answer, or a corrupted answer every time)."""


class RecordSubscription:
    """An async iterator of CycleRecords over a bounded queue. When full, the oldest record is dropped and counted."""

    def __init__(self, maxlen: int):
        if maxlen < 1:
            raise ValueError(f"subscriber queue length {maxlen}: must be at least 1")
        self.maxlen = maxlen
        self._queue: deque[CycleRecord] = deque()
        self._waiter: asyncio.Future | None = None
        self._closed = False
        self.dropped = 0
        self.delivered = 0

    def _put(self, record: CycleRecord) -> None:
        if len(self._queue) >= self.maxlen:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append(record)
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def _close(self) -> None:
        self._closed = True
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def __aiter__(self):
        return self

    async def __anext__(self) -> CycleRecord:
        while not self._queue:
            if self._closed:
                raise StopAsyncIteration
            self._waiter = asyncio.get_running_loop().create_future()
            await self._waiter
            self._waiter = None
        self.delivered += 1
        return self._queue.popleft()


@dataclass
class _Transaction:
    request: Request
    future: asyncio.Future
    attempts_left: int
    symbols: list[int] = field(default_factory=list)
    sent: int = 0
    last_cycle: int = -1  # cycle that carried the last request symbol
    reply: list[int] = field(default_factory=list)
    build: Callable[[int], Request] | None = None  # the request from its last cycle, made when it starts (SPEC 6.10)


class RecordSource:
    """What a source of CycleRecords offers its consumers, the master and a recording's player alike: bounded
    subscriptions, every record delivered in one order, and a stop after the current cycle. A subclass keeps
    ``_subscribers``, ``record_sinks`` and ``on_record`` (lists) and ``_stop``."""

    _subscribers: list[RecordSubscription]
    _stop: bool
    record_sinks: list
    on_record: list

    def _deliver(self, record: CycleRecord) -> None:
        """One record to every consumer, in the same order for every source: sinks, hooks, subscriptions."""
        for sink in self.record_sinks:
            sink.record(record)
        for hook in self.on_record:
            hook(record)
        for sub in self._subscribers:
            sub._put(record)

    def subscribe(self, maxlen: int = 1024) -> RecordSubscription:
        sub = RecordSubscription(maxlen)
        self._subscribers.append(sub)
        return sub

    def stop(self) -> None:
        """End the run after the current cycle (Ctrl-C)."""
        self._stop = True

    def _end_stream(self) -> None:
        """The stream has ended: every sink that has an ``end`` is told (one that holds records back hands them on),
        then every subscription is closed."""
        for sink in self.record_sinks:
            end = getattr(sink, "end", None)
            if end is not None:
                end()
        for sub in self._subscribers:
            sub._close()


class Master(RecordSource):
    def __init__(
        self,
        params: ProtocolParams,
        link: Link,
        clock: Clock,
        *,
        hip_angles: Callable[[int], tuple[float, ...]] | None = None,
        hip_angles_many: Callable[[np.ndarray], np.ndarray] | None = None,
        mgmt_retries: int = 2,
    ):
        self.params = params
        self.schedule = sch = CycleSchedule(params)
        self.link = link
        self.clock = clock
        self.hip_angles = hip_angles or (lambda t_ns: (float("nan"),) * 6)
        self.hip_angles_many = hip_angles_many  # the same, (K,) instants -> (K, 6), bit for bit (batches)
        self.batch_cycles = BATCH_CYCLES
        self.batched = 0  # cycles that ran in batches
        self.mgmt_retries = mgmt_retries
        n = params.n_slaves
        self._counts = [[0] * len(STATUS_KEYS) for _ in range(n)]  # per slot, indexed by SampleStatus value
        self.lateness = LatencyHistogram()  # cycle-start lateness (ns), bounded however long the run
        self.overruns = 0
        self.cycles = 0
        self.stray_frames = 0  # frames outside every window of their cycle
        self.lead_in_sent = 0  # lead-in syncs sent before cycle 0 (SPEC 8.1; those already past at the start are not)
        self.epoch_ns: int | None = None  # link time of cycle 0's deadline
        # consumers that take records one by one (``record(r)``) and, on a virtual clock, a batch of ordinary cycles at
        # once (``batch(b)``, a RecordBatch): run first, in order, before the hooks; ``end()``, if they have it, when
        # the run ends (docs/performance.md)
        self.record_sinks: list = []
        self.on_record: list[Callable[[CycleRecord], None]] = []  # synchronous hooks (checks, recording), run first
        # every finished management transaction: (request, response or None, error or None); the monitor and the
        # recordings' /legnet/mgmt channel
        self.on_mgmt: list[Callable[[Request, Response | None, Exception | None], None]] = []
        self._subscribers: list[RecordSubscription] = []
        self._stop = False
        self._mgmt: deque[_Transaction] = deque()
        self._mgmt_current: _Transaction | None = None
        self._idle_before_next = False  # SPEC 6.3: an IDLE precedes the first request too
        self._mgmt_hold_until = -1
        self._running = True
        # precomputed classification tables (the per-cycle hot path)
        self._slot0 = sch.slots[0].start_ns
        self._slot_step = sch.slots[1].start_ns - sch.slots[0].start_ns if n >= 1 else 1
        # a transport link that cannot keep the radio's timing widens the windows (legnet/transports.py)
        allowance = getattr(link, "allowance_ns", 0)
        self._windows = [(w.accept_from_ns - allowance, w.accept_until_ns + allowance, w.start_ns) for w in sch.slots]
        self._latch = sch.latch_offset_ns
        # timed link frames carry their own time: the master may wait into the slack for them (absorbs host hiccups)
        settle = int(0.6 * max(sch.slack_ns, 0)) if getattr(link, "timed", False) else 0
        self._collect = sch.collect_ns + allowance + getattr(link, "latency_ns", 0) + settle
        # over a transport (a pty, a socket, USB serial) replies come back late by the link's round trip; the master
        # tracks it from the on-time replies (an exponential average) and classifies against the shifted windows
        self._track_latency = allowance > 0
        self._defer = bool(getattr(link, "timed", False))  # publish a cycle's record one cycle late (timed links)
        self._held = None
        # real time on the virtual radio: one timer wake-up per cycle, not two. The medium is computed from
        # the frames' link times, whenever it is asked, so the collect wait only spent a wake-up: the cycle's replies
        # are taken at the next cycle's wake, right after its sync is out (the same frames, classified the same; the
        # record reaches subscribers one cycle later). tests/test_master.py runs both ways on the virtual clock.
        self.one_wake = not clock.virtual and isinstance(link, VirtualRadioPort) and not self._defer
        self._pending: tuple[int, int, int] | None = None  # (cycle, sync time, lateness) whose replies are not taken yet
        # real time on a clean virtual radio with in-process slaves (one_wake and VirtualRadio.can_plan): the slaves'
        # side of an ordinary cycle is computed, not observed, so a cycle's sync need not reach the medium at once.
        # Up to hold_cycles cycles are held (each sync stamped with its true link time as it goes out) and, once
        # they have all ended, planned at once (VirtualRadio.plan_cycles, the virtual clock's batch machinery) from
        # those times; a group the medium does not plan as ordinary is replayed cycle by cycle, exactly as it would
        # have run. Records reach consumers up to hold_cycles cycles later; the records themselves are the same
        # (tests/test_realtime_waiting.py runs both ways on the virtual clock). Management, an overrun or the end
        # of the run take the held cycles first.
        self.hold_cycles = HOLD_CYCLES if self.one_wake else 0
        self._withheld: list[tuple[int, int, int]] = []  # (cycle, sync time, lateness): syncs not on the medium yet
        self._hold_from = 0  # no cycle before this one is held (after a held group fell back, an overrun)
        self._hold_backoff = 1  # how many cycles the next held group that falls back holds none
        self.held_planned = 0  # cycles whose replies were planned in held groups
        self.held_postponed = 0  # cycles a full group waited for room before the next wake-up (HOLD_ROOM_MARGIN)
        # the wall time of the last held groups' planning (real-time clock only; a virtual clock's groups never wait)
        self._group_cost_ns: deque[int] = deque(maxlen=8)
        self._for_subscribers: deque[CycleRecord] = deque()  # held groups' records not handed to subscribers yet
        self._allowance = float(allowance)
        self.link_latency_ns = 0.0
        self._slack = max(sch.slack_ns, 0)  # a schedule that does not close still runs, to show what breaks
        self._bits = params.sample_bits
        self._single = params.reply_symbols == 1
        self._decode_1 = {}  # one-character reply byte -> (status, value) or None for corrupt
        for b in range(256):
            try:
                self._decode_1[bytes([b])] = decode_sample(bytes([b]), params.sample_bits) if self._single else None
            except ProtocolError:
                self._decode_1[bytes([b])] = None
        # the same tables as arrays, for batches: status (CORRUPT where no reply) and value (0xFFFF where None)
        self._dec_status = np.array([_CORRUPT if d is None else d[0] for d in self._decode_1.values()], dtype=np.uint8)
        self._dec_value = np.array([0xFFFF if d is None or d[1] is None else d[1] for d in self._decode_1.values()],
                                   dtype=np.int64)
        self._win_lo = np.array([w[0] for w in self._windows], dtype=np.int64)
        self._win_hi = np.array([w[1] for w in self._windows], dtype=np.int64)

    @property
    def counters(self) -> list[dict[str, int]]:
        """Per slot, how many records carried each status (a snapshot: {status name: count})."""
        return [dict(zip(STATUS_KEYS, c)) for c in self._counts]

    # ------------------------------------------------------------------ management (SPEC 6)
    async def read_register(self, address: int, register: int) -> Response:
        return await self._transact(Request(address, Op.READ, register))

    async def write_register(self, address: int, register: int, value: int) -> Response | None:
        return await self._transact(Request(address, Op.WRITE, register, value))

    async def announce_cycle(self) -> None:
        """Broadcast this master's cycle count above SEQ (SPEC 6.10), queued as any transaction: its value is the
        count of the cycle that will carry its last symbol, filled in when its first symbol goes out."""
        await self._transact(cycle_announcement(0), build=cycle_announcement)

    async def _transact(self, request: Request, build: Callable[[int], Request] | None = None):
        request.symbols(self.params.network_id)  # validate now, in the caller
        if not self._running:
            raise ManagementError(f"{request}: the master has stopped")
        fut = asyncio.get_running_loop().create_future()
        self._mgmt.append(_Transaction(request, fut, self.mgmt_retries + 1, build=build))
        return await fut

    def _next_mgmt_symbol(self, k: int) -> int | None:
        tr = self._mgmt_current
        if tr is None:
            if k <= self._mgmt_hold_until:  # a failed transaction's response window is still open (SPEC 6.4)
                self._idle_before_next = True
                return None
            if not self._mgmt or not self._idle_before_next:
                self._idle_before_next = True
                return None
            tr = self._mgmt_current = self._mgmt.popleft()
            if tr.build is not None:  # its first symbol goes out in this cycle (SPEC 6.10)
                tr.request = tr.build(k)
            tr.symbols = tr.request.symbols(self.params.network_id)  # CRC from the network id (SPEC 6.5)
            tr.sent = 0
        if tr.sent < len(tr.symbols):
            sym = tr.symbols[tr.sent]
            tr.sent += 1
            if tr.sent == len(tr.symbols):
                tr.last_cycle = k
                tr.reply = []
            self._idle_before_next = False
            return sym
        self._idle_before_next = True
        return None  # IDLE while the response comes in

    def _cut_request(self) -> None:
        """A cycle skipped (an overrun, SPEC 8.1) while a request's symbols are going out: every slave aborts it
        (SPEC 6.3) and answers nothing, so it is sent again from its first symbol, after an IDLE, as one of its
        attempts; a broadcast, which nothing answers, would otherwise be lost without a word. The cycle announcement
        goes on (no slave takes it; its listeners assemble it across skipped cycles, SPEC 6.10). After any skipped
        cycle the next request waits for an IDLE: a slave that missed a sync frames one only after it (SPEC 6.3)."""
        self._idle_before_next = False
        tr = self._mgmt_current
        if tr is None or not 0 < tr.sent < len(tr.symbols) or tr.build is not None:
            return
        self._mgmt_current = None
        tr.attempts_left -= 1
        if tr.attempts_left <= 0:
            self._finish(tr, None, ManagementError(f"{tr.request}: cut by skipped cycles (overruns) on every attempt"))
        else:
            self._mgmt.appendleft(tr)

    def _on_mgmt_reply(self, k: int, frame: RxFrame | None) -> None:
        tr = self._mgmt_current
        if tr is None or tr.sent < len(tr.symbols) or k <= tr.last_cycle:
            return
        if tr.request.address == BROADCAST:
            self._finish(tr, None, None)
            return
        symbol = None
        if frame is not None:
            try:
                symbol = decode_mgmt_reply(frame.data)
            except ProtocolError:
                symbol = None
        if symbol is None:
            self._retry(tr, "no or corrupted answer in the management slot")
            return
        tr.reply.append(symbol)
        if len(tr.reply) == RESPONSE_LENGTH:
            try:
                response = parse_response(tr.reply, self.params.network_id)  # a foreign slave's fails here
            except ProtocolError as exc:
                self._retry(tr, str(exc))
                return
            if response.address != tr.request.address or response.register != tr.request.register:
                self._retry(tr, "answer for another address or register")
                return
            self._finish(tr, response, None)

    def _retry(self, tr: _Transaction, why: str) -> None:
        tr.attempts_left -= 1
        self._mgmt_current = None
        # the slave may still be sending the old response: IDLE until its window has passed (SPEC 6.4)
        self._mgmt_hold_until = tr.last_cycle + RESPONSE_LENGTH
        if tr.attempts_left <= 0:
            self._finish(tr, None, ManagementError(f"{tr.request}: {why}"))
        else:
            self._mgmt.appendleft(tr)

    def _finish(self, tr: _Transaction, result, error) -> None:
        self._mgmt_current = None
        for hook in self.on_mgmt:
            hook(tr.request, result, error)
        if not tr.future.done():
            if error is not None:
                tr.future.set_exception(error)
            else:
                tr.future.set_result(result)

    # ------------------------------------------------------------------ the cycle (SPEC 8)
    async def run(self, n_cycles: int | None = None, start_ns: int | None = None) -> None:
        """Run cycles until n_cycles, stop(), or cancellation. Cycle k's deadline is start_ns + k * period."""
        clock, link, params = self.clock, self.link, self.params
        t0 = clock.now_ns() + START_LEAD_NS + lead_in_ns(params) if start_ns is None else start_ns
        net = params.network_id
        idle_syncs = [encode_sync(seq, None, params.preamble_chars, net) for seq in range(SEQ_MODULUS)]
        self.epoch_ns = t0
        # lead-in (SPEC 8.1): syncs on the grid before cycle 0, so the slaves have locked on this network (SPEC 5.9) and
        # answer from cycle 0; no records. Those already past when run() is called are skipped.
        for k in range(1 - LOCK_SYNCS, 0):
            deadline = t0 + params.cycle_start_ns(k)
            if deadline >= clock.now_ns():
                link.send(idle_syncs[k % SEQ_MODULUS], await clock.sleep_until(deadline, precise=True))
                self.lead_in_sent += 1
        k = 0
        plan = (getattr(link, "plan_cycles", None) if clock.virtual and hasattr(clock, "quiet_until_ns") and self._single
                and not self._defer else None)
        can_plan = getattr(link, "can_plan", None)
        hold = (self.hold_cycles if self.one_wake and self.hold_cycles > 1 and self._single and can_plan is not None
                and can_plan() else 0)
        self._hold_from, self._hold_backoff = 1, 1  # cycle 0's sync locks the slaves (a lead-in of LOCK_SYNCS - 1)
        try:
            while not self._stop and (n_cycles is None or k < n_cycles):
                if (plan is not None and self.batch_cycles > 1 and not self._mgmt and self._mgmt_current is None
                        and self._pending is None and not self._withheld):
                    done = self._run_batch(k, t0, n_cycles, idle_syncs, plan)
                    if done:
                        k += done
                        await clock.sleep_until(clock.now_ns())  # the loop's turn (signals), as every 64th wait
                        continue
                deadline = t0 + params.cycle_start_ns(k)
                if (self._pending is not None or self._withheld) and (self._mgmt_current is not None or self._mgmt):
                    # one wake-up per cycle, but a transaction in flight: its next symbol depends on the last cycle's
                    # reply (SPEC 6.3-6.4), so that reply is taken at its collect time, as with two wake-ups
                    last = self._withheld[-1] if self._withheld else self._pending
                    await clock.sleep_until(last[1] + self._collect)
                    self._take_pending()
                    self._take_withheld(idle_syncs)
                now = await clock.sleep_until(deadline, precise=True)
                lateness = now - deadline
                if self._for_subscribers:
                    self._hand_on(HANDED_PER_CYCLE)
                if lateness > self._slack:
                    # too late for this cycle's replies to end before the next sync: skip it, counted (SPEC 8.1)
                    self.overruns += 1
                    self.lateness.add(lateness)
                    self._take_pending()
                    self._take_withheld(idle_syncs)
                    self._hold_from = max(self._hold_from, k + 2)  # the slaves missed a sync: the next cycle is not ordinary
                    self._cut_request()
                    self._flush_held(now)
                    self._publish_overrun(k, deadline, lateness)
                    k += 1
                    continue
                self.lateness.add(lateness)
                if hold and k >= self._hold_from and not self._mgmt and self._mgmt_current is None:
                    # hold this cycle's sync (what _next_mgmt_symbol gives with nothing queued: IDLE); the cycles held
                    # before it have all ended by now
                    self._idle_before_next = True
                    self._take_pending()
                    if len(self._withheld) >= hold:
                        if len(self._withheld) < hold + HOLD_ROOM_EXTRA and not self._room_for_group(t0, k, now):
                            self.held_postponed += 1  # this cycle woke too late for the group to end before the next
                        elif clock.virtual:
                            self._take_withheld(idle_syncs)
                        else:
                            started = time.perf_counter_ns()
                            self._take_withheld(idle_syncs)
                            self._group_cost_ns.append(time.perf_counter_ns() - started)
                    self._withheld.append((k, now, lateness))
                    k += 1
                    continue
                withheld = bool(self._withheld)
                if withheld:  # a request was queued during the wait: the held cycles first, then as with a pending one
                    self._take_withheld(idle_syncs)
                if self._pending is not None or withheld:
                    # no transaction was in flight: an IDLE sync at once (what _next_mgmt_symbol gives then; a request
                    # queued during the wait starts next cycle), then the last cycle's replies, all ended by now
                    self._idle_before_next = True
                    link.send(idle_syncs[k % SEQ_MODULUS], now)
                    self._take_pending()
                else:
                    mgmt = self._next_mgmt_symbol(k)
                    seq = k % SEQ_MODULUS
                    link.send(idle_syncs[seq] if mgmt is None else encode_sync(seq, mgmt, params.preamble_chars, net), now)
                if self.one_wake:
                    self._pending = (k, now, lateness)
                    k += 1
                    continue
                await clock.sleep_until(now + self._collect)
                frames = link.receive(clock.now_ns())
                if self._defer:
                    # timed link frames carry their own time: replies the host received after the cycle closed are
                    # filed under their own cycle, published one cycle later (a host stall of up to a cycle costs nothing)
                    late = [f for f in frames if f.t_start_ns < now]
                    if late or self._held is not None:
                        self._flush_held(now, late)
                    self._held = (k, now, lateness, [f for f in frames if f.t_start_ns >= now])
                else:
                    self._publish(self._assemble(k, now, lateness, frames))
                k += 1
            if self._pending is not None:
                await clock.sleep_until(self._pending[1] + self._collect)
                self._take_pending()
            if self._withheld:
                await clock.sleep_until(self._withheld[-1][1] + self._collect)
                self._take_withheld(idle_syncs)
            self._flush_held(None)
            while self._for_subscribers:  # the rest, a few at a time: the subscribers catch up without overflowing
                self._hand_on(HANDED_PER_CYCLE)
                await asyncio.sleep(0)
        finally:
            self._running = False
            for sink in self.record_sinks:  # the end of the stream: a sink that holds records back hands them on
                end = getattr(sink, "end", None)
                if end is not None:
                    end()
            for tr in [self._mgmt_current, *self._mgmt]:
                if tr is not None and not tr.future.done():
                    tr.future.set_exception(ManagementError("master stopped"))
            for sub in self._subscribers:
                sub._close()

    def _run_batch(self, k: int, t0: int, n_cycles: int | None, idle_syncs: list[bytes], plan) -> int:
        """Up to batch_cycles ordinary cycles from cycle k in one step, on a virtual clock: as many as end
        before anything else could run (another task, a timer), each one whose link (the virtual radio and every
        slave) plans it as ordinary: no management, nothing on air, no subscriber to hand records to. The same records
        and state as cycle by cycle (tests/test_batch_cycles.py, tests/test_stream_pins.py). Returns how many ran (0:
        run cycle k the ordinary way)."""
        clock, params = self.clock, self.params
        if self._subscribers:
            return 0
        want = self.batch_cycles if n_cycles is None else min(self.batch_cycles, n_cycles - k)
        if want < 2:
            return 0
        quiet = clock.quiet_until_ns()  # nothing else may run before this link time
        deadlines = t0 + params.cycle_starts_ns(k, want)
        until = deadlines + self._collect
        if deadlines[0] < clock.now_ns():
            return 0
        want = int(np.searchsorted(until, quiet, side="left"))  # cycles whose collect comes before anything else
        if want < 2:
            return 0
        deadlines, until = deadlines[:want], until[:want]
        # the syncs of cycles k .. k + want - 1, by slicing the ring of SEQ_MODULUS (not one index per cycle)
        frames = (idle_syncs[k % SEQ_MODULUS:] + idle_syncs * (want // SEQ_MODULUS + 1))[:want]
        planned = plan(frames, deadlines, until)
        if planned is None:
            return 0
        batch = self._assemble_batch(k, deadlines, planned, np.zeros(want, dtype=np.int64))
        if batch is None:
            return 0
        planned.commit()
        clock.jump_to(int(until[-1]))
        self._idle_before_next = True  # _next_mgmt_symbol with nothing queued
        self.lateness.add_repeated(0, want)  # a virtual clock is never late
        self.batched += want
        self._publish_batch(batch)
        return want

    def _room_for_group(self, t0: int, k: int, now: int) -> bool:
        """Whether a held group planned now (cycle k's wake-up, at ``now``) ends before the next cycle's wake-up (its
        deadline less the clock's spin) with HOLD_ROOM_MARGIN to spare, by the recent cost of a group: the second
        largest of the last ones measured (one preempted group does not postpone the next eight). True before any
        was measured."""
        costs = self._group_cost_ns
        if not costs:
            return True
        cost = sorted(costs)[-2] if len(costs) > 1 else costs[0]
        next_wake = t0 + self.params.cycle_start_ns(k + 1) - getattr(self.clock, "spin_ns", 0)
        return next_wake - now >= HOLD_ROOM_MARGIN * cost

    def _take_withheld(self, idle_syncs: list[bytes]) -> None:
        """The held cycles (see ``hold_cycles``), all ended: planned at once from their syncs' link times and published,
        or, where the medium does not plan them as ordinary, replayed one by one as the one-wake cycle runs them (each
        sync, then the cycle before's replies), and then none held for a while (``_hold_backoff``)."""
        held, self._withheld = self._withheld, []
        if not held:
            return
        link, collect = self.link, self._collect
        n = len(held)
        frames = [idle_syncs[k % SEQ_MODULUS] for k, _, _ in held]
        t_sync = np.fromiter((t for _, t, _ in held), dtype=np.int64, count=n)
        planned = link.plan_cycles(frames, t_sync, t_sync + collect)
        batch = None
        if planned is not None:
            batch = self._assemble_batch(held[0][0], t_sync, planned,
                                         np.fromiter((late for _, _, late in held), dtype=np.int64, count=n))
        if batch is not None:
            planned.commit()
            self.held_planned += n
            self._hold_backoff = 1
            self._publish_batch(batch)
            return
        self._hold_from = held[-1][0] + 1 + self._hold_backoff
        self._hold_backoff = min(2 * self._hold_backoff, HOLD_RETRY_CYCLES)
        before = None
        for cycle, frame in zip(held, frames):
            link.send(frame, cycle[1])
            if before is not None:
                self._publish(self._assemble(*before, link.receive(before[1] + collect)))
            before = cycle
        self._publish(self._assemble(*before, link.receive(before[1] + collect)))

    def _assemble_batch(self, k: int, t_sync: np.ndarray, planned, lateness: np.ndarray) -> RecordBatch | None:
        """``_assemble`` over a batch of planned cycles, their syncs sent at ``t_sync`` and ``lateness`` late: classify
        each reply by its first bit against the windows and decode it, vectorised. None where a cycle needs the
        general path (a reply outside the sample slots, two in one slot, a link latency to track)."""
        n = self.params.n_slaves
        start, byte = planned.reply_start, planned.reply_byte
        kk, m = start.shape
        status = np.full((kk, n), int(_MISSING), dtype=np.uint8)
        value = np.full((kk, n), 0xFFFF, dtype=np.int64)
        if m:
            if self._track_latency or self.link_latency_ns:
                return None
            off = start - t_sync[:, None]
            slot = (off - self._slot0 + self._slot_step // 2) // self._slot_step
            if int(slot.min()) < 0 or int(slot.max()) >= n:
                return None  # a stray or a management-slot frame: _assemble counts it
            if m > 1 and np.any(np.diff(np.sort(slot, axis=1), axis=1) == 0):
                return None  # two replies in one slot
            on_time = (self._win_lo[slot] <= off) & (off <= self._win_hi[slot])
            dec = self._dec_status[byte]
            ok = on_time & (dec != int(_CORRUPT))
            rows = np.arange(kk)[:, None]
            status[rows, slot] = np.where(on_time | (dec == int(_CORRUPT)), dec, int(_LATE))
            value[rows, slot] = np.where(ok, self._dec_value[byte], 0xFFFF)
        t_sample = t_sync + self._latch
        many = self.hip_angles_many
        hips = (many(t_sample) if many is not None else
                np.array([tuple(self.hip_angles(t)) for t in t_sample.tolist()], dtype=float).reshape(kk, -1))
        return RecordBatch(k, t_sample, lateness, status, value, hips)

    def _publish_batch(self, batch: RecordBatch) -> None:
        self.cycles += len(batch)
        n_status = len(STATUS_KEYS)
        for c, column in zip(self._counts, batch.status.T):
            for s, count in enumerate(np.bincount(column, minlength=n_status).tolist()):
                c[s] += count
        for sink in self.record_sinks:
            sink.batch(batch)
        hooks = self.on_record
        if hooks:
            for record in batch.records():
                for hook in hooks:
                    hook(record)
        if self._subscribers:  # held cycles (a virtual clock's batch has no subscribers): handed on a few a cycle
            self._for_subscribers.extend(batch.records())

    def _hand_on(self, n: int | None = None) -> None:
        """The next n (all: None) records of held groups to every subscriber."""
        queue, subscribers = self._for_subscribers, self._subscribers
        for _ in range(len(queue) if n is None else min(n, len(queue))):
            record = queue.popleft()
            for sub in subscribers:
                sub._put(record)

    def _assemble(self, k: int, t_sync: int, lateness: int, frames: list[RxFrame]) -> CycleRecord:
        n = self.params.n_slaves
        status = [_MISSING] * n
        value: list[int | None] = [None] * n
        mgmt_frame = None
        windows = self._windows
        track = self._track_latency
        shift = int(self.link_latency_ns)
        for f in frames:
            off = f.t_start_ns - t_sync - shift
            slot = (off - self._slot0 + self._slot_step // 2) // self._slot_step
            if slot < 0 or slot > n:
                self.stray_frames += 1
                continue
            lo, hi, _ = windows[slot]
            on_time = lo <= off <= hi
            if slot == n:
                if on_time:
                    mgmt_frame = f
                continue
            if status[slot] is not _MISSING:
                status[slot], value[slot] = _CORRUPT, None  # two replies in one slot: a babbler
                continue
            if self._single:
                decoded = self._decode_1.get(f.data)
            else:
                try:
                    decoded = decode_sample(f.data, self._bits)
                except ProtocolError:
                    decoded = None
            if decoded is None:
                status[slot] = _CORRUPT
            elif not on_time:
                status[slot] = _LATE
            else:
                status[slot], value[slot] = decoded
                if track:
                    # a round trip is never negative and, beyond the configured latency, never more than the
                    # allowance: clamping keeps the estimate from locking one slot off (replies carry no sender)
                    est = self.link_latency_ns + 0.1 * (off - windows[slot][2])
                    self.link_latency_ns = min(max(est, 0.0), self._allowance)
        self._on_mgmt_reply(k, mgmt_frame)
        t_sample = t_sync + self._latch
        return CycleRecord(k, t_sample, tuple(status), tuple(value), tuple(self.hip_angles(t_sample)), lateness)

    def _take_pending(self) -> None:
        """One wake-up per cycle: take and publish the previous cycle, whose replies all ended at its collect time."""
        pending, self._pending = self._pending, None
        if pending is not None:
            k, t_sync, lateness = pending
            self._publish(self._assemble(k, t_sync, lateness, self.link.receive(t_sync + self._collect)))

    def _flush_held(self, now, late=()) -> None:
        """Publish the held cycle (deferred mode) with the replies that came in late for it."""
        held, self._held = self._held, None
        if held is None:
            # replies for a cycle already published (after an overrun flushed it, or a peer stalled past a cycle):
            # outside every window of a cycle still open, so counted as stray rather than lost without a word
            self.stray_frames += len(late)
            return
        k, t_sync, lateness, frames = held
        if now is None:  # end of the run: whatever is still on its way
            late = [f for f in self.link.receive(1 << 62) if f.t_start_ns >= t_sync]
        self._publish(self._assemble(k, t_sync, lateness, frames + list(late)))

    def _publish_overrun(self, k: int, deadline: int, lateness: int) -> None:
        n = self.params.n_slaves
        t_sample = deadline + self._latch
        self._publish(
            CycleRecord(k, t_sample, (SampleStatus.OVERRUN,) * n, (None,) * n, tuple(self.hip_angles(t_sample)), lateness)
        )

    def _deliver(self, record: CycleRecord) -> None:
        if not self._for_subscribers:
            return super()._deliver(record)
        for sink in self.record_sinks:  # (the order of RecordSource._deliver) and behind the held records for subscribers
            sink.record(record)
        for hook in self.on_record:
            hook(record)
        self._for_subscribers.append(record)

    def _publish(self, record: CycleRecord) -> None:
        self.cycles += 1
        for c, s in zip(self._counts, record.status):  # int lists, not dicts: the per-cycle path
            c[s] += 1
        self._deliver(record)
