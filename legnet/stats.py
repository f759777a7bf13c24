"""Bounded statistics for long runs: a log-linear histogram of integer durations (HDR-histogram style).

A robot runs for hours, so nothing may grow per cycle. ``LatencyHistogram`` keeps counts in a fixed number of
buckets: values below 2**SUB_BITS exactly, larger ones in buckets of relative width at most 2**-(SUB_BITS-1) (0.8 % with
SUB_BITS = 8), the scheme of Gil Tene's HdrHistogram. Percentiles come from the buckets (the bucket's midpoint, so within
0.4 % of the exact order statistic), the minimum and maximum are exact. Memory: 7,296 counters whatever the run length.
"""
from __future__ import annotations

import math

SUB_BITS = 8  # values < 256 are exact; above, 128 buckets per power of two
_HALF = 1 << (SUB_BITS - 1)
_EXACT = 1 << SUB_BITS
MAX_VALUE = (1 << 63) - 1
N_BUCKETS = _HALF * (MAX_VALUE.bit_length() - SUB_BITS + 1) + _HALF  # 7,296


def bucket_index(value: int) -> int:
    """The bucket of a non-negative value: ``value`` itself below 256, else 128 * e + (value >> e) with e the shift
    that leaves 8 significant bits."""
    if value < _EXACT:
        return value
    e = value.bit_length() - SUB_BITS
    return _HALF * e + (value >> e)


def bucket_bounds(index: int) -> tuple[int, int]:
    """[low, high) of the values that land in bucket ``index``."""
    if index < _EXACT:
        return index, index + 1
    e, m = divmod(index - _HALF, _HALF)  # index = 128 * e + m' with m' = m + 128 in [128, 256)
    m += _HALF
    return m << e, (m + 1) << e


class LatencyHistogram:
    """Counts of integer values (nanoseconds) in fixed log-linear buckets; negative values count as 0 (the minimum
    stays exact). ``add`` is the per-cycle hot path: one bit_length, one shift, one list increment."""

    __slots__ = ("counts", "count", "min", "max", "total")

    def __init__(self):
        self.counts = [0] * N_BUCKETS
        self.count = 0
        self.min: int | None = None
        self.max: int | None = None
        self.total = 0

    def add(self, value: int) -> None:
        self.add_repeated(value, 1)

    def add_repeated(self, value: int, n: int) -> None:
        """``add(value)`` n times, in one step (a batch of cycles with the same lateness)."""
        if n <= 0:
            return
        v = int(value)
        if self.count == 0:
            self.min = self.max = v
        elif v > self.max:
            self.max = v
        elif v < self.min:
            self.min = v
        self.count += n
        self.total += v * n
        self.counts[bucket_index(min(max(v, 0), MAX_VALUE))] += n

    def __len__(self) -> int:
        return self.count

    def copy(self) -> "LatencyHistogram":
        h = LatencyHistogram()
        h.counts = list(self.counts)
        h.count, h.min, h.max, h.total = self.count, self.min, self.max, self.total
        return h

    def since(self, earlier: "LatencyHistogram") -> "LatencyHistogram":
        """The values added after ``earlier`` (a copy of this histogram taken before): a status interval's figures.
        Its minimum and maximum are the bounds of the lowest and highest occupied buckets (exact for values < 256)."""
        h = LatencyHistogram()
        h.counts = [a - b for a, b in zip(self.counts, earlier.counts)]
        h.count = self.count - earlier.count
        h.total = self.total - earlier.total
        occupied = [i for i, c in enumerate(h.counts) if c]
        if occupied:
            h.min = max(bucket_bounds(occupied[0])[0], self.min)
            h.max = min(bucket_bounds(occupied[-1])[1] - 1, self.max)
        return h

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100) by nearest rank, as its bucket's midpoint clamped to the exact min and max;
        0.0 for an empty histogram."""
        if self.count == 0:
            return 0.0
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"percentile {q}: must be 0..100")
        rank = max(1, math.ceil(round(q * self.count / 100, 9)))  # nearest rank; round off float noise (99.9 % of 55000)
        seen = 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen >= rank:
                lo, hi = bucket_bounds(i)
                mid = lo if hi - lo == 1 else (lo + hi - 1) / 2
                return float(min(max(mid, self.min), self.max))
        return float(self.max)

    def mean(self) -> float:
        return self.total / self.count if self.count else 0.0

    def summary_us(self) -> dict:
        """p50, p99 and max in microseconds (the run summaries' ``lateness_us`` and ``update_us``)."""
        return {"p50": self.percentile(50) / 1e3, "p99": self.percentile(99) / 1e3,
                "max": (self.max or 0) / 1e3 if self.count else 0.0}
