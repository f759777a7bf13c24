"""One reader of the recorded estimate and truth channels (legnet/analysis/channels.py): the figures, the scores and
the SLIP fit read the same arrays, joined by cycle, in SI units."""
import json
from pathlib import Path

import numpy as np
import pytest

from legnet.analysis import figures
from legnet.analysis.channels import (ESTIMATE_LEGS_TOPIC, ESTIMATE_POSE_TOPIC, TRUTH_TOPIC, ChannelReader,
                                      read_channels)
from legnet.analysis.recorded import recorded_estimates_and_truth
from legnet.records.recording import read_recording
from legnet.records.replay import recording_config


@pytest.fixture(scope="module")
def recorded(recorded_run):
    """tests/conftest.py: a 2 s virtual run with bit errors (virtual clock: deterministic), recorded."""
    return recorded_run[0]


def test_the_figure_annotates_the_scores_own_numbers(recorded, tmp_path, capsys):
    """The leg-states figure's l NRMSE per leg is `legnet evaluate --recording`'s, from the same arrays; the pose
    figure draws the scored estimates and truth, only scaled to degrees and millimetres."""
    from legnet.cli.main import main

    assert main(["evaluate", "--recording", str(recorded), "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    rec = read_recording(recorded)
    cfg = recording_config(rec)
    est, _ = figures.estimates(rec, cfg, None)
    tru, source = figures.truth(rec, cfg, est)
    annotated = figures.leg_states_figure(est, tru, str(tmp_path / "legs.png"), "t", source)
    assert annotated == score["l_nrmse_pct_per_leg"]  # exactly: one computation over one set of arrays
    scored_est, scored_truth, _ = recorded_estimates_and_truth(rec)
    assert np.array_equal(scored_est["cycle"], est.cycle)
    curves = {unit: (e, t) for unit, e, t in figures.pose_curves(est, tru)}
    same = lambda a, b: np.allclose(a, b, rtol=1e-14, atol=0, equal_nan=True)  # noqa: E731 (the unit's scale only)
    assert same(curves["pitch (deg)"][0] / (180 / np.pi), scored_est["pitch_rad"])
    assert same(curves["roll (deg)"][1] / (180 / np.pi), scored_truth["rpy_rad"][:, 0])
    assert same(curves["height (mm)"][1] / 1e3, scored_truth["body_position_m"][:, 2])
    pitch_err = curves["pitch (deg)"][0] - curves["pitch (deg)"][1]
    on = np.isfinite(pitch_err)
    assert np.sqrt(np.mean(pitch_err[on] ** 2)) == pytest.approx(score["pitch_rms_deg"], rel=1e-12)


def test_the_old_outputs_are_unchanged(recorded, capsys):
    """Pinned from the readers this one replaced (figures by sample time in degrees and mm, scoring by cycle in
    radians and m), on the same deterministic recording: the score and the figure's curves to 1e-12 (the score is
    streamed: its sums are taken block by block, in another order than the batch's, so the last bit may move)."""
    from legnet.cli.main import main

    assert main(["evaluate", "--recording", str(recorded), "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["cycles"] == 600 and score["valid_cycles"] == 191
    pinned = {"l_nrmse_pct": 0.052619242185766586, "delta_nrmse_pct": 1.230342652683412,
              "roll_rms_deg": 0.029678389698902567, "pitch_rms_deg": 0.021386570707080502}
    assert {k: score[k] for k in pinned} == pytest.approx(pinned, rel=1e-12)
    rec = read_recording(recorded)
    cfg = recording_config(rec)
    est, _ = figures.estimates(rec, cfg, None)
    tru, _ = figures.truth(rec, cfg, est)
    curves = {unit: (e, t) for unit, e, t in figures.pose_curves(est, tru)}
    assert np.nansum(curves["pitch (deg)"][0]) == pytest.approx(-3.9895000000000014, rel=1e-12)
    assert np.nansum(curves["height (mm)"][1]) == pytest.approx(96571.78635218166, rel=1e-12)
    assert np.nansum(1e3 * est.length_m[:, 0]) == pytest.approx(96047.9823, rel=1e-12)


def test_streamed_and_whole_readers_give_the_same_arrays(recorded):
    whole = read_channels(read_recording(recorded))
    streamed = read_channels(Path(recorded))
    for a, b in zip((*whole.estimates, *whole.truth), (*streamed.estimates, *streamed.truth)):
        assert (a is None and b is None) or np.array_equal(a, b, equal_nan=True)
    assert whole.estimates.length_m.shape == (600, 6) and whole.truth.toe_force_n is None  # the kinematic robot


def _pose(cycle):
    return {"cycle": cycle, "sample_time_ns": 1000 * cycle, "valid": cycle % 2 == 0, "support": "tripod_a",
            "roll_deg": 1.0 * cycle, "pitch_deg": None, "yaw_deg": 0.0, "height_mm": 150.0, "x_m": 0.01 * cycle,
            "y_m": 0.0}


def _legs(cycle):
    return {"cycle": cycle, "valid": [True] * 6, "length_mm": [170.0 + cycle] * 6, "deflection_deg": [2.0] * 6,
            "fault": ["none"] * 6}


def _truth(cycle, length_m):
    return {"cycle": cycle, "sample_time_ns": 1000 * cycle, "t_s": cycle / 300, "leg_length_m": [length_m] * 6,
            "deflection_rad": [0.0] * 6, "hip_angle_rad": [0.0] * 6, "contact": [True] * 6,
            "body_position_m": [0.0, 0.0, 0.15], "rpy_rad": [0.0, 0.0, 0.0]}


def test_the_join_is_by_cycle_in_si_units():
    """Legs out of order, a cycle without legs, a truth missing and one repeated: rows pair by cycle number (the last
    message of a repeated cycle), never by position or time."""
    reader = ChannelReader()
    for c in (0, 1, 2, 3):
        reader(ESTIMATE_POSE_TOPIC, _pose(c))
    for c in (3, 0, 2):  # no legs for cycle 1
        reader(ESTIMATE_LEGS_TOPIC, _legs(c))
    for c, length in ((0, 0.1), (3, 0.2), (3, 0.3)):  # no truth for cycle 2; cycle 3 twice
        reader(TRUTH_TOPIC, _truth(c, length))
    reader("/other", {"ignored": True})
    ch = reader.result()
    assert ch.estimates.cycle.tolist() == [0, 2, 3]
    assert ch.estimates.length_m[:, 0].tolist() == pytest.approx([0.170, 0.172, 0.173])
    assert ch.estimates.roll_rad.tolist() == pytest.approx(np.radians([0.0, 2.0, 3.0]).tolist())
    assert np.isnan(ch.estimates.pitch_rad).all() and ch.estimates.valid.tolist() == [True, True, False]
    assert ch.estimates.leg_fault.tolist() == [[0] * 6] * 3
    est, truth = ch.joined()
    assert est.cycle.tolist() == truth.cycle.tolist() == [0, 3]
    assert truth.leg_length_m[:, 0].tolist() == [0.1, 0.3]
    assert ch.truth_at([0, 3]).leg_length_m[:, 0].tolist() == [0.1, 0.3]
    assert ch.truth_at([0, 2]) is None  # a figure then falls back to its other truth, never draws a shifted one
    only_pose = ChannelReader()
    only_pose(ESTIMATE_POSE_TOPIC, _pose(0))
    assert only_pose.result().estimates is None and only_pose.result().truth is None
    with pytest.raises(ValueError, match="no estimates"):
        only_pose.result().joined()


@pytest.mark.parametrize("argv", [
    ["plot", "{f}", "--figure", "leg-states", "--out", "{d}/a.png"], ["plot", "{f}", "--figure", "pose", "--out", "{d}/b.png"],
    ["plot", "{f}", "--figure", "link", "--out", "{d}/c.png"], ["plot", "{f}", "--figure", "timing", "--out", "{d}/e.png"],
    ["timing", "{f}", "--plot", "{d}/t.png"], ["evaluate", "--recording", "{f}"],
    ["export", "{f}", "--to", "parquet", "--out", "{d}/x", "--channels", "cycles", "frames", "truth"],
    ["slip", "--from-legnet", "{f}", "--no-spectrum-check"]])
def test_the_verbs_stream_a_recording_that_holds_its_records(recorded, tmp_path, monkeypatch, capsys, argv):
    """No message list is ever built of a recording with cycle records: every read is streamed (``on_message`` or
    ``iter_messages``), so memory does not grow with the frames (docs/recording.md, "Size and memory")."""
    from legnet.cli.main import main
    from legnet.records import recording

    whole_reads = []
    real = recording.read_recording

    def spy(path, *a, on_message=None, **kw):
        if on_message is None:
            whole_reads.append(path)
        return real(path, *a, on_message=on_message, **kw)

    monkeypatch.setattr(recording, "read_recording", spy)
    code = main([a.format(f=recorded, d=tmp_path) for a in argv])
    assert code in (0, 1), capsys.readouterr().err  # (slip: the short walk is no running trial; evaluate: targets)
    assert whole_reads == []


def test_a_bridge_recording_replays_streamed_and_plots_from_its_rebuilt_records(recorded, tmp_path, monkeypatch,
                                                                                 capsys):
    """A recording with frames only (a bridge's): `replay` rebuilds its records as a second pass streams the frames
    (no message list), and the link figure's per-cycle arrays come from the records the master's classifier
    rebuilds, the same as the recorded cycles'."""
    from legnet.records.recording import Recorder

    rec = read_recording(recorded)
    cfg = recording_config(rec)
    bridge = tmp_path / "bridge.mcap"
    w = Recorder(bridge, config={**rec.config, "link_url": "tcp://a"}, seed=0)
    for fr in rec.frames:  # as tests/test_replay_export.py: what a bridge beside the master records
        heard = [x for x in fr["faults"] if x["node"] == "master"]
        if fr["sender"] != "master" and "master" not in fr["receivers"]:
            continue
        data = bytes.fromhex(heard[0]["received"] if heard else fr["data"])
        w.frame("tcp://a" if fr["sender"] == "master" else "tcp://b", fr["t_start_ns"], fr["t_end_ns"], data, [], [])
    w.close()
    rebuilt = figures.CycleArrays.of_recording(read_recording(bridge), cfg).arrays()
    recorded_arrays = figures.CycleArrays.of_recording(rec, cfg).arrays()
    assert np.array_equal(rebuilt[0], recorded_arrays[0]) and np.array_equal(rebuilt[2], recorded_arrays[2])
    from legnet.cli.main import main

    from legnet.records import recording

    whole_reads = []
    real = recording.read_recording
    monkeypatch.setattr(recording, "read_recording", lambda path, *a, on_message=None, **kw: (
        whole_reads.append(path) if on_message is None else None) or real(path, *a, on_message=on_message, **kw))
    assert main(["plot", str(bridge), "--figure", "link", "--out", str(tmp_path / "l.png")]) == 0
    assert (tmp_path / "l.png").stat().st_size > 10_000
    capsys.readouterr()
    assert main(["replay", str(bridge), "--fast", "--json", "--no-pose"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["source"] == "frames" and out["cycles"] == len(rec.cycles) and whole_reads == []
