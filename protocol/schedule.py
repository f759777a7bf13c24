"""The cycle schedule: when every frame of a cycle starts and ends, and the windows replies must hit (SPEC.md section 5).

All offsets are integer ns from the cycle start T_c (the first bit of the sync frame). This module is the only place the
timeline is computed: the slave model, the master, the virtual radio and the budget all read it from here.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from .params import ProtocolParams


@dataclass(frozen=True)
class SlotWindow:
    """One reply slot. ``start_ns`` is the nominal first bit; a reply whose first bit falls in
    [accept_from_ns, accept_until_ns] is on time (SPEC 5.4)."""

    index: int  # slot number; index == n_slaves is the management reply slot
    start_ns: int
    end_ns: int  # nominal last bit
    accept_from_ns: int
    accept_until_ns: int
    guard_end_ns: int  # end of the idle guard after this slot


@dataclass(frozen=True)
class CycleSchedule:
    params: ProtocolParams

    @cached_property
    def char_ns(self) -> int:
        return self.params.airtime_ns(1)

    @cached_property
    def sync_end_ns(self) -> int:
        return self.params.airtime_ns(self.params.sync_chars)

    @cached_property
    def latch_offset_ns(self) -> int:
        """The sampling instant: end of the SYNC character's stop bit (SPEC 5.2)."""
        return self.params.airtime_ns(self.params.preamble_chars + 1)

    @cached_property
    def guard_ns(self) -> int:
        return round(self.params.slot_guard_us * 1000)

    @cached_property
    def turnaround_ns(self) -> int:
        return round(self.params.turnaround_us * 1000)

    @cached_property
    def slots(self) -> tuple[SlotWindow, ...]:
        """n_slaves sample slots, then the management reply slot (SPEC 5.3, 6.4)."""
        p = self.params
        half = self.guard_ns // 2
        reply_ns = p.airtime_ns(p.reply_symbols)
        out = []
        t = self.sync_end_ns + self.turnaround_ns
        for i in range(p.n_slaves + 1):
            length = reply_ns if i < p.n_slaves else self.char_ns
            out.append(SlotWindow(i, t, t + length, t - half, t + half, t + length + self.guard_ns))
            t += length + self.guard_ns
        return tuple(out)

    @property
    def mgmt_slot(self) -> SlotWindow:
        return self.slots[-1]

    @cached_property
    def used_ns(self) -> int:
        """Airtime plus guards of one cycle: the end of the last guard."""
        return self.slots[-1].guard_end_ns

    @cached_property
    def period_ns(self) -> float:
        return float(self.params.period)

    @cached_property
    def slack_ns(self) -> float:
        return self.period_ns - self.used_ns

    @property
    def closes(self) -> bool:
        return self.slack_ns >= 0

    @cached_property
    def collect_ns(self) -> int:
        """When the master has everything of the cycle: the management slot's acceptance window has closed and its
        reply, if any, has ended (SPEC 8.2)."""
        m = self.mgmt_slot
        return m.accept_until_ns + (m.end_ns - m.start_ns)

    @cached_property
    def tolerated_drift_ppm(self) -> float:
        """Largest slave clock error that keeps every reply inside its window (SPEC 5.5).

        The slave times its slots from its own latch instant, so the error grows with the offset of the last reply start
        from the latch; half a guard minus the firmware's reply jitter is what it may use.
        """
        budget_ns = self.guard_ns / 2 - self.params.reply_jitter_us * 1000
        longest = self.mgmt_slot.start_ns - self.latch_offset_ns
        return max(0.0, budget_ns / longest * 1e6)

    def slot_for_start(self, offset_ns: int) -> int | None:
        """The slot whose acceptance window contains a reply starting at offset_ns, else None."""
        for w in self.slots:
            if w.accept_from_ns <= offset_ns <= w.accept_until_ns:
                return w.index
        return None
