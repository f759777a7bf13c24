"""host.slip (SLIP seed 3.3-3.4): every stage alone, the whole pipeline on an exact SLIP runner, the CSV format, the
virtual force plate and `legnet slip`."""
import json
import math

import numpy as np
import pytest
from scipy import signal

from firmware_sim.forceplate import ForcePlateParams, sample_plate
from firmware_sim.slipworld import slip_running_gait
from host import slip
from host.forceplate import ForcePlateFormatError, read_forceplate_csv, write_forceplate_csv
from legnet.cli.main import main

G = slip.STANDARD_GRAVITY_MPS2


@pytest.fixture(scope="module")
def gait():
    return slip_running_gait()  # kappa 6100 N/m, q_r0 0.171 m, 11.94 kg (the seed's mean fit), 6 cycles at 1 kHz


def _walk_forces(fs=1000.0, cycle=1.2, duty=0.8, asymmetry=0.2, mass=7.5, seconds=12.0):
    """A slow tripod walk: each tripod's vertical force double-humped (an inverted-pendulum vault) and on the ground
    0.8 of the cycle; tripod A (two legs on one side) carries more than B. Mean force = body weight."""
    t = np.arange(0, seconds, 1 / fs)

    def tripod(t0):
        u = np.mod(t - t0, cycle) / (duty * cycle)
        return np.where(u < 1, np.sin(np.pi * u) - 0.2 * np.sin(3 * np.pi * u), 0.0)

    f = (1 + asymmetry) * tripod(0.0) + (1 - asymmetry) * tripod(cycle / 2)
    return t, f * mass * G / f.mean()


# --- 1. filter -----------------------------------------------------------------------------------------------------

def _gain(fn, f_hz, fs=1000.0):
    t = np.arange(0, 4, 1 / fs)
    out = fn(np.sin(2 * np.pi * f_hz * t))
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    return np.sqrt(2) * np.std(out[mid])


def test_butterworth_is_minus_3_db_at_50_hz_after_both_passes():
    g50 = _gain(lambda x: slip.lowpass_forces(x, 1000.0), 50.0)
    assert abs(g50 - 1 / math.sqrt(2)) < 0.01
    assert _gain(lambda x: slip.lowpass_forces(x, 1000.0), 5.0) > 0.999
    assert _gain(lambda x: slip.lowpass_forces(x, 1000.0), 200.0) < 0.01  # 4th-order roll-off
    # the naive design (cutoff 50 Hz, filtfilt) is -6 dB there: the correction is what makes the difference
    sos = signal.butter(2, 50.0, fs=1000.0, output="sos")
    assert abs(_gain(lambda x: signal.sosfiltfilt(sos, x), 50.0) - 0.5) < 0.01
    assert 60.0 < slip.two_pass_cutoff_hz(50.0, 1000.0) < 65.0
    # the reference gives the design cutoff the filter has
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "slip.md").read_text()
    assert f"raised to {slip.two_pass_cutoff_hz(50.0, 1000.0):.2f} Hz at 1 kHz" in doc
    assert f"{slip.two_pass_cutoff_hz(50.0, 300.0):.2f} Hz at 300 Hz" in doc


def test_filter_has_no_phase_lag_and_keeps_the_ends():
    t = np.arange(0, 1, 1e-3)
    x = 100 + 20 * np.sin(2 * np.pi * 3 * t)
    y = slip.lowpass_forces(x, 1000.0)
    assert np.max(np.abs(y - x)) < 0.05  # 3 Hz passes untouched, also at the first and last samples


# --- 2. strides ----------------------------------------------------------------------------------------------------

def test_force_minima_one_per_step_and_strides_of_two_steps():
    fs, cycle = 1000.0, 0.5
    t = np.arange(0, 3, 1 / fs)
    fz = 100 + 50 * np.cos(2 * np.pi * 2 / cycle * t) + 3 * np.sin(2 * np.pi * 40 * t)  # ripple must not split minima
    minima = slip.force_minima(fz, fs, cycle)
    expected = (np.arange(12) + 0.5) * cycle / 2
    assert len(minima) == 12
    assert np.max(np.abs(t[minima] - expected)) < 0.01
    strides = slip.strides_from_minima(minima)
    assert strides == [(minima[i], minima[i + 1], minima[i + 2]) for i in (0, 2, 4, 6, 8)]


# An exact SLIP of its own, independent of host/slip.py and firmware_sim/slipworld.py: a point mass on a massless
# spring leg (Cartesian stance about the toe, from touchdown at a fixed leg angle to the return to rest length),
# ballistic flights between, the touchdown horizontal speed solved so that liftoff mirrors touchdown (a periodic gait);
# one step tiled over the record, the force sampled at 1 kHz from a time that is no apex.


def _own_stance(m, k, q0, theta_td, vy, vz):
    from scipy.integrate import solve_ivp

    def rhs(_t, s):
        q = math.hypot(s[0], s[1])
        f = k * (q0 - q) / (m * q)
        return s[2], s[3], f * s[0], f * s[1] - G

    def lift(_t, s):
        return math.hypot(s[0], s[1]) - q0

    lift.terminal, lift.direction = True, 1.0
    sol = solve_ivp(rhs, (0, 2.0), (-q0 * math.sin(theta_td), q0 * math.cos(theta_td), vy, vz), method="DOP853",
                    rtol=1e-12, atol=1e-14, events=lift, dense_output=True)
    t_lo = [t for t in sol.t_events[0] if t > 1e-6]
    if not t_lo:
        raise ValueError("no liftoff")
    return sol, t_lo[0]


def _own_exact_slip(m, k, q0, theta_td, flight_s, steps=14, fs=1000.0, phase_s=0.0123):
    """(t, f_z, f_y, apex height, mean speed, cycle time, step time): apexes at t = j * step."""
    from scipy.optimize import brentq

    vz_td = -0.5 * G * flight_s

    def asymmetry(vy):  # liftoff ahead of the toe by as much as touchdown was behind it: a symmetric stance
        sol, t_lo = _own_stance(m, k, q0, theta_td, vy, vz_td)
        return sol.sol(t_lo)[0] - q0 * math.sin(theta_td)

    vys = np.linspace(0.1, 4.0, 79)
    vals = []
    for v in vys:
        try:
            vals.append(asymmetry(v))
        except ValueError:
            vals.append(np.nan)
    vals = np.array(vals)
    roots = np.flatnonzero(np.isfinite(vals[:-1]) & np.isfinite(vals[1:]) & (np.sign(vals[:-1]) != np.sign(vals[1:])))
    vy = brentq(asymmetry, vys[roots[-1]], vys[roots[-1] + 1], xtol=1e-13)  # the fastest root: a bounce, not a vault
    sol, t_stance = _own_stance(m, k, q0, theta_td, vy, vz_td)
    step = t_stance + flight_s
    t = phase_s + np.arange(int(steps * step * fs)) / fs
    tau = np.mod(t, step) - 0.5 * flight_s  # time since touchdown; the apex is half a flight before it
    f_z, f_y = np.zeros_like(t), np.zeros_like(t)
    inside = (tau > 0) & (tau < t_stance)
    y, z = sol.sol(tau[inside])[:2]
    q = np.hypot(y, z)
    f_y[inside], f_z[inside] = k * (q0 - q) * y / q, k * (q0 - q) * z / q
    apex = q0 * math.cos(theta_td) + vz_td ** 2 / (2 * G)
    return t, f_z, f_y, apex, (2 * q0 * math.sin(theta_td) + vy * flight_s) / step, 2 * step, step


def _with_noise_and_hum(t, f, seed, hum_n):
    """1 % white noise plus a 0.2 N floor (the seed's delta F ~ 0.01 F) and mains hum at 50 and 60 Hz."""
    rng = np.random.default_rng(seed)
    return (f + 0.01 * np.abs(f) * rng.standard_normal(t.size) + 0.2 * rng.standard_normal(t.size)
            + hum_n * np.sin(2 * np.pi * 50 * t + 0.3) + hum_n * np.sin(2 * np.pi * 60 * t + 1.1))


def _apex_offsets_ms(t, indices, step):
    """Each index's time from the nearest apex (ms), and how many apexes lie inside the record."""
    apexes = np.arange(0, int(t[-1] / step) + 2) * step
    inside = apexes[(apexes > t[0]) & (apexes < t[-1])]
    return np.array([1e3 * (t[i] - inside[np.argmin(np.abs(inside - t[i]))]) for i in indices]), inside.size


# mass, stiffness, rest length, touchdown angle, flight: the seed's masses (7.83-11.94 kg) and stiffnesses around its
# 6100 +- 940 N/m and beyond (3000-9000 N/m), flights 20-160 ms
EXACT_CASES = [(11.9, 3000.0, 0.20, 0.35, 0.150), (11.94, 6100.0, 0.171, 0.30, 0.020),
               (11.94, 6100.0, 0.171, 0.30, 0.097), (7.83, 9000.0, 0.17, 0.30, 0.060),
               (9.47, 5000.0, 0.18, 0.35, 0.120), (11.12, 4000.0, 0.171, 0.30, 0.160),
               (7.83, 4000.0, 0.171, 0.30, 0.100), (11.94, 9000.0, 0.171, 0.25, 0.040)]


@pytest.mark.parametrize("m,k,q0,theta,flight", EXACT_CASES)
def test_an_independent_exact_slip_with_flights_is_recovered(m, k, q0, theta, flight):
    """Strides start at the apexes (the flights' middles), none dropped, and every step's fit is within 0.5 % of
    kappa and 0.5 mm of q_r0 when the true neutral (apex) height is given."""
    t, fz, fy, apex, speed, cycle, step = _own_exact_slip(m, k, q0, theta, flight)
    a = slip.analyze_running(fz, fy, 1000.0, m, cycle, speed, apex, require_running=False)
    starts = sorted({i for s in a.strides for i in (s[0], s[1], s[2])})
    offsets, apexes = _apex_offsets_ms(t, starts, step)
    assert np.all(np.abs(offsets) <= 1.0), offsets
    assert len(a.strides) == (apexes - 1) // 2 and len(a.steps) == 2 * len(a.strides) and not a.skipped
    kappa = np.array([s.kappa_n_per_m for s in a.steps])
    q_r0 = np.array([s.q_r0_m for s in a.steps])
    assert np.max(np.abs(kappa / k - 1)) <= 0.005, kappa
    assert np.max(np.abs(q_r0 - q0)) <= 0.5e-3, q_r0


@pytest.mark.parametrize("m,k,q0,theta,flight", [EXACT_CASES[0], EXACT_CASES[2], EXACT_CASES[3], EXACT_CASES[7]])
def test_an_independent_exact_slip_through_noise_and_mains_hum(m, k, q0, theta, flight):
    """The same with 1 % force noise and 5 N of hum at 50 and 60 Hz on both channels (the 50 Hz filter passes both):
    no stride starts more than 3 ms from an apex, none is dropped, and the means over the steps are within 0.5 % and
    0.5 mm (each step alone scatters by about 1 %, as 1 % noise makes it)."""
    t, fz, fy, apex, speed, cycle, step = _own_exact_slip(m, k, q0, theta, flight, steps=24)
    fz, fy = _with_noise_and_hum(t, fz, 1, 5.0), _with_noise_and_hum(t, fy, 2, 5.0)
    a = slip.analyze_running(fz, fy, 1000.0, m, cycle, speed, apex, require_running=False)
    offsets, apexes = _apex_offsets_ms(t, sorted({i for s in a.strides for i in s}), step)
    assert np.all(np.abs(offsets) <= 3.0), offsets
    assert len(a.strides) == (apexes - 1) // 2 and len(a.steps) == 2 * len(a.strides)
    assert abs(np.mean([s.kappa_n_per_m for s in a.steps]) / k - 1) <= 0.005
    assert abs(np.mean([s.q_r0_m for s in a.steps]) - q0) <= 0.5e-3


@pytest.mark.parametrize("flight", [0.001, 0.005, 0.05, 0.2])
@pytest.mark.parametrize("hum", [0.0, 10.0])
def test_force_minima_are_the_flights_middles_never_a_filter_ripple(flight, hum):
    """From almost no flight to 200 ms, after the 50 Hz filter (whose ripples next to touchdown and lift-off are
    the force's smallest values in a long flight) and with up to 10 N of hum: one minimum per step, each within 3 ms
    of the apex."""
    t, fz, fy, apex, speed, cycle, step = _own_exact_slip(11.94, 6100.0, 0.171, 0.3, flight, steps=12)
    f = slip.lowpass_forces(_with_noise_and_hum(t, fz, 3, hum), 1000.0)
    minima = slip.force_minima(f, 1000.0, cycle)
    offsets, apexes = _apex_offsets_ms(t, minima, step)
    assert minima.size == apexes - 1 or minima.size == apexes  # the first apex lies 12 ms before the record starts
    assert np.all(np.abs(offsets) <= 3.0), offsets
    if flight >= 0.1:  # the filter's ripple is there, and it is not where the minimum is put
        k = int(minima[3])
        ripple = k - int(0.5 * step * 1000) + int(np.argmin(f[k - int(0.5 * step * 1000):k]))
        assert abs(ripple - k) > 20


# --- 3. spectrum ---------------------------------------------------------------------------------------------------

def test_running_passes_the_spectrum_criterion(gait):
    c = slip.spectrum_criterion(gait.f_z_n, gait.rate_hz, gait.cycle_time_s)
    assert c.running and c.ratio > 0.9
    assert abs(c.peak_hz - 2 / gait.cycle_time_s) < 0.1


def test_a_walking_gait_is_rejected_by_the_spectrum_criterion():
    t, fz = _walk_forces()
    c = slip.spectrum_criterion(fz, 1000.0, 1.2)
    assert not c.running
    assert abs(c.peak_hz - 1 / 1.2) < 0.05  # the tripods' unequal shares, once a cycle, dominate
    assert "not at 2 f_c" in c.reason
    # the same walk with equal tripods peaks at 2 f_c but spreads its power: the ratio test decides
    t, fz = _walk_forces(asymmetry=0.1)
    c = slip.spectrum_criterion(fz, 1000.0, 1.2)
    assert abs(c.peak_hz - 2 / 1.2) < 0.05 and c.ratio < 0.8 and not c.running


def test_analyze_running_drops_a_walking_trial_unless_asked():
    t, fz = _walk_forces()
    a = slip.analyze_running(fz, np.zeros_like(fz), 1000.0, 7.5, 1.2, 0.2)
    assert not a.spectrum.running and a.steps == []


# --- 4. integration ------------------------------------------------------------------------------------------------

def test_integration_uses_the_seed_constants():
    fs, T, m = 1000.0, 0.5, 10.0
    t = np.arange(0, T + 0.5 / fs, 1 / fs)
    w = 2 * np.pi / T
    z_true = 0.164 + 0.01 * np.sin(w * t)  # periodic, starts at the neutral height
    y_true = 0.8 * t + 0.005 * np.sin(w * t)
    fz = m * (G - 0.01 * w * w * np.sin(w * t))
    fy = m * (-0.005 * w * w * np.sin(w * t))
    k = slip.integrate_stride(fy, fz, fs, m, forward_speed_mps=0.8, neutral_height_m=0.164)
    assert np.max(np.abs(k.z_m - z_true)) < 1e-5
    assert np.max(np.abs(k.vz_mps - 0.01 * w * np.cos(w * t))) < 1e-3
    assert np.max(np.abs(k.vy_mps - (0.8 + 0.005 * w * np.cos(w * t)))) < 1e-3
    assert np.max(np.abs(k.y_m - y_true)) < 1e-5
    assert k.z_m[0] == 0.164 and k.y_m[0] == 0.0
    # a different measured speed shifts the forward speed by exactly the difference
    k2 = slip.integrate_stride(fy, fz, fs, m, forward_speed_mps=1.0, neutral_height_m=0.2)
    assert np.allclose(k2.vy_mps - k.vy_mps, 0.2) and np.allclose(k2.z_m - k.z_m, 0.036)


# --- 5. populations ------------------------------------------------------------------------------------------------

def test_population_runs_from_the_vertical_minimum_to_the_zero_crossing_of_the_net_force():
    m = 1.0
    z = np.array([0.20, 0.18, 0.17, 0.16, 0.17, 0.18, 0.19, 0.20])
    fz = m * G + np.array([-1, 2, 3, 4, 3, 1, -0.5, -1.0])
    assert slip.fitting_population(z, fz, m, 0, 8) == (3, 6)
    fz_no_cross = m * G + np.array([-1, 2, 3, 4, 3, 1, 0.5, 0.2])
    assert slip.fitting_population(z, fz_no_cross, m, 0, 7) is None


# --- 6.-8. fit, simulation, errors ---------------------------------------------------------------------------------

def _truth_population(g):
    """The exact gait's first population from the true data (no integration); a sample is at mid-stance."""
    end = int(np.argmax(g.f_z_n <= 0))
    i0, i1 = slip.fitting_population(g.z_m, g.f_z_n, g.mass_kg, 0, end)
    assert i0 == 0
    p = slice(i0, i1 + 1)
    return p, (g.t_s[p], g.y_m[p], g.z_m[p], g.vy_mps[p], g.vz_mps[p], g.f_y_n[p], g.f_z_n[p])


def test_exact_slip_data_are_fitted_with_near_zero_error_and_recover_kappa_and_q_r0():
    gait = slip_running_gait(start_at_midstance=True, cycles=1)
    p, arrays = _truth_population(gait)
    fit, sim, errors, cross, data, slip_traj = slip.fit_population(*arrays, gait.mass_kg, 1 / gait.rate_hz)
    assert fit.kappa_n_per_m == pytest.approx(6100.0, rel=1e-6)
    assert fit.q_r0_m == pytest.approx(0.171, rel=1e-8)
    assert fit.residual_rms_n < 1e-6
    assert errors.l2_avg < 1e-4 and errors.l1_avg < 1e-3
    assert cross.r >= 2 and cross.l2_cross < 1e-4
    assert abs(data["y"][0]) == 0.0  # the pivot is under the minimum


def test_hooke_fit_is_linear_least_squares():
    rng = np.random.default_rng(1)
    th = np.linspace(0, 0.4, 50)
    q = np.linspace(0.15, 0.17, 50)
    by, bz = q * np.sin(th), q * np.cos(th)
    f = 5000.0 * (0.18 - q)
    fit = slip.fit_hooke(by, bz, f * np.sin(th), f * np.cos(th))
    assert fit.kappa_n_per_m == pytest.approx(5000.0) and fit.q_r0_m == pytest.approx(0.18)
    noisy = slip.fit_hooke(by, bz, f * np.sin(th) + rng.normal(0, 1, 50), f * np.cos(th) + rng.normal(0, 1, 50))
    assert noisy.kappa_n_per_m == pytest.approx(5000.0, rel=0.05) and 0.3 < noisy.residual_rms_n < 2.0


def test_vertical_slip_matches_the_harmonic_oscillator_and_lifts_off_at_rest_length():
    m, k, q0, z0 = 10.0, 4000.0, 0.2, 0.15
    w = math.sqrt(k / m)
    t = np.linspace(0, 0.3, 301)
    sim = slip.simulate_slip(t, (0.0, z0, 0.0, 0.0), k, q0, m)
    z_eq = q0 - m * G / k  # z(t) = z_eq + (z0 - z_eq) cos(w t) while in stance
    stance = t < sim.liftoff_s
    assert np.allclose(sim.z_m[stance], z_eq + (z0 - z_eq) * np.cos(w * t[stance]), atol=1e-9)
    t_lo = math.acos((q0 - z_eq) / (z0 - z_eq)) / w
    assert sim.liftoff_s == pytest.approx(t_lo, rel=1e-8)
    flight = ~stance
    assert flight.any() and np.allclose(np.diff(sim.vz_mps[flight]), -G * (t[1] - t[0]))  # ballistic
    assert not sim.fell
    # without enough energy the mass falls: NaN after the fall
    drop = slip.simulate_slip(t, (0.0, 0.15, 0.0, -3.0), 100.0, q0, m)
    assert drop.fell and np.isnan(drop.z_m[-1])


def test_percent_errors_follow_the_seed_definitions():
    x = {"y": np.linspace(0, 1, 11), "z": np.full(11, 2.0), "vy": np.linspace(-1, 1, 11), "vz": np.ones(11)}
    s = {k: v.copy() for k, v in x.items()}
    s["y"] = s["y"] + 0.1
    s["z"] = s["z"] * 0.9
    e = slip.percent_errors(x, s, 0.01)
    assert e.l1["y"] == pytest.approx(10.0)  # mean |0.1| over a range of 1
    assert e.l2["z"] == pytest.approx(10.0)  # ||0.2|| / ||2||
    assert math.isnan(e.l1["z"])  # a constant has no range
    assert e.l2["vy"] == 0.0 and e.l2_avg == pytest.approx((e.l2["y"] + 10.0) / 4)


# --- 9. cross-validation -------------------------------------------------------------------------------------------

def test_cross_validation_populations_are_r_evenly_spaced_interleaved_sets():
    pops = slip.cross_validation_populations(107)
    assert len(pops) == 5 and all(len(p) == 21 for p in pops)
    assert pops[2][:3].tolist() == [2, 7, 12]
    assert len(set(np.concatenate(pops).tolist())) == 105
    assert [p.tolist() for p in slip.cross_validation_populations(11)] == [[0, 2, 4, 6, 8], [1, 3, 5, 7, 9]]
    assert slip.cross_validation_populations(9) == []  # too few for two halves of two unknowns


# --- 10. noise floor -----------------------------------------------------------------------------------------------

def test_noise_floor_scales_with_its_sources(gait):
    n = int(gait.cycle_time_s * gait.rate_hz)
    fy, fz = gait.f_y_n[:n], gait.f_z_n[:n]
    ranges = {"y": 0.05, "z": 0.01, "vy": 0.1, "vz": 0.3}
    zero = slip.noise_floor(fy, fz, 1000.0, gait.mass_kg, 0.7, 0.16, ranges, force_error=0.0, speed_error_mps=0.0)
    assert all(v == 0.0 for v in zero.values())
    one = slip.noise_floor(fy, fz, 1000.0, gait.mass_kg, 0.7, 0.16, ranges, speed_error_mps=0.0)
    two = slip.noise_floor(fy, fz, 1000.0, gait.mass_kg, 0.7, 0.16, ranges, force_error=0.02, speed_error_mps=0.0)
    assert all(two[x] == pytest.approx(2 * one[x]) for x in slip.X_NAMES) and one["vz"] > 0
    speed = slip.noise_floor(fy, fz, 1000.0, gait.mass_kg, 0.7, 0.16, ranges, force_error=0.0, speed_error_mps=0.01)
    assert speed["vy"] == pytest.approx(10.0) and speed["z"] == 0.0  # 0.01 m/s over a 0.1 m/s range


# --- the whole pipeline --------------------------------------------------------------------------------------------

def test_pipeline_on_an_exact_slip_runner_recovers_kappa_and_q_r0(gait):
    a = slip.analyze_running(gait.f_z_n, gait.f_y_n, gait.rate_hz, gait.mass_kg, gait.cycle_time_s,
                             gait.mean_speed_mps, neutral_height_m=float(gait.z_m[0]))
    assert a.spectrum.running and len(a.strides) == 5 and len(a.steps) == 10 and not a.skipped
    kappa = np.array([s.kappa_n_per_m for s in a.steps])
    q_r0 = np.array([s.q_r0_m for s in a.steps])
    assert np.all(np.abs(kappa / 6100 - 1) < 0.01) and np.all(np.abs(q_r0 / 0.171 - 1) < 0.002)
    t = slip.table1(a.steps)
    assert t["L2"]["avg"][0] < 0.2 and t["L1"]["avg"][0] < 0.5
    assert abs(t["L2"]["fit_over_cross"][0] - 1) < 0.05
    assert "kappa = 6" in slip.format_table1(t)


def test_pipeline_with_a_wrong_mass_fits_worse(gait):
    """The errors measure something: the same forces read with 10 % too little mass no longer look like a SLIP."""
    args = (gait.f_z_n, gait.f_y_n, gait.rate_hz)
    good = slip.analyze_running(*args, gait.mass_kg, gait.cycle_time_s, gait.mean_speed_mps, float(gait.z_m[0]))
    bad = slip.analyze_running(*args, 0.9 * gait.mass_kg, gait.cycle_time_s, gait.mean_speed_mps, float(gait.z_m[0]),
                               require_running=False)
    assert slip.table1(bad.steps)["L2"]["avg"][0] > 5 * slip.table1(good.steps)["L2"]["avg"][0]


def test_kinematic_path_alone_gives_the_same_slip(gait):
    a = slip.analyze_kinematics(gait.t_s, gait.y_m, gait.z_m, gait.mass_kg, gait.cycle_time_s, window_s=0.011)
    kappa = np.median([s.kappa_n_per_m for s in a.steps])
    assert len(a.steps) >= 8 and abs(kappa / 6100 - 1) < 0.05
    assert abs(np.median([s.q_r0_m for s in a.steps]) / 0.171 - 1) < 0.01


def test_a_simulations_own_data_give_the_slip_from_the_true_vertical_minimum(gait):
    """SimSect's fits (seed 3.5.1) used the simulation's force, velocity and position: each population starts at the
    path's own vertical minimum, whatever error the force carries (no integration constant to absorb it)."""
    path = (gait.y_m, gait.z_m, gait.vy_mps, gait.vz_mps)
    a = slip.analyze_simulation(gait.f_z_n, gait.f_y_n, gait.rate_hz, gait.mass_kg, gait.cycle_time_s, *path)
    assert len(a.steps) == 10 and not a.skipped
    assert all(abs(s.kappa_n_per_m / 6100 - 1) < 0.01 and abs(s.q_r0_m / 0.171 - 1) < 0.002 for s in a.steps)
    assert slip.table1(a.steps)["L2"]["avg"][0] < 0.2
    for s in a.steps:
        a0, m, b = a.strides[s.stride]
        lo, hi = (a0, m) if s.minimum == 1 else (m, b)
        assert s.start_index == lo + int(np.argmin(gait.z_m[lo:hi]))
    biased = slip.analyze_simulation(1.02 * gait.f_z_n, gait.f_y_n, gait.rate_hz, gait.mass_kg, gait.cycle_time_s,
                                     *path)
    assert [s.start_index for s in biased.steps] == [s.start_index for s in a.steps]
    with pytest.raises(slip.SlipError):
        slip.analyze_simulation(gait.f_z_n, gait.f_y_n, gait.rate_hz, gait.mass_kg, gait.cycle_time_s,
                                gait.y_m[:-1], *path[1:])


# --- CSV, virtual plate, CLI ---------------------------------------------------------------------------------------

def test_csv_round_trip_and_bad_files(tmp_path, gait):
    p = tmp_path / "f.csv"
    write_forceplate_csv(p, gait.t_s, gait.f_z_n, gait.f_y_n, comment="exact SLIP")
    r = read_forceplate_csv(p)
    assert r.rate_hz == pytest.approx(1000.0) and np.allclose(r.fz_n, gait.f_z_n, atol=1e-4)
    cases = {"t,fz,fy\n0,1,2\n": "header", "t_s,fz_N,fy_N\n0,1,2\n0.001,x,2\n0.002,1,2\n": "line 3",
             "t_s,fz_N,fy_N\n0,1,2\n0.001,1,2\n0.003,1,2\n0.004,1,2\n": "not uniform",
             "t_s,fz_N,fy_N\n0,1,2\n0.001,1\n": "expected 3", "": "empty",
             "t_s,fz_N,fy_N\n0,1,2\n0.001,nan,2\n0.002,1,2\n": "finite"}
    for text, words in cases.items():
        p.write_text(text)
        with pytest.raises(ForcePlateFormatError, match=words):
            read_forceplate_csv(p)
    p.write_bytes(b"\x89PNG\0\0\0")
    with pytest.raises(ForcePlateFormatError, match="binary"):
        read_forceplate_csv(p)
    with pytest.raises(ForcePlateFormatError, match="directory"):
        read_forceplate_csv(tmp_path)


def test_virtual_plate_noise_bandwidth_and_gain():
    fs = 2000.0
    t = np.arange(0, 2, 1 / fs)
    fz = np.full(t.size, 100.0)
    rec = sample_plate(t, fz, np.zeros_like(fz), ForcePlateParams(gain_error_std=0.0), seed=3)
    assert rec.rate_hz == 1000.0 and rec.t_s.size == 2000
    assert abs(np.mean(rec.fz_n) - 100.0) < 0.2
    assert np.std(rec.fz_n) == pytest.approx(math.hypot(1.0, 0.2), rel=0.1)  # 1 % of 100 N and the 0.2 N floor
    assert np.std(rec.fy_n) == pytest.approx(0.2, rel=0.1)
    quiet = ForcePlateParams(noise_relative=0.0, noise_floor_n=0.0, gain_error_std=0.0)
    sine = sample_plate(t, np.sin(2 * np.pi * 300 * t), np.zeros_like(t), quiet)
    assert np.sqrt(2) * np.std(sine.fz_n[500:]) == pytest.approx(1 / math.sqrt(2), rel=0.05)  # -3 dB at 300 Hz
    again = sample_plate(t, fz, np.zeros_like(fz), seed=3)
    assert np.array_equal(again.fz_n, sample_plate(t, fz, np.zeros_like(fz), seed=3).fz_n)
    assert not np.array_equal(again.fz_n, sample_plate(t, fz, np.zeros_like(fz), seed=4).fz_n)


def test_legnet_slip_on_a_plate_record(tmp_path, gait, capsys):
    rec = sample_plate(gait.t_s, gait.f_z_n, gait.f_y_n, seed=1)
    p = tmp_path / "plate.csv"
    write_forceplate_csv(p, rec.t_s, rec.fz_n, rec.fy_n)
    png = tmp_path / "fig34.png"
    args = [str(p), "--mass", str(gait.mass_kg), "--cycle-time", str(gait.cycle_time_s), "--speed",
            str(gait.mean_speed_mps), "--neutral-height", str(gait.z_m[0])]
    assert main(["slip", *args, "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["steps"]) >= 8
    assert all(abs(s["kappa_N_per_m"] / 6100 - 1) < 0.05 and abs(s["q_r0_m"] / 0.171 - 1) < 0.01 for s in out["steps"])
    assert out["table1"]["L2"]["avg"][0] < 2.0 and out["spectrum"]["running"]
    assert png.stat().st_size > 10_000
    assert main(["slip", *args]) == 0
    text = capsys.readouterr().out
    assert "ΔLp,fit/ΔLp,cross" in text and "noise floor" in text


def test_legnet_slip_bad_input_is_one_line_and_non_zero(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("time,force\n1,2\n")
    assert main(["slip", str(p), "--mass", "10", "--cycle-time", "0.5", "--speed", "0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "header" in err[0]
    assert main(["slip", str(tmp_path / "none.csv"), "--mass", "10", "--cycle-time", "0.5", "--speed", "1"]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["slip", str(p), "--mass", "-1", "--cycle-time", "0.5", "--speed", "1"]) == 2
    assert "--mass" in capsys.readouterr().err
    assert main(["slip", str(p), "--mass", "10", "--cycle-time", "0.5"]) == 2
    assert "--speed" in capsys.readouterr().err
    assert main(["slip", str(p), "--mass", "10", "--cycle-time", "0.5", "--speed", "1", "--plot",
                 str(tmp_path / "no" / "f.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_legnet_slip_says_a_walk_is_not_running(tmp_path, capsys):
    t, fz = _walk_forces()
    p = tmp_path / "walk.csv"
    write_forceplate_csv(p, t, fz, np.zeros_like(fz))
    assert main(["slip", str(p), "--mass", "7.5", "--cycle-time", "1.2", "--speed", "0.2"]) == 1
    captured = capsys.readouterr()
    assert "not running" in captured.out and "not at 2 f_c" in captured.err


def test_legnet_slip_from_a_kinematic_recording_says_there_is_no_force_plate(tmp_path, capsys):
    """The LegNet path end to end on a recording of the kinematic robot: a SLIP fit from the estimated pose, and no
    force-plate comparison because that robot computes no forces."""
    rec = tmp_path / "walk.mcap"
    assert main(["run", "--clock", "virtual", "--duration", "3", "--record", str(rec), "--quiet", "--no-pose",
                 "--json"]) == 0
    capsys.readouterr()
    code = main(["slip", "--from-legnet", str(rec), "--json"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["forceplate"] is None and "kinematic robot" in out["forceplate_reason"]
    assert out["inputs"]["robot"] == "kinematic" and out["inputs"]["valid_pose_fraction"] > 0.3
    assert "legs in contact" in out["inputs"]["height_source"]  # no IMU on that robot: no fused body state
    # the default walk is no running: said on stderr and in the report, exit 1 unless --no-spectrum-check
    assert not out["legnet"]["spectrum"]["running"] and code == 1
    assert any("not running" in w for w in out["warnings"]) and "legnet: warning: LegNet fit: the trial is not " \
        "running" in captured.err and "--no-spectrum-check" in captured.err.splitlines()[-1]
    code = main(["slip", "--from-legnet", str(rec), "--json", "--no-spectrum-check"])
    out = json.loads(capsys.readouterr().out)
    assert code == (0 if out["legnet"]["steps"] else 1) and any("not running" in w for w in out["warnings"])
    assert main(["slip", "--from-legnet", str(tmp_path / "none.mcap")]) == 2


def test_the_mujoco_robot_walking_is_rejected_by_the_spectrum_criterion():
    """The seed's criterion on a world no one here wrote: the MuJoCo RHex's slow walk (LegNet seed's 0.2 m/s) through
    the virtual force plate is not running."""
    pytest.importorskip("mujoco")
    from firmware_sim.physics import PhysicsParams, gait, simulate

    robot = gait("walk_0.2")
    traj = simulate(robot, PhysicsParams(warmup_s=1.0), duration_s=2.0 * robot.cycle_time_s + 0.2, seed=0)
    plate = sample_plate(traj.truth.t_s, traj.ground_force_n[:, 2], traj.ground_force_n[:, 0], seed=0)
    c = slip.spectrum_criterion(slip.lowpass_forces(plate.fz_n, plate.rate_hz), plate.rate_hz, robot.cycle_time_s)
    assert not c.running and c.ratio < 0.5


def test_legnet_slip_on_the_virtual_plate_under_the_mujoco_robot(tmp_path, capsys):
    """`legnet slip --virtual-plate`: the heavy robot jogging, its summed contact forces through the plate; the plate
    record written as CSV reads back and gives the same fit through `legnet slip FILE`."""
    pytest.importorskip("mujoco")
    cfg = tmp_path / "jog.toml"
    cfg.write_text("[robot]\ncycle_time_s = 0.32\nduty_factor = 0.45\nsweep_rad = 0.8\nbody_mass_kg = 11.9\n"
                   "[physics]\nwarmup_s = 0.7\n")
    csv_path = tmp_path / "plate.csv"
    assert main(["slip", "--virtual-plate", "--config", str(cfg), "--duration", "1.6", "--no-spectrum-check",
                 "--plate-csv", str(csv_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    steps = out["steps"]
    assert len(steps) >= 6 and 2.0 < out["table1"]["L2"]["avg"][0] < 20.0
    assert all(10_000 < s["kappa_N_per_m"] < 60_000 and 0.14 < s["q_r0_m"] < 0.19 for s in steps)
    inp = out["inputs"]
    assert main(["slip", str(csv_path), "--mass", str(inp["mass_kg"]), "--cycle-time", "0.32", "--speed",
                 repr(inp["forward_speed_mps"]), "--neutral-height", repr(inp["neutral_height_m"]),
                 "--no-spectrum-check", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["table1"]["kappa_N_per_m"][0] == pytest.approx(out["table1"]["kappa_N_per_m"][0], rel=1e-3)


# --- warnings and cells without data -------------------------------------------------------------------------------

def test_weak_results_are_warned_about(tmp_path, gait, capsys):
    """Exact SLIP data fit so well that the plate's 1 % noise floor is above the L1 errors: warned (stderr and JSON);
    a record of two strides: too few steps; a walk fitted with --no-spectrum-check: not running, exit 0."""
    rec = sample_plate(gait.t_s, gait.f_z_n, gait.f_y_n, seed=1)
    p = tmp_path / "plate.csv"
    write_forceplate_csv(p, rec.t_s, rec.fz_n, rec.fy_n)
    args = [str(p), "--mass", str(gait.mass_kg), "--cycle-time", str(gait.cycle_time_s), "--speed",
            str(gait.mean_speed_mps), "--neutral-height", str(gait.z_m[0])]
    assert main(["slip", *args, "--json"]) == 0
    captured = capsys.readouterr()
    warnings = json.loads(captured.out)["warnings"]
    assert len(warnings) == 1 and "noise floor is not well below the L1 errors" in warnings[0]
    assert captured.err == f"legnet: warning: {warnings[0]}\n"
    # "well below" is below half the L1 error of each X (the seed's own Table 1: 0.22-0.45 of it)
    a = slip.analyze_running(rec.fz_n, rec.fy_n, 1000.0, gait.mass_kg, gait.cycle_time_s, gait.mean_speed_mps,
                             float(gait.z_m[0]))
    table = slip.table1(a.steps)
    table["noise_floor"] = {x: 0.45 * table["L1"][x][0] for x in slip.X_NAMES}
    assert slip.analysis_warnings(a, table) == []
    table["noise_floor"]["vz"] = 0.55 * table["L1"]["vz"][0]
    (w,) = slip.analysis_warnings(a, table)
    assert "vz" in w and "y " not in w
    short = int(2.3 * gait.cycle_time_s * 1000)
    write_forceplate_csv(p, rec.t_s[:short], rec.fz_n[:short], rec.fy_n[:short])
    main(["slip", *args, "--json", "--no-spectrum-check"])
    out = json.loads(capsys.readouterr().out)
    assert len(out["steps"]) < slip.MIN_STEPS and any("fewer than 4" in w for w in out["warnings"])
    t, fz = _walk_forces()
    write_forceplate_csv(p, t, fz, np.zeros_like(fz))
    assert main(["slip", str(p), "--mass", "7.5", "--cycle-time", "1.2", "--speed", "0.2", "--no-spectrum-check",
                 "--json"]) == 0
    captured = capsys.readouterr()
    assert any(w.startswith("the trial is not running") for w in json.loads(captured.out)["warnings"])
    assert "legnet: warning: the trial is not running" in captured.err


def test_a_table_cell_without_data_says_why(gait):
    """No "nan ± nan": the kinematic path has no noise floor, short populations no cross-validation, no steps no
    table; each such cell is "n/a [k]" with note k saying why, and JSON gets the reasons in table1.missing."""
    a = slip.analyze_kinematics(gait.t_s, gait.y_m, gait.z_m, gait.mass_kg, gait.cycle_time_s, window_s=0.011)
    table = slip.table1(a.steps)
    text = slip.format_table1(table)
    assert "nan" not in text.lower() and "n/a [1]" in text and "[1] no step has a noise floor" in text
    assert set(table["missing"]) == {f"noise_floor.{x}" for x in slip.X_NAMES}
    short = [s._replace(cross=slip.CrossValidation(0, *[float("nan")] * 6)) for s in a.steps]
    text = slip.format_table1(slip.table1(short))
    assert "nan" not in text.lower() and "10 samples a cross-validation needs" in text
    empty = slip.format_table1(slip.table1([]))
    assert "nan" not in empty.lower() and "no step was fitted" in empty


def test_neutral_height_is_honoured_with_the_virtual_plate(monkeypatch, capsys):
    """--virtual-plate takes the run's own neutral height unless --neutral-height is given (the world is stubbed
    with the exact SLIP runner: what is tested is the option's path, not MuJoCo)."""
    import legnet.analysis.slip as analysis

    g = slip_running_gait(cycles=4)
    rec = sample_plate(g.t_s, g.f_z_n, g.f_y_n, seed=2)
    monkeypatch.setattr(analysis, "virtual_plate_run", lambda *a: (rec, g.mass_kg, g.mean_speed_mps, float(g.z_m[0]),
                                                                 float(g.z_m[0]) - 0.01))
    base = ["slip", "--virtual-plate", "--cycle-time", str(g.cycle_time_s), "--json"]
    main(base)
    run_own = json.loads(capsys.readouterr().out)
    main([*base, "--neutral-height", "0.2"])
    given = json.loads(capsys.readouterr().out)
    assert run_own["inputs"]["neutral_height_m"] == pytest.approx(g.z_m[0])
    assert run_own["inputs"]["true_start_height_m"] == pytest.approx(g.z_m[0] - 0.01)  # reported beside it
    assert run_own["inputs"]["neutral_height_source"] == "legs vertical, standing"
    assert given["inputs"]["neutral_height_m"] == 0.2
    assert abs(run_own["table1"]["q_r0_m"][0] - g.q_r0_m) < 1e-3 < abs(given["table1"]["q_r0_m"][0] - g.q_r0_m)
    assert main([*base, "--neutral-height", "-1"]) == 2
