"""An optional signal of the table, mapped by the config, reaches the recorded signals through the bus.

The motor current (CiA 402 0x6078, per mille of 0x6075) is not in the default layout; a config
that maps it in TPDO2 gets it from the emulated drive's sensor model (i = tau_m / k_t of the
motor torque applied over the period), scaled by the drive's own 0x6075, into the run's signals.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hilbridge.busrun import make_bus_factory
from hilbridge.config import PdoLayoutConfig, load_config
from hilbridge.experiment.runner import run_law
from hilbridge.master import replay
from hilbridge.master.layout import make_layout
from hilbridge.model import build_robot
from hilbridge.protocol import pdo
from hilbridge.trajectory import make_trajectory

TPDOS = (pdo.DEFAULT_TPDO_SIGNALS[0], (*pdo.DEFAULT_TPDO_SIGNALS[1], "motor_current_a"))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = load_config()
    cfg = dataclasses.replace(
        cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=0.5),
        bus=dataclasses.replace(cfg.bus, pdo=PdoLayoutConfig(tpdos=TPDOS)))
    robot = build_robot(cfg)
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    out = tmp_path_factory.mktemp("current")
    factory = make_bus_factory(cfg, robot, out_dir=out, embedded=True, interface="virtual", channel="t-current")
    with factory("adaptive", traj) as link:
        rec = run_law(cfg, robot, "adaptive", link, traj, periods=1)
    return cfg, rec, out


def test_current_is_recorded_and_is_the_applied_torque_over_k_t(run):
    cfg, rec, _ = run
    assert "motor_current_a" in rec.measured and "statusword" in rec.measured
    i = rec.measured["motor_current_a"]
    assert i.shape == rec.tau_m.shape and np.isfinite(i).all()
    # cycle k reports the torque applied over period k-1 .. k: the command of cycle k-2 (one
    # period of delay on the bus), clamped by the drive to 0x6072, in counts of 10 mA
    k_t = cfg.sensors.motor_torque_constant_nm_per_a
    limits = np.array([j.torque_limit_nm for j in cfg.robot.joints])
    applied = np.clip(np.round(rec.tau_m[:-2] / 0.01) * 0.01, -limits, limits)
    np.testing.assert_allclose(i[2:], applied / k_t, atol=0.005 + 1e-9)
    assert np.abs(i).max() > 1.0  # the run does move the motors


def test_current_replays_from_the_log(run):
    cfg, rec, out = run
    layout = make_layout(cfg.node_ids, cfg.pdo_layout())
    stacked = replay(out / "adaptive.log", layout).stacked()
    np.testing.assert_array_equal(stacked["motor_current_a"][: rec.cycles], rec.measured["motor_current_a"])
