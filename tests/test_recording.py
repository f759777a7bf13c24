"""Recording (MCAP), `legnet inspect`, `legnet timing`, and the emulator staying inside its own budget."""
import json
import os
import signal
import subprocess
import sys
import time

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.network import VirtualNetwork
from legnet.records.recording import MemoryRecorder, read_recording
from legnet.analysis.timing import analyse_timing
from protocol.budget import analyse
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

LEGNET = [sys.executable, "-m", "legnet"]


def legnet(*args, timeout=120):
    return subprocess.run(LEGNET + list(args), capture_output=True, text=True, timeout=timeout)


def test_record_inspect_and_read_back(tmp_path):
    f = tmp_path / "run.mcap"
    plain = json.loads(legnet("run", "--clock", "virtual", "--duration", "3", "--ber", "1e-3", "--json", "--quiet").stdout)
    out = legnet("run", "--clock", "virtual", "--duration", "3", "--ber", "1e-3", "--json", "--quiet", "--record", str(f))
    s = json.loads(out.stdout)
    assert s["stream_digest"] == plain["stream_digest"]  # recording does not change the run
    rec = read_recording(f)
    assert rec.complete and rec.error is None
    assert len(rec.cycles) == 900 and rec.seed == 0 and rec.metadata["protocol_version"] == "1.1"
    assert rec.config["protocol"]["cycle_hz"] == 300.0 and rec.config["link"]["ber"] == 1e-3
    assert len(rec.frames) == s["radio"]["frames"]
    sync = rec.frames[0]
    assert sync["sender"] == "master" and sync["direction"] == "master->slaves" and sync["data"].startswith("f0d8")
    assert sync["t_end_ns"] - sync["t_start_ns"] == 800_000 and sync["receivers"] == ["0", "1", "2", "3", "4", "5"]
    faulty = [fr for fr in rec.frames if fr["faults"]]
    assert faulty and all(x["fault"] in ("bit_errors", "collision", "collision+bit_errors") for fr in faulty for x in fr["faults"])
    # records read back are the records the master published: same digest
    import hashlib

    h = hashlib.sha256()
    for r in rec.records():
        h.update(r.canonical_bytes())
    assert h.hexdigest() == s["stream_digest"]
    info = json.loads(legnet("inspect", str(f), "--json").stdout)
    assert info["integrity"] == "complete" and info["channels"]["/legnet/frames"] == len(rec.frames)
    assert info["channels"]["/legnet/cycles"] == 900 and info["channels"]["/legnet/estimate/pose"] == 900
    assert abs(info["duration_s"] - 3.0) < 1e-6
    assert sum(info["per_slave"]["0"].values()) == 900


def test_truncated_and_garbage_files(tmp_path):
    f = tmp_path / "run.mcap"
    legnet("run", "--clock", "virtual", "--duration", "4", "--quiet", "--record", str(f))
    data = f.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    rec = read_recording(cut)
    assert not rec.complete and rec.error
    assert 300 < len(rec.cycles) < 1200
    assert [c["cycle"] for c in rec.cycles] == list(range(len(rec.cycles)))  # what was recovered is intact and in order
    out = legnet("inspect", str(cut))
    assert out.returncode == 3 and "truncated" in out.stdout and "recovered" in out.stdout
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(5000))
    out = legnet("inspect", str(junk))
    assert out.returncode == 2 and "not an MCAP file" in out.stderr and "Traceback" not in out.stderr
    out = legnet("inspect", str(tmp_path / "missing.mcap"))
    assert out.returncode == 2 and "not found" in out.stderr


def test_a_killed_recording_process_leaves_a_readable_file(tmp_path):
    """Done-when: a recording process killed mid-run leaves a file that inspect reads, reporting what was recovered."""
    f = tmp_path / "killed.mcap"
    proc = subprocess.Popen(LEGNET + ["run", "--record", str(f), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not f.exists() or f.stat().st_size < 200_000):
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    info = json.loads(legnet("inspect", str(f), "--json").stdout)
    assert info["integrity"] == "truncated"
    assert info["channels"]["/legnet/cycles"] > 50
    assert info["seed"] == 0 and info["config"]["protocol"]["n_slaves"] == 6


def test_timing_of_a_virtual_recording_with_drift_and_bit_errors(tmp_path):
    """`legnet timing` lists what the link did: drift beyond the tolerance puts frames outside windows, bit errors show."""
    cfg = tmp_path / "drift.toml"
    cfg.write_text("[slaves.unit.5]\nclock_ppm = 12000.0\n[link]\nber = 1e-3\n")
    f = tmp_path / "drift.mcap"
    legnet("run", "--clock", "virtual", "--duration", "2", "--quiet", "--config", str(cfg), "--record", str(f))
    out = legnet("timing", str(f), "--json")
    t = json.loads(out.stdout)
    assert out.returncode == 1 and t["verdict"] == "fail"
    assert t["violations"] and all(v["sender"] == "5" for v in t["violations"])
    assert t["link_faults"]["bit_errors"] > 0
    assert t["per_slot"]["slot 0"]["margin_ns"]["min"] == 15_000
    png = tmp_path / "timing.png"
    out = legnet("timing", str(f), "--plot", str(png))
    assert "outside their budgeted window" in out.stdout and png.read_bytes()[:4] == b"\x89PNG"


def test_timing_of_a_realtime_recording_has_no_slot_violations(tmp_path):
    """Done-when: a real-time recording shows no slot violations; syncs late beyond the slack are exactly the overruns."""
    f = tmp_path / "rt.mcap"
    out = legnet("run", "--duration", "2", "--json", "--quiet", "--record", str(f))
    s = json.loads(out.stdout)
    t = json.loads(legnet("timing", str(f), "--json").stdout)
    slot_violations = [v for v in t["violations"] if v["sender"] != "master"]
    assert slot_violations == []
    assert len(t["violations"]) >= s["overruns"]
    assert t["cycles"] == 600


def _run_recorded(params: dict, drift: dict, n_cycles: int):
    """A virtual run recorded in memory; the drifting slave is also asked management reads, so it uses the
    management slot, the last one and the one the drift tolerance is computed for (SPEC 5.5)."""
    import asyncio

    from legnet.master import ManagementError
    from protocol.mgmt import Reg

    cfg = from_dict({"run": {"clock": "virtual"}, "protocol": params,
                     "slaves": {"unit": {str(k): {"clock_ppm": v} for k, v in drift.items()}}})
    clock = VirtualClock()
    mem = MemoryRecorder()
    net = VirtualNetwork(cfg, clock, mem)

    async def main():
        async with asyncio.TaskGroup() as tg:
            tg.create_task(net.master.run(n_cycles, start_ns=net.epoch_ns))
            for address in drift:
                try:
                    await net.master.read_register(address, Reg.PROTOCOL_VERSION)
                except ManagementError:
                    pass

    clock.run(main)
    return cfg, net, mem


configs = st.fixed_dictionaries({
    "cycle_hz": st.sampled_from([50.0, 100.0, 200.0, 300.0, 333.0, 400.0, 500.0]),
    "n_slaves": st.integers(1, 10),
    "baud": st.sampled_from([19_200, 38_400, 50_000, 57_600, 100_000, 115_200]),
    "sample_bits": st.sampled_from([4, 6, 8, 12]),
})
# drift as a share of the tolerated drift: inside it, or beyond the point where even a jitter-free slave (the model's)
# leaves the window (the budget also reserves reply_jitter_us for real firmware: SPEC 5.5)
drift_shares = st.one_of(st.floats(-0.95, 0.95), st.floats(1.6, 3.0), st.floats(-3.0, -1.6))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configs, drift_shares, st.integers(0, 9))
@example({"cycle_hz": 400.0, "n_slaves": 2, "baud": 38400, "sample_bits": 8}, 0.0, 0)  # closes, fails only on jitter
def test_emulator_stays_inside_the_budget_it_is_given(params, drift_share, drifting):
    """Over random configurations, no recorded frame falls outside the window `budget` computed for it when
    the budget passes; configurations `budget` rejects show collisions or frames outside their windows when run."""
    p = ProtocolParams(**params)
    tol = CycleSchedule(p).tolerated_drift_ppm
    drift = {min(drifting, p.n_slaves - 1): max(-49_000.0, min(49_000.0, drift_share * tol))}  # config allows +-50000
    b = analyse(p, drift_ppm=max(abs(v) for v in drift.values()), required_margin=0.0)
    cfg, net, mem = _run_recorded(params, drift, 40)
    t = analyse_timing(cfg.to_dict(), mem.frame_messages, mem.cycle_messages)
    if abs(drift_share * tol) > 49_000 and b["verdict"] != "pass":
        return  # the cap brought the drift back inside what the budget tolerates: not a case to judge
    failed = {c["check"] for c in b["checks"] if not c["ok"]}
    # the virtual clock has no host timer jitter: a cycle the budget rejects only for that runs clean here
    if b["verdict"] == "pass" or failed == {"host timer jitter within slack"}:
        assert t["violations"] == [], t["violations"][:3]
        assert net.radio.collisions == 0
        assert all(c["ok"] == 40 for c in net.master.counters)
    elif not CycleSchedule(p).closes:
        assert net.radio.collisions > 0 or net.master.overruns > 0
    else:
        assert any(v["sender"] == str(next(iter(drift))) for v in t["violations"])
