"""Bounded statistics (legnet/stats.py): the same p50/p99/max as keeping every value, in fixed memory."""
import math
import random
from fractions import Fraction

import numpy as np
import pytest

from legnet.stats import N_BUCKETS, LatencyHistogram, bucket_bounds, bucket_index


def test_every_value_lands_in_a_bucket_that_contains_it_and_buckets_are_narrow():
    rng = random.Random(3)
    for v in [*range(0, 3000), *(rng.randrange(1 << 63) for _ in range(20000)), (1 << 63) - 1]:
        i = bucket_index(v)
        lo, hi = bucket_bounds(i)
        assert 0 <= i < N_BUCKETS and lo <= v < hi
        assert hi - lo <= max(1, lo / 128)  # relative width at most 1/128 (HDR precision of 2-3 digits)


@pytest.mark.parametrize("seed", [0, 1])
def test_percentiles_match_the_exact_order_statistics(seed):
    rng = np.random.default_rng(seed)
    values = np.concatenate([rng.lognormal(11, 1.5, 50_000), rng.integers(0, 300, 5_000)]).astype(np.int64)
    h = LatencyHistogram()
    for v in values.tolist():
        h.add(v)
    assert h.count == values.size and h.max == values.max() and h.min == values.min()
    ordered = np.sort(values)
    for q in (1, 50, 90, 99, 99.9):
        exact = float(ordered[math.ceil(Fraction(str(q)) * values.size / 100) - 1])  # nearest rank, exact arithmetic
        assert abs(h.percentile(q) - exact) <= 0.005 * exact + 0.5, q
    s = h.summary_us()
    assert s["max"] == values.max() / 1e3
    assert abs(s["p99"] - ordered[math.ceil(0.99 * values.size) - 1] / 1e3) <= 0.005 * s["p99"]


def test_memory_does_not_grow_with_the_number_of_values():
    h = LatencyHistogram()
    size = len(h.counts)
    for v in range(0, 10**9, 997):
        h.add(v)
    assert len(h.counts) == size == N_BUCKETS and h.count == len(range(0, 10**9, 997))


def test_an_interval_since_a_copy_holds_only_the_later_values():
    h = LatencyHistogram()
    for v in (5, 7, 100_000):
        h.add(v)
    before = h.copy()
    for v in (1000, 2000, 3000):
        h.add(v)
    d = h.since(before)
    assert d.count == 3 and d.percentile(50) == pytest.approx(2000, rel=0.005)
    assert d.min <= 1000 and d.max >= 3000 and d.max < 3000 * 1.01  # bucket bounds, not the older 100 us
    empty = LatencyHistogram()
    assert empty.percentile(99) == 0.0 and empty.summary_us() == {"p50": 0.0, "p99": 0.0, "max": 0.0}


def test_the_run_summaries_use_bounded_structures():
    """The master's lateness and the live pose's update time: one fixed histogram each, however many cycles."""
    from legnet.analysis.estimation import LivePose, virtual_calibration
    from legnet.clocks import VirtualClock
    from legnet.config import from_dict
    from legnet.network import run_virtual_network

    cfg = from_dict({"run": {"clock": "virtual"}})
    live = LivePose(virtual_calibration(cfg)[0], cfg.robot.hip_positions_m)
    net, summary = run_virtual_network(cfg, VirtualClock(), 300, consumers=[lambda n: live.attach(n)])
    for hist in (net.master.lateness, live.latency_ns):
        assert isinstance(hist, LatencyHistogram) and hist.count == 300 and len(hist.counts) == N_BUCKETS
    assert summary["lateness_us"] == net.master.lateness.summary_us()
    assert live.summary()["update_us"]["p99"] == live.latency_ns.percentile(99) / 1e3 > 0
