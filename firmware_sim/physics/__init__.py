"""The physics the emulated drives stand in for: Spong's flexible-joint plant and the drive sensors."""

from firmware_sim.physics.plant import FlexibleJointPlant, PlantState
from firmware_sim.physics.sensors import DriveSensors

__all__ = ["FlexibleJointPlant", "PlantState", "DriveSensors", "build_plant"]


def build_plant(cfg, *, robot=None):
    """The plant of a validated HilConfig, with its sensor models (implements PlantPort)."""
    from hilbridge.model import build_robot

    robot = robot or build_robot(cfg)
    return FlexibleJointPlant(robot, period_substeps=cfg.plant.substeps,
                              sensors=DriveSensors(cfg.sensors, robot.n, period_s=cfg.control.period_s))
