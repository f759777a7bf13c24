"""The body unit's IMU (firmware_sim/imu.py): its error model's statistics, determinism, and the world's sensors."""
import math
import subprocess
import sys

import numpy as np
import pytest

from firmware_sim.imu import ImuErrorModel, ImuParams
from legnet.config import ConfigError, from_dict

QUIET = dict(gyro_bias_dps=0.0, gyro_bias_instability_dph=0.0, accel_bias_mg=0.0, accel_bias_instability_ug=0.0)


def allan_deviation(x: np.ndarray, rate_hz: float, tau_s: float) -> np.ndarray:
    """Non-overlapping Allan deviation per column of a stationary record at cluster time tau_s."""
    m = int(round(tau_s * rate_hz))
    k = x.shape[0] // m
    means = x[:k * m].reshape(k, m, -1).mean(axis=1)
    return np.sqrt(0.5 * np.mean(np.diff(means, axis=0) ** 2, axis=0))


def test_noise_density_recovered_from_allan_deviation():
    p = ImuParams(**QUIET)
    y = ImuErrorModel(p, seed=3).apply(np.zeros((100_000, 6)))  # 100 s at rest at 1 kHz
    for tau in (0.01, 0.1):
        adev = allan_deviation(y, p.rate_hz, tau) * math.sqrt(tau)  # white noise: N = sigma_A(tau) sqrt(tau)
        assert np.allclose(adev, p.noise_density, rtol=0.1), (tau, adev / p.noise_density)


def test_bias_instability_is_a_gauss_markov_process_of_its_sigma_and_time():
    p = ImuParams(gyro_noise_dps_rthz=0.0, accel_noise_ug_rthz=0.0, gyro_bias_dps=0.0, accel_bias_mg=0.0,
                  gyro_bias_instability_dph=900.0, bias_time_s=0.5, rate_hz=300.0, bits=24)
    m = ImuErrorModel(p, seed=1)
    b = m.bias_walk(300 * 400)[:, 0]  # 400 s = 800 correlation times
    sigma = math.radians(0.25)
    assert abs(np.std(b) / sigma - 1.0) < 0.15
    lag = int(round(p.bias_time_s * p.rate_hz))
    rho = np.corrcoef(b[:-lag], b[lag:])[0, 1]
    assert abs(rho - math.exp(-1.0)) < 0.1


def test_turn_on_bias_is_drawn_per_seed_with_the_datasheet_sigma():
    p = ImuParams()
    biases = np.array([ImuErrorModel(p, seed=s).turn_on for s in range(400)])
    assert np.allclose(biases.std(axis=0) / p.turn_on_bias, 1.0, atol=0.15)
    y = ImuErrorModel(ImuParams(gyro_noise_dps_rthz=0.0, accel_noise_ug_rthz=0.0, gyro_bias_instability_dph=0.0,
                                accel_bias_instability_ug=0.0), seed=5)
    out = y.apply(np.zeros((10, 6)))
    assert np.allclose(out, y.turn_on, atol=p.lsb.max())  # a constant offset, quantised


def test_range_clipping_and_quantisation():
    p = ImuParams(**QUIET)
    m = ImuErrorModel(p, seed=0)
    true = np.zeros((5, 6))
    true[:, 0] = math.radians(3000.0)  # beyond the gyro's 2000 dps
    true[:, 3] = -40 * 9.80665  # beyond the accelerometer's 24 g
    y = m.apply(true)
    assert np.allclose(y[:, 0], p.full_scale[0], rtol=1e-4)
    assert np.allclose(y[:, 3], -p.full_scale[3], rtol=1e-4)
    codes = y / p.lsb
    assert np.allclose(codes, np.round(codes), atol=1e-6)  # every output is a whole code


def test_deterministic_for_a_seed_whatever_the_blocks():
    p = ImuParams()
    x = np.random.default_rng(0).standard_normal((900, 6))
    a = ImuErrorModel(p, seed=7).apply(x)
    m = ImuErrorModel(p, seed=7)
    b = np.concatenate([m.apply(x[:1]), m.apply(x[1:400]), m.apply(x[400:])])
    assert np.array_equal(a, b)
    assert not np.array_equal(a, ImuErrorModel(p, seed=8).apply(x))


def test_world_imu_sees_gravity_and_the_body_turning():
    from firmware_sim.imu import BodyImu
    from firmware_sim.physics import MujocoRobot

    world = MujocoRobot(seed=1)
    t = np.arange(0.0, 0.6, 0.001)
    truth = world.truth_at(t)
    imu = world.imu_at(t)
    assert abs(imu[:, 5].mean() - 9.80665) < 0.5  # specific force: +g on z for a body on the ground
    pitch_rate = np.gradient(truth.rpy_rad[:, 1], t)
    assert np.corrcoef(imu[:, 1], pitch_rate)[0, 1] > 0.95
    body = BodyImu(MujocoRobot(seed=1), ImuParams(), seed=2)
    s = body.read_until(int(0.1e9))
    assert s.t_ns.size == 100 and s.t_ns[0] == 137_000  # 1 kHz, the body unit's own clock offset
    assert np.all(np.diff(s.t_ns) == 1_000_020)  # its clock 20 ppm fast
    assert body.read_until(int(0.1e9)).t_ns.size == 0  # each sample is read once
    err = np.abs(np.array(body.gyro_bias_rps) - body.model.turn_on[:3])
    assert np.all(err < 4 * body.gyro_bias_sigma_rps)  # the standstill's bias estimate


@pytest.mark.parametrize("table, key", [({"rate_hz": 100.0}, "imu.rate_hz"), ({"gyro_range_dps": 10.0}, "imu.gyro_range_dps"),
                                        ({"part": "mpu6050"}, "imu.part"), ({"enabled": 1}, "imu.enabled"),
                                        ({"bogus": 1}, "imu.bogus")])
def test_imu_config_bad_values(table, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_dict({"imu": table})


def test_imu_config_bad_value_is_one_line_exit_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[imu]\nrate_hz = 100\n")
    r = subprocess.run([sys.executable, "-m", "legnet", "run", "--config", str(path), "--clock", "virtual",
                        "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("legnet: ") and "imu.rate_hz" in r.stderr
