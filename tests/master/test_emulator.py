"""The master against the project's emulated drives (``firmware_sim.drive.DriveHost``) on the
python-can virtual bus, with a tiny fake plant implementing the contract's PlantPort."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.drive import DriveHost
from hilbridge.errors import BringUpError, DriveFaultError
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig, replay
from hilbridge.protocol.od import load_dictionary
from hilbridge.signals import DriveCommands, DriveMeasurements

NODES = (1, 2)
PERIOD_S = 0.001


class FakePlant:
    """q' = omega, omega' = tau_m - q (unit inertia and stiffness), motor = link; PlantPort."""

    def __init__(self, n: int):
        self.n_joints = n
        self.q = np.zeros(n)
        self.w = np.zeros(n)
        self.taus: list[np.ndarray] = []

    def sense(self) -> DriveMeasurements:
        return DriveMeasurements(link_position_rad=self.q.copy(), motor_position_rad=self.q.copy(),
                                 joint_torque_nm=0.5 * self.q, joint_torque_rate_nm_per_s=np.zeros(self.n_joints))

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        tau = np.asarray(motor_torque_nm, dtype=float)
        self.taus.append(tau.copy())
        self.w += (tau - self.q) * period_s
        self.q += self.w * period_s


def identity() -> tuple[int, int]:
    """(vendor, product) the emulated drive reports: the EDS defaults, through the protocol's od module."""
    defaults = load_dictionary(1).defaults()
    return int(defaults[(0x1018, 1)]), int(defaults[(0x1018, 2)])


def make_host(bus, plant, nodes=NODES, **kw) -> DriveHost:
    return DriveHost(bus, plant, nodes, PERIOD_S, clock="lockstep", **kw)


@pytest.fixture
def emu(buses):
    plant = FakePlant(len(NODES))
    drive_bus, master_bus = buses(), buses()
    with make_host(drive_bus, plant) as host:
        yield host, plant, master_bus
    master_bus.shutdown()
    drive_bus.shutdown()


def config(nodes=NODES, **kw):
    vendor, product = identity()
    return MasterConfig(BringUpConfig(tuple(nodes), vendor, product, torque_limit_nm=20.0, bootup_timeout_s=1.0),
                        period_s=PERIOD_S, mode=ClockMode.LOCKSTEP, **kw)


def test_emulator_bringup_cycles_replay(emu, tmp_path):
    host, plant, bus = emu
    log = tmp_path / "emu.log"
    live = []
    with Master(bus, config(), log_path=log) as m:
        m.bring_up()
        cmd = None
        for _ in range(300):
            meas = m.exchange(cmd)
            assert m.cycle.last_sample.complete
            cmd = DriveCommands(5.0 * (1.0 - meas.link_position_rad))
            live.append(meas)
    assert not m.shutdown_report.problems, m.shutdown_report
    assert plant.q.max() > 0.05  # the torques reached the plant
    run = replay(log, m.layout)
    for k, meas in enumerate(live):
        np.testing.assert_array_equal(run.cycles[k].measurements.link_position_rad, meas.link_position_rad)
        np.testing.assert_array_equal(run.cycles[k].measurements.statusword, meas.statusword)


def test_emulator_wrong_identity(emu):
    _, _, bus = emu
    cfg = MasterConfig(BringUpConfig(NODES, 0xBAD, 0xBAD, bootup_timeout_s=1.0), period_s=PERIOD_S)
    with pytest.raises(BringUpError, match="node 1: identity"):
        with Master(bus, cfg) as m:
            m.bring_up()


def test_emulator_fault_via_emcy(emu):
    host, _, bus = emu
    with pytest.raises(DriveFaultError, match="node 2"):
        with Master(bus, config()) as m:
            m.bring_up()
            for k in range(50):
                m.exchange(DriveCommands(np.zeros(len(NODES))))
                if k == 5:
                    host.inject_fault(2)
    assert m.cycle.counters.cycles < 50  # it stopped the run, not the end of the loop
