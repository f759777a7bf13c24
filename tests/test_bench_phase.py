"""The bench board's virtual robot in phase with the master's hips: the board takes the master's cycle count from the
network, SEQ in every sync and the count above it in the master's cycle announcement (SPEC 6.10;
legnet/roles/slave_board.py NetworkPhase), so `legnet slaves` and `legnet master` started seconds apart give the pose
`legnet run` gives."""
import asyncio
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import VirtualNetwork
from legnet.roles.slave_board import NetworkPhase, SlaveBoard, first_cycle
from protocol.errors import ProtocolError
from protocol.mgmt import (BROADCAST, CYCLE_ANNOUNCE, VALID_REGISTERS, Op, Reg, Request, announced_cycle,
                           cycle_announcement, parse_request)
from protocol.params import ProtocolParams

from processes import free_port, wait_listening

LEGNET = [sys.executable, "-m", "legnet"]


def test_the_cycle_count_from_seq_lead_in_counting_and_a_late_join():
    p = ProtocolParams()
    air = p.airtime_ns(p.sync_chars)
    ph = NetworkPhase(p)
    t0 = 5_000_000_000  # the master's cycle 0 deadline in the board's link time
    end = lambda k: t0 + p.cycle_start_ns(k) + air  # noqa: E731  the sync of cycle k ends here
    assert ph.sync(62, end(-2)) == t0 and ph.cycle == -2 and not ph.joined_running  # the lead-in
    for k in (-1, 0, 1, 2, 5, 70, 200):  # syncs lost in between are counted from their spacing
        assert ph.sync(k % 64, end(k)) is None and ph.cycle == k
    assert ph.sync(7, end(201)) is None and ph.cycle == 199  # SEQ out of step (201 has SEQ 9): the nearest k with SEQ 7
    late = NetworkPhase(p)
    assert late.sync(40, end(1000)) is not None and late.cycle == 40 and late.joined_running  # known modulo 64 only
    assert [first_cycle(s) for s in (0, 47, 48, 62, 63)] == [0, 47, -16, -2, -1]  # a block's cycles -16..47
    fresh = NetworkPhase(p)
    assert fresh.sync(0, end(0)) == t0 and fresh.cycle == 0  # a master whose lead-in was skipped starts at SEQ 0
    assert fresh.sync(0, end(0) + int(2e9)) is not None  # a silence ends the stream: a new master is anchored anew


def _pose_stats(path):
    from legnet.records.recording import read_recording

    poses = read_recording(path).channels["/legnet/estimate/pose"]
    valid = [m for m in poses if m["valid"]]
    h = np.array([m["height_mm"] for m in valid])
    return {"valid": len(valid), "height_mm": float(np.median(h)) if valid else float("nan"),
            "roll_sd": float(np.std([m["roll_deg"] for m in valid])) if valid else float("nan"),
            "pitch_sd": float(np.std([m["pitch_deg"] for m in valid])) if valid else float("nan"),
            "double_pct": 100 * sum(m["support"] == "double" for m in poses) / len(poses)}


@pytest.fixture(scope="module")
def virtual_pose(tmp_path_factory):
    """The pose of `legnet run` on the virtual clock for the bench's 5 s, the reference of both orders (one run: the
    virtual clock gives the same records every time)."""
    virtual = tmp_path_factory.mktemp("virtual_run") / "run.mcap"
    r = subprocess.run(LEGNET + ["run", "--clock", "virtual", "--duration", "5", "--record", str(virtual), "--json",
                                 "--quiet"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return _pose_stats(virtual)


@pytest.mark.parametrize("first", ["slaves", "master"])
def test_slaves_and_master_started_seconds_apart_over_tcp_give_the_pose_of_a_virtual_run(tmp_path, first, virtual_pose):
    """Either process first, the other a second after it listens (the scenario, not a timed assertion); the listening side
    is the one started first. A master waits for its link to come up before its cycle 0."""
    port = free_port()
    bench = tmp_path / "bench.mcap"
    listen, connect = f"tcp-listen://127.0.0.1:{port}", f"tcp://127.0.0.1:{port}"
    board_cmd = LEGNET + ["slaves", "--link", listen if first == "slaves" else connect, "--duration", "0", "--json"]
    master_cmd = LEGNET + ["master", "--link", connect if first == "slaves" else listen, "--duration", "5", "--record",
                           str(bench), "--json", "--quiet"]
    procs = {}
    try:
        for role in (first, "master" if first == "slaves" else "slaves"):
            procs[role] = subprocess.Popen(board_cmd if role == "slaves" else master_cmd, stdout=subprocess.PIPE,
                                           stderr=subprocess.PIPE, text=True)
            if role == first:  # the other a second after the first listens (its start-up's length, whatever the load)
                wait_listening(procs[role], port)
                time.sleep(1.0)
        m_out, m_err = procs["master"].communicate(timeout=120)
        assert procs["master"].returncode == 0, m_err
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(2)
        out, err = procs["slaves"].communicate(timeout=60)
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    summary = json.loads(out)
    assert summary["phase"]["streams"] == 1, err
    # a board started first hears the stream begin; one connecting to a master already cycling joins it and takes
    # the count the master announces (SPEC 6.10); either way it ends knowing the count, not guessing it
    assert first == "master" or not summary["phase"]["joined_running"], err
    assert summary["phase"]["exact"] and summary["phase"]["announcements"] > 0, err
    b, v = _pose_stats(bench), virtual_pose
    assert b["valid"] > 0.4 * v["valid"], (b, v)
    assert abs(b["height_mm"] - v["height_mm"]) < 1.0, (b, v)
    assert abs(b["roll_sd"] - v["roll_sd"]) < 0.25 * v["roll_sd"] and abs(b["pitch_sd"] - v["pitch_sd"]) < 0.25 * v["pitch_sd"]
    assert b["double_pct"] > 0.5 * v["double_pct"] > 5, (b, v)


def test_the_cycle_announcement_round_trips_the_count_above_seq_and_is_no_slave_register():
    """SPEC 6.10: value = k >> 6 of the cycle that carries the first symbol; the receiver gets k back modulo 2^22, the
    one nearest its own count; it is a broadcast WRITE to a number no slave keeps."""
    for k in (0, 63, 64, 368, 1_000_003, (1 << 21) - 1):
        req = cycle_announcement(k)
        assert req.address == BROADCAST and req.op == Op.WRITE and req.register == CYCLE_ANNOUNCE
        assert parse_request(req.symbols(9), 9) == req  # seven symbols, CRC from the network id (SPEC 6.5)
        assert announced_cycle(req, k % 64, near=k % 64 - 16) == k  # a board that guessed k in -16..47
    assert announced_cycle(cycle_announcement((1 << 22) + 5), 5, near=(1 << 22) - 59) == (1 << 22) + 5  # past the wrap
    assert announced_cycle(Request(BROADCAST, Op.WRITE, Reg.MODE, 1), 3, near=3) is None  # any other request
    assert announced_cycle(Request(2, Op.WRITE, CYCLE_ANNOUNCE, 1), 3, near=3) is None  # not a broadcast
    assert CYCLE_ANNOUNCE not in VALID_REGISTERS
    with pytest.raises(ProtocolError):
        cycle_announcement(-1)


JOIN = 5 * 64 + 48  # the board first hears SEQ 48: taken as cycle -16 of its block, 5 * 64 + 64 cycles behind
N_CYCLES = 600


def _virtual(announce_at=None, board_from=None, on_anchor=None):
    """`legnet run --clock virtual`'s network; with ``board_from``, its slaves are a bench board's: their robot keeps
    its own time until the board (SlaveBoard._on_frame, fed every sync the master sends from cycle ``board_from`` on)
    moves it to the network's; with ``announce_at``, the master announces its cycle count from that cycle on."""
    cfg = from_dict({"run": {"clock": "virtual"}})
    clock = VirtualClock()
    net = VirtualNetwork(cfg, clock)
    p = cfg.protocol
    board = None
    if board_from is not None:
        net.master.batch_cycles = 0  # every sync through link.send, where the board hears it
        board = SlaveBoard(None, net.slaves, p)
        if on_anchor is not None:
            board.on_anchor.append(on_anchor)
        for fw in net.slaves:
            fw.strain.epoch_ns += int(7.7e9)  # a board started seconds apart: its robot's time is its own
        send = net.port.send
        air = p.airtime_ns(p.sync_chars)

        def tapped(data, t_start):
            if len(data) == p.sync_chars and t_start >= net.epoch_ns + p.cycle_start_ns(board_from):
                board._on_frame(data, t_start + air)
            return send(data, t_start)

        net.port.send = tapped
    records = []
    net.master.on_record.append(records.append)

    async def main():
        async with asyncio.TaskGroup() as tg:
            m = tg.create_task(net.master.run(N_CYCLES, start_ns=net.epoch_ns))
            if announce_at is not None:
                await clock.sleep_until(net.epoch_ns + p.cycle_start_ns(announce_at))
                await net.master.announce_cycle()
            await m

    clock.run(main)
    return net, board, [r.value for r in records]


def test_a_board_joining_at_the_worst_seq_takes_the_announced_count_and_latches_what_legnet_run_latches():
    """The flake's alignment on purpose, on the virtual clock: the board first hears the master at SEQ 48 and guesses
    its block wrong (its legs 384 cycles behind the hips, the old failure); the master's cycle announcement (SPEC
    6.10) moves them to the master's count, and from the cycle that carried it every sample is bit for bit the one
    `legnet run` latches, so the pose is `legnet run`'s. Without the announcement the legs stay out of phase."""
    _, _, reference = _virtual()
    anchors = []
    net, board, bench = _virtual(announce_at=JOIN + 2, board_from=JOIN, on_anchor=lambda *a: anchors.append(a))
    ph = board.phase
    assert ph.joined_running and ph.exact and ph.streams == 1 and ph.announcements == 1
    assert ph.moved_cycles == JOIN + 16 and ph.cycle == N_CYCLES - 1
    assert all(fw.strain.epoch_ns == net.epoch_ns for fw in net.slaves)
    assert all(fw.counters["rx_errors"] == 0 for fw in net.slaves) and all(c["ok"] == N_CYCLES for c in net.master.counters)
    # the announcement's seven symbols go out from the first cycle after an IDLE: by cycle JOIN + 2 + 8
    differ = [k for k in range(JOIN, N_CYCLES) if bench[k] != reference[k]]
    assert differ and differ[-1] < JOIN + 2 + 8 and len(differ) >= 5, differ
    assert bench[:JOIN] != reference[:JOIN]  # before the board heard anything: its own time
    assert anchors[-1] == (net.epoch_ns, True) and anchors[0][1] is False  # the guess, then the announced count
    _, unannounced, stale = _virtual(board_from=JOIN)
    assert not unannounced.phase.exact and unannounced.phase.cycle == N_CYCLES - 1 - JOIN - 16
    assert sum(stale[k] != reference[k] for k in range(JOIN, N_CYCLES)) > 0.8 * (N_CYCLES - JOIN)


def test_slave_models_ignore_the_cycle_announcement():
    """SPEC 6.10, 6.7: every slave takes the broadcast as a write to a register it does not have: no answer, no
    register or counter changed, no sample lost."""
    net, _, values = _virtual(announce_at=100)
    _, _, reference = _virtual()
    assert values == reference
    fresh = VirtualNetwork(from_dict({"run": {"clock": "virtual"}}), VirtualClock())
    for fw, new in zip(net.slaves, fresh.slaves):
        assert fw.assembler.errors == 0 and fw.counters["mgmt_requests"] == 1
        assert {r: fw.read_register(r) for r in range(0x20) if r != Reg.STATUS} == \
               {r: new.read_register(r) for r in range(0x20) if r != Reg.STATUS} | {Reg.SYNCS_MISSED: fw.read_register(Reg.SYNCS_MISSED)}


def test_a_skipped_cycle_restarts_a_request_but_not_the_announcement():
    """An overrun (a skipped cycle, SPEC 8.1) mid-request makes every slave abort it (SPEC 6.3): a broadcast has no
    answer to miss, so the master sends it again whole, after an IDLE. The cycle announcement, which no slave takes,
    goes on with its next symbol, its value the count of its HDR's cycle (SPEC 6.10), and a board assembles it across
    the gap."""
    clock = VirtualClock()
    m = VirtualNetwork(from_dict({"run": {"clock": "virtual"}}), clock).master

    async def main():
        task = asyncio.ensure_future(m.write_register(BROADCAST, Reg.MODE, 1))
        await asyncio.sleep(0)
        first = [m._next_mgmt_symbol(k) for k in (56, 57, 58)]  # IDLE, HDR, REG
        m._cut_request()  # cycle 59 skipped
        again = [m._next_mgmt_symbol(k) for k in range(60, 68)]  # IDLE, then all seven
        m._on_mgmt_reply(68, None)
        await task
        task = asyncio.ensure_future(m.announce_cycle())
        await asyncio.sleep(0)
        ann = [m._next_mgmt_symbol(k) for k in (69, 70, 71)]  # IDLE, HDR in cycle 70, REG
        m._cut_request()  # cycle 72 skipped
        ann += [m._next_mgmt_symbol(k) for k in range(73, 78)]  # the other five
        m._on_mgmt_reply(78, None)
        await task
        return first, again, ann

    first, again, ann = clock.run(main)
    mode = Request(BROADCAST, Op.WRITE, Reg.MODE, 1).symbols()
    assert first == [None] + mode[:2] and again == [None] + mode
    assert ann == [None] + cycle_announcement(70).symbols() and cycle_announcement(70).value == 1
    p = ProtocolParams()
    ph = NetworkPhase(p)
    t0, air = 10**9, p.airtime_ns(p.sync_chars)
    end = lambda k: t0 + p.cycle_start_ns(k) + air  # noqa: E731
    for k in range(60, 70):
        ph.sync(k % 64, end(k))  # joined at SEQ 60: taken as cycle -4
    for k, sym in zip((70, 71, 73, 74, 75, 76, 77), ann[1:]):
        epoch = ph.sync(k % 64, end(k), sym)
    assert ph.announcements == 1 and ph.cycle == 77 and epoch == t0  # moved by one block, to the master's cycle 0


def test_the_body_units_imu_starts_on_an_exact_count_or_a_guess_that_stood():
    """legnet/imulink.py ImuServer.anchor: a guessed count (a board that joined a running master) holds the samples
    back until the announcement makes it exact, so the IMU's world time is the legs'; a master that never announces
    leaves the guess, taken after GUESS_WAIT_S; a later anchor (a restarted master) does not move the IMU."""
    from types import SimpleNamespace

    from legnet.imulink import ImuServer

    now = [0]
    srv = SimpleNamespace(epoch_ns=None, _guess=None, imu=SimpleNamespace(epoch_ns=0), log=None,
                          clock=SimpleNamespace(now_ns=lambda: now[0]))
    ImuServer.anchor(srv, 1000, exact=False)
    assert srv.epoch_ns is None and srv._guess == (1000, 0)
    ImuServer.anchor(srv, 5000, exact=True)
    assert srv.epoch_ns == srv.imu.epoch_ns == 5000
    ImuServer.anchor(srv, 9000, exact=True)
    assert srv.epoch_ns == 5000
