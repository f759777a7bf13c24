"""Who is down at each MuJoCo sweep point's vertical minima: the measurements behind docs/slip.md `legnet sweep`
"What the defaults give".

Reads a results file of `legnet sweep --world mujoco` (each row's parameters and seed), runs every point again as
the sweep does (the simulation's own force, COM position and velocity, ``host.slip.analyze_simulation``) and prints
per point: its status in the file, the steps fitted, how many of them have both tripods down at the COM's true
vertical minimum, the median share of the vertical load the lesser tripod carries there, the median hip angle of
the loaded tripod there from the stance's centre (the leg offset; the slow phase spans +- sweep / 2: a minimum at
mid-stance is SLIP-like, one at the hand-over an inverted pendulum's), the time with six legs down, the aerial time
and the speed.

    legnet sweep --workers 1 --results sweep.jsonl
    .venv/bin/python benchmarks/bench_sweep_minima.py sweep.jsonl
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a legnet sweep results file (JSON Lines) of the mujoco world")
    args = ap.parse_args()

    from firmware_sim.physics import PhysicsParams, simulate
    from firmware_sim.robot import TRIPOD_OF_LEG, RobotParams
    from host import slip as slipfit
    from legnet.analysis import sweep as sw

    lines = open(args.results).read().splitlines()
    header = json.loads(lines[0])
    if header.get("world") != "mujoco":
        raise SystemExit(f"{args.results}: not a sweep of the mujoco world")
    duration = header["options"].get("duration_s", 3.0)
    rows = {}
    for line in lines[1:]:
        r = json.loads(line)
        rows[r["key"]] = r  # a resumed point's later row counts
    tripod = np.asarray(TRIPOD_OF_LEG)
    print(f"{'sweep':>6} {'t_c':>5} {'offset':>6}  {'status':8} steps both-down lesser-share hip-from-centre "
          f"(half-sweep) six-down aerial speed")
    for r in sorted(rows.values(), key=lambda r: r["index"]):
        tables = sw.split_overrides(r["params"])
        robot = RobotParams(**tables.get("robot", {}))
        physics = PhysicsParams(**{k: tuple(v) if isinstance(v, list) else v
                                   for k, v in tables.get("physics", {}).items()})
        traj = simulate(robot, physics, duration_s=duration, sample_hz=1000.0, seed=r["seed"])
        truth = traj.truth
        mass = robot.body_mass_kg + 6 * physics.leg_mass_kg
        rate = 1.0 / float(np.median(np.diff(truth.t_s)))
        a = slipfit.analyze_simulation(traj.ground_force_n[:, 2], traj.ground_force_n[:, 0], rate, mass,
                                       robot.cycle_time_s, truth.com_m[:, 0], truth.com_m[:, 2],
                                       truth.com_velocity_mps[:, 0], truth.com_velocity_mps[:, 2])
        both, shares, hips = 0, [], []
        for s in a.steps:
            i = s.start_index
            c = truth.contact[i]
            fz = np.abs(truth.toe_force_n[i, :, 2])
            fa, fb = fz[tripod == 0].sum(), fz[tripod == 1].sum()
            if c[tripod == 0].any() and c[tripod == 1].any():
                both += 1
                shares.append(min(fa, fb) / (fa + fb))
            loaded = 0 if fa >= fb else 1
            hips.append(float(np.mean(truth.hip_angle_rad[i][tripod == loaded])) - robot.leg_offset_rad)
        med = (lambda v: float(np.median(v)) if v else math.nan)
        six = 100.0 * float(np.mean(truth.contact.sum(axis=1) == 6))
        print(f"{robot.sweep_rad:6.2f} {robot.cycle_time_s:5.2f} {robot.leg_offset_rad:+6.2f}  {r['status']:8} "
              f"{len(a.steps):5d} {both:9d} {med(shares):12.2f} {med(hips):+15.2f} ({0.5 * robot.sweep_rad:.2f}) "
              f"{six:7.1f}% {100.0 * traj.aerial_fraction:5.1f}% {traj.speed_mps:5.2f}"
              + ("" if a.steps else f"  no step: {sorted({why for *_, why in a.skipped})[:1]}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
