"""Robot model: description -> pinocchio, rigid-body dynamics and the Slotine-Li regressor."""

from hilbridge.model.robot import RobotModel, build_robot
from hilbridge.model.dynamics import Dynamics

__all__ = ["RobotModel", "build_robot", "Dynamics"]
