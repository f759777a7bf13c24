"""The fused body-state filter (host/bodystate.py) on a synthetic run with a known truth: a body bobbing, rocking and
turning over alternating tripods with a flight phase between them, an IMU with noise and biases, and legs that report
their stance feet with noise."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from host.bodystate import BodyStateEstimator, BodyStateParams, stack_states
from host.calibration import AdcConversion, Calibration, LegCalibration
from host.grf import LegStiffness
from host.kinematics import RHEX_HIP_POSITIONS_M
from host.legmodel import LegModel

RATE = 300.0
IMU_RATE = 1000.0
G = np.array([0.0, 0.0, -9.80665])
STRIDE_S = 1.0 / 3.0  # tripod A stance [0, 0.4), flight, B stance [0.5, 0.9), flight, of each stride
TRIPODS = ((0, 2, 4), (1, 3, 5))
GYRO_BIAS = np.array([0.004, -0.003, 0.006])
ACCEL_BIAS = np.array([0.05, -0.08, 0.1])


def motion(t):
    """(p (N, 3), rpy (N, 3), v (N, 3), a (N, 3), rpy rates (N, 3)) of the synthetic body at times t (N,)."""
    w1, w2 = 2 * math.pi * 3.0, 2 * math.pi * 1.5
    p = np.stack([0.5 * t, 0.05 * np.sin(0.5 * t), 0.15 + 0.01 * np.sin(w1 * t)], axis=1)
    v = np.stack([0.5 + 0 * t, 0.025 * np.cos(0.5 * t), 0.01 * w1 * np.cos(w1 * t)], axis=1)
    a = np.stack([0 * t, -0.0125 * np.sin(0.5 * t), -0.01 * w1 * w1 * np.sin(w1 * t)], axis=1)
    rpy = np.stack([0.03 * np.sin(w2 * t), 0.02 * np.cos(w1 * t), 0.05 * t], axis=1)
    rates = np.stack([0.03 * w2 * np.cos(w2 * t), -0.02 * w1 * np.sin(w1 * t), 0.05 + 0 * t], axis=1)
    return p, rpy, v, a, rates


def rotation(rpy):
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                     np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                     np.stack([-sp, cp * sr, cp * cr], -1)], -2)


K_R, L0 = 3000.0, 0.17  # the synthetic legs' radial stiffness and rest length
PEAK_LOAD_N = 50.0  # a stance leg's load: PEAK_LOAD_N sin(pi s) over its stance, s from 0 to 1


def calibration():
    model = LegModel(1, 1.0, np.array([L0, 0.0]), np.array([0.0, 0.0]))
    stiffness = LegStiffness(L0, K_R, 0.0, 1000.0, 0.0, 100, 0.0, 0.0)
    legs = tuple(LegCalibration(i, model, AdcConversion(), None, (0.0, 1000.0), stiffness) for i in range(6))
    return Calibration(legs)


def synthetic_run(seconds=6.0, seed=0, leg_noise_m=0.002, compliance_m_per_n=0.0):
    """The synthetic run; on a compliant ground (``compliance_m_per_n`` > 0) each stance toe sinks by c times its
    leg's vertical load below the ground's unloaded surface z = 0, where it touched down."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE)
    t_ns = (np.arange(n) * (1e9 / RATE)).astype(np.int64) + 1_000_000
    t = t_ns * 1e-9
    p, rpy, v, _, _ = motion(t)
    R = rotation(rpy)
    phase = np.mod(t / STRIDE_S, 1.0)
    stance = np.zeros((n, 6), bool)
    for leg in TRIPODS[0]:
        stance[:, leg] = phase < 0.4
    for leg in TRIPODS[1]:
        stance[:, leg] = (phase >= 0.5) & (phase < 0.9)
    hips = np.array(RHEX_HIP_POSITIONS_M)
    feet = np.zeros((6, 3))
    start = np.zeros(6, dtype=int)
    records, poses = [], []
    for k in range(n):
        toes, lengths = [], []
        for leg in range(6):
            if stance[k, leg] and (k == 0 or not stance[k - 1, leg]):  # touchdown below the hip, on the ground
                w = p[k] + R[k] @ (hips[leg] + np.array([0.0, 0.0, -0.15]))
                feet[leg] = (w[0], w[1], 0.0)
                start[leg] = k
            load = 0.0
            if stance[k, leg]:
                load = PEAK_LOAD_N * math.sin(math.pi * (k - start[leg] + 0.5) / (0.4 * STRIDE_S * RATE))
                sink = compliance_m_per_n * load * R[k][2, 2]  # the load along the leg (B's z), its vertical part
                toes.append(R[k].T @ (feet[leg] - np.array([0.0, 0.0, sink]) - p[k])
                            + leg_noise_m * rng.standard_normal(3))
            else:
                toes.append(hips[leg] + np.array([0.0, 0.0, -0.1]))
            lengths.append(L0 - load / K_R)
        value = tuple(40 if stance[k, leg] else 4 for leg in range(6))
        records.append(SimpleNamespace(cycle=k, sample_time_ns=int(t_ns[k]), value=value, hip_angle_rad=(0.0,) * 6))
        tripod_ok = stance[k, list(TRIPODS[0])].all() or stance[k, list(TRIPODS[1])].all()
        loaded = tuple(bool(stance[max(0, k - 2):k + 1, leg].all()) for leg in range(6))  # the pose's steady check
        poses.append(SimpleNamespace(leg_valid=(True,) * 6, toe_body_m=tuple(map(tuple, toes)), deflection_rad=(0.0,) * 6,
                                     length_m=tuple(lengths),
                                     valid=bool(tripod_ok), roll_rad=float(rpy[k, 0]), pitch_rad=float(rpy[k, 1]),
                                     leg_loaded=loaded))
    # the IMU: gyro = body rates (E(rpy) rpy'), accel = R^T (a - g), with biases and white noise
    ti = np.arange(0.0, t[-1] + 1e-3, 1.0 / IMU_RATE)
    _, rpy_i, _, a_i, rates = motion(ti)
    r_, p_ = rpy_i[:, 0], rpy_i[:, 1]
    w = np.stack([rates[:, 0] - rates[:, 2] * np.sin(p_),
                  rates[:, 1] * np.cos(r_) + rates[:, 2] * np.sin(r_) * np.cos(p_),
                  -rates[:, 1] * np.sin(r_) + rates[:, 2] * np.cos(r_) * np.cos(p_)], axis=1)
    f = np.einsum("nji,nj->ni", rotation(rpy_i), a_i - G)
    gyro = w + GYRO_BIAS + 0.014 * math.pi / 180 * math.sqrt(IMU_RATE) * rng.standard_normal(w.shape)
    accel = f + ACCEL_BIAS + 175e-6 * 9.81 * math.sqrt(IMU_RATE) * rng.standard_normal(f.shape)
    imu_t = (ti * 1e9).astype(np.int64)
    truth = {"rpy": rpy, "p": p, "v": v, "stance": stance}
    return records, poses, (imu_t, gyro, accel), truth


def chunks(records, imu):
    t, g, a = imu
    ends = np.searchsorted(t, [r.sample_time_ns for r in records], side="right")
    start = 0
    for e in ends:
        yield t[start:e], g[start:e], a[start:e]
        start = e


# the gyro's yaw-axis bias from a standstill (as the body unit's, firmware_sim/imu.py), 0.3 mrad/s off; the roll and
# pitch axes' start at 0, for the feet to find
PARAMS = BodyStateParams(gyro_bias0=(0.0, 0.0, float(GYRO_BIAS[2]) + 3e-4), gyro_bias_sigma=0.005, leg_sigma_m=0.003,
                         foot_walk_m=0.002)


def run(params=PARAMS, estimator_cls=BodyStateEstimator, **kw):
    records, poses, imu, truth = synthetic_run(**kw)
    est = estimator_cls(calibration(), params)
    states = [est.update(r, p, *c) for r, p, c in zip(records, poses, chunks(records, imu))]
    return stack_states(states), truth, (records, poses, imu)


def in_3_sigma(s, truth):
    v = s["valid"]
    er = s["roll_rad"] - truth["rpy"][:, 0]
    ep = s["pitch_rad"] - truth["rpy"][:, 1]
    eh = s["height_m"] - truth["p"][:, 2]
    ev = s["velocity_mps"] - truth["v"]
    return {"roll": np.mean(np.abs(er[v]) <= 3 * s["sigma_rpy_rad"][v, 0]),
            "pitch": np.mean(np.abs(ep[v]) <= 3 * s["sigma_rpy_rad"][v, 1]),
            "height": np.mean(np.abs(eh[v]) <= 3 * s["sigma_position_m"][v, 2]),
            "velocity": np.mean(np.all(np.abs(ev[v]) <= 3 * s["sigma_velocity_mps"][v], axis=1))}


@pytest.fixture(scope="module")
def healthy():
    return run()


def test_converges_on_the_synthetic_run(healthy):
    s, truth, _ = healthy
    v = s["valid"]
    assert v.mean() > 0.99  # starts at the first valid tripod pose
    late = v & (np.arange(v.size) > v.size // 2)
    assert np.degrees(np.sqrt(np.mean((s["roll_rad"] - truth["rpy"][:, 0])[late] ** 2))) < 0.2
    assert np.degrees(np.sqrt(np.mean((s["pitch_rad"] - truth["rpy"][:, 1])[late] ** 2))) < 0.2
    assert 1e3 * np.sqrt(np.mean((s["height_m"] - truth["p"][:, 2])[late] ** 2)) < 2.0
    assert np.sqrt(np.mean((s["velocity_mps"] - truth["v"])[late] ** 2)) < 0.03
    # the feet make the gyro's roll and pitch biases observable (its yaw axis only weakly: hence the standstill)
    assert np.allclose(s["gyro_bias_rps"][-1, :2], GYRO_BIAS[:2], atol=0.001)
    yaw_err = (s["yaw_rad"][-1] - s["yaw_rad"][0]) - (truth["rpy"][-1, 2] - truth["rpy"][0, 2])
    assert abs(math.degrees(yaw_err)) < 0.3  # 3 m walked: under 0.1 deg/m


def test_the_covariance_is_honest(healthy):
    s, truth, _ = healthy
    shares = in_3_sigma(s, truth)
    assert all(v >= 0.99 for v in shares.values()), shares


def test_flight_is_carried_by_the_imu_alone(healthy):
    s, truth, _ = healthy
    flight = ~truth["stance"].any(axis=1) & s["valid"]
    assert flight.sum() > 100
    assert not s["contact"][flight].any()
    assert np.all(np.isfinite(s["roll_rad"][flight])) and np.all(np.isfinite(s["height_m"][flight]))
    assert 1e3 * np.max(np.abs(s["height_m"] - truth["p"][:, 2])[flight]) < 5.0


def test_stream_and_batch_give_the_same_estimates(healthy):
    s, _, (records, poses, imu) = healthy
    b = BodyStateEstimator(calibration(), PARAMS).estimate_batch(records, poses, *imu)
    assert b.keys() == s.keys()
    for k in s:
        assert np.array_equal(s[k], b[k], equal_nan=s[k].dtype.kind == "f"), k


def unsteady(poses):
    """The poses of a gait whose strain is never steady (the MuJoCo `run`): the load check never passes, so the tripod
    pose is never valid and has no roll or pitch."""
    nan = float("nan")
    return [SimpleNamespace(**{**vars(p), "valid": False, "roll_rad": nan, "pitch_rad": nan,
                               "leg_loaded": (False,) * 6}) for p in poses]


def test_without_a_valid_pose_the_filter_starts_from_a_tripods_geometry_and_anchors_feet_after_n_cycles():
    records, poses, imu, truth = synthetic_run(seconds=4.0)
    poses = unsteady(poses)
    never = BodyStateEstimator(calibration(), PARAMS._replace(anchor_after_cycles=0)).estimate_batch(records, poses, *imu)
    assert not never["valid"].any()  # the steady rule alone: no start, no feet
    s = BodyStateEstimator(calibration(), PARAMS).estimate_batch(records, poses, *imu)
    n = PARAMS.anchor_after_cycles
    assert not s["valid"][:n - 1].any() and s["valid"][n - 1:].all()  # tripod A stands from cycle 0: start at n - 1
    late = s["valid"] & (np.arange(s["valid"].size) > s["valid"].size // 4)
    assert s["contact"][late].any(axis=1).mean() > 0.5  # feet anchored in stance
    assert np.degrees(np.sqrt(np.mean((s["roll_rad"] - truth["rpy"][:, 0])[late] ** 2))) < 0.2
    assert np.degrees(np.sqrt(np.mean((s["pitch_rad"] - truth["rpy"][:, 1])[late] ** 2))) < 0.2
    assert 1e3 * np.sqrt(np.mean((s["height_m"] - truth["p"][:, 2])[late] ** 2)) < 2.0
    shares = in_3_sigma(s, truth)
    assert all(v >= 0.99 for v in shares.values()), shares
    # a tripod tilted past start_tilt_max_rad is not a start
    flat = BodyStateEstimator(calibration(), PARAMS._replace(start_tilt_max_rad=1e-6)).estimate_batch(
        records, poses, *imu)
    assert not flat["valid"].any()


class SignFlipped(BodyStateEstimator):
    """A broken leg measurement: the foot's lateral coordinate with its sign flipped."""

    def _foot_points(self, record, pose):
        m, a = super()._foot_points(record, pose)
        m[:, 1] = -m[:, 1]
        return m, a


def test_a_sign_flip_in_the_leg_measurement_is_caught_by_the_consistency_check():
    s, truth, _ = run(estimator_cls=SignFlipped, seconds=3.0)
    shares = in_3_sigma(s, truth)
    assert min(shares.values()) < 0.9, shares


def test_a_stale_record_changes_nothing(healthy):
    _, _, (records, poses, imu) = healthy
    est = BodyStateEstimator(calibration(), PARAMS)
    cs = list(chunks(records[:400], imu))
    for r, p, c in zip(records[:400], poses[:400], cs):
        last = est.update(r, p, *c)
    again = est.update(records[399], poses[399])
    assert again == last


def test_a_calibration_without_strain_spans_is_refused():
    legs = tuple(lc._replace(strain_range_ue=None) for lc in calibration().legs)
    with pytest.raises(ValueError, match="strain_range_ue"):
        BodyStateEstimator(Calibration(legs), PARAMS)


def test_a_compliant_ground_is_a_state_of_the_filter_and_its_sink_does_not_reach_the_height():
    """Toes that sink c F into a soft ground (a foam mat) as their legs load: the sink varies over each stance while
    the IMU holds the body, so c is observable. With it the height is unbiased and its covariance honest; held at rigid
    ground (a tight prior) the height reads high by part of the sink (0.45 mm mean here, 0.90 of the cycles in 3
    sigma)."""
    c = 2e-4  # 10 mm at the 50 N peak
    records, poses, imu, truth = synthetic_run(compliance_m_per_n=c, seconds=4.0)
    est = BodyStateEstimator(calibration(), PARAMS)
    s = stack_states([est.update(r, p, *ch) for r, p, ch in zip(records, poses, chunks(records, imu))])
    assert est.ground_compliance_m_per_n == pytest.approx(c, rel=0.1)
    rigid = BodyStateEstimator(calibration(), PARAMS._replace(compliance_sigma_m_per_n=1e-9)).estimate_batch(
        records, poses, *imu)
    late = s["valid"] & (np.arange(s["valid"].size) > s["valid"].size // 2)
    err = lambda st: 1e3 * (st["height_m"] - truth["p"][:, 2])[late]  # noqa: E731
    assert abs(err(s).mean()) < 0.15 and np.sqrt(np.mean(err(s) ** 2)) < 1.0
    assert err(rigid).mean() > 0.3
    assert all(v >= 0.99 for v in in_3_sigma(s, truth).values())
    assert in_3_sigma(rigid, truth)["height"] < 0.95


def test_on_rigid_ground_the_compliance_stays_at_zero(healthy):
    """c >= 0 (a ground does not lift a loaded toe): on the rigid synthetic ground the estimate is held at 0 or
    just above it."""
    _, _, (records, poses, imu) = healthy
    est = BodyStateEstimator(calibration(), PARAMS)
    for r, p, ch in zip(records, poses, chunks(records, imu)):
        est.update(r, p, *ch)
    assert 0.0 <= est.ground_compliance_m_per_n < 1e-5
