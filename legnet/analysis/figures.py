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
    annotation, computed as `legnet evaluate --recording` computes ``l_nrmse_pct_per_leg`` (evaluation.StreamedScore:
    the same sums)."""
    from legnet.analysis.evaluation import LegNRMSE

    acc = LegNRMSE()
    acc.add(tru.leg_length_m, est.length_m, est.leg_valid.astype(bool))
    return acc.percent()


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


def leg_states_figure(est, tru, path: str, title: str, truth_source: str | None = None,
                      nrmse: list[float] | None = None) -> list[float] | None:
    """Seed Fig. 5; returns the per-leg l NRMSE (%) it annotates (None without a truth): ``nrmse`` if given (over a
    whole recording, while ``est`` and ``tru`` hold only the cycles drawn: EstimateFigure), else over ``est``."""
    t = (est.sample_time_ns - est.sample_time_ns[0]) / 1e9
    m = _window(t)
    if tru is None:
        nrmse = None
    elif nrmse is None:
        nrmse = leg_length_nrmse_pct(est, tru)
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


def pose_curves(est, tru, ties: dict | None = None) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """(axis label, estimate, truth or None) per row of the pose figure, in the axis's units. ``ties``: per tied
    row, (estimate, truth) at the first cycle whose estimate is a number, if that cycle may lie outside ``est``
    (EstimateFigure.ties); else it is found in ``est``."""
    out = []
    for unit, get_est, get_true, scale in _POSE_ROWS:
        e = scale * get_est(est)
        true = None
        if tru is not None:
            true = scale * get_true(tru)
            if unit in _TIED:  # (host/estimator.py): compare from there
                if ties is not None:
                    tie = ties.get(unit)
                else:
                    first = np.flatnonzero(np.isfinite(e))
                    tie = (e[first[0]], true[first[0]]) if first.size else None
                if tie is not None:
                    true = true - tie[1] + tie[0]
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


def pose_figure(est, tru, path: str, title: str, truth_source: str | None = None, ties: dict | None = None,
                fused=None) -> None:
    """Seed Fig. 7: the tripod pose (and, where recorded, the fused body state over every cycle) over the truth."""
    t = (est.sample_time_ns - est.sample_time_ns[0]) / 1e9
    m = _window(t)
    curves = pose_curves(est, tru, ties)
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
    """``cycles``: a LinkFigure (streamed), a CycleArrays or a Recording read whole; drawn in at most MAX_POINTS
    points a trace (MinMaxTrace)."""
    if not isinstance(cycles, LinkFigure):
        if not isinstance(cycles, CycleArrays):
            cycles = CycleArrays.of_recording(cycles, cfg)
        t, late, ok = cycles.arrays()
        link = LinkFigure()
        for i in range(t.size):
            link.add({"cycle": i, "sample_time_ns": int(t[i]), "lateness_ns": int(late[i]),
                      "status": ["ok" if v else "missing" for v in ok[i]]})
        cycles = link
    link_figure_streamed(cycles, cfg, path, title)


# ---------------------------------------------------------------------------------------------- streamed, bounded
MAX_POINTS = 4000  # points a trace of a figure holds at most, whatever the recording's length (MinMaxTrace)


class MinMaxTrace:
    """A series of any length drawn in at most ``max_points`` points: x is cut into max_points / 2 bins and each
    bin keeps its lowest and its highest point (the min/max decimation plotting tools use for long series: every
    spike of one sample stays visible, the line looks as the full series at the figure's resolution). Bins start
    ``width`` wide (a series shorter than max_points / 2 bins of it is kept whole) and double, neighbours merged,
    when x runs past the last; x < 0 goes to the first bin. Non-finite y values are not drawn."""

    def __init__(self, max_points: int = MAX_POINTS, width: float = 1e-3):
        self.bins = max(2, max_points // 4 * 2)  # (even: bins merge in pairs)
        self.width = float(width)
        self.lo_x, self.hi_x = np.zeros(self.bins), np.zeros(self.bins)
        self.lo_y, self.hi_y = np.full(self.bins, np.inf), np.full(self.bins, -np.inf)

    def add(self, x, y) -> None:
        x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
        keep = np.isfinite(x) & np.isfinite(y)
        x, y = x[keep], y[keep]
        if not x.size:
            return
        while x.max() >= self.width * self.bins:
            self._merge()
        idx = np.clip((x // self.width).astype(np.int64), 0, self.bins - 1)
        order = np.lexsort((y, idx))
        idx, xs, ys = idx[order], x[order], y[order]
        first = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
        last = np.r_[first[1:], idx.size] - 1
        b = idx[first]
        lower = ys[first] < self.lo_y[b]
        self.lo_y[b[lower]], self.lo_x[b[lower]] = ys[first][lower], xs[first][lower]
        higher = ys[last] > self.hi_y[b]
        self.hi_y[b[higher]], self.hi_x[b[higher]] = ys[last][higher], xs[last][higher]

    def _merge(self) -> None:
        half = self.bins // 2
        for ys, xs, pick in ((self.lo_y, self.lo_x, np.argmin), (self.hi_y, self.hi_x, np.argmax)):
            pairs_y, pairs_x = ys.reshape(half, 2), xs.reshape(half, 2)
            k = pick(pairs_y, axis=1)
            rows = np.arange(half)
            ys[:half], xs[:half] = pairs_y[rows, k], pairs_x[rows, k]
            ys[half:] = np.inf if pick is np.argmin else -np.inf
        self.width *= 2

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) in x order: each bin's lowest and highest point (one where they are the same)."""
        full = np.isfinite(self.lo_y)
        x = np.concatenate([self.lo_x[full], self.hi_x[full]])
        y = np.concatenate([self.lo_y[full], self.hi_y[full]])
        same = np.r_[np.zeros(full.sum(), bool), (self.hi_x[full] == self.lo_x[full]) & (self.hi_y[full] == self.lo_y[full])]
        x, y = x[~same], y[~same]
        order = np.argsort(x, kind="stable")
        return x[order], y[order]


class EstimateFigure:
    """What the leg-states and pose figures need of a recording, gathered block by block (a ChannelStream sink,
    ``add(estimates, truth or None)``) in memory that does not grow with it: the cycles of the first SHOW_SECONDS
    (what is drawn), the per-leg l NRMSE over every cycle from the scorer's sums (evaluation.LegNRMSE), and the
    values the pose figure ties yaw, x and y at (the first cycle whose estimate is a number)."""

    def __init__(self):
        from legnet.analysis.evaluation import LegNRMSE

        self.t0, self.n, self.with_truth = None, 0, 0
        self.est, self.truth = [], []
        self.nrmse = LegNRMSE()
        self.ties: dict = {}

    def add(self, est, tru) -> None:
        n = len(est.cycle)
        if not n:
            return
        if self.t0 is None:
            self.t0 = int(est.sample_time_ns[0])
        drawn = (est.sample_time_ns - self.t0) / 1e9 < SHOW_SECONDS  # (_window: from the first cycle)
        if drawn.any():
            self.est.append(est.take(drawn))
            self.truth.append(None if tru is None else tru.take(drawn))
        self.n += n
        if tru is not None:
            self.with_truth += n
            self.nrmse.add(tru.leg_length_m, est.length_m, est.leg_valid.astype(bool))
        for unit, get_est, get_true, scale in _POSE_ROWS:
            if unit in _TIED and unit not in self.ties:
                e = scale * get_est(est)
                first = np.flatnonzero(np.isfinite(e))
                if first.size:
                    self.ties[unit] = (e[first[0]], None if tru is None else (scale * get_true(tru))[first[0]])

    @property
    def every_cycle_has_truth(self) -> bool:
        return self.n > 0 and self.with_truth == self.n and all(t is not None for t in self.truth)

    def drawn(self):
        """(Estimates, Truth or None) of the cycles drawn."""
        from legnet.analysis.channels import Estimates, Truth

        def cat(parts, cls):
            return cls(*(None if any(getattr(p, f) is None for p in parts)
                         else np.concatenate([getattr(p, f) for p in parts]) for f in cls._fields))

        est = cat(self.est, Estimates) if self.est else None
        tru = cat(self.truth, Truth) if self.est and self.every_cycle_has_truth else None
        return est, tru

    def draw(self, figure: str, path: str, title: str, truth_source: str | None, fused=None) -> None:
        """``fused``: the recording's fused body state (bodylive.BodyColumns of at least the drawn cycles), or None."""
        est, tru = self.drawn()
        if tru is None:
            truth_source = None
        if figure == "leg-states":
            leg_states_figure(est, tru, path, title, truth_source, nrmse=self.nrmse.percent() if tru is not None else None)
        else:
            pose_figure(est, tru, path, title, truth_source,
                        ties={u: v for u, v in self.ties.items() if v[1] is not None} if tru is not None else None,
                        fused=fused.at(est.cycle) if fused is not None else None)


def stream_estimated(path, cfg, calibration, on_block, n_cycles: int, on_truth=None, block: int = 2048) -> None:
    """The pose estimator run over a recording's records, streamed: ``block`` records at a time through
    PoseEstimator.update_batch (the streaming state carried between blocks), each block's Estimates to
    ``on_block``; ``on_truth(topic, message)`` gets the truth messages as they come. A recording without cycle
    messages (a `legnet bridge` one) has its records rebuilt from its frames (records/replay.py)."""
    from host.estimator import PoseEstimator, records_to_arrays
    from legnet.analysis.channels import TRUTH_TOPIC, Estimates
    from legnet.analysis.estimation import foot_arc_of
    from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC, iter_messages, record_from_json
    from legnet.records.replay import records_from_frames

    estimator = PoseEstimator(calibration, cfg.robot.hip_positions_m, foot_arc_m=foot_arc_of(cfg))

    def run(records):
        b = estimator.update_batch(*records_to_arrays(records))
        on_block(Estimates(cycle=b.cycle, sample_time_ns=b.sample_time_ns, valid=b.valid, support=b.support,
                           roll_rad=b.roll_rad, pitch_rad=b.pitch_rad, yaw_rad=b.yaw_rad, height_m=b.height_m,
                           x_m=b.position_m[:, 0], y_m=b.position_m[:, 1], leg_valid=b.leg_valid, length_m=b.length_m,
                           deflection_rad=b.deflection_rad, leg_fault=getattr(b, "leg_fault", None)))

    topics = {CYCLES_TOPIC if n_cycles else FRAMES_TOPIC} | ({TRUTH_TOPIC} if on_truth is not None else set())
    buf, frames = [], []
    for topic, m in iter_messages(path, topics=topics):
        if topic == TRUTH_TOPIC:
            on_truth(topic, m)
        elif topic == CYCLES_TOPIC:
            buf.append(record_from_json(m))
            if len(buf) >= block:
                run(buf)
                buf = []
        else:
            frames.append(m)
    if frames:  # (a bridge's recording: the records come from the frames as a whole)
        buf = records_from_frames(frames, cfg)
    for i in range(0, len(buf), block):
        run(buf[i:i + block])


class LinkFigure:
    """What the link figure draws, gathered cycle by cycle (``add`` each /legnet/cycles message) in bounded memory:
    per slot the share of valid samples of each second, and each cycle's lateness, as MinMaxTraces."""

    def __init__(self, max_points: int = MAX_POINTS):
        self.max_points = max_points
        self.n, self.slots, self.first, self.t0 = 0, None, None, None
        self.open: dict[int, list] = {}  # second -> [cycles, valid samples per slot], until the second is over
        self.pct: list[MinMaxTrace] = []
        self.late = MinMaxTrace(max_points, width=1e-3)
        self._t, self._late = [], []

    def add(self, c: dict) -> None:
        if self.first is None:
            self.first, self.slots, self.t0 = c, len(c["status"]), c["sample_time_ns"]
            self.pct = [MinMaxTrace(self.max_points, width=1.0) for _ in range(self.slots)]
        if len(c["status"]) != self.slots:
            raise ValueError(f"cycle {c['cycle']} has {len(c['status'])} slots, the first had {self.slots}")
        self.n += 1
        ts = (c["sample_time_ns"] - self.t0) / 1e9
        self._t.append(ts)
        self._late.append(c.get("lateness_ns", 0) / 1e3)
        if len(self._t) >= 512:
            self._flush_late()
        if ts >= 0:  # (a cycle stamped before the first one has no second of its own)
            sec = int(ts // 1)
            entry = self.open.get(sec)
            if entry is None:
                entry = self.open[sec] = [0, [0] * self.slots]
                for done in [s for s in self.open if s < sec - 1]:
                    self._close_second(done)
            entry[0] += 1
            for slot, s in enumerate(c["status"]):
                entry[1][slot] += s == "ok"

    def add_record(self, r) -> None:
        self.add({"cycle": r.cycle, "sample_time_ns": r.sample_time_ns, "lateness_ns": r.lateness_ns,
                  "status": [s.name.lower() for s in r.status]})

    def _flush_late(self) -> None:
        self.late.add(self._t, self._late)
        self._t, self._late = [], []

    def _close_second(self, sec: int) -> None:
        n, ok = self.open.pop(sec)
        for slot in range(self.slots):
            self.pct[slot].add([sec + 1], [100.0 * ok[slot] / n])

    def finish(self) -> None:
        self._flush_late()
        for sec in sorted(self.open):
            self._close_second(sec)


def link_figure_streamed(link: LinkFigure, cfg, path: str, title: str) -> None:
    from protocol.schedule import CycleSchedule

    link.finish()
    slack_us = CycleSchedule(cfg.protocol).slack_ns / 1e3
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for slot, trace in enumerate(link.pct):
        x, y = trace.points()
        a1.step(x, y, where="pre", label=f"slot {slot}")
    a1.set_ylabel("valid samples per second (%)")
    a1.set_ylim(-2, 102)
    a1.legend(fontsize=7, ncol=6)
    x, y = link.late.points()
    a2.plot(x, y, ".", markersize=2, color="#4c72b0", label="sync lateness")
    a2.axhline(slack_us, color="#c44e52", linestyle="--", label=f"slack {slack_us:.0f} us (SPEC 5.8; later = overrun)")
    a2.set_ylabel("cycle lateness (us)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=7)
    fig.suptitle(f"link quality and cycle timing: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
