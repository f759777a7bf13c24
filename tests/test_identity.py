"""Network identity (protocol 1.1, SPEC 4.5, 5.9, 6.5): SEQ whitening, the CRC's initial value, the slave's lock."""
import random

import pytest

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import SlaveFirmware
from protocol.frames import decode_sync, encode_sync
from protocol.errors import ProtocolError
from protocol.identity import LOCK_SYNCS, foreign_continuations, seq_dewhitening, seq_whitening
from protocol.mgmt import BROADCAST, Mode, Op, Reg, Request, Response, Status, parse_request, parse_response
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule


class _Const:
    def strain_ue(self, t_ns):
        return 300.0


def _slave(network_id, address=0):
    p = ProtocolParams(network_id=network_id)
    return SlaveFirmware(address, p, _Const(), AdcModel(AdcParams(noise_ue_rms=0), 6, random.Random(0)))


def test_whitening_is_a_permutation_network_0_is_the_identity_and_the_spec_vector_holds():
    """SPEC 4.5: W is a permutation of 0..63; network 0 sends SEQ as is; the algorithm's output for network 1."""
    assert seq_whitening(0) == tuple(range(64))
    for n in (1, 2, 77, 4095):
        w = seq_whitening(n)
        assert sorted(w) == list(range(64)) and w != tuple(range(64))
        assert all(seq_dewhitening(n)[w[s]] == s for s in range(64))
    assert seq_whitening(1)[:10] == (26, 49, 34, 0, 20, 29, 59, 15, 33, 37)  # network 1: the first whitened SEQ values (SPEC 4.5)
    assert len({seq_whitening(n) for n in range(1, 200)}) == 199  # no two networks share a whitening
    with pytest.raises(ValueError):
        seq_whitening(4096)


def test_sync_round_trip_with_its_own_network_and_out_of_step_with_another():
    for seq in range(64):
        assert decode_sync(encode_sync(seq, 5, 1, 300), 1, 300).seq == seq
    foreign = [decode_sync(encode_sync(seq, None, 1, 300), 1, 301).seq for seq in range(64)]
    steps = sum((b - a) % 64 == 1 for a, b in zip(foreign, foreign[1:]))
    assert steps <= 4  # a foreign stream read with our whitening hardly ever counts up by one
    pairs = [foreign_continuations(a, b) for a in range(0, 4096, 131) for b in range(1, 4096, 257) if a != b]
    assert sum(pairs) / len(pairs) == pytest.approx(1.0, abs=0.35)  # about 1 in 64 per pair, as SPEC 5.9 says


def test_management_crc_starts_from_the_network_id():
    """SPEC 6.5: any message of another network fails the CRC; network 0 is protocol 1.0's CRC."""
    rng = random.Random(1)
    for _ in range(300):
        a, b = rng.randrange(4096), rng.randrange(4096)
        if a == b:
            continue
        req = Request(rng.randrange(16), Op.WRITE, rng.randrange(64), rng.randrange(65536))
        assert parse_request(req.symbols(a), a) == req
        with pytest.raises(ProtocolError):
            parse_request(req.symbols(a), b)
        resp = Response(3, Status.OK, Reg.MODE, 1)
        with pytest.raises(ProtocolError):
            parse_response(resp.symbols(a), b)


def _drive(slave, frames_by_cycle, period_ns, t0=10_000_000):
    """Feed (cycle index -> sync frame bytes) at the cycle grid; returns {cycle: transmissions}."""
    sch = CycleSchedule(slave.params)
    out = {}
    for k, frame in frames_by_cycle:
        out[k] = slave.receive(frame, t0 + round(k * period_ns) + sch.sync_end_ns)
    return out


@pytest.mark.parametrize("offset", [0.3, 0.7])
def test_slave_locks_on_its_network_and_ignores_a_foreign_master_and_its_broadcast(offset):
    """SPEC 5.9, 6.5, 9.4: LOCK_SYNCS in-step syncs lock; a foreign master's syncs are not answered, counted; its broadcast
    MODE=IDLE (well-framed, with its own CRC) changes nothing. Less than half a cycle after ours a foreign sync is
    always rejected; later in the cycle it passes the SEQ check with chance ~1/64 and then costs our next sync."""
    own, foreign = 17, 18
    s = _slave(own)
    p = s.params
    period = CycleSchedule(p).period_ns
    # acquiring: the first LOCK_SYNCS - 1 syncs are not answered, the next is
    got = _drive(s, [(k, encode_sync(k, None, 1, own)) for k in range(LOCK_SYNCS)], period)
    assert [bool(got[k]) for k in range(LOCK_SYNCS)] == [False] * (LOCK_SYNCS - 1) + [True]
    # a foreign master off our grid, broadcasting MODE=IDLE, interleaved with our master's syncs
    req = Request(BROADCAST, Op.WRITE, Reg.MODE, int(Mode.IDLE)).symbols(foreign)
    mgmt = [None] + req + [None] * 5
    feed = []
    for i, m in enumerate(mgmt * 8):
        k = LOCK_SYNCS + i
        feed.append((k, encode_sync(k, None, 1, own)))
        feed.append((k + offset, encode_sync(i, m, 1, foreign)))
    got = _drive(s, feed, period)
    own_answers = [bool(got[k]) for k, _ in feed if float(k).is_integer()]
    foreign_answers = [bool(got[k]) for k, _ in feed if not float(k).is_integer()]
    if offset < 0.5:
        assert all(own_answers) and not any(foreign_answers)
    else:
        assert sum(foreign_answers) <= 5 and sum(own_answers) >= len(own_answers) - 5
    assert s.registers[Reg.MODE] == Mode.RUN
    assert s.read_register(Reg.FOREIGN_SYNCS) == (Status.OK, len(feed) - sum(own_answers) - sum(foreign_answers))
    assert s.read_register(Reg.NETWORK_ID) == (Status.OK, own)


def test_foreign_master_alone_is_not_locked_on_and_its_writes_fail_the_crc():
    """A foreign master as the only one on the medium: the slave (acquiring all along) answers almost none of its
    syncs, and a unicast write it sends with its CRC is never executed."""
    s = _slave(5, address=2)
    period = CycleSchedule(s.params).period_ns
    req = Request(2, Op.WRITE, Reg.CAL_0, 1234).symbols(6)
    mgmt = ([None] + req) * 60
    got = _drive(s, [(k, encode_sync(k, m, 1, 6)) for k, m in enumerate(mgmt)], period)
    answered = sum(bool(v) for v in got.values())
    assert answered == 0  # no pair of network ids shares a lock window (below)
    assert s.registers[Reg.CAL_0] == 0 and s.counters["syncs"] == len(mgmt)


def test_no_pair_of_network_ids_lets_a_foreign_master_alone_lock_a_slave():
    """SPEC 5.9: a master alone on the medium locks a slave only if LOCK_SYNCS consecutive entries of its whitening
    (cyclically) are LOCK_SYNCS consecutive entries of the slave's; over all 4096 ids (every one of the 8,386,560
    pairs) no two tables share such a window. Before (three syncs, gaps allowed) 1.7 % of random pairs had one, and
    a pair that has one locks every 64 cycles."""
    from protocol.identity import lock_windows_shared

    assert lock_windows_shared() == []
    assert len(lock_windows_shared(length=3)) > 90_000  # the old window: tens of thousands of pairs


@pytest.mark.parametrize("own, foreign", [(2703, 2813), (5, 6), (0, 1), (4095, 0)])
def test_a_foreign_master_alone_gets_no_answer_in_any_phase_of_its_count(own, foreign):
    """Every starting SEQ of the foreign master, 64 x 64 cycles: not one answer (the issue's pair 2703/2813 had the
    foreign master collect 278 of 3000 samples per slot)."""
    s = _slave(own, address=1)
    period = CycleSchedule(s.params).period_ns
    got = _drive(s, [(k, encode_sync(k % 64, None, 1, foreign)) for k in range(64 * 64)], period)
    assert sum(bool(v) for v in got.values()) == 0 and s.counters["syncs"] == 64 * 64


def test_acquiring_a_stream_that_misses_a_cycle_starts_over():
    """SPEC 5.9: the lock takes LOCK_SYNCS syncs in consecutive cycles; one missing restarts the count."""
    s = _slave(9)
    period = CycleSchedule(s.params).period_ns
    ks = [k for k in range(2 * LOCK_SYNCS) if k != LOCK_SYNCS - 1]
    got = _drive(s, [(k, encode_sync(k, None, 1, 9)) for k in ks], period)
    assert [k for k in ks if got[k]] == [2 * LOCK_SYNCS - 1]


def _two_masters(foreign_id: int, n_cycles: int = 150):
    """Network A (network_id 1: master and six slaves) and a second master B with ``foreign_id`` and no slaves on one
    virtual medium; B's cycle grid 2.5 ms after A's (its syncs fall where A's slaves listen, clear of A's frames), B
    broadcasting MODE=IDLE and reading A's unit 2. Returns A's network and B's master."""
    import asyncio

    from legnet.clocks import VirtualClock
    from legnet.config import from_dict
    from legnet.links.base import VirtualRadioPort
    from legnet.master import ManagementError, Master
    from legnet.network import VirtualNetwork

    cfg = from_dict({"run": {"clock": "virtual"}, "protocol": {"network_id": 1}})
    clock = VirtualClock()
    net = VirtualNetwork(cfg, clock)
    b_params = ProtocolParams(network_id=foreign_id)
    rogue = Master(b_params, VirtualRadioPort(net.radio, node_id=101), clock)
    result = {}

    async def rogue_script():
        await rogue.write_register(BROADCAST, Reg.MODE, int(Mode.IDLE))
        try:
            result["read"] = (await rogue.read_register(2, Reg.CAL_0)).value
        except ManagementError:
            result["read"] = None

    async def main():
        async with asyncio.TaskGroup() as tg:
            tg.create_task(rogue.run(n_cycles, start_ns=net.epoch_ns + 2_500_000))
            tg.create_task(rogue_script())
            await net.run(n_cycles)

    clock.run(main)
    return net, rogue, result


def test_two_networks_on_one_medium_a_foreign_master_drives_nothing():
    """Before network identity, a second master on the slaves' medium got valid samples and one broadcast MODE=IDLE silenced
    every slave for good. With another network_id its syncs are ignored and counted (so its write is never taken; an
    acquiring slave would fail it on the CRC, test above), it gets no valid sample and no answer, and network A keeps
    every sample."""
    net, rogue, result = _two_masters(foreign_id=2)
    assert sum(c["ok"] for c in rogue.counters) == 0 and result["read"] is None
    assert all(c["ok"] == 150 for c in net.master.counters)
    for fw in net.slaves:
        assert fw.registers[Reg.MODE] == Mode.RUN
        assert fw.counters["foreign_syncs"] >= 140  # B's syncs (a few fall before A's slaves lock)
        assert fw.assembler.errors == 0  # B's request symbols came in syncs already refused: never even assembled

