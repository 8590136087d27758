"""The master against the project's emulated drives (``firmware_sim.drive.DriveHost``) on the
python-can virtual bus, with a tiny fake plant implementing the contract's PlantPort.

Skipped while ``firmware_sim.drive`` does not provide ``DriveHost``.
"""

from __future__ import annotations

import inspect

import can
import numpy as np
import pytest

from hilbridge.errors import BringUpError, DriveFaultError
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig, replay
from hilbridge.signals import DriveCommands, DriveMeasurements

drive_mod = pytest.importorskip("firmware_sim.drive")
DriveHost = getattr(drive_mod, "DriveHost", None)
if DriveHost is None:
    pytest.skip("firmware_sim.drive has no DriveHost yet", allow_module_level=True)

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
        return DriveMeasurements(self.q.copy(), self.q.copy(), 0.5 * self.q, np.zeros(self.n_joints))

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        tau = np.asarray(motor_torque_nm, dtype=float)
        self.taus.append(tau.copy())
        self.w += (tau - self.q) * period_s
        self.q += self.w * period_s


def _identity():
    """(vendor, product) the emulated drive reports: the EDS defaults, through the protocol's od module."""
    from hilbridge.protocol.od import load_dictionary  # noqa: PLC0415

    defaults = load_dictionary(1).defaults()
    return int(defaults[(0x1018, 1)]), int(defaults[(0x1018, 2)])


def _host(bus, plant):
    params = inspect.signature(DriveHost).parameters
    kwargs = {}
    if "clock" in params:
        kwargs["clock"] = "lockstep"
    return DriveHost(bus, plant, NODES, PERIOD_S, **kwargs)


@pytest.fixture
def emu(virtual_channel, buses):
    plant = FakePlant(len(NODES))
    drive_bus = buses(can.Bus(interface="virtual", channel=virtual_channel))
    master_bus = buses(can.Bus(interface="virtual", channel=virtual_channel))
    host = _host(drive_bus, plant)
    if hasattr(host, "__enter__"):
        host.__enter__()
    elif hasattr(host, "start"):
        host.start()
    yield host, plant, master_bus
    for name in ("__exit__", "close", "stop", "shutdown"):
        if hasattr(host, name):
            getattr(host, name)(*((None, None, None) if name == "__exit__" else ()))
            break
    master_bus.shutdown()
    drive_bus.shutdown()


def config(**kw):
    vendor, product = _identity()
    return MasterConfig(BringUpConfig(NODES, vendor, product, torque_limit_nm=20.0, bootup_timeout_s=1.0),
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
    inject = getattr(host, "inject_fault", None)
    if inject is None:
        pytest.skip("DriveHost has no inject_fault hook")
    with pytest.raises(DriveFaultError):
        with Master(bus, config()) as m:
            m.bring_up()
            for k in range(50):
                m.exchange(DriveCommands(np.zeros(len(NODES))))
                if k == 5:
                    inject(2)
