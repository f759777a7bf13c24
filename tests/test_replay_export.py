"""Replay through the estimators, export to CSV/Parquet, Foxglove channels and wall-clock, ordered log times."""
import csv
import json
import subprocess
import sys
import time

import pytest

from legnet.records.recording import Recorder, read_recording
from protocol.frames import SampleStatus
from protocol.records import CycleRecord

LEGNET = [sys.executable, "-m", "legnet"]


def legnet(*args, timeout=120):
    return subprocess.run(LEGNET + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def recorded(recorded_run):
    """tests/conftest.py: a 2 s virtual run with bit errors, recorded, and its JSON summary."""
    return recorded_run


def test_replay_gives_the_live_runs_estimates(recorded):
    f, live = recorded
    out = legnet("replay", str(f), "--fast", "--json")
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["source"] == "cycles" and rep["cycles"] == live["cycles"] == 600
    assert rep["stream_digest"] == live["stream_digest"]
    assert rep["pose"]["estimate_digest"] == live["pose"]["estimate_digest"]
    assert rep["pose"]["valid"] == live["pose"]["valid"] > 0 and rep["pose"]["calibration"] == "recording"
    assert rep["slaves"] == live["slaves"]


def test_replay_rebuilds_cycles_from_frames_as_a_bridge_records_them(recorded, tmp_path):
    """A bridge recording has frames only: the master's classifier rebuilds the same statuses and values."""
    from legnet.records.replay import recorded_records, recording_config

    f, live = recorded
    rec = read_recording(f)
    bridge = tmp_path / "bridge.mcap"
    w = Recorder(bridge, config={**rec.config, "link_url": "tcp://a"}, seed=0)  # `legnet master` adds link_url
    for fr in rec.frames:  # as `legnet bridge` records: the sender is the link URL; it knows no receivers
        data = bytes.fromhex(fr["data"])
        heard = [x for x in fr["faults"] if x["node"] == "master"]
        if fr["sender"] != "master" and "master" not in fr["receivers"]:
            continue  # the master never heard it: a bridge at the master's side would not have either
        if heard:
            data = bytes.fromhex(heard[0]["received"])
        w.frame("tcp://a" if fr["sender"] == "master" else "tcp://b", fr["t_start_ns"], fr["t_end_ns"], data, [], [])
    w.close()
    brec = read_recording(bridge)
    assert not brec.cycles
    rebuilt, source = recorded_records(brec, recording_config(brec))
    assert source == "frames" and len(rebuilt) == len(rec.cycles)
    original = rec.records()
    assert [r.status for r in rebuilt] == [r.status for r in original]
    assert [r.value for r in rebuilt] == [r.value for r in original]
    assert any(s is not SampleStatus.OK for r in original for s in r.status)  # the faults were there to rebuild
    out = legnet("replay", str(bridge), "--fast", "--json", "--no-pose")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["source"] == "frames"


def test_log_times_are_wall_clock_and_monotonic_per_channel(recorded):
    f, _ = recorded
    rec = read_recording(f, keep_log_times=True)
    now = time.time_ns()
    for topic, times in rec.log_times.items():
        assert all(a <= b for a, b in zip(times, times[1:])), topic
        assert abs(times[0] - now) < 3600 * 10**9, topic  # today, not "1970 + uptime"
    first = rec.cycles[0]
    assert rec.log_times["/legnet/cycles"][0] == first["sample_time_ns"] + rec.wall_offset_ns


def test_late_frames_are_put_in_order():
    """A master on a timed link records the next sync before the late replies of the cycle it is about to publish
    (the 159-of-8501 frames out of order of a TCP master recording): the file holds them in link-time order."""
    import tempfile
    from pathlib import Path

    path = Path(tempfile.mkdtemp()) / "late.mcap"
    w = Recorder(path, config={}, seed=0, wall_offset=10**18)
    period = 3_333_333
    for k in range(50):
        t = k * period
        w.frame("master", t + period, t + period + 800_000, b"\x55\xd8\x00\x00")  # sync k+1 goes out first ...
        w.frame("slave", t + 1_000_000, t + 1_200_000, b"\x11")  # ... then cycle k's late reply arrives
        w.cycle(CycleRecord(k, t + 800_000, (SampleStatus.OK,), (1,), (0.0,) * 6))
    w.frame("slave", 0, 1, b"\x22")  # a straggler far behind what was written
    w.close()
    rec = read_recording(path, keep_log_times=True)
    times = rec.log_times["/legnet/frames"]
    assert len(times) == 101 and all(a <= b for a, b in zip(times, times[1:]))
    ends = [fr["t_end_ns"] for fr in rec.frames if fr["data"] != "22"]
    assert ends == sorted(ends)
    straggler = [i for i, fr in enumerate(rec.frames) if fr["data"] == "22"]
    assert len(straggler) == 1 and straggler[0] > 0  # kept, at the last time written before it
    assert times[straggler[0]] == times[straggler[0] - 1]


def test_foxglove_channels_in_a_recording(recorded):
    f, live = recorded
    rec = read_recording(f)
    assert rec.counts["/legnet/estimate/pose"] == rec.counts["/legnet/estimate/legs"] == rec.counts["/legnet/link"] == 600
    assert rec.counts["/legnet/scene"] == 60  # every 10th cycle
    valid_scene_cycles = sum(1 for m in rec.channels["/legnet/estimate/pose"] if m["valid"] and m["cycle"] % 10 == 0)
    assert rec.counts["/tf"] == rec.counts["/legnet/pose"] == valid_scene_cycles > 0
    from mcap.reader import make_reader

    with open(f, "rb") as fh:
        summary = make_reader(fh).get_summary()
    by_topic = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding, c.message_encoding)
                for c in summary.channels.values()}
    assert by_topic["/tf"] == ("foxglove.FrameTransforms", "protobuf", "protobuf")
    assert by_topic["/legnet/pose"] == ("foxglove.PoseInFrame", "protobuf", "protobuf")
    assert by_topic["/legnet/scene"] == ("foxglove.SceneUpdate", "protobuf", "protobuf")
    assert by_topic["/legnet/link"] == ("legnet.LinkQuality", "jsonschema", "json")
    legs = rec.channels["/legnet/estimate/legs"]
    pose = rec.channels["/legnet/estimate/pose"]
    for m, p in zip(legs, pose):
        if p["support"] == "tripod_a":
            assert m["state"] == ["stance", "swing"] * 3
    link = rec.channels["/legnet/link"]
    bad = [i for i, c in enumerate(rec.cycles) if c["status"][0] != "ok"]
    assert bad and link[-1]["ok_pct"][0] < 100.0 or not bad


def test_export_csv_and_parquet(recorded, tmp_path, capsys):
    f, _ = recorded
    rec = read_recording(f)
    from legnet.cli.main import main

    assert main(["export", str(f), "--to", "csv", "--out", str(tmp_path / "cycles.csv"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["written"]["/legnet/cycles"]["rows"] == 600
    with open(tmp_path / "cycles.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 600
    for row, c in zip(rows, rec.cycles):
        assert int(row["cycle"]) == c["cycle"] and int(row["sample_time_ns"]) == c["sample_time_ns"]
        assert [row[f"status_slot{i}"] for i in range(6)] == c["status"]
        assert [None if row[f"counts_slot{i}"] == "" else int(row[f"counts_slot{i}"]) for i in range(6)] == c["value"]
        assert int(row["wall_time_ns"]) == c["sample_time_ns"] + rec.wall_offset_ns
    pq = pytest.importorskip("pyarrow.parquet")
    assert main(["export", str(f), "--to", "parquet", "--out", str(tmp_path / "all"), "--channels", "cycles", "pose",
                 "legs", "link", "frames"]) == 0
    legs = pq.read_table(tmp_path / "all" / "legs.parquet").to_pydict()
    assert legs["length_mm_leg2"] == [m["length_mm"][2] for m in rec.channels["/legnet/estimate/legs"]]
    assert legs["toe_z_m_leg5"][0] == rec.channels["/legnet/estimate/legs"][0]["toe_body_m"][5][2]
    frames = pq.read_table(tmp_path / "all" / "frames.parquet")
    assert frames.num_rows == len(rec.frames)
    # bad requests: one line, exit 2, nothing written
    for bad in (["--channels", "nosuch"], ["--out", str(tmp_path / "missing" / "x.csv")]):
        capsys.readouterr()
        assert main(["export", str(f), "--to", "csv", "--out", str(tmp_path / "x.csv"), *bad]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "x.csv").exists()


def test_parquet_streams_in_row_groups_and_equals_the_whole_table(recorded, tmp_path, capsys, monkeypatch):
    """`export --to parquet` writes a row group per PARQUET_GROUP_CELLS cells as it reads (ParquetWriter, the
    schema from the first pass); the tables equal those built from the whole recording in memory (records/export.py:
    export), types included."""
    pq = pytest.importorskip("pyarrow.parquet")
    from legnet.cli.main import main
    from legnet.records import export as ex

    f, _ = recorded
    monkeypatch.setattr(ex, "PARQUET_GROUP_CELLS", 5000)
    channels = ["cycles", "frames", "pose", "legs", "link", "truth"]
    assert main(["export", str(f), "--to", "parquet", "--out", str(tmp_path / "s"), "--channels", *channels]) == 0
    whole = ex.export(read_recording(f), "parquet", tmp_path / "w", channels)
    for topic, w in whole.items():
        streamed = pq.ParquetFile(w["path"].replace(str(tmp_path / "w"), str(tmp_path / "s")))
        per_group = 5000 // w["columns"]
        assert w["rows"] > per_group and streamed.num_row_groups == -(-w["rows"] // per_group), topic
        assert streamed.read().equals(pq.read_table(w["path"])), topic


def test_the_foxglove_layout_names_only_channels_a_recording_has(recorded, tmp_path):
    import re

    f, _ = recorded
    rec = read_recording(f)
    from legnet.cli.main import main

    assert main(["export", str(f), "--layout", str(tmp_path / "layout.json")]) == 0
    layout = json.loads((tmp_path / "layout.json").read_text())
    text = json.dumps(layout["configById"])
    topics = set(re.findall(r'"(/[a-z_/]+)[.\[]', text)) | set(layout["configById"]["3D!legnet"]["topics"])
    assert {"/legnet/scene", "/legnet/estimate/pose", "/legnet/link", "/legnet/estimate/legs"} <= topics
    assert all(rec.counts.get(t, 0) > 0 for t in topics), topics - {t for t, n in rec.counts.items() if n}
    fields = set(re.findall(r'"/legnet/estimate/pose\.([a-z_]+)"', text))
    assert fields and fields <= set(rec.channels["/legnet/estimate/pose"][0])


def test_plot_figures_from_a_recording(recorded, tmp_path, capsys):
    import numpy as np

    from legnet.analysis import figures
    from legnet.cli.main import main
    from legnet.records.replay import recording_config

    f, _ = recorded
    out = tmp_path / "pose.png"
    assert main(["plot", str(f), "--figure", "pose", "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["figure"] == "pose" and info["estimates"] == "recorded estimates" and info["truth"] == "recorded truth"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    rec = read_recording(f)
    cfg = recording_config(rec)
    est, est_source = figures.estimates(rec, cfg, None)
    tru, tru_source = figures.truth(rec, cfg, est)
    assert est_source == "recorded estimates" and tru_source == "recorded truth"
    # a recording without its truth channel: the kinematic robot's truth at the reconstructed instants, the same
    rec.channels.pop("/legnet/truth/state")
    own, own_source = figures.truth(rec, cfg, est)
    assert own_source == "virtual robot"
    assert np.allclose(own.leg_length_m, tru.leg_length_m, atol=1e-9)
    assert np.allclose(own.rpy_rad[:, 1], tru.rpy_rad[:, 1], atol=1e-8)
    figures.leg_states_figure(est, tru, str(tmp_path / "legs.png"), "t", tru_source)
    figures.link_figure(rec, cfg, str(tmp_path / "link.png"), "t")
    assert all((tmp_path / n).stat().st_size > 10_000 for n in ("legs.png", "link.png"))
    # the truth drawn under the estimate is the robot's at the same instants: a sampling-instant error of one latch
    # offset (1.4 ms) doubles the leg-length residual
    err = est.length_m - tru.leg_length_m
    assert np.sqrt(np.nanmean(err * err)) < 0.13e-3
    # without recorded estimates the estimator runs over the records: the same numbers as the live run's
    from legnet.cli.replay import calibration_for

    bare = read_recording(f)
    bare.channels.clear()
    batch, batch_source = figures.estimates(bare, cfg, calibration_for(bare, cfg)[0])
    assert batch_source == "estimator run over the records"
    assert np.array_equal(batch.cycle, est.cycle)
    assert np.allclose(batch.length_m, est.length_m, atol=2e-7, equal_nan=True)
    assert main(["plot", str(f), "--figure", "pose", "--out", str(tmp_path / "no" / "x.png")]) == 2


def test_the_parser_imports_no_heavy_library():
    """Every verb pays for what the parser imports: matplotlib, textual, pyarrow and foxglove load only when used."""
    code = ("import sys; from legnet.cli.main import build_parser; build_parser(); "
            "print(sorted(m for m in ('matplotlib', 'textual', 'pyarrow', 'foxglove', 'websockets') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_management_transactions_are_recorded_as_they_finish(tmp_path):
    """Master.on_mgmt -> /legnet/mgmt: a read of slave 2's SLOT register answers 2; a read of an absent address fails."""
    import asyncio

    from legnet.clocks import VirtualClock
    from legnet.config import from_dict
    from legnet.master import ManagementError
    from legnet.network import VirtualNetwork
    from legnet.records.foxglove import FoxgloveView, RecorderSink
    from protocol.mgmt import Reg

    cfg = from_dict({"run": {"clock": "virtual"}})
    clock = VirtualClock()
    path = tmp_path / "mgmt.mcap"
    rec = Recorder(path, config=cfg.to_dict(), seed=0, wall_offset=0)
    net = VirtualNetwork(cfg, clock, rec)
    view = FoxgloveView(6, 800_000.0)
    view.sinks.append(RecorderSink(rec))
    view.hook_master(net.master)
    answers = {}

    async def main():
        async def ask():
            answers["slot"] = (await net.master.read_register(2, Reg.SLOT)).value
            try:
                await net.master.read_register(9, Reg.SLOT)
            except ManagementError:
                answers["absent"] = "failed"
            net.master.stop()

        async with asyncio.TaskGroup() as tg:
            tg.create_task(net.master.run(600, start_ns=net.epoch_ns))
            tg.create_task(ask())

    clock.run(main)
    rec.close()
    msgs = read_recording(path).channels["/legnet/mgmt"]
    assert answers == {"slot": 2, "absent": "failed"}
    ok = [m for m in msgs if m["result"] == "ok"]
    failed = [m for m in msgs if m["result"] == "failed"]
    assert len(ok) == 1 and ok[0]["address"] == 2 and ok[0]["register"] == int(Reg.SLOT) and ok[0]["response_value"] == 2
    assert ok[0]["op"] == "read" and ok[0]["status"] == "ok"
    assert len(failed) == 1 and failed[0]["address"] == 9 and failed[0]["error"]
    assert ok[0]["t_ns"] < failed[0]["t_ns"]


def test_link_quality_is_over_the_last_window_only():
    from legnet.records.foxglove import FoxgloveView

    ok, missing = SampleStatus.OK, SampleStatus.MISSING
    view = FoxgloveView(2, 800_000.0, link_window=100)
    msgs = []
    for k in range(250):
        st = (ok, ok if k < 150 else missing)
        msgs.append(view.link_message(CycleRecord(k, k, st, (1, 1 if k < 150 else None), (0.0,) * 6, 400_000 if k == 7 else 0)))
    assert msgs[99]["ok_pct"] == [100.0, 100.0] and msgs[99]["window_cycles"] == 100
    assert msgs[199]["ok_pct"] == [100.0, 50.0]  # cycles 100..199: 50 of them before the slot went silent
    assert msgs[249]["ok_pct"] == [100.0, 0.0] and msgs[249]["window_cycles"] == 100
    assert msgs[7]["lateness_us"] == 400.0 and msgs[7]["lateness_pct_of_slack"] == 50.0 and msgs[8]["lateness_us"] == 0
