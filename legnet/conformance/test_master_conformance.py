"""Master conformance (the mirror image): emulated slaves, one of them dead and one babbling late into its neighbour's
slot, face a master at ``--legnet-master URL`` and check its sync frames. Run while the master under test runs, e.g.
``legnet master --link tcp://127.0.0.1:5760`` and ``pytest --pyargs legnet.conformance --legnet-master
tcp-listen://127.0.0.1:5760``."""
from __future__ import annotations

import numpy as np
import pytest

from protocol.errors import ProtocolError
from protocol.frames import SEQ_MODULUS, decode_sync
from protocol.mgmt import BROADCAST, RESPONSE_LENGTH, RequestAssembler


@pytest.mark.legnet_clause("4.1")
def test_every_master_frame_is_a_well_formed_sync(legnet_master_capture, clause):
    """SPEC 4.1, 4.3: everything the master sends is a sync frame with a data SEQ and a data or IDLE MGMT."""
    cap = legnet_master_capture
    assert len(cap.syncs) > 100, f"SPEC 4.1: only {len(cap.syncs)} sync frames in {cap.seconds} s"
    bad = 0
    for _, data in cap.syncs:
        try:
            decode_sync(data, cap.params.preamble_chars, cap.params.network_id)
        except ProtocolError:
            bad += 1
    clause("4.1", detail=f"{len(cap.syncs)} syncs, {bad} malformed")
    assert bad == 0, f"SPEC 4.1: {bad} malformed sync frames"


@pytest.mark.legnet_clause("4.3")
def test_seq_counts_cycles(legnet_master_capture, clause):
    """SPEC 4.3: SEQ is the cycle index mod 64: consecutive syncs differ by the number of periods between them."""
    cap = legnet_master_capture
    period = cap.period_ns
    wrong = 0
    for (t0, d0), (t1, d1) in zip(cap.syncs, cap.syncs[1:]):
        s0, s1 = decode_sync(d0, cap.params.preamble_chars, cap.params.network_id).seq, decode_sync(d1, cap.params.preamble_chars, cap.params.network_id).seq
        if (s1 - s0) % SEQ_MODULUS != round((t1 - t0) / period) % SEQ_MODULUS:
            wrong += 1
    clause("4.3", detail=f"{wrong} SEQ steps disagree with the time between syncs")
    assert wrong == 0, f"SPEC 4.3: {wrong} SEQ steps disagree with the cycle count"


@pytest.mark.legnet_clause("5.1")
def test_syncs_keep_the_absolute_cycle_grid_despite_faulty_slaves(legnet_master_capture, clause):
    """SPEC 5.1, 8.1: sync starts stay on an absolute grid of 1/cycle_hz (rate within 200 ppm; jitter within the
    slack), while one slave is dead and another babbles into its neighbour's slot."""
    cap = legnet_master_capture
    t = np.array([ts for ts, _ in cap.syncs], dtype=np.float64)
    k = np.round((t - t[0]) / cap.period_ns)
    slope, intercept = np.polyfit(k, t, 1)
    resid = t - (slope * k + intercept)
    rate_ppm = (slope / cap.period_ns - 1) * 1e6
    p99 = float(np.percentile(np.abs(resid), 99))
    slack = cap.schedule.slack_ns
    clause("5.1", margin_us=(slack - p99) / 1e3, marginal=p99 > 0.2 * slack,
           detail=f"rate {rate_ppm:+.1f} ppm, jitter p99 {p99 / 1e3:.1f} us, max {np.abs(resid).max() / 1e3:.1f} us")
    assert abs(rate_ppm) < 200, f"SPEC 5.1: sync rate off by {rate_ppm:.0f} ppm"
    assert p99 < slack, f"SPEC 8.1: sync jitter p99 {p99 / 1e3:.0f} us exceeds the cycle's slack"


@pytest.mark.legnet_clause("6.3")
def test_management_requests_are_framed_and_wait_for_their_response(legnet_master_capture, clause):
    """SPEC 6.3, 6.4: requests are separated by IDLE and pass their CRC; after a request the master sends IDLE for
    the whole response window (a retry must not overlap the slave's answer)."""
    cap = legnet_master_capture
    asm = RequestAssembler(cap.params.network_id)
    mgmt = [decode_sync(data, cap.params.preamble_chars, cap.params.network_id).mgmt for _, data in cap.syncs]
    # windows are cycles, not syncs: a cycle the master skipped (an overrun, SPEC 8.1) sends no sync, and the slave
    # counts its response by time (SPEC 6.4); so each sync is placed on the cycle grid by its first bit
    period = float(cap.params.period)
    t0 = cap.syncs[0][0] if cap.syncs else 0
    cycle = [round((t - t0) / period) for t, _ in cap.syncs]
    sym_at = dict(zip(cycle, mgmt))
    requests, overlaps, cut = 0, 0, 0
    for i, sym in enumerate(mgmt):
        if i and cycle[i] - cycle[i - 1] > 1:  # skipped cycles: a slave loses the symbol there, as on a lost sync
            before = asm.errors
            asm.feed(RequestAssembler.LOST)
            cut += asm.errors - before  # a request cut by the master's own overrun: retried, not malformed
        r = asm.feed(sym)
        if r is not None:
            requests += 1
            if r.address != BROADCAST and any(sym_at.get(cycle[i] + j) is not None for j in range(1, RESPONSE_LENGTH + 1)):
                overlaps += 1
    if requests == 0:
        pytest.skip("the master sent no management requests: nothing to check (run it with --health-interval)")
    clause("6.3", detail=f"{requests} requests, {asm.errors - cut} framing or CRC errors, {cut} cut by skipped cycles, "
                         f"{overlaps} sent into a response")
    assert asm.errors - cut == 0, f"SPEC 6.3: {asm.errors - cut} malformed management requests"
    assert overlaps == 0, f"SPEC 6.4: {overlaps} requests followed by MGMT symbols inside their response window"
