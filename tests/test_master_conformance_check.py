"""The master conformance suite's own checks can fail (legnet/conformance/test_master_conformance.py): fed captures of
a well-behaved master and of one that breaks SPEC 6.4, with and without cycles skipped for overruns (SPEC 8.1)."""
from __future__ import annotations

import pytest

from legnet.conformance.master_capture import MasterCapture
from legnet.conformance.test_master_conformance import test_management_requests_are_framed_and_wait_for_their_response as check_6_4
from protocol.frames import encode_sync
from protocol.mgmt import RESPONSE_LENGTH, Op, Reg, Request
from protocol.params import ProtocolParams

P = ProtocolParams(network_id=3)
REQUEST = Request(2, Op.READ, int(Reg.ADC_GAIN)).symbols(P.network_id)


def capture(plan: dict[int, int], n_cycles: int, skipped=()) -> MasterCapture:
    """Syncs on the cycle grid carrying ``plan[cycle]`` (IDLE elsewhere); ``skipped`` cycles send no sync."""
    cap = MasterCapture(P, n_cycles / 300.0)
    for k in range(n_cycles):
        if k not in skipped:
            cap.syncs.append((10**9 + P.cycle_start_ns(k), encode_sync(k % 64, plan.get(k), P.preamble_chars, P.network_id)))
    return cap


def requests_at(*starts: int) -> dict[int, int]:
    return {s + i: sym for s in starts for i, sym in enumerate(REQUEST)}


def run(cap) -> str:
    seen = []
    check_6_4(cap, lambda clause, detail="": seen.append(detail))
    return seen[0]


def test_requests_a_response_window_apart_pass():
    gap = len(REQUEST) + RESPONSE_LENGTH + 1  # the next request's leading IDLE comes after the window
    assert "2 requests, 0 framing" in run(capture(requests_at(2, 2 + gap), 60))


def test_a_request_inside_the_previous_response_window_fails():
    with pytest.raises(AssertionError, match="SPEC 6.4"):
        run(capture(requests_at(2, 2 + len(REQUEST) + 3), 60))


def test_skipped_cycles_neither_hide_nor_fake_an_overlap():
    """Overruns right after a request: counted in syncs the next request would look early, in cycles it is not; and a
    request cut by a skipped cycle is the master's retry, not a malformed request. Inside the window it still fails."""
    gap = len(REQUEST) + RESPONSE_LENGTH + 1
    end = 2 + len(REQUEST)
    assert "0 framing" in run(capture(requests_at(2, 2 + gap), 60, skipped={end, end + 1, end + 2}))
    assert "1 cut by skipped cycles" in run(capture(requests_at(2, 2 + gap), 60, skipped={4}))
    with pytest.raises(AssertionError, match="SPEC 6.4"):
        run(capture(requests_at(2, end + 3), 60, skipped={end}))
