"""The generic CiA 402 drive end to end: the emulator runs its own EDS and profile, the master
brings it up (fixed TPDO1 kept, TPDO2 remapped, fixed RPDO1 used in the drive's order), and the
experiment runs in lockstep through the bus, agreeing with the direct coupling; without a torque
sensor the controller estimates tau and says so."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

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
    assert "loses its torque feedback" in err
    assert "refused" not in err  # the profile asks the fixed PDOs as they are
    direct = run_experiment(cfg, tmp_path / "direct", periods=2, laws=LAWS, factory_maker=direct_link_factory,
                            figures=False)
    b = np.asarray(bus["runs"]["nonadaptive"]["rms_s_per_period"])
    d = np.asarray(direct["runs"]["nonadaptive"]["rms_s_per_period"])
    assert np.isfinite(b).all() and b.max() < 5.0  # it tracks (bounded), with the estimated torque
    # the drive's quantisation (0.176 N m per count of 0x6071, increments) is all that differs
    np.testing.assert_allclose(b, d, rtol=0.05)


def variant_config(tmp_path):
    """lwr2_generic.yaml with a profile that asks RPDO1 in the other order than the drive's fixed one."""
    import yaml

    from hilbridge.protocol.profile import PROFILE_DIR
    d = yaml.safe_load((PROFILE_DIR / "generic_cia402.yaml").read_text())
    d["name"], d["rpdo"], d["eds"] = "torque_first", ["motor_torque_nm", "controlword"], str(PROFILE_DIR / d["eds"])
    (tmp_path / "torque_first.yaml").write_text(yaml.safe_dump(d))
    c = yaml.safe_load(Path("configs/lwr2_generic.yaml").read_text())
    c["bus"]["drive_profile"] = "torque_first.yaml"  # relative to the config file
    if "urdf" in c["robot"]:
        c["robot"]["urdf"] = str((Path("configs") / c["robot"]["urdf"]).resolve())
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(c))
    return load_config(tmp_path / "c.yaml")


def test_kept_mapping_with_slower_sdo_answers(tmp_path):
    """Every frame of the generic drives 10 ms late (SDO answers included; the master waits
    0.5 s), and a profile that asks RPDO1 the other way round: bring-up keeps the drive's fixed
    RPDO1 (abort 0x06010002), the master encodes in the drive's order, and the drives apply the
    torques asked (per mille of 0x6076), with the bus budget of the PDOs in force."""
    import can

    from firmware_sim.drive import DriveHost
    from firmware_sim.physics import build_plant
    from hilbridge.busrun import _check_layout_in_force, master_config
    from hilbridge.master import Master

    cfg = variant_config(tmp_path)
    channel = "t-generic-slow"
    with can.Bus(interface="virtual", channel=channel) as drive_bus, can.Bus(interface="virtual", channel=channel) as bus:
        with DriveHost(drive_bus, build_plant(cfg), cfg.node_ids, cfg.control.period_s,
                       profiles=cfg.drive_bindings()) as host:
            for n in cfg.node_ids:
                host.faults.delay(n, 0.01)
            with Master(bus, master_config(cfg)) as m:
                report = m.bring_up()
                assert report.enabled == set(cfg.node_ids) and set(report.pdos) == set(cfg.node_ids)
                assert host.faults.counters.delayed > 100
                for n in cfg.node_ids:
                    assert report.kept_mappings[n] == [
                        "RPDO1 0x1600: the drive refused [0x6071:00, 0x6040:00] (abort 0x06010002); "
                        "its own [0x6040:00, 0x6071:00] is used"]
                    host.faults.delay(n, None)
                m.exchange(None)
                for _ in range(5):
                    m.send_commands(np.array([10.0, -5.0]))
                    meas = m.sync_and_collect().measurements
                assert np.isfinite(meas.link_position_rad).all() and (meas.statusword & 0x6F == 0x27).all()
                # 57 and -28 per mille of 176 N m (round(10 / 0.176), round(-5 / 0.176))
                assert [host.nodes[n].applied_torque_nm for n in cfg.node_ids] == pytest.approx([57 * 0.176, -28 * 0.176])
                err = io.StringIO()
                with contextlib.redirect_stderr(err):
                    _check_layout_in_force(cfg, "baseline", m, "virtual")
                assert ("the PDOs in force need 66.5 % of a 1000000 bit/s bus at 1000 Hz (limit 70 %; "
                        "per node: node 1 30.5 %; node 2 30.5 %)") in err.getvalue()
