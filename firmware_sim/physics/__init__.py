"""The physics the emulated drives stand in for: Spong's flexible-joint plant and the drive sensors."""

from firmware_sim.physics.plant import FlexibleJointPlant, PlantState, make_engine
from firmware_sim.physics.sensors import DriveSensors
from hilbridge.config import HilConfig
from hilbridge.model import RobotModel, build_robot

__all__ = ["FlexibleJointPlant", "PlantState", "DriveSensors", "build_plant", "make_engine"]


def build_plant(cfg: HilConfig, *, robot: RobotModel | None = None, engine: str | None = None) -> FlexibleJointPlant:
    """The plant of a validated HilConfig, with its sensor models (implements PlantPort).

    ``engine`` overrides ``cfg.physics.engine`` (the benchmarks and tests compare the two).
    """
    robot = robot or build_robot(cfg)
    return FlexibleJointPlant(robot, period_substeps=cfg.physics.substeps, engine=engine or cfg.physics.engine,
                              sensors=DriveSensors(cfg.sensors, robot.n, period_s=cfg.control.period_s))
