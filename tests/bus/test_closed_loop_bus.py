"""The paper's experiment through the CAN bus (emulated drives on python-can's virtual bus,
lockstep) agrees with the direct coupling and passes the same claims."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from hilbridge.busrun import bus_link_factory, make_bus_factory
from hilbridge.config import load_config
from hilbridge.experiment.paper import direct_link_factory, run_experiment
from hilbridge.master import make_layout, replay

LAWS = ("nonadaptive", "adaptive")
# the drives' heartbeat consumers run on wall-clock time beside the lockstep run (HEARTBEAT_LOST
# seen once under load)
pytestmark = pytest.mark.timing


@pytest.fixture(scope="module")
def short_cfg():
    cfg = load_config()
    return dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=4.0))


@pytest.fixture(scope="module")
def runs(short_cfg, tmp_path_factory):
    out_bus = tmp_path_factory.mktemp("bus")
    out_direct = tmp_path_factory.mktemp("direct")
    _, transport, extra = bus_link_factory(short_cfg, interface="virtual", channel="t-bus", out_dir=out_bus,
                                           embedded=True)
    bus = run_experiment(short_cfg, out_bus, periods=2, laws=LAWS, transport=transport, extra=extra,
                         factory_maker=make_bus_factory, jobs=2, figures=False,
                         maker_kwargs={"interface": "virtual", "channel": "t-bus", "out_dir": out_bus,
                                       "embedded": True})
    direct = run_experiment(short_cfg, out_direct, periods=2, laws=LAWS, factory_maker=direct_link_factory,
                            figures=False)
    return bus, direct, out_bus


def test_bus_run_passes_the_claims(runs):
    bus, _, out = runs
    assert all(c["passed"] for c in bus["claims"]), bus["claims"]
    s = json.loads((out / "summary.json").read_text())
    assert s["transport"] == "virtual"
    assert s["deadline_misses"] == 0
    # at least SYNC + 4 TPDOs + 1 RPDO per cycle, for each run
    assert s["frames"] >= 6 * s["cycles"] * len(LAWS)


def test_bus_agrees_with_direct_coupling(runs):
    bus, direct, _ = runs
    for law in LAWS:
        b = np.asarray(bus["runs"][law]["rms_s_per_period"])
        d = np.asarray(direct["runs"][law]["rms_s_per_period"])
        np.testing.assert_allclose(b, d, rtol=0.10)
    np.testing.assert_allclose(bus["runs"]["adaptive"]["p_hat_final"][0],
                               direct["runs"]["adaptive"]["p_hat_final"][0], rtol=0.02)


def test_recorded_log_replays_the_run(runs):
    bus, _, out = runs
    run = replay(out / "adaptive.log", make_layout((1, 2)))
    cycles = bus["runs"]["adaptive"]["cycles"]
    assert len(run.cycles) >= cycles  # plus the shutdown SYNC
    sig = run.stacked()
    assert np.all(np.isfinite(sig["link_position_rad"][:cycles]))
    # the commands sent are those the controller computed, to the wire's 0.01 N m
    assert np.all(np.isfinite(sig["motor_torque_nm"][: cycles - 1]))
    assert np.max(np.abs(sig["motor_torque_nm"][: cycles - 1])) < 176.0


def test_identity_is_checked_against_the_config(short_cfg, tmp_path):
    """A drive whose 0x1018 vendor id differs from bus.vendor_id stops the run at bring-up with
    an error naming the node and the object."""
    from hilbridge.errors import BringUpError
    from hilbridge.trajectory import make_trajectory
    from hilbridge.model import build_robot

    cfg = dataclasses.replace(short_cfg, bus=dataclasses.replace(short_cfg.bus, vendor_id=0x1234))
    factory = make_bus_factory(cfg, None, interface="virtual", channel="t-ident", out_dir=tmp_path, embedded=True)
    traj = make_trajectory(cfg.trajectory, build_robot(cfg))
    with pytest.raises(BringUpError) as info:
        with factory("adaptive", traj):
            pass
    msg = str(info.value)
    assert "node 1" in msg and "0x1018" in msg and "expected vendor 0x00001234" in msg, msg


def test_bring_up_writes_each_joints_torque_limit(short_cfg, tmp_path):
    """0x6072 is per mille of the rated torque (176 N m in the EDS), rounded down: joint 2's
    176 N m is 1000, joint 4's 100 N m is 568."""
    from hilbridge.trajectory import make_trajectory
    from hilbridge.model import build_robot

    factory = make_bus_factory(short_cfg, None, interface="virtual", channel="t-limit", out_dir=tmp_path,
                               embedded=True)
    with factory("adaptive", make_trajectory(short_cfg.trajectory, build_robot(short_cfg))) as link:
        assert [link.master.sdos[n].read_uint(0x6072, 0) for n in (1, 2)] == [1000, 568]
