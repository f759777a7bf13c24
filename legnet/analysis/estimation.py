"""The estimators on the network: calibration from the virtual benchtop, the live pose consumer of `legnet run`, and
`legnet evaluate` (the seed's Table 2 and pose errors against the virtual robot's ground truth).

The estimators themselves live in host/ and know nothing of the runtime; this module feeds them CycleRecords exactly as
the robot's host would, and, for evaluation only, lines their output up with the robot's truth at the sampling instants.
"""
from __future__ import annotations

import dataclasses
import hashlib
import struct
import time
from itertools import chain

import numpy as np

from firmware_sim.adc import factory_offset_q4
from firmware_sim.benchtop import BenchtopParams, run_benchtop_legs
from firmware_sim.robot import RobotParams
from host.calibration import AdcConversion, Calibration, calibration_from_sysid
from host.estimator import PoseEstimator, records_to_arrays
from host.legmodel import nrmse_percent
from host.stance import (
    StanceParams,
    Support,
    calibrate_thresholds,
    detection_accuracy,
    support_labels_from_contact,
)
from host.sysid import BenchData, identify
from legnet.clocks import VirtualClock
from legnet.config import Config, from_dict
from legnet.network import VirtualNetwork
from legnet.stats import LatencyHistogram

_PLACEHOLDER_STANCE = StanceParams(0.5e-3, 2e-3)


def adc_conversion(config: Config) -> AdcConversion:
    """The host's view of every slave's ADC at power-up (SPEC 6.8 registers, firmware_sim/adc.py)."""
    bits = config.protocol.sample_bits
    return AdcConversion(bits=bits, full_scale_ue=config.adc.full_scale_ue, gain_q12=4096,
                         offset_q4=factory_offset_q4(config.adc, bits))


def bench_data(config: Config, seed: int = 0) -> BenchData:
    """The virtual benchtop session of all six legs, as host/sysid reads it from a CSV."""
    d = run_benchtop_legs(config.robot, params=BenchtopParams(), seed=seed)
    return BenchData(d.leg, d.strain_ue, d.length_m, d.deflection_rad, d.force_normal_n, d.force_shear_n)


def record_walk(config: Config, n_cycles: int):
    """Run the virtual network and keep every record; returns (network, records)."""
    clock = VirtualClock()
    net = VirtualNetwork(config, clock)
    records = []
    net.master.on_record.append(records.append)
    clock.run(lambda: net.master.run(n_cycles, start_ns=net.epoch_ns))
    return net, records


def truth_at(net: VirtualNetwork, sample_time_ns: np.ndarray):
    return net.robot.truth((np.asarray(sample_time_ns, dtype=np.int64) - net.epoch_ns) / 1e9)


def calibrate_stance(config: Config, calibration: Calibration, seconds: float = 10.0) -> StanceParams:
    """The co-planarity thresholds, calibrated on a labelled walk (seed 5.2: 'we empirically pick a threshold'; here
    the pick is the accuracy-maximising hysteresis pair against the virtual robot's contact truth)."""
    net, records = record_walk(config, round(seconds * config.protocol.cycle_hz))
    est = PoseEstimator(calibration, config.robot.hip_positions_m, _PLACEHOLDER_STANCE)
    batch = est.estimate_batch(*records_to_arrays(records))
    labels = support_labels_from_contact(truth_at(net, batch.sample_time_ns).contact)
    return calibrate_thresholds(batch.rho_rms_m, labels)


def virtual_calibration(config: Config, seed: int = 0, with_stance: bool = True) -> tuple[Calibration, dict]:
    """Calibration from the virtual benchtop (seed 4.1), plus stance thresholds from a labelled calibration walk."""
    results = identify(bench_data(config, seed))
    cal = calibration_from_sysid(results, adc_conversion(config), source=f"legnet virtual benchtop, seed {seed}")
    if with_stance:
        walk = dataclasses.replace(config, run=dataclasses.replace(config.run, seed=seed + 1000))
        cal = cal.with_stance(calibrate_stance(walk, cal))
    return cal, results


_NAN = float("nan")
_FLOAT_PACKS: dict = {}
_EST_HEAD = struct.Struct("<qqbq?")


def estimate_bytes(e) -> bytes:
    """A PoseEstimate's canonical bytes for ``estimate_digest``: little-endian cycle, sampling instant, support,
    stride, valid, the six leg flags, then every float as ``<d`` (one fixed NaN pattern, whatever produced it):
    l, delta, toes, rho, pose."""
    floats = [*e.length_m, *e.deflection_rad, *chain.from_iterable(e.toe_body_m), e.rho_rms_m, e.rho_seed_m2,
              e.roll_rad, e.pitch_rad, e.yaw_rad, e.height_m, *e.position_m]
    pack = _FLOAT_PACKS.get(len(floats))
    if pack is None:
        pack = _FLOAT_PACKS[len(floats)] = struct.Struct(f"<{len(floats)}d").pack
    # one pack call for all floats (issue 12: this ran once per float per cycle); x != x is NaN, packed as float("nan")
    return (_EST_HEAD.pack(e.cycle, e.sample_time_ns, int(e.support), int(e.stride), bool(e.valid))
            + bytes(map(bool, e.leg_valid)) + pack(*[_NAN if x != x else x for x in floats]))


async def _nothing() -> None:
    return None


class LivePose:
    """The live consumer of `legnet run` (and of `legnet replay`): reads a record stream and keeps the latest
    estimate. ``on_estimate`` hooks get (record, estimate) for every cycle (the Foxglove view, the monitor)."""

    def __init__(self, calibration: Calibration, hip_positions_m):
        self.calibration = calibration
        self.estimator = PoseEstimator(calibration, hip_positions_m)
        self.latest = None
        self.latest_valid = None
        self.estimates = 0
        self.valid = 0
        self.latency_ns = LatencyHistogram()  # update time per record, bounded however long the run
        self.digest = hashlib.sha256()
        self.on_estimate: list = []

    def attach(self, net, queue_length: int = 1024):
        """Subscribe to the network's master (or any record source with ``subscribe``: a replay) now, before its first
        cycle, and return the consuming coroutine.

        On a virtual clock the records come through a synchronous ``on_record`` hook instead (issue 12): virtual time
        has no lag for a queue to absorb, and the asyncio hand-off per record cost as much as the estimate. The
        estimates are the same, record by record (a bounded queue there could only lose records that the virtual
        clock's fast-forward had not yet let the consumer take)."""
        source = getattr(net, "master", net)
        if getattr(getattr(net, "clock", None), "virtual", False) and hasattr(source, "on_record"):
            source.on_record.append(self.take)
            return _nothing()
        return self.consume(source.subscribe(queue_length))

    async def consume(self, subscription) -> None:
        async for record in subscription:
            self.take(record)

    def take(self, record) -> None:
        """Estimate one record."""
        t0 = time.perf_counter_ns()
        est = self.estimator.update(record)
        self.latency_ns.add(time.perf_counter_ns() - t0)
        self.estimates += 1
        self.latest = est
        self.digest.update(estimate_bytes(est))
        if est.valid:
            self.valid += 1
            self.latest_valid = est
        for hook in self.on_estimate:
            hook(record, est)

    def status(self) -> str:
        e = self.latest_valid
        if e is None:
            return "pose: -"
        sup = Support(self.latest.support).name.lower() if self.latest is not None else "-"
        return (f"pose roll {np.degrees(e.roll_rad):+5.2f} pitch {np.degrees(e.pitch_rad):+5.2f} deg "
                f"h {1e3 * e.height_m:5.1f} mm yaw {np.degrees(e.yaw_rad):+6.1f} deg [{sup}]")

    def summary(self) -> dict:
        e = self.latest_valid
        return {
            "estimates": self.estimates,
            "valid": self.valid,
            "estimate_digest": self.digest.hexdigest(),
            "update_us": {k: v for k, v in self.latency_ns.summary_us().items() if k != "max"},
            "last_valid": None if e is None else {
                "cycle": e.cycle, "roll_deg": float(np.degrees(e.roll_rad)), "pitch_deg": float(np.degrees(e.pitch_rad)),
                "yaw_deg": float(np.degrees(e.yaw_rad)), "height_mm": 1e3 * e.height_m,
                "position_m": [float(x) for x in e.position_m]},
        }


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def evaluate_run(config: Config, calibration: Calibration, seconds: float) -> tuple[dict, dict]:
    """One walk: the estimator fed live record by record, scored against truth. Returns (figures, traces)."""
    net, records = record_walk(config, round(seconds * config.protocol.cycle_hz))
    est = PoseEstimator(calibration, config.robot.hip_positions_m)
    estimates = [est.update(r) for r in records]  # the streaming path, as on the robot
    t_ns = np.array([e.sample_time_ns for e in estimates])
    truth = truth_at(net, t_ns)
    leg_valid = np.array([e.leg_valid for e in estimates])
    l_hat = np.array([e.length_m for e in estimates])
    d_hat = np.array([e.deflection_rad for e in estimates])
    # seed Table 2: NRMSE over the legs' valid samples, normalised by d_max of the true data (seed 4.1)
    per_leg_l = [nrmse_percent(truth.leg_length_m[leg_valid[:, i], i], l_hat[leg_valid[:, i], i]) for i in range(6)]
    per_leg_d = [nrmse_percent(truth.deflection_rad[leg_valid[:, i], i], d_hat[leg_valid[:, i], i]) for i in range(6)]
    labels = support_labels_from_contact(truth.contact)
    support = np.array([e.support for e in estimates])
    valid = np.array([e.valid for e in estimates])
    tripod_true = (labels == Support.TRIPOD_A) | (labels == Support.TRIPOD_B)
    scored = valid & tripod_true
    roll = np.array([e.roll_rad for e in estimates])
    pitch = np.array([e.pitch_rad for e in estimates])
    yaw = np.array([e.yaw_rad for e in estimates])
    height = np.array([e.height_m for e in estimates])
    pos = np.array([e.position_m for e in estimates])
    strides = np.array([e.stride for e in estimates])
    yaw_err = yaw - truth.rpy_rad[:, 2]
    yaw_err -= yaw_err[np.nonzero(valid)[0][0]] if valid.any() else 0.0
    n_strides = max(1, int(strides.max()) + 1)
    walked = float(np.linalg.norm(truth.body_position_m[-1, :2] - truth.body_position_m[0, :2]))
    pos_err = np.linalg.norm((pos[:, :2] - pos[valid][0, :2]) - (truth.body_position_m[:, :2] - truth.body_position_m[valid][0, :2]), axis=1) if valid.any() else np.array([np.nan])
    last_valid = np.nonzero(valid)[0][-1] if valid.any() else 0
    figures = {
        "speed_mps": config.robot.speed_mps,
        "seed": config.run.seed,
        "ber": config.link.ber,
        "cycles": len(records),
        "l_nrmse_pct": float(np.mean(per_leg_l)),
        "delta_nrmse_pct": float(np.mean(per_leg_d)),
        "l_nrmse_pct_per_leg": per_leg_l,
        "delta_nrmse_pct_per_leg": per_leg_d,
        "roll_rms_deg": float(np.degrees(_rms(roll[scored] - truth.rpy_rad[scored, 0]))),
        "pitch_rms_deg": float(np.degrees(_rms(pitch[scored] - truth.rpy_rad[scored, 1]))),
        "height_rms_mm": 1e3 * _rms(height[scored] - truth.body_position_m[scored, 2]),
        "yaw_drift_deg_per_stride": float(np.degrees(abs(yaw_err[last_valid]))) / n_strides,
        "position_drift_pct_of_distance": float(100 * pos_err[last_valid] / walked) if walked > 0 else float("nan"),
        "stance_accuracy_pct": 100 * detection_accuracy(support, labels),
        "valid_pose_pct": float(100 * valid.mean()),
        "strides": n_strides,
        "samples_lost_pct": float(100 * (1 - leg_valid.mean())),
    }
    traces = {"t_s": (t_ns - net.epoch_ns) / 1e9, "l": l_hat, "l_true": truth.leg_length_m, "d": d_hat,
              "d_true": truth.deflection_rad, "roll": roll, "roll_true": truth.rpy_rad[:, 0], "pitch": pitch,
              "pitch_true": truth.rpy_rad[:, 1], "height": height, "height_true": truth.body_position_m[:, 2],
              "valid": valid}
    return figures, traces


TARGETS = {"l_nrmse_pct": 1.1, "delta_nrmse_pct": 5.0, "roll_rms_deg": 0.5, "pitch_rms_deg": 0.5, "height_rms_mm": 2.0}


def evaluate(config: Config, speeds=(0.2, 0.45), runs: int = 3, seconds: float = 20.0, ber: float = 1e-4,
             calibration: Calibration | None = None, seed: int = 0, on_run=None) -> tuple[dict, dict]:
    """The seed's two walking speeds, several runs each, through the whole chain. ``on_run(figures)`` is called
    after each run (progress)."""
    results = []
    traces = {}
    for v in speeds:
        robot = RobotParams.for_speed(v, **{f.name: getattr(config.robot, f.name) for f in dataclasses.fields(RobotParams)
                                            if f.name not in ("cycle_time_s", "forward_speed_mps")})
        for i in range(runs):
            run_seed = seed + 100 * i + round(1000 * v)
            cfg = from_dict({"link": {"ber": ber}, "run": {"seed": run_seed, "clock": "virtual"}},
                            dataclasses.replace(config, robot=robot))
            cal = calibration or virtual_calibration(cfg, seed=seed)[0]
            figures, tr = evaluate_run(cfg, cal, seconds)
            figures["run"] = i
            results.append(figures)
            traces.setdefault(v, tr)
            if on_run is not None:
                on_run(figures)
    worst = {k: max(r[k] for r in results) for k in TARGETS}
    stance_min = min(r["stance_accuracy_pct"] for r in results)
    verdicts = {k: worst[k] <= t for k, t in TARGETS.items()}
    verdicts["stance_accuracy_pct"] = stance_min >= 98.0
    return {"runs": results, "worst": {**worst, "stance_accuracy_pct": stance_min}, "targets": {**TARGETS, "stance_accuracy_pct": 98.0},
            "met": verdicts, "seconds_per_run": seconds, "ber": ber}, traces


def render_evaluation(report: dict) -> str:
    lines = ["Table 2 (seed): leg configuration NRMSE per run, % of d_max; pose errors during tripod support",
             "speed m/s  run   l %    delta %   roll deg  pitch deg  height mm  yaw deg/stride  pos drift %  stance %  valid %"]
    for r in report["runs"]:
        lines.append(f"{r['speed_mps']:8.3f}  {r['run']:>3}  {r['l_nrmse_pct']:5.2f}  {r['delta_nrmse_pct']:7.2f}   "
                     f"{r['roll_rms_deg']:8.3f}  {r['pitch_rms_deg']:9.3f}  {r['height_rms_mm']:9.3f}  "
                     f"{r['yaw_drift_deg_per_stride']:14.4f}  {r['position_drift_pct_of_distance']:11.2f}  "
                     f"{r['stance_accuracy_pct']:8.2f}  {r['valid_pose_pct']:7.1f}")
    lines.append("")
    for k, target in report["targets"].items():
        w = report["worst"][k]
        cmp = ">=" if k == "stance_accuracy_pct" else "<="
        lines.append(f"  [{'met' if report['met'][k] else 'NOT MET'}] {k}: worst {w:.3f} (target {cmp} {target})")
    return "\n".join(lines)


def evaluation_plot(traces: dict, path: str) -> None:
    """Seed Figs. 5 and 7: estimated over true traces (one leg's l and delta; roll, pitch, height)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted(traces)
    fig, axes = plt.subplots(5, len(speeds), figsize=(6 * len(speeds), 11), squeeze=False, sharex="col")
    for c, v in enumerate(speeds):
        tr = traces[v]
        t = tr["t_s"]
        m = t < t[0] + 3.0
        for r, (key, scale, unit) in enumerate((("l", 1e3, "l leg 0 (mm)"), ("d", 180 / np.pi, "delta leg 0 (deg)"),
                                                ("roll", 180 / np.pi, "roll (deg)"), ("pitch", 180 / np.pi, "pitch (deg)"),
                                                ("height", 1e3, "height (mm)"))):
            ax = axes[r][c]
            est, true = tr[key], tr[key + "_true"]
            if est.ndim == 2:
                est, true = est[:, 0], true[:, 0]
            else:
                est = np.where(tr["valid"], est, np.nan)
            ax.plot(t[m], true[m] * scale, color="black", linewidth=1, label="true")
            ax.plot(t[m], est[m] * scale, ".", markersize=2, color="#c44e52", label="estimated")
            ax.set_ylabel(unit)
            if r == 0:
                ax.set_title(f"{v} m/s")
                ax.legend(fontsize=7)
        axes[-1][c].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
