"""Fixtures: the drives of ``localnode_drive`` (canopen's LocalNode) on python-can's virtual bus."""

from __future__ import annotations

import dataclasses
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can
import numpy as np
import pytest

from hilbridge.config import HilConfig, load_config
from hilbridge.signals import DriveMeasurements

from .localnode_drive import FOREIGN_PRODUCT_CODE, LocalNodeRig, arm_plant_maker


@pytest.fixture(scope="package")
def short_cfg() -> HilConfig:
    """The default config on a 2 s trajectory, the foreign drive's identity (product code), and
    a lockstep TPDO deadline of 2 s instead of 0.5 s: the drives run in the master's process (one
    GIL) on a machine shared by several jobs, where a stall of half a second was seen once in
    eight runs (8 TPDOs counted late or missing); in lockstep the deadline changes no result."""
    cfg = load_config()
    return dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=2.0),
                               bus=dataclasses.replace(cfg.bus, product_code=FOREIGN_PRODUCT_CODE,
                                                       tpdo_deadline_s=2.0))


class RestPlant:
    """One joint at rest (the conformance suite checks the protocol, not the physics)."""

    def sense(self) -> DriveMeasurements:
        z = np.zeros(1)
        return DriveMeasurements(link_position_rad=z, motor_position_rad=z, joint_torque_nm=z,
                                 joint_torque_rate_nm_per_s=z)

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        pass


@dataclass
class Foreign:
    rig: LocalNodeRig
    channel: str
    bus: can.BusABC  # the master's side


@pytest.fixture
def foreign_arm(short_cfg) -> Iterator[Foreign]:
    """The arm's drives (nodes of the config) as LocalNodes, and the master's bus."""
    channel = f"foreign-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        with LocalNodeRig(drive_bus, arm_plant_maker(short_cfg), short_cfg.node_ids,
                          short_cfg.control.period_s) as rig:
            yield Foreign(rig, channel, bus)
        assert not rig.errors, rig.errors
    finally:
        bus.shutdown()
        drive_bus.shutdown()
