"""The fused body-state filter's cost per cycle (host/bodystate.py ``update``), on a MuJoCo jog's records and the body
unit's IMU samples (target: <= 20 us a cycle, docs/estimation.md "The fused body state"). Prints, for the compiled
step (host/_bodystate_c.c) and the numpy one, interleaved run by run, the median over ``--runs`` of the per-cycle mean
(process CPU time, which a loaded machine inflates less than the wall clock, and wall clock) and the p50/p99 of single
cycles (wall clock); the largest difference between the two steps' estimates; and the tripod pose's ``update`` on the
same records, for scale.

    .venv/bin/python benchmarks/bench_bodystate.py [--seconds 10] [--runs 3]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from firmware_sim.physics.gaits import named_overrides
import host.bodystate as bs
from host.bodystate import BodyStateEstimator, stack_states
from host.estimator import PoseEstimator
from legnet.analysis.estimation import (ImuLog, body_state_params, foot_arc_of, record_walk_with_truth,
                                        virtual_calibration)
from legnet.config import from_dict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    cfg = from_dict({"robot": {"model": "mujoco"}, "run": {"clock": "virtual"}})
    cfg = from_dict(named_overrides("jog", cfg.robot, cfg.physics), cfg)
    cal, _ = virtual_calibration(cfg)
    logs = []
    _, records, _ = record_walk_with_truth(cfg, round(args.seconds * 300), lambda net: logs.append(ImuLog(net)))
    log = logs[0]
    pose_est = PoseEstimator(cal, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg))  # one estimator, the run's
    poses = [pose_est.update(r) for r in records]
    params = body_state_params(cfg, log.gyro_bias_rps, log.gyro_bias_sigma_rps)
    paths = [True, False] if bs._compiled is not None else [False]  # the compiled step, and numpy's beside it
    figures = {c: ([], [], []) for c in paths}
    outputs = {}
    for _ in range(args.runs):
        for compiled in paths:  # interleaved, so that the machine's load falls on both alike
            means, cpus, singles = figures[compiled]
            est = BodyStateEstimator(cal, params, compiled=compiled)
            per = np.empty(len(records))
            out = []
            t_all, c_all = time.perf_counter(), time.process_time()
            for k, (r, p, c) in enumerate(zip(records, poses, log.chunks)):
                t0 = time.perf_counter_ns()
                out.append(est.update(r, p, c.t_ns, c.gyro_rps, c.accel_mps2))
                per[k] = time.perf_counter_ns() - t0
            means.append((time.perf_counter() - t_all) / len(records) * 1e6)
            cpus.append((time.process_time() - c_all) / len(records) * 1e6)
            singles.append(per)
            outputs[compiled] = stack_states(out)
            if not est.started:
                raise SystemExit("bench_bodystate: the filter never started (no valid tripod pose): nothing measured")
    pose_walls = []
    for _ in range(args.runs):
        pe = PoseEstimator(cal, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg))
        t0 = time.process_time()
        for r in records:
            pe.update(r)
        pose_walls.append((time.process_time() - t0) / len(records) * 1e6)
    print(f"cycles {len(records)} (jog, MuJoCo world, {args.seconds:g} s), runs {args.runs}; filter running from "
          f"cycle {int(np.argmax([p.valid for p in poses]))}, {est.rejected} leg updates gated")
    for compiled in paths:
        means, cpus, singles = figures[compiled]
        one = np.concatenate(singles) / 1e3
        print(f"fused body state update ({'compiled' if compiled else 'numpy'} step): {statistics.median(cpus):.1f} us "
              f"of CPU a cycle, {statistics.median(means):.1f} us of wall clock (medians of runs); single cycles "
              f"p50 {np.percentile(one, 50):.1f} us, p99 {np.percentile(one, 99):.1f} us; target <= 20 us")
    if len(paths) == 2:
        a, b = outputs[True], outputs[False]
        diff = max(float(np.nanmax(np.abs(a[k] - b[k]), initial=0.0)) for k in a if a[k].dtype.kind == "f")
        print(f"compiled - numpy: largest difference of an estimate {diff:.1e}, contacts "
              f"{'equal' if np.array_equal(a['contact'], b['contact']) else 'DIFFERENT'}")
    else:
        print("(host/_bodystate_c is not built: numpy step only)")
    print(f"tripod pose update (for scale): {statistics.median(pose_walls):.1f} us of CPU a cycle")


if __name__ == "__main__":
    main()
