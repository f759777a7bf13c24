"""The C master, C slave boards and one radio medium on one emulated time line (legnet/boards/avr_network.py)."""
from __future__ import annotations


import pytest

from legnet.links.radio import ChannelParams
from protocol.params import ProtocolParams
from protocol.records import SampleStatus

from processes import require_avr_tools

PARAMS = ProtocolParams()


@pytest.fixture(scope="module")
def builds():
    from legnet.boards import avr
    from legnet.boards.avr_master import build_master

    require_avr_tools()
    return build_master(), avr.build(), avr.build("wrong-slot")


def network(builds, n_cycles, planted: int | None = None, channel=ChannelParams(), seed=0):
    """Six C slaves (addresses 0..5, each ADC held at its own strain); ``planted``: that address runs the wrong-slot
    build (every reply one slot late, board.h LG_FAULT_WRONG_SLOT) in a process of its own."""
    from legnet.boards import avr
    from legnet.boards.avr_network import SlaveGroup, run_network

    master, slave, wrong = builds
    plain = [a for a in range(6) if a != planted]
    groups = [SlaveGroup(avr.LockstepHarness(slave, [avr.eeprom_image(a, True, 0) for a in plain]), plain)]
    if planted is not None:
        groups.append(SlaveGroup(avr.LockstepHarness(wrong, [avr.eeprom_image(planted, True, 0)]), [planted]))
    try:
        for g in groups:
            for i, a in enumerate(g.addresses):
                g.harness.strain(i, 0, avr.front_end_uv(240.0 + 96.0 * a))
        run = run_network(groups, n_cycles, PARAMS, channel=channel, seed=seed, build=master)
    finally:
        stats = [g.harness.close() for g in groups]
    assert all(s["late_inputs"] == 0 for s in stats) and run.master_stats["late_inputs"] == 0
    return run


def statuses(run):
    return {"".join("." if s is SampleStatus.OK else s.name[0] for s in r.status) for r in run.records}


def test_a_wrong_slot_slave_collides_with_its_neighbour_on_the_medium(builds):
    """Slave 2 answers in slot 3: on the medium its reply and slave 3's overlap, every receiver gets both lost, and
    the C master records slot 3 CORRUPT (and slot 2 MISSING) every cycle; without the plant every sample is OK."""
    clean = network(builds, 60)
    assert [r.cycle for r in clean.records] == list(range(60))
    assert statuses(clean) == {"......"}
    assert clean.medium["collisions"] == 0 and clean.undetected_errors == 0
    planted = network(builds, 60, planted=2)
    assert [r.cycle for r in planted.records] == list(range(60))
    assert statuses(planted) == {"..MC.."}
    m = planted.medium
    # one overlap a cycle (lead-in syncs have no replies), both replies lost, found in time at every receiver
    assert m["collisions"] >= 60 and m["collided_frames"] == 2 * m["collisions"] and m["late_overlaps"] == 0
    assert planted.undetected_errors == 0


def test_bit_errors_on_the_medium_are_caught_and_the_run_repeats_for_a_seed(builds):
    """BER 1e-3 on every receiver (syncs and replies): some samples lost, none wrong undetected; the same seed gives
    the same records, another seed others."""
    noisy = ChannelParams(ber=1e-3)
    a = network(builds, 150, channel=noisy, seed=3)
    b = network(builds, 150, channel=noisy, seed=3)
    assert a.medium["bit_errors"] > 0 and a.undetected_errors == 0
    assert [r.canonical_bytes() for r in a.records] == [r.canonical_bytes() for r in b.records]
    assert any(s is not SampleStatus.OK for r in a.records for s in r.status)
    c = network(builds, 150, channel=noisy, seed=4)
    assert [r.canonical_bytes() for r in a.records] != [r.canonical_bytes() for r in c.records]


def legnet(*args, timeout=300):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "legnet", *args], capture_output=True, text=True, timeout=timeout)


def test_legnet_run_firmware_avr_is_deterministic_and_its_recording_replays(builds, tmp_path):
    """`legnet run --firmware avr --clock virtual`: 0.5 s gives 150 cycles in order, nothing missing or corrupt at
    BER 0, the live pose fed; the same stream_digest twice, and recording it does not change it; the recording's
    cycles replay to that digest (the host's CycleRecords went to the recorder as read)."""
    import json

    f = tmp_path / "avr.mcap"
    args = ["run", "--firmware", "avr", "--clock", "virtual", "--duration", "0.5", "--json", "--quiet"]
    a = legnet(*args)
    assert a.returncode == 0, a.stderr
    s = json.loads(a.stdout)
    assert s["cycles"] == 150 and s["cycles_in_order"] and s["missing"] == 0 and s["corrupt"] == 0
    assert s["undetected_errors"] == 0 and s["radio"]["collisions"] == 0 and s["pose"]["estimates"] == 150
    b = legnet(*args, "--record", str(f))
    assert b.returncode == 0, b.stderr
    s2 = json.loads(b.stdout)
    assert s2["stream_digest"] == s["stream_digest"] and s2["recording"]["cycles"] == 150
    from legnet.records.recording import read_recording

    rec = read_recording(f)
    assert rec.complete and len(rec.frames) == s2["radio"]["frames"]
    assert rec.frames[0]["sender"] == "master" and sorted(rec.frames[0]["receivers"]) == [str(a) for a in range(6)]
    r = legnet("replay", str(f), "--fast", "--no-pose", "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["stream_digest"] == s["stream_digest"]


@pytest.mark.parametrize("extra, why", [
    (["--remote-slave", "0=tcp://127.0.0.1:1"], "--remote-slave is not supported"),
    (["--config", "{d}/net3.toml"], "compile-time constant"),
    (["--avr-step-us", "200"], "10..150 microseconds"),
])
def test_legnet_run_firmware_avr_refuses_what_it_cannot_run(extra, why, tmp_path):
    (tmp_path / "net3.toml").write_text("[protocol]\nnetwork_id = 3\n")
    extra = [x.format(d=tmp_path) for x in extra]
    out = legnet("run", "--firmware", "avr", "--clock", "virtual", "--duration", "0.1", "--json", *extra)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert out.stderr.strip().startswith("legnet: ") and why in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_the_truth_check_counts_an_ok_sample_that_was_not_sent():
    """The driver's undetected-error check (no emulator): a record OK with the value sent is right; OK with another
    value, or OK in a slot nobody sent in, is counted."""
    from legnet.boards.avr_network import LEAD_IN_SYNCS, _TruthCheck
    from protocol.coding import encode_data
    from protocol.records import CycleRecord
    from protocol.schedule import CycleSchedule

    check = _TruthCheck(PARAMS)
    slots = CycleSchedule(PARAMS).slots
    t_sync = 0
    for _ in range(LEAD_IN_SYNCS + 1):
        t_sync += 3_333_333
        check.master_frame(t_sync)
    check.slave_frame(t_sync + slots[0].start_ns, bytes([encode_data(17)]))
    check.slave_frame(t_sync + slots[1].start_ns, bytes([encode_data(18)]))
    ok, missing = SampleStatus.OK, SampleStatus.MISSING
    status = (ok, ok, ok) + (missing,) * 3
    check.record(CycleRecord(0, t_sync, status, (17, 19, 5, None, None, None), (0.0,) * 6))
    assert check.errors == 2  # slot 1 (19, not 18) and slot 2 (nothing sent)


def test_legnet_run_firmware_avr_on_the_real_time_clock_gives_the_virtual_runs_records(builds):
    """--clock realtime paces the same lock-step loop on the wall clock (never ahead of it): the records are the
    virtual run's (the same digest), and the live pose takes them from its subscription, every one."""
    import json

    outs = [legnet("run", "--firmware", "avr", "--clock", clock, "--duration", "0.2", "--json", "--quiet")
            for clock in ("realtime", "virtual")]
    assert all(o.returncode == 0 for o in outs), [o.stderr for o in outs]
    rt, virtual = (json.loads(o.stdout) for o in outs)
    assert rt["clock"] == "realtime" and rt["cycles"] == 60 and rt["missing"] == 0 and rt["corrupt"] == 0
    assert rt["stream_digest"] == virtual["stream_digest"] and rt["pose"]["estimates"] == 60
