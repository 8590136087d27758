"""The generic CiA 402 drive end to end: the emulator runs its own EDS and profile, the master
brings it up (fixed TPDO1 kept, TPDO2 remapped, fixed RPDO1 used in the drive's order), and the
experiment runs in lockstep through the bus, agreeing with the direct coupling; without a torque
sensor the controller estimates tau and says so."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hilbridge.busrun import bus_link_factory, make_bus_factory
from hilbridge.config import load_config
from hilbridge.control.laws import make_params, torque_sensor_note
from hilbridge.experiment.paper import direct_link_factory, run_experiment

LAWS = ("nonadaptive",)


@pytest.fixture(scope="module")
def cfg():
    c = load_config("configs/lwr2_generic.yaml")
    return dataclasses.replace(c, trajectory=dataclasses.replace(c.trajectory, period_s=1.0))


def test_config_is_the_generic_drive(cfg):
    assert cfg.torque_sensors() == (False, False)
    assert all(b.profile.name == "generic_cia402" for b in cfg.drive_bindings().values())
    note = torque_sensor_note(cfg.torque_sensors(), cfg.node_ids)
    assert note is not None and "law (21) loses its torque feedback" in note


def test_controller_estimates_tau_from_the_motor_side(cfg):
    from hilbridge.control.laws import ControllerState, estimate_torque
    from hilbridge.model.robot import build_robot
    from hilbridge.signals import DriveMeasurements
    robot = build_robot(cfg)
    p = make_params(cfg, robot, "nonadaptive")
    assert p.torque_sensor is not None and not p.torque_sensor.any()
    st = ControllerState(p_hat=np.zeros(0), q_fine_prev=None, v_est=np.zeros(2))
    m = DriveMeasurements(link_position_rad=np.array([0.1, 0.2]), motor_position_rad=np.array([0.1001, 0.1998]),
                          joint_torque_nm=np.full(2, np.nan), joint_torque_rate_nm_per_s=np.full(2, np.nan))
    tau, rate, est = estimate_torque(p, st, m)
    np.testing.assert_allclose(tau, robot.stiffness_nm_per_rad * np.array([1e-4, -2e-4]), rtol=1e-9)
    assert rate.tolist() == [0.0, 0.0]
    tau2, rate2, _ = estimate_torque(p, dataclasses.replace(st, torque_est=est), m)
    assert rate2.tolist() == [0.0, 0.0] and (tau2 == tau).all()


def test_experiment_in_lockstep_through_the_generic_drives(cfg, tmp_path, capfd):
    out = tmp_path / "bus"
    _, transport, extra = bus_link_factory(cfg, interface="virtual", channel="t-generic", out_dir=out, embedded=True)
    bus = run_experiment(cfg, out, periods=2, laws=LAWS, transport=transport, extra=extra,
                         factory_maker=make_bus_factory, jobs=1, figures=False,
                         maker_kwargs={"interface": "virtual", "channel": "t-generic", "out_dir": out,
                                       "embedded": True})
    err = capfd.readouterr().err
    assert "RPDO1 0x1600: the drive refused [0x6071:00, 0x6040:00] (abort 0x06010002)" in err
    assert "loses its torque feedback" in err
    direct = run_experiment(cfg, tmp_path / "direct", periods=2, laws=LAWS, factory_maker=direct_link_factory,
                            figures=False)
    b = np.asarray(bus["runs"]["nonadaptive"]["rms_s_per_period"])
    d = np.asarray(direct["runs"]["nonadaptive"]["rms_s_per_period"])
    assert np.isfinite(b).all() and b.max() < 5.0  # it tracks (bounded), with the estimated torque
    # the drive's quantisation (0.176 N m per count of 0x6071, increments) is all that differs
    np.testing.assert_allclose(b, d, rtol=0.05)
