"""The fused body-state filter's cost per cycle (host/bodystate.py ``update``), on a MuJoCo jog's records and the body
unit's IMU samples (target: <= 20 us a cycle, docs/estimation.md "The fused body state"). Prints the median over
``--runs`` of the per-cycle mean (process CPU time, which a loaded machine inflates less than the wall clock, and wall
clock), and the p50/p99 of single cycles (wall clock), beside the tripod pose's ``update`` on the same records.

    .venv/bin/python benchmarks/bench_bodystate.py [--seconds 10] [--runs 3]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from firmware_sim.physics.gaits import named_overrides
from host.bodystate import BodyStateEstimator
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
    means, cpus, singles = [], [], []
    for _ in range(args.runs):
        est = BodyStateEstimator(cal, params)
        per = np.empty(len(records))
        t_all, c_all = time.perf_counter(), time.process_time()
        for k, (r, p, c) in enumerate(zip(records, poses, log.chunks)):
            t0 = time.perf_counter_ns()
            est.update(r, p, c.t_ns, c.gyro_rps, c.accel_mps2)
            per[k] = time.perf_counter_ns() - t0
        means.append((time.perf_counter() - t_all) / len(records) * 1e6)
        cpus.append((time.process_time() - c_all) / len(records) * 1e6)
        singles.append(per)
        if not est.started:
            raise SystemExit("bench_bodystate: the filter never started (no valid tripod pose): nothing measured")
    pose_walls = []
    for _ in range(args.runs):
        pe = PoseEstimator(cal, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg))
        t0 = time.process_time()
        for r in records:
            pe.update(r)
        pose_walls.append((time.process_time() - t0) / len(records) * 1e6)
    one = np.concatenate(singles) / 1e3
    print(f"cycles {len(records)} (jog, MuJoCo world, {args.seconds:g} s), runs {args.runs}; filter running from "
          f"cycle {int(np.argmax([p.valid for p in poses]))}, {est.rejected} leg updates gated")
    print(f"fused body state update: {statistics.median(cpus):.1f} us of CPU a cycle, {statistics.median(means):.1f} us "
          f"of wall clock (medians of runs); single cycles "
          f"p50 {np.percentile(one, 50):.1f} us, p99 {np.percentile(one, 99):.1f} us; target <= 20 us")
    print(f"tripod pose update (for scale): {statistics.median(pose_walls):.1f} us of CPU a cycle")


if __name__ == "__main__":
    main()
