"""The MuJoCo RHex: a physics ground truth and strain source beside the kinematic robot (firmware_sim/robot.py).

Sans-I/O and stepped by the time it is given; imports only protocol/, firmware_sim's own robot parameters, mujoco and
numpy (never host/). ``MujocoRobot`` is the world, ``simulate`` a whole run's truth, ``gaits`` the gait settings by
speed, ``benchtop`` the virtual rig on the same MuJoCo leg. Its use: docs/estimation.md.
"""
from .params import TERRAINS, PhysicsParams
from .gaits import GAITS, for_speed, gait

_WORLD = ("MujocoRobot", "MujocoSampler", "PhysicsTruth", "Trajectory", "simulate")


def __getattr__(name):
    """The world's names load mujoco on first use: reading the configuration (``.params``) must not import it, it
    costs every `legnet` start 0.2-0.4 s."""
    if name in _WORLD:
        from . import world

        return getattr(world, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["GAITS", "TERRAINS", "MujocoRobot", "MujocoSampler", "PhysicsParams", "PhysicsTruth", "Trajectory",
           "for_speed", "gait", "simulate"]
