"""Protocol parameters: the paper's defaults, every one configurable (SPEC.md section 2)."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from fractions import Fraction

import numpy as np

from .coding import CHAR_BITS, DATA_BITS_PER_SYMBOL
from .identity import NETWORK_ID_MAX

MAX_SLAVES = 15  # 4-bit management address, 15 is broadcast (SPEC 6.2)
# Transmitter key-up (RX->TX) of the assumed radio: 12 us (SPEC 1.4; background.md#radio, TR1000). Larger than the 10 us a reply
# may be off in its window (guard/2 - reply_jitter), so a slave starts keying up this long before its slot (SPEC 5.3).
TX_KEYUP_US = 12.0
_AIRTIME_CACHE = 256  # frame lengths remembered per ProtocolParams (frames are a few characters; bounded whatever comes)


@dataclass(frozen=True)
class ProtocolParams:
    """Everything that fixes the cycle. Defaults are the LegNet paper's (seed section 2) and SPEC.md section 2."""

    baud: int = 50_000  # seed: 50 kbaud channel
    cycle_hz: float = 300.0  # seed: synchronous sampling at 300 Hz
    n_slaves: int = 6  # seed: six leg units
    sample_bits: int = 6  # seed: 6-bit resolution
    preamble_chars: int = 1  # 0xf0 training characters before SYNC (SPEC 4.1)
    turnaround_us: float = 60.0  # master TX->RX + slave RX->TX before slot 0 (SPEC 5.3; background.md#radio: RX->TX 12 us)
    slot_guard_us: float = 30.0  # idle after every reply: transmitter hand-over and clock drift (SPEC 5.4)
    reply_jitter_us: float = 5.0  # slave firmware reply-time jitter the guard must also absorb (SPEC 5.5)
    network_id: int = 0  # the network's identity: SEQ whitening and management CRC initial value (SPEC 4.5, 6.5)

    # (name, low, high) allowed ranges; checked by validate() and named in every error (SPEC 2)
    RANGES = {
        "baud": (1200, 1_000_000),
        "cycle_hz": (1.0, 5000.0),
        "n_slaves": (1, MAX_SLAVES),
        "sample_bits": (1, 12),
        "preamble_chars": (0, 8),
        "turnaround_us": (0.0, 10_000.0),
        "slot_guard_us": (0.0, 10_000.0),
        "reply_jitter_us": (0.0, 10_000.0),
        "network_id": (0, NETWORK_ID_MAX),
    }

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            lo, hi = self.RANGES[f.name]
            integral = isinstance(lo, int)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (integral and not float(value).is_integer()):
                raise ValueError(f"protocol.{f.name} = {value!r}: must be {'an integer' if integral else 'a number'} in {lo}..{hi}")
            if not (lo <= value <= hi) or (isinstance(value, float) and not math.isfinite(value)):
                raise ValueError(f"protocol.{f.name} = {value!r}: allowed range is {lo}..{hi}")
        if self.reply_jitter_us * 2 > self.slot_guard_us:
            raise ValueError(
                f"protocol.reply_jitter_us = {self.reply_jitter_us}: must be at most half of slot_guard_us ({self.slot_guard_us})"
            )

    # --- derived quantities, the single source for codec, schedule, link and budget ---
    @property
    def bit_ns(self) -> Fraction:
        return Fraction(10**9, self.baud)

    @property
    def reply_symbols(self) -> int:
        """Characters in one sample reply (SPEC 7.1): ceil(sample_bits / 6)."""
        return -(-self.sample_bits // DATA_BITS_PER_SYMBOL)

    @property
    def sync_chars(self) -> int:
        """Characters in the sync frame: preamble, SYNC, SEQ, MGMT (SPEC 4.1)."""
        return self.preamble_chars + 3

    def airtime_ns(self, n_chars: int) -> int:
        """Time on air of n_chars 8N1 characters, integer ns (rounded once, at the frame edge)."""
        try:
            return self.__dict__["_airtime"][n_chars]
        except KeyError:  # exact Fraction arithmetic, remembered: every frame on a real-time link asks
            table = self.__dict__.setdefault("_airtime", {})
            ns = round(n_chars * CHAR_BITS * self.bit_ns)
            if len(table) < _AIRTIME_CACHE:
                table[n_chars] = ns
            return ns

    @property
    def period(self) -> Fraction:
        """Cycle period in ns, exact."""
        return Fraction(10**9) / Fraction(self.cycle_hz).limit_denominator(10**6)

    def cycle_start_ns(self, k: int) -> int:
        """Start of cycle k relative to cycle 0, on an absolute grid: no accumulated rounding (SPEC 5.1)."""
        num, den = self._period_ratio
        return (k * num) // den

    def cycle_starts_ns(self, k0: int, n: int):
        """``cycle_start_ns(k)`` for k = k0 .. k0 + n - 1, as an int64 array (the master's batches)."""
        num, den = self._period_ratio
        if (k0 + n) * num >= 1 << 62:  # beyond int64: exact Python ints
            return np.array([(k * num) // den for k in range(k0, k0 + n)], dtype=np.int64)
        return (np.arange(k0, k0 + n, dtype=np.int64) * num) // den

    @property
    def _period_ratio(self) -> tuple[int, int]:
        try:
            return self.__dict__["_ratio"]
        except KeyError:
            p = self.period
            object.__setattr__(self, "_ratio", (p.numerator, p.denominator))
            return self.__dict__["_ratio"]
