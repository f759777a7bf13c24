"""Gait settings of the MuJoCo RHex by name and by speed (Buehler-clock parameters in ``RobotParams``).

The MuJoCo robot's speed is what its dynamics make of a clock, not a parameter: these settings were measured on the
default world (``simulate``, 6 s after the 2 s warm-up, contact_timeconst_s 0.02, on this repository's model; mujoco-rhex.md's probe gave similar
figures). ``for_speed`` picks the walk whose measured speed is nearest and scales its cycle time (speed ~ 1 / t_c at
fixed sweep and duty); the speed actually walked is in every truth record and every evaluation report.
"""
from __future__ import annotations

import dataclasses

from firmware_sim.robot import RobotParams

# name -> (cycle time s, duty factor, sweep rad, leg offset rad, measured speed m/s)
GAITS = {
    # LegNet seed Table 2's slow walk (0.2 m/s): mujoco-rhex.md's 1.0 s walk (0.18 m/s here) at 0.917 s
    "walk_0.2": (0.917, 0.6226, 0.698, 0.0, 0.2),
    # the seed's fast walk (0.45 m/s): mujoco-rhex.md's 0.45 s setting (0.41 m/s here at 0.411 s; a faster clock
    # alone does not walk faster) with the sweep widened to 0.85 rad
    "walk_0.45": (0.411, 0.6, 0.85, -0.1, 0.45),
    # a jog with an aerial phase (mujoco-rhex.md 0.35 / 0.45 / 0.8 / 0): ~0.61 m/s, ~8 % of the time no toe down
    "jog": (0.35, 0.45, 0.8, 0.0, 0.61),
    # a run: the jog's sweep on a faster clock with a shorter stance (0.30 s, duty 0.40; measured here with
    # ``simulate``: 0.76 m/s, ~31 % of the time no toe down). RHex runs with this same alternating-tripod clock; the
    # world has no other running gait (no bound or pronk)
    "run": (0.30, 0.40, 0.8, 0.0, 0.76),
    # the stance-threshold calibration walk: a gait used by no evaluation (different clock and seed)
    "calibration_walk": (0.7, 0.62, 0.75, -0.05, 0.27),
}


def gait(name: str, base: RobotParams = RobotParams()) -> RobotParams:
    """``base`` with the clock of gait ``name`` (GAITS)."""
    if name not in GAITS:
        raise ValueError(f"unknown gait {name!r}; known: {', '.join(GAITS)}")
    tc, duty, sweep, offset, _ = GAITS[name]
    return dataclasses.replace(base, cycle_time_s=tc, duty_factor=duty, sweep_rad=sweep, leg_offset_rad=offset,
                               forward_speed_mps=None)


def for_speed(speed_mps: float, base: RobotParams = RobotParams()) -> RobotParams:
    """A walk for ``speed_mps``: the walk of GAITS nearest in speed, its cycle time scaled by measured / wanted."""
    if not speed_mps > 0.0:
        raise ValueError(f"speed_mps = {speed_mps!r} must be positive")
    name = min(("walk_0.2", "walk_0.45"), key=lambda g: abs(GAITS[g][4] - speed_mps))
    tc, duty, sweep, offset, measured = GAITS[name]
    return dataclasses.replace(base, cycle_time_s=tc * measured / speed_mps, duty_factor=duty, sweep_rad=sweep,
                               leg_offset_rad=offset, forward_speed_mps=None)
