"""How the MuJoCo ground behaves, measured from the world's own steps: penetration, contact breaks, slip.

``ContactMonitor`` is fed blocks of the world's ring (world.py) at every step from run time 0 on, so nothing is missed
between the 300 Hz records and nothing grows with the length of a run. Per step and leg, from MuJoCo's state:

- penetration: toe radius minus the toe sphere centre's distance from the ground (the plane's normal distance; on the
  bump field the height above the height field under the centre), over the steps with a contact force;
- stances: a leg's stance is its clock cycle cut at mid-swing (the Buehler clock of world.py), so a stance holds one
  touchdown however it chatters; a contact break is a loss and regain of contact force inside one stance, so
  breaks = contact runs - 1 over the stances with any contact. The first and last (partial) windows are not counted;
- slip: the tangential displacement, step to step, of the toe's material point at the contact (the point of the sphere
  nearest the ground, carried by the shin's rotation R_body Ry(theta + knee) and the centre's motion): rolling
  without sliding is zero slip, however far the centre travels. Summed over the contact steps of a stance (a path
  length, mm);
- friction limit: the share of contact steps whose tangential force is within 2 % of mu times the normal force
  (the toe slides there).
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.robot import NUM_LEGS

_PEN_BIN_M = 1e-6
_PEN_BINS = 50_000  # 1 um bins up to 50 mm; deeper goes in the last bin (the maximum is kept exactly)


class ContactMonitor:
    """Accumulates the module docstring's figures; ``summary()`` gives them (NaN before any stance)."""

    def __init__(self, clock, toe_radius_m: float, friction: float, normal, height_fn=None) -> None:
        self.clock = clock
        self.r = toe_radius_m
        self.mu = friction
        self.n = np.asarray(normal, dtype=float)  # ground normal (flat, tilted); the bump field: up, height_fn
        self.height_fn = height_fn
        self.hist = np.zeros(_PEN_BINS, dtype=np.int64)
        self.pen_max = 0.0
        self.contact_steps = 0
        self.limit_steps = 0
        self._prev = np.zeros(NUM_LEGS, dtype=bool)
        self._first_window = [None] * NUM_LEGS
        self._open: list[dict] = [{} for _ in range(NUM_LEGS)]  # window -> [runs, slip_m]
        self.stances = np.zeros(NUM_LEGS, dtype=np.int64)
        self.breaks = np.zeros(NUM_LEGS, dtype=np.int64)
        self.breaks_max = 0
        self.slip_m = np.zeros(NUM_LEGS)
        self.slip_max_m = 0.0
        lag = np.array([0.0 if leg % 2 == 0 else 0.5 for leg in range(NUM_LEGS)])  # TRIPOD_OF_LEG
        self._cut = lag + clock.duty + 0.5 * (1.0 - clock.duty)

    def feed(self, t_s, toe_w, force, rot_shin, contact_next_toe, rot_next) -> None:
        """One block of B steps: run times (B,), toe centres (B, 6, 3), ground force on the toes (B, 6, 3), shin
        rotations (B, 6, 3, 3), and the toe centres and shin rotations one step later (for the slip)."""
        n = self.n
        fn = force @ n
        contact = fn > 0.0
        if self.height_fn is None:
            dist = toe_w @ n
        else:
            dist = toe_w[..., 2] - self.height_fn(toe_w[..., 0], toe_w[..., 1])
        pen = (self.r - dist)[contact]
        if pen.size:
            self.pen_max = max(self.pen_max, float(pen.max()))
            idx = np.clip((np.maximum(pen, 0.0) / _PEN_BIN_M).astype(np.int64), 0, _PEN_BINS - 1)
            self.hist += np.bincount(idx, minlength=_PEN_BINS)
            self.contact_steps += pen.size
            ft = force - fn[..., None] * n
            self.limit_steps += int(np.count_nonzero(np.linalg.norm(ft, axis=-1)[contact] >= 0.98 * self.mu * fn[contact]))
        # slip of the material contact point: d = x' - x + (R' R^T - I)(-r n), tangential part
        arm = -self.r * n
        local = np.einsum("bkji,j->bki", rot_shin, arm)  # R^T arm: the contact point in the shin's frame
        moved = np.einsum("bkij,bkj->bki", rot_next, local) - arm
        d = contact_next_toe - toe_w + moved
        d -= (d @ n)[..., None] * n
        slip = np.where(contact, np.linalg.norm(d, axis=-1), 0.0)
        prev = np.vstack([self._prev[None], contact[:-1]])
        rises = contact & ~prev
        self._prev = contact[-1].copy()
        window = np.floor(np.asarray(t_s)[:, None] / self.clock.tc - self._cut[None, :]).astype(np.int64)
        for leg in range(NUM_LEGS):
            w = window[:, leg]
            if self._first_window[leg] is None:
                self._first_window[leg] = int(w[0])
            lo = int(w[0])
            runs = np.bincount(w - lo, weights=rises[:, leg])
            slips = np.bincount(w - lo, weights=slip[:, leg])
            have = np.bincount(w - lo, weights=contact[:, leg])
            book = self._open[leg]
            for j in np.flatnonzero(have > 0):
                acc = book.setdefault(lo + int(j), [0, 0.0])
                acc[0] += int(runs[j])
                acc[1] += float(slips[j])
            self._close(leg, int(w[-1]))

    def _close(self, leg: int, current: int) -> None:
        book = self._open[leg]
        for wid in [w for w in book if w < current]:
            runs, slip = book.pop(wid)
            if wid == self._first_window[leg]:
                continue  # begun before the monitor
            if runs == 0:  # in contact from the window's start (a stance across the cut): one run
                runs = 1
            self.stances[leg] += 1
            self.breaks[leg] += runs - 1
            self.breaks_max = max(self.breaks_max, runs - 1)
            self.slip_m[leg] += slip
            self.slip_max_m = max(self.slip_max_m, slip)

    def summary(self) -> dict:
        """The figures so far (the module docstring); per-stance figures over the whole stances seen."""
        nan = float("nan")
        total = int(self.stances.sum())
        out = {"stances": total}
        if self.contact_steps:
            cum = np.cumsum(self.hist)
            out["penetration_mm_median"] = float(np.searchsorted(cum, 0.5 * cum[-1]) + 0.5) * _PEN_BIN_M * 1e3
            out["penetration_mm_p99"] = float(np.searchsorted(cum, 0.99 * cum[-1]) + 0.5) * _PEN_BIN_M * 1e3
            out["penetration_mm_max"] = self.pen_max * 1e3
            out["friction_limit_pct"] = 100.0 * self.limit_steps / self.contact_steps
        else:
            out.update(penetration_mm_median=nan, penetration_mm_p99=nan, penetration_mm_max=nan,
                       friction_limit_pct=nan)
        if total:
            per_leg = np.where(self.stances > 0, self.slip_m / np.maximum(self.stances, 1), np.nan)
            out["contact_breaks_per_stance"] = float(self.breaks.sum() / total)
            out["contact_breaks_per_stance_max"] = int(self.breaks_max)
            out["slip_mm_per_stance"] = float(self.slip_m.sum() / total * 1e3)
            out["slip_mm_per_stance_worst_leg"] = float(np.nanmax(per_leg) * 1e3)
            out["slip_mm_per_stance_max"] = self.slip_max_m * 1e3
        else:
            out.update(contact_breaks_per_stance=nan, contact_breaks_per_stance_max=nan, slip_mm_per_stance=nan,
                       slip_mm_per_stance_worst_leg=nan, slip_mm_per_stance_max=nan)
        return out


def ground_normal(terrain: str, slope_rad: float) -> tuple[float, float, float]:
    """Unit normal of the ground plane (model.py: tilted is the plane pitched by -slope about y)."""
    if terrain == "tilted":
        return (-math.sin(slope_rad), 0.0, math.cos(slope_rad))
    return (0.0, 0.0, 1.0)
