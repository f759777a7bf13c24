"""The virtual slave units: slave firmware models built from a config, each with its strain source and ADC, seen from
link time. Both the virtual network and the bench board build them here."""
from __future__ import annotations

import random

from firmware_sim.adc import AdcModel
from firmware_sim.robot import VirtualRobot
from firmware_sim.slave import SlaveFaults, SlaveFirmware
from firmware_sim.sources import strain_source_from_spec
from legnet.cache import cached_robot_sampler
from legnet.config import Config


class _Shifted:
    """A strain source in run time (ns since cycle 0's deadline) seen from link time."""

    __slots__ = ("source", "epoch_ns")

    def __init__(self, source, epoch_ns: int):
        self.source, self.epoch_ns = source, epoch_ns

    def strain_ue(self, t_ns: int) -> float:
        return self.source.strain_ue(t_ns - self.epoch_ns)


class _ShiftedRobotLeg:
    """One leg of the robot sampler seen from link time (the per-sample path: one call, not three)."""

    __slots__ = ("sampler_strain", "leg", "epoch_ns", "strain_many")

    def __init__(self, sampler, leg: int, epoch_ns: int):
        self.sampler_strain, self.leg, self.epoch_ns = sampler.strain_ue, leg, epoch_ns
        # strain_ue at many instants (an int64 array), bit for bit, for the slaves' batch of ordinary cycles; the
        # kinematic robot's sampler has it, the MuJoCo world (which steps as time goes) has not
        many = getattr(sampler, "strain_many", None)
        self.strain_many = None if many is None else (lambda t_ns: many(leg, t_ns - self.epoch_ns))

    def strain_ue(self, t_ns: int) -> float:
        return self.sampler_strain(self.leg, t_ns - self.epoch_ns)


def build_slaves(config: Config, ids, epoch_ns: int, sampler, faults: SlaveFaults | None = None) -> list[SlaveFirmware]:
    """Slave firmware models for these addresses, with the configured strain sources seen from link time (epoch_ns is
    cycle 0's deadline; VirtualNetwork.run moves it if the start is later). Every random stream is seeded from the
    run's seed and the address."""
    params, seed = config.protocol, config.run.seed
    out = []
    for address in ids:
        sp = config.slaves[address] if address < len(config.slaves) else config.slaves[-1]
        if sp.source.get("kind") == "robot":
            # the robot has six legs; slaves beyond six (budget what-ifs) reuse them in turn
            strain = _ShiftedRobotLeg(sampler, sp.source.get("leg", address % 6), epoch_ns)
        else:
            strain = _Shifted(strain_source_from_spec(sp.source, sampler), epoch_ns)
        adc = AdcModel(config.adc, params.sample_bits, random.Random(f"{seed}/adc{address}"))
        out.append(SlaveFirmware(address, params, strain, adc, clock_ppm=sp.clock_ppm, calibrated=sp.calibrated,
                                 faults=SlaveFaults(**vars(faults)) if faults else None,
                                 rng=random.Random(f"{seed}/fault{address}")))
    return out


def make_slaves(config: Config, ids: list[int], faults: SlaveFaults, epoch_ns: int) -> list[SlaveFirmware]:
    """Slave firmware models with the same strain sources as `legnet run` (build_slaves)."""
    if config.robot.model == "mujoco":
        from firmware_sim.physics import MujocoRobot, MujocoSampler

        sampler = MujocoSampler(MujocoRobot(config.robot, config.physics, config.run.seed))
    else:
        sampler = cached_robot_sampler(VirtualRobot(config.robot))
    return build_slaves(config, ids, epoch_ns, sampler, faults)
