"""Cost per cycle of the recording's Foxglove channels and the live pose: a 10 s virtual run's records are
fed to the pose estimator and the FoxgloveView into a Recorder, and the time per cycle of each stage is printed
(median of 3 passes). These run in the master's event loop with --record (and in `legnet master --record`).

    .venv/bin/python benchmarks/bench_views.py
"""
import statistics
import tempfile
import time
from pathlib import Path

from host.estimator import PoseEstimator
from legnet.analysis.estimation import record_walk, virtual_calibration
from legnet.config import from_dict
from legnet.records.foxglove import FoxgloveView, RecorderSink
from legnet.records.recording import Recorder
from protocol.schedule import CycleSchedule


def main():
    cfg = from_dict({"run": {"clock": "virtual"}})
    cal = virtual_calibration(cfg)[0]
    _, records = record_walk(cfg, 3000)
    ests = [PoseEstimator(cal, cfg.robot.hip_positions_m).update(r) for r in records]
    figures = {"estimator update": [], "view messages": [], "view + recorder (file)": [], "cycle record only": []}
    for _ in range(3):
        est = PoseEstimator(cal, cfg.robot.hip_positions_m)
        t0 = time.perf_counter()
        for r in records:
            est.update(r)
        figures["estimator update"].append((time.perf_counter() - t0) / len(records))
        view = FoxgloveView(6, CycleSchedule(cfg.protocol).slack_ns, calibration=cal, hip_positions_m=cfg.robot.hip_positions_m)
        t0 = time.perf_counter()
        for r, e in zip(records, ests):
            view.messages(r, e)
        figures["view messages"].append((time.perf_counter() - t0) / len(records))
        with tempfile.TemporaryDirectory() as d:
            rec = Recorder(Path(d) / "v.mcap", config={}, seed=0)
            view = FoxgloveView(6, CycleSchedule(cfg.protocol).slack_ns, calibration=cal, hip_positions_m=cfg.robot.hip_positions_m)
            view.sinks.append(RecorderSink(rec))
            t0 = time.perf_counter()
            for r, e in zip(records, ests):
                view.publish(r, e)
            figures["view + recorder (file)"].append((time.perf_counter() - t0) / len(records))
            t0 = time.perf_counter()
            for r in records:
                rec.cycle(r)
            figures["cycle record only"].append((time.perf_counter() - t0) / len(records))
            rec.close()
    period_us = 1e6 / cfg.protocol.cycle_hz
    for name, xs in figures.items():
        m = statistics.median(xs) * 1e6
        print(f"{name:<26} {m:7.1f} us per cycle  ({100 * m / period_us:4.1f} % of the {period_us:.0f} us cycle)")


if __name__ == "__main__":
    main()
