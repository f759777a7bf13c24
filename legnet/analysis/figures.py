"""`legnet plot FILE.mcap --figure ...`: the seed's figures from a recording (matplotlib, no display needed).

- ``leg-states``: seed Fig. 5: each leg's effective length l (top row) and deflection delta (bottom row) over the first
  seconds, the estimate (dashed) over the truth (solid) where the recording has a truth.
- ``pose``: seed Fig. 7: roll, pitch, yaw, height and x, y of the body, estimate (dashed) over truth (solid); the
  estimate exists only in tripod support (seed 5.2), so it has gaps.
- ``timing``: the measured link timing against the budget (`legnet timing --plot`).
- ``link``: per slot the share of valid samples per second, and each cycle's lateness against the schedule's slack.

Estimates and truth are read by legnet/analysis/channels.py (the reader `legnet evaluate --recording` scores from:
SI arrays joined by cycle; degrees and millimetres only at the axis). Estimates: the recording's own
(``/legnet/estimate/*``, what the live run computed), else the pose estimator run over
its records with the stored calibration (or the virtual benchtop's). Truth: ``/legnet/truth/state`` when the recording
has it (`legnet run --record` writes it, legnet/analysis/recorded.py), else, for a recording of `legnet run` on the
kinematic robot, that robot's own truth at the sampling instants (its own kinematics, not the estimators'); a recording
of real slaves has no truth and shows the estimate alone.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

FIGURES = ("leg-states", "pose", "timing", "link")  # legnet/cli/export.py repeats them (the parser must not import matplotlib)
SHOW_SECONDS = 3.0  # the seed's Figs. 5 and 7 show a few strides


def estimates(rec, cfg, calibration, channels=None, records=None):
    """(Estimates, source) over the cycles (analysis/channels.py, SI units): the recording's own (``channels`` as
    read by ChannelReader, else read from ``rec``), or the pose estimator run over its records (``records``, else
    those of ``rec``) with ``calibration``."""
    from legnet.analysis.channels import Estimates, read_channels

    channels = read_channels(rec) if channels is None else channels
    if channels.estimates is not None:
        return channels.estimates, "recorded estimates"
    from host.estimator import PoseEstimator, records_to_arrays
    from legnet.analysis.estimation import foot_arc_of
    from legnet.records.replay import recorded_records

    if records is None:
        records, _ = recorded_records(rec, cfg)
    b = PoseEstimator(calibration, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg)).estimate_batch(*records_to_arrays(records))
    return (Estimates(cycle=b.cycle, sample_time_ns=b.sample_time_ns, valid=b.valid, support=b.support,
                      roll_rad=b.roll_rad, pitch_rad=b.pitch_rad, yaw_rad=b.yaw_rad, height_m=b.height_m,
                      x_m=b.position_m[:, 0], y_m=b.position_m[:, 1], leg_valid=b.leg_valid, length_m=b.length_m,
                      deflection_rad=b.deflection_rad, leg_fault=getattr(b, "leg_fault", None)),
            "estimator run over the records")


def truth(rec, cfg, est, channels=None, first_cycle=None):
    """(Truth at the estimates' cycles, source), or (None, None) (module docstring). ``first_cycle``: the recording's
    first cycle message (default ``rec.cycles[0]``), which ties link time to the virtual robot's clock."""
    from legnet.analysis.channels import Truth, read_channels

    channels = read_channels(rec) if channels is None else channels
    recorded = channels.truth_at(est.cycle)
    if recorded is not None:
        return recorded, "recorded truth"
    first = first_cycle if first_cycle is not None else (rec.cycles[0] if rec.cycles else None)
    raw = rec.config
    sources = [s.get("source", {}).get("kind") for s in raw.get("slaves", [])] if isinstance(raw.get("slaves"), list) else []
    if ("link_url" in raw or first is None or (sources and any(k != "robot" for k in sources))
            or raw.get("robot", {}).get("model", "kinematic") != "kinematic"):
        return None, None  # real slaves, a bridge, strain not from the kinematic robot, or the MuJoCo world without its truth
    from firmware_sim.robot import VirtualRobot
    from protocol.schedule import CycleSchedule

    # the network's epoch is cycle 0's deadline: its record's sampling instant less its lateness and the latch offset
    epoch = first["sample_time_ns"] - first.get("lateness_ns", 0) - CycleSchedule(cfg.protocol).latch_offset_ns
    t_s = (np.asarray(est.sample_time_ns, dtype=np.int64) - epoch) / 1e9
    tr = VirtualRobot(cfg.robot).truth(t_s)
    rpy = np.array(tr.rpy_rad, dtype=float)
    rpy[:, 2] = np.unwrap(rpy[:, 2])
    return (Truth(cycle=est.cycle, sample_time_ns=est.sample_time_ns, t_s=t_s, leg_length_m=tr.leg_length_m,
                  deflection_rad=tr.deflection_rad, hip_angle_rad=tr.hip_angle_rad, contact=tr.contact,
                  body_position_m=tr.body_position_m, rpy_rad=rpy), "virtual robot")


def leg_length_nrmse_pct(est, tru) -> list[float]:
    """Per leg, the NRMSE (%) of the estimated leg length over the cycles its estimate is valid: the figure's
    annotation, computed as `legnet evaluate` computes ``l_nrmse_pct_per_leg`` (evaluation.score)."""
    from legnet.analysis.evaluation import _nrmse

    return [_nrmse(tru.leg_length_m[est.leg_valid[:, i], i], est.length_m[est.leg_valid[:, i], i]) for i in range(6)]


def _window(t_s: np.ndarray) -> np.ndarray:
    return t_s < (t_s[0] if t_s.size else 0.0) + SHOW_SECONDS


# the drawn quantities, SI arrays converted to the axis's units here only
_LEG_ROWS = (("length_m", "l (mm)", 1e3), ("deflection_rad", "delta (deg)", 180 / np.pi))
_POSE_ROWS = (("roll (deg)", lambda e: e.roll_rad, lambda t: t.rpy_rad[:, 0], 180 / np.pi),
              ("pitch (deg)", lambda e: e.pitch_rad, lambda t: t.rpy_rad[:, 1], 180 / np.pi),
              ("yaw (deg)", lambda e: e.yaw_rad, lambda t: t.rpy_rad[:, 2], 180 / np.pi),
              ("height (mm)", lambda e: e.height_m, lambda t: t.body_position_m[:, 2], 1e3),
              ("x (m)", lambda e: e.x_m, lambda t: t.body_position_m[:, 0], 1.0),
              ("y (m)", lambda e: e.y_m, lambda t: t.body_position_m[:, 1], 1.0))
_TIED = ("yaw (deg)", "x (m)", "y (m)")  # the estimator's world frame is tied at its first valid cycle


def leg_states_figure(est, tru, path: str, title: str, truth_source: str | None = None) -> list[float] | None:
    """Seed Fig. 5; returns the per-leg l NRMSE (%) it annotates (None without a truth)."""
    t = (est.sample_time_ns - est.sample_time_ns[0]) / 1e9
    m = _window(t)
    nrmse = leg_length_nrmse_pct(est, tru) if tru is not None else None
    fig, axes = plt.subplots(2, 6, figsize=(18, 5.5), sharex=True, squeeze=False)
    for leg in range(6):
        for row, (key, unit, scale) in enumerate(_LEG_ROWS):
            ax = axes[row][leg]
            if tru is not None:
                true = tru.leg_length_m if key == "length_m" else tru.deflection_rad
                ax.plot(t[m], scale * true[m, leg], color="black", linewidth=1, label=f"true ({truth_source})")
            ax.plot(t[m], scale * getattr(est, key)[m, leg], "--", color="#c44e52", linewidth=1, label="estimated")
            if leg == 0:
                ax.set_ylabel(unit)
            if row == 0:
                ax.set_title(f"leg {leg}" + (f" (l NRMSE {nrmse[leg]:.3f} %)" if nrmse is not None else ""), fontsize=9)
            else:
                ax.set_xlabel("time (s)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"leg configuration states, seed Fig. 5 style: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return nrmse


def pose_curves(est, tru) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """(axis label, estimate, truth or None) per row of the pose figure, in the axis's units."""
    out = []
    for unit, get_est, get_true, scale in _POSE_ROWS:
        e = scale * get_est(est)
        true = None
        if tru is not None:
            true = scale * get_true(tru)
            if unit in _TIED:  # (host/estimator.py): compare from there
                first = np.flatnonzero(np.isfinite(e))
                if first.size:
                    true = true - true[first[0]] + e[first[0]]
        out.append((unit, e, true))
    return out


def fused_curves(fused, curves) -> list[np.ndarray]:
    """The fused body state (legnet/analysis/bodylive.py ``BodyColumns.at``, at the estimates' cycles) per row of
    ``pose_curves``, in the axis's units; its yaw and horizontal position (its own world frame) start where the
    drawn truth is at its first estimate."""
    out = []
    for (unit, get_est, _, scale), (_, _, true) in zip(_POSE_ROWS, curves):
        f = scale * get_est(fused)
        if unit in _TIED and true is not None:
            first = np.flatnonzero(np.isfinite(f) & np.isfinite(true))
            if first.size:
                f = f - f[first[0]] + true[first[0]]
        out.append(f)
    return out


def pose_figure(est, tru, path: str, title: str, truth_source: str | None = None, fused=None) -> None:
    """Seed Fig. 7: the tripod pose (and, where recorded, the fused body state over every cycle) over the truth."""
    t = (est.sample_time_ns - est.sample_time_ns[0]) / 1e9
    m = _window(t)
    curves = pose_curves(est, tru)
    fused_rows = fused_curves(fused, curves) if fused is not None else [None] * len(curves)
    fig, axes = plt.subplots(len(curves), 1, figsize=(8, 11), sharex=True)
    for ax, (unit, e, true), f in zip(axes, curves, fused_rows):
        if true is not None:
            ax.plot(t[m], true[m], color="black", linewidth=1, label=f"true ({truth_source})")
        ax.plot(t[m], e[m], "--", color="#c44e52", linewidth=1.2, label="estimated (tripod support)")
        if f is not None:
            ax.plot(t[m], f[m], color="#4c72b0", linewidth=1.0, alpha=0.9, label="fused (IMU + legs, every cycle)")
        ax.set_ylabel(unit)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"body pose, seed Fig. 7 style: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


class CycleArrays:
    """What the link figure draws of each cycle (sampling instant, lateness, which slots were ok), kept as typed
    columns while a recording streams (``add`` each /legnet/cycles message); ``first``: the first message."""

    def __init__(self):
        from array import array

        self.t, self.late, self.ok = array("q"), array("q"), array("b")
        self.n, self.slots, self.first = 0, None, None

    def add(self, c: dict) -> None:
        if self.first is None:
            self.first, self.slots = c, len(c["status"])
        if len(c["status"]) != self.slots:
            raise ValueError(f"cycle {c['cycle']} has {len(c['status'])} slots, the first had {self.slots}")
        self.n += 1
        self.t.append(c["sample_time_ns"])
        self.late.append(c.get("lateness_ns", 0))
        self.ok.extend(s == "ok" for s in c["status"])

    @classmethod
    def of_records(cls, records) -> "CycleArrays":
        out = cls()
        for r in records:
            out.add({"cycle": r.cycle, "sample_time_ns": r.sample_time_ns, "lateness_ns": r.lateness_ns,
                     "status": [s.name.lower() for s in r.status]})
        return out

    @classmethod
    def of_recording(cls, rec, cfg) -> "CycleArrays":
        """From a Recording read whole (its cycles, else its records rebuilt from the frames)."""
        if rec.cycles:
            out = cls()
            for c in rec.cycles:
                out.add(c)
            return out
        from legnet.records.replay import recorded_records

        return cls.of_records(recorded_records(rec, cfg)[0])

    def arrays(self):
        """(sample_time_ns (N,), lateness_ns (N,), ok (N, slots) bool)."""
        t = np.frombuffer(self.t, dtype=np.int64) if self.n else np.zeros(0, np.int64)
        late = np.frombuffer(self.late, dtype=np.int64) if self.n else np.zeros(0, np.int64)
        ok = (np.frombuffer(self.ok, dtype=np.int8).astype(bool).reshape(self.n, self.slots) if self.n
              else np.zeros((0, 0), bool))
        return t, late, ok


def link_figure(cycles, cfg, path: str, title: str) -> None:
    """``cycles``: a CycleArrays (or a Recording read whole)."""
    from protocol.schedule import CycleSchedule

    if not isinstance(cycles, CycleArrays):
        cycles = CycleArrays.of_recording(cycles, cfg)
    t, late, ok = cycles.arrays()
    ts = (t - t[0]) / 1e9 if t.size else t.astype(float)
    lat_us = late / 1e3
    slack_us = CycleSchedule(cfg.protocol).slack_ns / 1e3
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    sec = np.floor(ts).astype(int) if ts.size else np.zeros(0, int)
    if ts.size and sec.max() >= 0:
        bins = np.arange(sec.max() + 1)
        after = sec >= 0  # (a cycle stamped before the first one has no second of its own)
        n_per = np.bincount(sec[after], minlength=bins.size)
        for slot in range(ok.shape[1]):
            k = np.bincount(sec[after], weights=ok[after, slot], minlength=bins.size)
            with np.errstate(invalid="ignore", divide="ignore"):
                pct = np.where(n_per > 0, 100.0 * k / n_per, np.nan)
            a1.step(bins + 1, pct, where="pre", label=f"slot {slot}")
    a1.set_ylabel("valid samples per second (%)")
    a1.set_ylim(-2, 102)
    a1.legend(fontsize=7, ncol=6)
    a2.plot(ts, lat_us, ".", markersize=2, color="#4c72b0", label="sync lateness")
    a2.axhline(slack_us, color="#c44e52", linestyle="--", label=f"slack {slack_us:.0f} us (SPEC 5.8; later = overrun)")
    a2.set_ylabel("cycle lateness (us)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=7)
    fig.suptitle(f"link quality and cycle timing: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
