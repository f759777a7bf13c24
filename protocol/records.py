"""CycleRecord: what the master delivers per cycle. Plain data, defined here so host/ consumes it without the runtime (SPEC 8.3)."""
from __future__ import annotations

import struct
from dataclasses import dataclass

from .frames import SampleStatus

_NO_VALUE = 0xFFFF


@dataclass(frozen=True, slots=True)
class CycleRecord:
    cycle: int  # cycle index k since the start of the run
    sample_time_ns: int  # the sampling instant (SYNC stop bit) on the master's link clock (SPEC 5.2)
    status: tuple[SampleStatus, ...]  # one per slave, by slot
    value: tuple[int | None, ...]  # ADC counts 0..2^bits-1 where status is OK, else None
    hip_angle_rad: tuple[float, ...]  # six hip angles from the motor side at sample_time_ns
    lateness_ns: int = 0  # how late the cycle's sync went out against its absolute deadline (SPEC 8.1)

    def canonical_bytes(self) -> bytes:
        """Canonical serialisation for the stream digest: little-endian, fixed layout, floats as IEEE-754 binary64."""
        n = len(self.status)
        return struct.pack(
            f"<qqq{n}B{n}H{len(self.hip_angle_rad)}d",
            self.cycle,
            self.sample_time_ns,
            self.lateness_ns,
            *self.status,
            *(_NO_VALUE if v is None else v for v in self.value),
            *self.hip_angle_rad,
        )

    def valid(self, slot: int) -> bool:
        return self.status[slot] == SampleStatus.OK
