"""The master's plausibility checks (hilbridge.master.plausibility): the joint torque sensor
against the spring K (theta - q), judged per cycle on exact numbers; the drives' link-encoder
limits 0x2040/0x2041 written by bring-up from the config; a torque sensor offset on an emulated
drive stops the run naming the joint, with every drive left safe."""

from __future__ import annotations

import math
import uuid

import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from firmware_sim.drive import DriveHost
from hilbridge.busrun import master_config
from hilbridge.config import PlausibilityConfig, load_config
from hilbridge.errors import ConfigError, DriveFaultError, NodeFaultError
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig
from hilbridge.master.cycle import CycleSample
from hilbridge.master.plausibility import (
    TorqueMonitor,
    TorquePlausibility,
    deflection_limit_mrad,
    torque_plausibility,
    torque_residual,
)
from hilbridge.protocol.constants import Cia402State
from hilbridge.protocol.od import load_dictionary
from hilbridge.signals import DriveCommands, DriveMeasurements

from .conftest import RestPlant

K = 1.0e4
NODES = (1, 2)


def _sample(k: int, tau, theta, q, skipped: int = 0) -> CycleSample:
    m = DriveMeasurements(link_position_rad=np.array(q, float), motor_position_rad=np.array(theta, float),
                          joint_torque_nm=np.array(tau, float), joint_torque_rate_nm_per_s=np.zeros(len(q)))
    fresh = np.array([not math.isnan(x) for x in tau])
    return CycleSample(k, 0.0, m, fresh, NODES, bool(fresh.all()), skipped)


def test_residual_is_the_spring_law():
    assert torque_residual(10.0, 0.002, 0.001, K) == pytest.approx(0.0)
    assert torque_residual(15.0, 0.002, 0.001, K) == pytest.approx(5.0)
    assert torque_residual(10.0, 0.002, 0.001, K, 50.0, 0.1) == pytest.approx(-5.0)


def test_an_offset_beyond_the_bound_stops_on_the_nth_cycle_naming_the_joint():
    mon = TorqueMonitor(TorquePlausibility((K, K), 2.0, 3, joint_names=("joint a", "joint b")), NODES, 0.001)
    for k in range(5):  # within the bound (1.9 N m off): never
        mon(_sample(k, [1.9 + 10.0, -1.9], [0.001, 0.0], [0.0, 0.0]))
    mon(_sample(5, [0.0, 5.0], [0.0, 0.0], [0.0, 0.0]))
    mon(_sample(6, [0.0, 5.0], [0.0, 0.0], [0.0, 0.0]))
    with pytest.raises(NodeFaultError, match=r"node 2: joint b: torque sensor and encoders disagree .* residual "
                                             r"\+5\.00 N m beyond 2 N m in 3 consecutive cycles") as e:
        mon(_sample(7, [0.0, 5.0], [0.0, 0.0], [0.0, 0.0]))
    assert e.value.node_id == 2 and isinstance(e.value, DriveFaultError)
    assert mon.worst_nm[0] == pytest.approx(1.9) and mon.worst_nm[1] == pytest.approx(5.0)


def test_a_sample_within_the_bound_restarts_the_count_and_a_stale_one_keeps_it():
    mon = TorqueMonitor(TorquePlausibility((K, K), 2.0, 3), NODES, 0.001)
    nan = math.nan
    mon(_sample(0, [3.0, 0.0], [0.0, 0.0], [0.0, 0.0]))
    mon(_sample(1, [3.0, 0.0], [0.0, 0.0], [0.0, 0.0]))
    mon(_sample(2, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]))  # back within: restart
    mon(_sample(3, [3.0, 0.0], [0.0, 0.0], [0.0, 0.0]))
    mon(_sample(4, [nan, 0.0], [nan, 0.0], [nan, 0.0]))  # stale: not judged, count kept (1)
    assert mon.beyond == [1, 0]
    mon(_sample(5, [3.0, 0.0], [0.0, 0.0], [0.0, 0.0]))
    with pytest.raises(NodeFaultError, match="node 1: joint 1: torque sensor"):
        mon(_sample(6, [-3.0, 0.0], [0.0, 0.0], [0.0, 0.0]))


def test_a_joint_without_a_torque_signal_is_refused_not_skipped():
    mon = TorqueMonitor(TorquePlausibility((K, K), 2.0, 3), NODES, 0.001)
    s = _sample(0, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    m = s.measurements
    no_torque = CycleSample(0, 0.0, DriveMeasurements(link_position_rad=m.link_position_rad,
                                                       motor_position_rad=m.motor_position_rad,
                                                       joint_torque_nm=np.array([0.0, math.nan]),
                                                       joint_torque_rate_nm_per_s=np.zeros(2)),
                            np.array([True, True]), NODES, True)
    with pytest.raises(ConfigError, match=r"plausibility.torque_residual_limit_nm: node 2 \(joint 2\) sends no "
                                          r"joint torque"):
        mon(no_torque)


def test_damping_uses_the_deflection_rate_between_fresh_samples():
    d = 100.0  # N m s/rad
    mon = TorqueMonitor(TorquePlausibility((K, K), 0.5, 1, damping_nm_s_per_rad=(d, d)), NODES, 0.001)
    # deflection grows 1e-4 rad per cycle: the spring's torque 1, 2, ... N m plus D * 0.1 rad/s = 10 N m
    mon(_sample(0, [1.0, 0.0], [1e-4, 0.0], [0.0, 0.0]))  # no rate yet: not judged
    mon(_sample(1, [2.0 + 10.0, 0.0], [2e-4, 0.0], [0.0, 0.0]))
    mon(_sample(3, [4.0 + 10.0, 0.0], [4e-4, 0.0], [0.0, 0.0]))  # a cycle lost in between: the rate over 2 periods
    mon(_sample(5, [5.0 + 10.0 / 3, 0.0], [5e-4, 0.0], [0.0, 0.0], skipped=1))  # a tick skipped: 1e-4 over 3 periods
    with pytest.raises(NodeFaultError, match="node 1"):
        mon(_sample(6, [6.0, 0.0], [6e-4, 0.0], [0.0, 0.0]))  # the damping torque (10 N m) missing


def test_bad_checks_are_refused_naming_the_key():
    with pytest.raises(ConfigError, match="plausibility.torque_residual_limit_nm: must be > 0"):
        TorquePlausibility((K,), 0.0)
    with pytest.raises(ConfigError, match="plausibility.torque_residual_cycles: must be >= 1"):
        TorquePlausibility((K,), 1.0, 0)
    with pytest.raises(ConfigError, match="3 joints, the master 2 nodes"):
        TorqueMonitor(TorquePlausibility((K, K, K), 1.0), NODES, 0.001)


def test_the_config_section_reaches_bring_up_and_the_cycle(tmp_path):
    cfg = load_config()
    assert torque_plausibility(cfg) is None  # off by default
    mc = master_config(cfg)
    assert mc.torque_plausibility is None
    assert (mc.bringup.link_speed_limit_rad_per_s, mc.bringup.deflection_limit_rad) == (0, 0.0)
    import dataclasses

    cfg = dataclasses.replace(cfg, plausibility=PlausibilityConfig(20, 0.0104, 2.0, 4))
    mc = master_config(cfg)
    assert (mc.bringup.link_speed_limit_rad_per_s, mc.bringup.deflection_limit_rad) == (20, 0.0104)
    tp = mc.torque_plausibility
    assert tp is not None and (tp.limit_nm, tp.cycles) == (2.0, 4)
    assert tp.stiffness_nm_per_rad == tuple(j.stiffness_nm_per_rad for j in cfg.robot.joints)
    assert tp.joint_names == tuple(j.name for j in cfg.robot.joints)
    assert deflection_limit_mrad(0.0104) == 10 and deflection_limit_mrad(1e-5) == 1 and deflection_limit_mrad(0) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text((load_config().source_path and open(load_config().source_path).read())
                   + "\nplausibility: {torque_residual_cycles: 0}\n")
    with pytest.raises(ConfigError, match="plausibility.torque_residual_cycles.*must be >= 1"):
        load_config(bad)


class _MovingPlant(RestPlant):
    """Joints moving at 2 rad/s, the spring unloaded (link = motor, no torque)."""

    def __init__(self, n: int):
        super().__init__(n)
        self.q = np.zeros(n)

    def sense(self) -> DriveMeasurements:
        z = np.zeros(self.n_joints)
        return DriveMeasurements(link_position_rad=self.q.copy(), motor_position_rad=self.q.copy(),
                                 joint_torque_nm=z, joint_torque_rate_nm_per_s=z)

    def advance(self, motor_torque_nm, period_s) -> None:
        self.q += 2.0 * period_s


def _master_config(**kw) -> MasterConfig:
    d = load_dictionary(1).defaults()
    check = kw.pop("torque_plausibility", None)
    return MasterConfig(BringUpConfig(NODES, int(d[(0x1018, 1)]), int(d[(0x1018, 2)]), torque_limit_nm=20.0, **kw),
                        period_s=0.001, mode=ClockMode.LOCKSTEP, deadline_s=0.1, torque_plausibility=check)


def _rig(cfg: MasterConfig):
    channel = f"plaus-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    host = DriveHost(drive_bus, _MovingPlant(len(NODES)), NODES, 0.001, clock="lockstep")
    return host, bus, drive_bus


def _safe(host) -> None:
    for n, node in host.nodes.items():
        assert node.state is not Cia402State.OPERATION_ENABLED, (n, node.state)
        assert node.applied_torque_nm == 0.0, (n, node.applied_torque_nm)


def test_bring_up_writes_the_encoder_limits_and_the_drive_then_catches_a_stuck_encoder():
    cfg = _master_config(link_speed_limit_rad_per_s=20, deflection_limit_rad=0.010)
    host, bus, drive_bus = _rig(cfg)
    try:
        with host, Master(bus, cfg) as m:
            m.bring_up()
            for n in NODES:
                assert (m.sdos[n].read(0x2040, 0), m.sdos[n].read(0x2041, 0)) == (20, 10)
            cmd = DriveCommands(np.zeros(len(NODES)))
            for _ in range(20):
                m.exchange(cmd)
            host.nodes[2].sensor_faults.stick_link()
            cycles = 0
            with pytest.raises(NodeFaultError, match=r"node 2: EMCY 0x7305 \(LINK_ENCODER\)"):
                for _ in range(100):
                    cycles += 1
                    m.exchange(cmd)
        assert cycles in (6, 7)  # 2 mrad a cycle beyond 10 mrad (see test_transport_faults)
        _safe(host)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def test_limits_off_write_nothing_and_leave_the_drive_unchecked():
    cfg = _master_config()
    host, bus, drive_bus = _rig(cfg)
    try:
        with host, Master(bus, cfg) as m:
            m.bring_up()
            assert (m.sdos[2].read(0x2040, 0), m.sdos[2].read(0x2041, 0)) == (0, 0)
            host.nodes[2].sensor_faults.stick_link()
            for _ in range(30):
                m.exchange(DriveCommands(np.zeros(len(NODES))))
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def test_a_torque_sensor_offset_stops_the_run_in_3_cycles_naming_the_joint():
    cfg = _master_config(torque_plausibility=TorquePlausibility((K, K), 2.0, 3))
    host, bus, drive_bus = _rig(cfg)
    try:
        with host, Master(bus, cfg) as m:
            m.bring_up()
            cmd = DriveCommands(np.full(len(NODES), 1.0))
            for _ in range(20):
                m.exchange(cmd)
            host.nodes[2].sensor_faults.offset_torque(5.0)
            cycles = 0
            with pytest.raises(NodeFaultError, match=r"node 2: joint 2: torque sensor and encoders disagree .*"
                                                     r"residual \+5\.00 N m") as e:
                for _ in range(100):
                    cycles += 1
                    m.exchange(cmd)
        assert cycles == 3 and e.value.node_id == 2
        _safe(host)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def test_a_demo_with_a_torque_sensor_offset_exits_with_an_error_naming_the_joint(tmp_path):
    """The whole path: the config's check on, every torque sensor 5 N m off (sensors.torque_offset_nm):
    the law stops in its 3rd cycle, the drives are left safe, the command exits 2 naming node and joint."""
    import subprocess
    import sys

    from hilbridge.config import DEFAULT_CONFIG

    text = DEFAULT_CONFIG.read_text()
    assert "\n  torque_noise_nm:" in text
    text = text.replace("\n  torque_noise_nm:", "\n  torque_offset_nm: 5.0\n  torque_noise_nm:", 1)
    cfg = tmp_path / "offset.yaml"
    cfg.write_text(text + "\nplausibility: {torque_residual_limit_nm: 2.0, torque_residual_cycles: 3}\n")
    p = subprocess.run([sys.executable, "-m", "hilbridge.cli", "demo", "--config", str(cfg), "--transport", "virtual",
                        "--laws", "baseline", "--periods", "1", "--trajectory-period-s", "0.5", "--no-figures",
                        "--rerun", "off", "--jobs", "1", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.splitlines()
    joint = load_config().robot.joints[0].name
    want = f"node 1: {joint}: torque sensor and encoders disagree"
    assert any("baseline: drives left safe" in x and f"fault of node 1: {joint}: torque sensor" in x for x in lines), lines
    assert lines[-1].startswith(f"hilbridge: error: {want}") and "in 3 consecutive cycles" in lines[-1], lines[-1]


def test_the_residual_peaks_of_a_demo_s_signals(tmp_path, capsys):
    """``python -m hilbridge.conformance.robustness --residuals signals.npz``: per law and joint the
    peak |tau - K (theta - q) - D (deflection rate)| over the fresh rows (a stale row is NaN)."""
    from hilbridge.conformance import robustness

    k = [j.stiffness_nm_per_rad for j in load_config().robot.joints]
    theta = np.array([[1e-4, 0.0], [2e-4, 0.0], [np.nan, np.nan], [3e-4, 1e-4]])
    q = np.zeros((4, 2))
    tau = theta * np.array(k) + np.array([[0.5, -0.25], [-0.75, 0.0], [np.nan, np.nan], [0.0, 0.125]])
    path = tmp_path / "signals.npz"
    np.savez(path, law_measured_joint_torque_nm=tau, law_measured_motor_position_rad=theta,
             law_measured_link_position_rad=q)
    assert robustness.residual_peaks(str(path), None) == [("law", [0.75, 0.25])]
    assert robustness.main(["--residuals", str(path)]) == 0
    assert "law: peak |tau - K (theta - q) - D (deflection rate)| per joint [0.75, 0.25] N m" in capsys.readouterr().out
    assert robustness.main(["--residuals", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err
