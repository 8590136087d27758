"""Signals that cross the boundary between the drives and the controller.

All arrays have one entry per joint, SI units, link side (motor quantities after the gear).
The same types are used for the direct coupling and through the CAN bus, so the controller
cannot tell the two apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class DriveMeasurements:
    """What the drives report for one control cycle (sampled at the same SYNC instant).

    Attributes:
        link_position_rad: link encoder, q (rad).
        motor_position_rad: motor encoder at the link side, theta (rad).
        joint_torque_nm: joint torque sensor, tau = K (theta - q) (N m).
        joint_torque_rate_nm_per_s: the drive's estimate of d tau / dt (N m / s).
        statusword: CiA 402 statusword per joint (None when coupled directly).
    """

    link_position_rad: np.ndarray
    motor_position_rad: np.ndarray
    joint_torque_nm: np.ndarray
    joint_torque_rate_nm_per_s: np.ndarray
    statusword: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class DriveCommands:
    """What the controller sends for one control cycle: motor torque at the link side (N m)."""

    motor_torque_nm: np.ndarray
