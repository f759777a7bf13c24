"""`legnet evaluate --recording` and `legnet plot` in memory that does not grow with the recording: the cycles joined
block by block (analysis/channels.py ChannelStream), the scores from sums and counts (analysis/evaluation.py
StreamedScore) equal to the batch scoring of the same channels, the figures' traces min/max decimated
(analysis/figures.py MinMaxTrace); and a check that nothing of them keeps a number per cycle."""
import gc
import math
import tracemalloc

import numpy as np
import pytest

from legnet.analysis import figures
from legnet.analysis.channels import (ESTIMATE_LEGS_TOPIC, ESTIMATE_POSE_TOPIC, TRUTH_TOPIC, ChannelReader,
                                      ChannelStream, estimates_dict)
from legnet.analysis.evaluation import StreamedScore, score
from legnet.analysis.recorded import recorded_estimates_and_truth, score_recording
from legnet.records.foxglove import LEG_FAULT_NAMES
from legnet.records.recording import iter_messages, read_recording

SUPPORTS = ("none", "double", "tripod_a", "tripod_b")
LAG = 64  # the truth follows its cycle's estimates by up to TRUTH_BATCH cycles, as legnet run --record writes it


def synthetic_messages(n: int, seed: int = 0):
    """(topic, message) of n cycles as a recording holds them: pose and legs of each cycle, the truth in batches of
    LAG cycles after them; flickering contact, lost legs, NaN poses, host flags and a yaw that wraps."""
    rng = np.random.default_rng(seed)
    pending = []
    for k in range(n):
        t_ns = 10_000_000 + k * 3_333_333
        valid = bool(rng.random() < 0.6)
        contact = [bool(rng.random() < 0.7) for _ in range(6)]
        yaw_true = math.remainder(0.01 * k, 2 * math.pi)
        yield ESTIMATE_POSE_TOPIC, {
            "cycle": k, "sample_time_ns": t_ns, "valid": valid, "support": SUPPORTS[int(rng.integers(4))],
            "roll_deg": float(rng.normal(0, 2)) if valid else None, "pitch_deg": float(rng.normal(0, 2)) if valid else None,
            "yaw_deg": math.degrees(0.01 * k) + float(rng.normal(0, 1)) if valid else None,
            "height_mm": 170 + float(rng.normal(0, 4)) if valid and rng.random() > 0.02 else None,
            "x_m": 0.001 * k if valid else None, "y_m": float(rng.normal(0, 0.01)) if valid else None}
        lv = [bool(rng.random() < 0.95) for _ in range(6)]
        yield ESTIMATE_LEGS_TOPIC, {
            "cycle": k, "valid": lv, "length_mm": [170 + float(rng.normal(0, 5)) if v else None for v in lv],
            "deflection_deg": [float(rng.normal(0, 5)) if v else None for v in lv],
            "fault": [LEG_FAULT_NAMES[int(rng.integers(4))] if rng.random() < 0.05 else "none" for _ in range(6)]}
        pending.append({
            "cycle": k, "sample_time_ns": t_ns, "t_s": k / 300, "leg_length_m": [0.17 + float(rng.normal(0, 0.005)) for _ in range(6)],
            "deflection_rad": [float(rng.normal(0, 0.08)) for _ in range(6)], "hip_angle_rad": [0.0] * 6,
            "contact": contact, "toe_force_n": None, "body_position_m": [0.001 * k, 0.0, 0.17 + float(rng.normal(0, 0.003))],
            "rpy_rad": [float(rng.normal(0, 0.03)), float(rng.normal(0, 0.03)), yaw_true]})
        if len(pending) >= LAG or k == n - 1:
            for m in pending:
                yield TRUTH_TOPIC, m
            pending = []


def batch_score(messages, toe_radius_m=0.0) -> dict:
    reader = ChannelReader()
    for topic, m in messages:
        reader(topic, m)
    est, tru = reader.result().joined()
    return score(estimates_dict(est), tru.as_dict(), toe_radius_m)


def streamed_score(messages, toe_radius_m=0.0, **kw) -> dict:
    scorer = StreamedScore(toe_radius_m)
    stream = ChannelStream(scorer.add, **kw)
    for topic, m in messages:
        stream(topic, m)
    stream.close()
    return scorer.result(faults_recorded=stream.legs_have_fault)


def assert_same(a, b, path=""):
    """Equal to float rounding (the sums are taken in another order): keys, order, counts and every number."""
    if isinstance(a, dict):
        assert list(a) == list(b), path
        for k in a:
            assert_same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-12), (path, a, b)
    else:
        assert a == b, (path, a, b)


@pytest.mark.parametrize("block, window", [(7, 70), (2048, 4096)])
def test_streamed_scores_equal_the_batch_scores_of_the_same_channels(block, window):
    """Blocks of 7 cycles (every figure's sums cross block boundaries, the debounced stance truth its neighbours)
    and the default blocks; a toe radius as on the MuJoCo robot."""
    msgs = list(synthetic_messages(1500))
    batch = batch_score(msgs, 0.012)
    assert batch["host_flags_cycles_per_leg"] and 0 < batch["truth_debounce_changed_pct"] < 100
    assert 0 < batch["valid_but_wrong_pct"] < 100 and math.isfinite(batch["yaw_drift_deg_per_m"])
    assert_same(batch, streamed_score(msgs, 0.012, block=block, window=window))


def test_a_cycle_the_truth_never_reaches_is_left_out_as_the_batch_join_leaves_it():
    msgs = [(t, m) for t, m in synthetic_messages(600, seed=1) if not (t == TRUTH_TOPIC and m["cycle"] % 50 == 7)]
    s = streamed_score(msgs, window=100)
    assert s["cycles"] == 600 - 12
    assert_same(batch_score(msgs), s)


def test_flags_are_left_out_when_a_legs_message_has_none():
    msgs = list(synthetic_messages(300))
    last_legs = max(i for i, (t, _) in enumerate(msgs) if t == ESTIMATE_LEGS_TOPIC)
    msgs[last_legs] = (ESTIMATE_LEGS_TOPIC, {k: v for k, v in msgs[last_legs][1].items() if k != "fault"})
    s = streamed_score(msgs)
    assert s["host_flags_cycles_per_leg"] == {} == batch_score(msgs)["host_flags_cycles_per_leg"]


def test_a_recorded_run_scores_the_same_streamed_as_in_batch(recorded_run):
    """`legnet evaluate --recording`'s path (score_recording) against the batch reader and scoring of the same file
    (tests/conftest.py: a virtual run with bit errors)."""
    path = recorded_run[0]
    est, tru, r = recorded_estimates_and_truth(read_recording(path))
    streamed, rec = score_recording(path)
    assert rec.integrity == "complete" and streamed["cycles"] == 600
    assert_same(score(est, tru, r), streamed)


def test_the_figures_draw_the_batch_curves_from_the_stream(recorded_run, tmp_path):
    path = recorded_run[0]
    data = figures.EstimateFigure()
    stream = ChannelStream(data.add, need_truth=False)
    for topic, m in iter_messages(path):
        stream(topic, m)
    stream.close()
    channels = ChannelReader()
    for topic, m in iter_messages(path):
        channels(topic, m)
    channels = channels.result()
    est, tru = channels.estimates, channels.truth_at(channels.estimates.cycle)
    shown, shown_truth = data.drawn()
    n = len(shown.cycle)
    assert data.every_cycle_has_truth and n == int(np.sum((est.sample_time_ns - est.sample_time_ns[0]) < 3e9))
    ties = {u: v for u, v in data.ties.items() if v[1] is not None}
    for (unit, e, t), (_, e2, t2) in zip(figures.pose_curves(est, tru), figures.pose_curves(shown, shown_truth, ties)):
        assert np.allclose(e[:n], e2, equal_nan=True, rtol=0, atol=0) and np.allclose(t[:n], t2, rtol=1e-12), unit
    assert data.nrmse.percent() == pytest.approx(figures.leg_length_nrmse_pct(est, tru), rel=1e-12)


def test_a_trace_keeps_at_most_its_points_and_every_spike():
    trace = figures.MinMaxTrace(max_points=400, width=1e-3)
    x = np.arange(200_000) / 300.0
    y = np.sin(x)
    y[123_457], y[7] = 50.0, -50.0  # one-sample spikes
    for i in range(0, x.size, 5000):
        trace.add(x[i:i + 5000], y[i:i + 5000])
    px, py = trace.points()
    assert px.size <= 400 and np.all(np.diff(px) >= 0)
    assert py.max() == 50.0 and py.min() == -50.0 and px[np.argmax(py)] == x[123_457]
    short = figures.MinMaxTrace(max_points=400, width=1e-3)
    short.add(x[:150], y[:150])
    assert np.array_equal(short.points()[1], y[:150])  # shorter than its bins: every point, as it was


def _peak_kb(run) -> float:
    """The traced peak of ``run()`` (KB), with the cyclic collector off: what it leaves for the collector would come
    and go with the collector's timing, a block per cycle kept for ever stays (and is seen)."""
    gc.collect()
    gc.disable()
    tracemalloc.start()
    try:
        run()
        return tracemalloc.get_traced_memory()[1] / 1024
    finally:
        tracemalloc.stop()
        gc.enable()


def _score_and_figures(messages):
    def run():
        scorer, data, link = StreamedScore(0.0), figures.EstimateFigure(), figures.LinkFigure()

        def both(est, tru):
            if tru is not None:
                scorer.add(est, tru)
            data.add(est, tru)

        stream = ChannelStream(both, need_truth=False, block=512)
        for topic, m in messages:
            stream(topic, m)
            if topic == ESTIMATE_LEGS_TOPIC:
                link.add({"cycle": m["cycle"], "sample_time_ns": 10_000_000 + m["cycle"] * 3_333_333,
                          "lateness_ns": m["cycle"] % 97, "status": ["ok" if v else "missing" for v in m["valid"]]})
        stream.close()
        scorer.result()
        link.finish()
    return run


def test_scoring_and_figures_keep_nothing_per_cycle():
    """The traced peak over 4N cycles of a channel stream (the scores, the leg and pose figures' data, the link
    figure's traces) is within a small constant of that over N: one number per cycle kept anywhere (8 B in an
    array, 32 B in a list) would add 48 KB to 190 KB over the 3N cycles more. The messages are made before tracing
    (they are the file's, not the reader's)."""
    n = 2000
    short, long = list(synthetic_messages(n)), list(synthetic_messages(4 * n))
    _peak_kb(_score_and_figures(short[:300]))  # (first use: imports and caches)
    small, large = _peak_kb(_score_and_figures(short)), _peak_kb(_score_and_figures(long))
    assert large - small < 32, (small, large)


def test_estimates_computed_block_by_block_equal_the_batch_estimator(tmp_path):
    """A recording without live estimates: the figures run the pose estimator over its records in blocks
    (PoseEstimator.update_batch, the state carried across) and get the batch estimator's estimates."""
    import subprocess
    import sys

    from legnet.records.replay import recording_config

    path = tmp_path / "no-pose.mcap"
    out = subprocess.run([sys.executable, "-m", "legnet", "run", "--clock", "virtual", "--duration", "2", "--no-pose",
                          "--json", "--quiet", "--record", str(path)], capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    rec = read_recording(path)
    cfg = recording_config(rec)
    from legnet.cli.replay import calibration_for

    cal = calibration_for(rec, cfg, None)[0]
    whole, source = figures.estimates(rec, cfg, cal)
    assert source == "estimator run over the records"
    blocks = []
    figures.stream_estimated(path, cfg, cal, blocks.append, len(rec.cycles), block=97)
    assert len(blocks) == -(-600 // 97)
    for name in whole._fields:
        a, b = getattr(whole, name), [getattr(blk, name) for blk in blocks]
        assert (a is None and all(x is None for x in b)) or np.allclose(a, np.concatenate(b), rtol=1e-12, atol=1e-15,
                                                                        equal_nan=True), name
