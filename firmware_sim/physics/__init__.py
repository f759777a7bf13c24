"""The MuJoCo RHex: a physics ground truth and strain source beside the kinematic robot (firmware_sim/robot.py).

Sans-I/O and stepped by the time it is given; imports only protocol/, firmware_sim's own robot parameters, mujoco and
numpy (never host/). ``MujocoRobot`` is the world, ``simulate`` a whole run's truth, ``gaits`` the gait settings by
speed, ``benchtop`` the virtual rig on the same MuJoCo leg. API notes: /work/notes/physics-api.md and docs/estimation.md.
"""
from .params import TERRAINS, PhysicsParams
from .gaits import GAITS, for_speed, gait
from .world import MujocoRobot, MujocoSampler, PhysicsTruth, Trajectory, simulate

__all__ = ["GAITS", "TERRAINS", "MujocoRobot", "MujocoSampler", "PhysicsParams", "PhysicsTruth", "Trajectory",
           "for_speed", "gait", "simulate"]
