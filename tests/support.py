"""Helpers several test modules share (imported by name: pytest puts tests/ on sys.path, as for fuzz_targets)."""
from legnet.clocks import RealtimeClock


def run_on_realtime_clock(coro_fn):
    """``coro_fn()`` run to its end on a fresh real-time clock, which is closed after, whatever happened."""
    clock = RealtimeClock()
    try:
        return clock.run(coro_fn)
    finally:
        clock.close()
