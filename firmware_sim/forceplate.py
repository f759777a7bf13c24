"""A virtual force plate: what a plate and its amplifier make of the world's summed contact forces.

The SLIP seed's plates (section 3.2: AMTI six-component platforms and SGA amplifiers, each channel sampled at
1000 Hz) add three things to the true force, all modelled here, all seeded:
- bandwidth: the amplifier's anti-alias low-pass, a causal 2nd-order Butterworth (default 300 Hz, below the 500 Hz
  Nyquist frequency of a 1 kHz plate);
- a gain error per channel, drawn once per plate (default standard deviation 0.5 %), and white noise proportional to
  the force (default 1 % RMS: the seed's delta F_ground ~ 0.01 F_ground, section 3.4.1) plus a floor (0.2 N RMS);
- sampling at the plate rate (linear interpolation of the filtered world force).

Sans-I/O and stateless between calls: ``sample`` takes whole arrays of the world's force (any rate at least the
plate's) and returns the plate's record. Imports only numpy and scipy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class ForcePlateParams:
    rate_hz: float = 1000.0  # SLIP seed 3.2
    bandwidth_hz: float = 300.0
    gain_error_std: float = 0.005
    noise_relative: float = 0.01  # SLIP seed 3.4.1
    noise_floor_n: float = 0.2

    def __post_init__(self):
        if not self.rate_hz > 0:
            raise ValueError("ForcePlateParams.rate_hz must be positive")
        if not 0 < self.bandwidth_hz < self.rate_hz / 2:
            raise ValueError("ForcePlateParams.bandwidth_hz must be in (0, rate_hz / 2)")
        for name in ("gain_error_std", "noise_relative", "noise_floor_n"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ForcePlateParams.{name} must be >= 0")


class PlateRecord(NamedTuple):
    t_s: np.ndarray
    fz_n: np.ndarray
    fy_n: np.ndarray
    rate_hz: float


def sample_plate(t_s: np.ndarray, fz_n: np.ndarray, fy_n: np.ndarray, params: ForcePlateParams = ForcePlateParams(),
                 seed: int = 0) -> PlateRecord:
    """The plate's record of the world force (``t_s``, ``fz_n``, ``fy_n`` (N,), uniformly sampled at a rate of at
    least ``params.rate_hz``): amplifier low-pass at the world rate, gain errors, noise, sampled at the plate rate
    from the first world time on."""
    t_s = np.asarray(t_s, dtype=float)
    world_rate = 1.0 / float(np.median(np.diff(t_s)))
    if world_rate < params.rate_hz * 0.999:
        raise ValueError(f"world force at {world_rate:.1f} Hz is slower than the plate's {params.rate_hz} Hz")
    sos = signal.butter(2, params.bandwidth_hz, fs=world_rate, output="sos")
    rng = np.random.default_rng(seed)
    gains = 1.0 + params.gain_error_std * rng.standard_normal(2)
    t_plate = t_s[0] + np.arange(int(np.floor((t_s[-1] - t_s[0]) * params.rate_hz)) + 1) / params.rate_hz
    out = []
    for gain, f in zip(gains, (fz_n, fy_n)):
        f = np.asarray(f, dtype=float)
        filtered, _ = signal.sosfilt(sos, f, zi=signal.sosfilt_zi(sos) * f[0])  # settled on the first value
        at_plate = np.interp(t_plate, t_s, filtered)
        noise_sd = np.hypot(params.noise_relative * at_plate, params.noise_floor_n)
        out.append(gain * at_plate + noise_sd * rng.standard_normal(t_plate.size))
    return PlateRecord(t_plate, out[0], out[1], params.rate_hz)
