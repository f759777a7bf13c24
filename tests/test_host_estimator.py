"""host.estimator: the streaming consumer and its batch twin, against the virtual robot's truth (used in tests only)."""
import math

import numpy as np
import pytest

from firmware_sim.benchtop import run_benchtop
from firmware_sim.robot import RobotParams, VirtualRobot
from host.calibration import AdcConversion, Calibration, calibration_from_sysid
from host.estimator import InitialPose, PoseEstimator, records_to_arrays, stack_estimates
from host.kinematics import toe_positions_body
from host.legmodel import fit_leg_model, nrmse_percent
from host.stance import (Support, StanceParams, calibrate_thresholds, detection_accuracy, plane_fit_rms_m,
                         support_labels_from_contact)
from host.sysid import identify_leg
from protocol.frames import SampleStatus
from protocol.records import CycleRecord

RATE_HZ = 300.0  # seed section 2: all legs sampled at 300 Hz
P = RobotParams()
ROBOT = VirtualRobot(P)
FINE_ADC = AdcConversion(bits=16, full_scale_ue=6144.0, gain_q12=4096, offset_q4=16384)  # ~0.1 ue a count


def _times(n, start=0.0007):
    return start + np.arange(n) / RATE_HZ


def _records(status, counts, hips, cycles=None, t_ns=None):
    n = status.shape[0]
    cycles = np.arange(n) if cycles is None else cycles
    t_ns = (np.arange(n) * (1e9 / RATE_HZ)).astype(np.int64) if t_ns is None else t_ns
    out = []
    for k in range(n):
        st = tuple(SampleStatus(int(s)) for s in status[k])
        val = tuple(int(c) if s == SampleStatus.OK else None for s, c in zip(st, counts[k]))
        out.append(CycleRecord(int(cycles[k]), int(t_ns[k]), st, val, tuple(float(h) for h in hips[k])))
    return out


def _counts(adc, strain_ue, rng=None, noise_ue=0.0):
    s = strain_ue + (rng.normal(0.0, noise_ue, strain_ue.shape) if noise_ue else 0.0)
    c = np.floor(adc.offset_counts + adc.counts_per_ue * s + 0.5).astype(np.int64)
    status = np.where(c < 0, SampleStatus.SAT_LOW, np.where(c > adc.max_count, SampleStatus.SAT_HIGH, SampleStatus.OK))
    return status.astype(np.int64), c


def _thresholds(cal):
    """Stance thresholds calibrated on a labelled run of the truth (another stretch of time than the tests use)."""
    tr = ROBOT.truth(_times(1500, start=100.0013))
    status, counts = _counts(cal.legs[0].adc, tr.strain_ue)
    l, d = cal.leg_configuration(cal.counts_to_strain_ue(counts))
    rho = plane_fit_rms_m(toe_positions_body(tr.hip_angle_rad, l, d, P.hip_positions_m), status == SampleStatus.OK)
    return calibrate_thresholds(rho, support_labels_from_contact(tr.contact))


@pytest.fixture(scope="module")
def exact():
    """A near-exact leg model (order 4 on the locus) and a 16-bit ADC: what is left is the estimator's own error."""
    x = np.linspace(0.0, 0.014, 200)
    model = fit_leg_model(P.strain_ue(x), P.rest_length_m - x, P.deflection_rad(x), 4)
    cal = Calibration.from_models([model] * 6, FINE_ADC)
    return cal, _thresholds(cal)


@pytest.fixture(scope="module")
def bench():
    """The whole chain: benchtop calibration, 6-bit ADC with 3 ue of noise (firmware_sim/adc.py's defaults)."""
    d = run_benchtop(P, 0, seed=0)
    r = identify_leg(d.strain_ue, d.length_m, d.deflection_rad, d.force_normal_n, d.force_shear_n)
    cal = calibration_from_sysid({0: r}, AdcConversion(), missing_legs_from=0)
    return cal, _thresholds(cal)


def test_noise_free_strain_reproduces_the_truth(exact):
    cal, sp = exact
    tr = ROBOT.truth(_times(2400))
    status, counts = _counts(FINE_ADC, tr.strain_ue)
    est = PoseEstimator(cal, P.hip_positions_m, sp)
    b = est.estimate_batch(np.arange(2400), np.zeros(2400, np.int64), status, counts, tr.hip_angle_rad)
    assert np.max(np.abs(b.length_m - tr.leg_length_m)) < 2e-6
    assert np.max(np.abs(b.deflection_rad - tr.deflection_rad)) < 1e-5
    assert np.max(np.abs(b.toe_body_m - tr.toe_body_m)) < 3e-6
    labels = support_labels_from_contact(tr.contact)
    assert detection_accuracy(b.support, labels) == 1.0
    v = b.valid
    assert 0.6 < v.mean() < 0.9
    # a valid pose only where its tripod's three legs are truly down
    for tri, legs in ((Support.TRIPOD_A, [0, 2, 4]), (Support.TRIPOD_B, [1, 3, 5])):
        m = v & (b.support == tri)
        assert m.any() and np.all(tr.contact[m][:, legs])
    assert np.max(np.abs(b.roll_rad[v] - tr.rpy_rad[v, 0])) < 2e-5
    assert np.max(np.abs(b.pitch_rad[v] - tr.rpy_rad[v, 1])) < 2e-5
    assert np.max(np.abs(b.height_m[v] - tr.body_position_m[v, 2])) < 2e-6
    assert b.unlinked_strides == 0 and b.stride.max() >= 8


def test_world_yaw_and_position_chained_over_strides(exact):
    """World yaw and position are chained over strides. The truth's stance toes slide (its docstring): with its
    default roll and pitch the three toes of a tripod slide by 3-10 mm fore-aft, unequally, so the world toe triangle
    itself turns by ~0.017 rad within a stance; a level body keeps it from turning. So: yaw exact for a level body,
    position within the toes' fore-aft sliding (a few mm a stride)."""
    cal, sp = exact
    level = VirtualRobot(RobotParams(roll_amplitude_rad=0.0, pitch_amplitude_rad=0.0))
    for robot, yaw_tol in ((level, 1e-6), (ROBOT, 0.03)):
        tr = robot.truth(_times(2400))
        status, counts = _counts(FINE_ADC, tr.strain_ue)
        b = PoseEstimator(cal, P.hip_positions_m, sp).estimate_batch(np.arange(2400), np.zeros(2400, np.int64),
                                                                     status, counts, tr.hip_angle_rad)
        v = b.valid
        k0 = np.flatnonzero(v)[0]
        assert np.max(np.abs(b.yaw_rad[v] - (tr.rpy_rad[v, 2] - tr.rpy_rad[k0, 2]))) < yaw_tol
        moved = tr.body_position_m[v, :2] - tr.body_position_m[k0, :2]
        err = np.linalg.norm(b.position_m[v, :2] - moved, axis=1)
        strides = b.stride[v] - b.stride[k0]
        assert np.all(err < 0.005 * (strides + 1))


def test_whole_chain_with_6_bit_strain_meets_the_targets(bench):
    """Benchtop calibration, 6-bit counts with noise: the issue's targets (l <= 1.1 %, delta <= 5 % NRMSE normalised
    by d_max; roll/pitch RMS <= 0.5 deg and height RMS <= 2 mm in tripod support; stance right on >= 98 %)."""
    cal, sp = bench
    rng = np.random.default_rng(5)
    tr = ROBOT.truth(_times(3000))
    status, counts = _counts(cal.legs[0].adc, tr.strain_ue, rng, 3.0)
    b = PoseEstimator(cal, P.hip_positions_m, sp).estimate_batch(np.arange(3000), np.zeros(3000, np.int64), status,
                                                                 counts, tr.hip_angle_rad)
    for leg in range(6):
        ok = b.leg_valid[:, leg]
        assert nrmse_percent(tr.leg_length_m[ok, leg], b.length_m[ok, leg]) < 1.1
        assert nrmse_percent(tr.deflection_rad[ok, leg], b.deflection_rad[ok, leg]) < 5.0
    v = b.valid
    rms = lambda e: float(np.sqrt(np.mean(e**2)))
    assert math.degrees(rms(b.roll_rad[v] - tr.rpy_rad[v, 0])) < 0.5
    assert math.degrees(rms(b.pitch_rad[v] - tr.rpy_rad[v, 1])) < 0.5
    assert rms(b.height_m[v] - tr.body_position_m[v, 2]) < 0.002
    assert detection_accuracy(b.support, support_labels_from_contact(tr.contact)) >= 0.98


def _corrupted_stream(cal, n=3000, seed=11, lost_after=1500):
    """6-bit counts with every kind of bad sample, a whole-cycle overrun, a duplicate record and a stretch of lost
    double support (so one stride cannot be linked): the first after cycle ``lost_after``, or with
    ``lost_after=None`` the first after the first tripod stance (stride 0 -> 1 unlinked)."""
    rng = np.random.default_rng(seed)
    tr = ROBOT.truth(_times(n))
    status, counts = _counts(cal.legs[0].adc, tr.strain_ue, rng, 3.0)
    bad = rng.random((n, 6)) < 0.01
    status[bad] = rng.choice([SampleStatus.MISSING, SampleStatus.CORRUPT, SampleStatus.LATE, SampleStatus.SAT_HIGH,
                              SampleStatus.ADC_FAULT, SampleStatus.NOT_CALIBRATED], bad.sum())
    status[200] = SampleStatus.OVERRUN
    labels = support_labels_from_contact(tr.contact)
    if lost_after is None:
        lost_after = int(np.flatnonzero(labels >= Support.TRIPOD_A)[0])
    double = np.flatnonzero((labels == Support.DOUBLE) & (np.arange(n) > lost_after))
    first = double[: np.flatnonzero(np.diff(double) > 1)[0] + 1]  # the first double support after lost_after
    status[first[0] - 6:first[-1] + 6, [0, 1, 2]] = SampleStatus.MISSING  # ... and a few cycles either side
    hips = tr.hip_angle_rad.copy()
    hips[300, 4] = np.nan  # no encoder reading
    cycles = np.arange(n)
    cycles[1000] = 999  # a duplicate (stale) record
    return tr, cycles, status, counts, hips


def test_streaming_equals_batch_on_a_corrupted_stream(bench):
    cal, sp = bench
    tr, cycles, status, counts, hips = _corrupted_stream(cal)
    t_ns = (np.arange(cycles.size) * 3333333).astype(np.int64)
    est = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0))
    records = _records(status, counts, hips, cycles, t_ns)
    streamed = [est.update(r) for r in records]
    s = stack_estimates(streamed)
    b = est.estimate_batch(cycles, t_ns, status, np.where(status == SampleStatus.OK, counts, -1), hips)
    for name in ("cycle", "sample_time_ns", "leg_valid", "support", "stride", "valid"):
        assert np.array_equal(s[name], getattr(b, name)), name
    for name in ("length_m", "deflection_rad", "toe_body_m", "rho_rms_m", "rho_seed_m2", "roll_rad", "pitch_rad",
                 "yaw_rad", "height_m", "position_m"):
        a, c = s[name], getattr(b, name)
        assert np.array_equal(np.isnan(a), np.isnan(c)), name
        assert np.allclose(a[~np.isnan(a)], c[~np.isnan(c)], rtol=0.0, atol=1e-9), name
    assert est.unlinked_strides == b.unlinked_strides == 1
    # and the record helper gives the same arrays
    c2, t2, st2, v2, h2 = records_to_arrays(records)
    b2 = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0)).estimate_batch(
        c2, t2, st2, v2, h2)
    assert np.array_equal(b2.valid, b.valid) and np.allclose(b2.yaw_rad[b.valid], b.yaw_rad[b.valid])


def test_update_batch_in_chunks_equals_update_record_by_record(bench):
    """update_batch carries the streaming state: chunks of any size (1 record, across a stride, across the unlinked
    stretch, across the duplicate) give update's estimates, and leave the estimator where update leaves it."""
    cal, sp = bench
    tr, cycles, status, counts, hips = _corrupted_stream(cal)
    t_ns = (np.arange(cycles.size) * 3333333).astype(np.int64)
    records = _records(status, counts, hips, cycles, t_ns)
    one = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0))
    s = stack_estimates([one.update(r) for r in records])
    chunked = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0))
    bounds = [0, 1, 2, 37, 199, 201, 999, 1000, 1001, 1024, 1700, 2048, 2990, 3000]
    parts = [chunked.update_batch(*records_to_arrays(records[a:b])) for a, b in zip(bounds, bounds[1:])]
    for name in ("cycle", "sample_time_ns", "leg_valid", "support", "stride", "valid"):
        assert np.array_equal(s[name], np.concatenate([getattr(b, name) for b in parts])), name
    for name in ("length_m", "deflection_rad", "toe_body_m", "rho_rms_m", "rho_seed_m2", "roll_rad", "pitch_rad",
                 "yaw_rad", "height_m", "position_m"):
        a, c = s[name], np.concatenate([getattr(b, name) for b in parts])
        assert np.array_equal(np.isnan(a), np.isnan(c)), name
        assert np.allclose(a[~np.isnan(a)], c[~np.isnan(c)], rtol=0.0, atol=1e-9), name
    assert s["valid"].sum() > 1000 and len(set(s["stride"].tolist())) > 10
    for attr in ("_last_cycle", "_memory", "_active", "_stride", "_anchored", "unlinked_strides"):
        assert getattr(chunked, attr) == getattr(one, attr), attr
    assert chunked.unlinked_strides == 1
    assert np.allclose([chunked._psi, chunked._px, chunked._py, chunked._prev_yaw, *chunked._link[:4]],
                       [one._psi, one._px, one._py, one._prev_yaw, *one._link[:4]], rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("lost_after", [1500, None], ids=["a later stride unlinked", "stride 0 to 1 unlinked"])
def test_update_batch_in_chunks_of_one_to_seven_equals_update(bench, lost_after):
    """Chunks of 1 to 7 records, so chunk edges fall everywhere: on a stride's last tripod row, inside a double
    support that links two strides, inside the detector's band (memory carried), on the unlinked transition; the
    same estimates and end state as update."""
    cal, sp = bench
    tr, cycles, status, counts, hips = _corrupted_stream(cal, lost_after=lost_after)
    # a flicker: one double-support sample inside a tripod stance, so the detector says DOUBLE for a cycle and the
    # tripod again after it (same stride); its bogus link sums must be dropped at the next tripod row, a chunk's first
    labels = support_labels_from_contact(tr.contact)
    stance = np.flatnonzero((labels >= Support.TRIPOD_A) & (np.arange(cycles.size) > 2200))
    flicker = int(stance[np.flatnonzero(np.diff(stance) > 1)[0] + 1] + 20)  # 20 cycles into a stance after 2200
    double = int(np.flatnonzero((labels == Support.DOUBLE) & (np.arange(cycles.size) > 2200))[3])
    status[flicker], counts[flicker], hips[flicker] = SampleStatus.OK, counts[double], hips[double]
    records = _records(status, counts, hips, cycles, (np.arange(cycles.size) * 3333333).astype(np.int64))
    one = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0))
    streamed, unlinked_at = [], []
    for r in records:
        streamed.append(one.update(r))
        unlinked_at.append(one.unlinked_strides)
    s = stack_estimates(streamed)
    assert s["support"][flicker] == Support.DOUBLE and s["support"][flicker + 1] >= Support.TRIPOD_A
    assert s["stride"][flicker - 1] == s["stride"][flicker + 1]
    first_unlinked_stride = int(s["stride"][unlinked_at.index(1)])
    assert one.unlinked_strides == 1
    assert first_unlinked_stride == 1 if lost_after is None else first_unlinked_stride > 5, first_unlinked_stride
    whole = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0))
    chunked = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(0.5, 1.0, -2.0))
    bounds = np.cumsum([0] + [1 + k % 7 for k in range(len(records))])
    bounds = sorted(set(bounds[bounds < len(records)].tolist()) | {flicker + 1}) + [len(records)]
    for parts in ([whole.update_batch(*records_to_arrays(records))],
                  [chunked.update_batch(*records_to_arrays(records[a:b]))  # and an empty chunk at the start
                   for a, b in [(0, 0)] + list(zip(bounds, bounds[1:]))]):
        for name in ("cycle", "leg_valid", "support", "stride", "valid"):
            assert np.array_equal(s[name], np.concatenate([getattr(b, name) for b in parts])), name
        for name in ("rho_rms_m", "roll_rad", "yaw_rad", "height_m", "position_m"):
            a, c = s[name], np.concatenate([getattr(b, name) for b in parts])
            assert np.array_equal(np.isnan(a), np.isnan(c)), name
            assert np.allclose(a[~np.isnan(a)], c[~np.isnan(c)], rtol=0.0, atol=1e-9), name
    assert [b.unlinked_strides for b in parts][-1] == chunked.unlinked_strides == 1
    for attr in ("_last_cycle", "_memory", "_active", "_stride", "_anchored"):
        assert getattr(chunked, attr) == getattr(one, attr), attr
    assert np.allclose([chunked._psi, chunked._px, chunked._py, chunked._prev_yaw, *chunked._link[:4]],
                       [one._psi, one._px, one._py, one._prev_yaw, *one._link[:4]], rtol=0.0, atol=1e-9)
    assert chunked._link[4] == one._link[4]


def test_bad_samples_never_give_a_valid_or_stale_estimate(bench):
    cal, sp = bench
    tr, cycles, status, counts, hips = _corrupted_stream(cal, seed=12)
    est = PoseEstimator(cal, P.hip_positions_m, sp)
    out = [est.update(r) for r in _records(status, counts, hips, cycles)]
    bad_leg = (status != SampleStatus.OK) | ~np.isfinite(hips)
    for k, e in enumerate(out):
        for leg in range(6):
            if bad_leg[k, leg] or k == 1000:
                assert not e.leg_valid[leg]
                assert math.isnan(e.length_m[leg]) and math.isnan(e.deflection_rad[leg])
                assert all(math.isnan(c) for c in e.toe_body_m[leg])
        if e.valid:
            legs = (0, 2, 4) if e.support == Support.TRIPOD_A else (1, 3, 5)
            assert e.support in (Support.TRIPOD_A, Support.TRIPOD_B)
            assert all(e.leg_valid[i] for i in legs)
            assert all(math.isfinite(v) for v in (e.roll_rad, e.pitch_rad, e.yaw_rad, e.height_m))
        else:
            assert all(math.isnan(v) for v in (e.roll_rad, e.pitch_rad, e.yaw_rad, e.height_m, *e.position_m))
    assert not out[200].valid and out[200].support == Support.NONE  # the overrun cycle
    assert not any(out[1000].leg_valid) and out[1000].support == Support.NONE  # the duplicate


def test_values_outside_the_adc_range_or_without_status_ok_are_rejected(exact):
    cal, sp = exact
    est = PoseEstimator(cal, P.hip_positions_m, sp)
    hips = (0.0,) * 6
    ok = SampleStatus.OK
    e = est.update(CycleRecord(0, 0, (ok,) * 6, (20000, 70000, -1, None, 20000, 20000), hips))
    assert e.leg_valid == (True, False, False, False, True, True)
    e = est.update(CycleRecord(1, 0, (ok, SampleStatus.LATE) + (ok,) * 4, (20000,) * 6, hips))
    assert e.leg_valid == (True, False, True, True, True, True)  # a late reply is not used, even with a value
    with pytest.raises(ValueError):
        est.update(CycleRecord(2, 0, (ok,) * 5, (1,) * 5, (0.0,) * 5))


def test_world_pose_starts_from_the_initial_pose_near_180_degrees(exact):
    cal, sp = exact
    tr = VirtualRobot(RobotParams(roll_amplitude_rad=0.0, pitch_amplitude_rad=0.0)).truth(_times(1800))
    status, counts = _counts(FINE_ADC, tr.strain_ue)
    yaw0 = math.radians(179.95)
    b = PoseEstimator(cal, P.hip_positions_m, sp, initial_pose=InitialPose(yaw0, 3.0, 4.0)).estimate_batch(
        np.arange(1800), np.zeros(1800, np.int64), status, counts, tr.hip_angle_rad)
    v = np.flatnonzero(b.valid)
    yaw = b.yaw_rad[v]
    assert yaw[0] == pytest.approx(yaw0)
    assert np.max(np.abs(np.diff(yaw))) < 0.01  # unwrapped: no 2 pi jumps although yaw_Q sits near +-pi
    assert np.max(np.abs(yaw - yaw0)) < 1e-6
    # the body walks forward along its heading, here the world's -x
    moved = b.position_m[v[-1], :2] - b.position_m[v[0], :2]
    true_forward = tr.body_position_m[v[-1], 0] - tr.body_position_m[v[0], 0]
    assert moved[0] == pytest.approx(-true_forward, rel=0.05) and abs(moved[1]) < 0.02
    assert b.position_m[v[0], :2] == pytest.approx([3.0, 4.0])


def test_estimator_needs_thresholds(exact):
    cal, sp = exact
    with pytest.raises(ValueError):
        PoseEstimator(cal, P.hip_positions_m)
    est = PoseEstimator(cal.with_stance(sp), P.hip_positions_m)
    assert est.stance == sp
    with pytest.raises(ValueError):
        PoseEstimator(cal, P.hip_positions_m, StanceParams(0.002, 0.001))
