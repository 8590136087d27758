"""The master against drives that are not ours: canopen's ``LocalNode`` (``localnode_drive``).

Bring-up (NMT, identity, PDO mapping by SDO into someone else's object store and PDO engine,
CiA 402 enable), the cyclic exchange, the shutdown, and the paper's experiment in lockstep,
compared with the project's own emulator under the same master.
"""

from __future__ import annotations

import dataclasses
import time
import uuid

import can
import numpy as np
import pytest

from hilbridge.busrun import make_bus_factory, master_config
from hilbridge.errors import NodeFaultError
from hilbridge.experiment.paper import run_experiment
from hilbridge.master import Master
from hilbridge.signals import DriveCommands

from .localnode_drive import NMT_OPERATIONAL, LocalNodeRig, State, arm_plant_maker

LAW = "adaptive"
PERIODS = 2


def _mapping_of(pdo_map) -> list[tuple[int, int, int]]:
    """A canopen ``PdoMap`` as (index, sub, bits) entries, dummies included."""
    return [(v.index, v.subindex, v.length) for v in pdo_map.map]


def test_bring_up_exchange_and_shutdown(foreign_arm, short_cfg):
    """Every step of bring-up lands in canopen's dictionary and PDO engine as the master meant it;
    the measurements come back scaled; the shutdown leaves the drives safe."""
    rig = foreign_arm.rig
    with Master(foreign_arm.bus, master_config(short_cfg)) as master:
        report = master.bring_up()
        assert report.booted == set(short_cfg.node_ids) and report.enabled == set(short_cfg.node_ids)
        for j in rig.joints:
            assert j.state == State.ENABLED and j.node.nmt._state == NMT_OPERATIONAL
            assert j.get(0x6061) == 10
            want = master.layout.nodes[j.node.id]
            for configs, maps in ((want.tpdos, j.node.tpdo.map), (want.rpdos, j.node.rpdo.map)):
                enabled = [m for m in maps.values() if m.enabled]
                assert len(enabled) == len(configs)
                for cfg, m in zip(configs, enabled):
                    assert m.cob_id == cfg.cob_id and m.trans_type == cfg.transmission_type
                    assert _mapping_of(m) == [(e.index, e.sub, e.bit_length) for e in cfg.mapping.entries]
            # 0x6072 per mille of 0x6076 = the config's limit, rounded down
            limit = short_cfg.robot.joints[short_cfg.node_ids.index(j.node.id)].torque_limit_nm
            assert 0 <= limit - j.get(0x6072) * j.get(0x6076) * 1e-6 < j.get(0x6076) * 1e-6
        tau = np.array([3.0, -2.0])
        for _ in range(5):
            meas = master.exchange(DriveCommands(tau))
        truth = rig.plant.sense()  # the plant has advanced once more since the last SYNC's sample
        np.testing.assert_allclose(meas.link_position_rad, truth.link_position_rad, atol=1e-3)
        assert [j.torque_nm() for j in rig.joints] == pytest.approx(tau)
        assert all(j.rpdos_refused == 0 for j in rig.joints)
        syncs = rig.syncs
    assert rig.syncs == syncs + 1  # the shutdown's SYNC applies the quick-stop RPDO
    for j in rig.joints:
        assert j.state == State.SWITCH_ON_DISABLED and j.node.nmt.state == "PRE-OPERATIONAL"
        assert j.get(0x1016, 1) == 0  # the consumer of our heartbeat disarmed
        assert j.torque_nm() == 0.0
    assert "normal end" in master.shutdown_report.reason and not master.shutdown_report.problems


def test_bring_up_without_boot_up(short_cfg):
    """A node that sends no boot-up after reset communication (canopen's bare NmtSlave does not)
    is found by SDO instead."""
    channel = f"foreign-nb-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    mc = master_config(short_cfg)
    mc = dataclasses.replace(mc, bringup=dataclasses.replace(mc.bringup, bootup_timeout_s=0.2))
    try:
        with LocalNodeRig(drive_bus, arm_plant_maker(short_cfg), short_cfg.node_ids, short_cfg.control.period_s,
                          send_bootup=False) as rig, Master(bus, mc) as master:
            report = master.bring_up()
            assert report.booted == set() and report.answered == set(short_cfg.node_ids)
            assert all(j.state == State.ENABLED for j in rig.joints)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


@pytest.fixture(scope="module")
def runs(short_cfg, tmp_path_factory):
    """The adaptive law, 2 periods of the 2 s trajectory, through the LocalNode drives and through
    the project's emulator, both in lockstep on the virtual bus under the same master."""
    out_foreign = tmp_path_factory.mktemp("foreign")
    out_ours = tmp_path_factory.mktemp("ours")
    channel = f"foreign-run-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    try:
        with LocalNodeRig(drive_bus, arm_plant_maker(short_cfg), short_cfg.node_ids,
                          short_cfg.control.period_s) as rig:
            factory = make_bus_factory(short_cfg, None, interface="virtual", channel=channel, out_dir=out_foreign,
                                       embedded=False)
            foreign = run_experiment(short_cfg, out_foreign, link_factory=factory, periods=PERIODS, laws=(LAW,),
                                     transport="virtual", figures=False)
        assert not rig.errors, rig.errors
    finally:
        drive_bus.shutdown()
    ours_cfg = dataclasses.replace(short_cfg, bus=dataclasses.replace(short_cfg.bus, product_code=None))
    factory = make_bus_factory(ours_cfg, None, interface="virtual", channel=f"ours-{uuid.uuid4().hex[:8]}",
                               out_dir=out_ours, embedded=True)
    ours = run_experiment(ours_cfg, out_ours, link_factory=factory, periods=PERIODS, laws=(LAW,),
                          transport="virtual", figures=False)
    return foreign, ours


def test_experiment_tracks_through_the_foreign_drives(runs):
    """The law tracks through someone else's PDO engine: no missed cycle, and the adaptive law's
    RMS of s falls to under half of the first period's in the second, below 0.2 rad/s per joint
    (measured here on the 2 s trajectory: 0.24, 0.62 then 0.060, 0.129 rad/s)."""
    foreign, _ = runs
    run = foreign["runs"][LAW]
    assert foreign["deadline_misses"] == 0
    assert run["cycles"] == foreign["cycles"]
    first, last = np.asarray(run["rms_s_per_period"][0]), np.asarray(run["rms_s_per_period"][-1])
    assert np.all(last < 0.5 * first) and np.all(last < 0.2), run["rms_s_per_period"]


def test_experiment_agrees_with_the_emulator(runs):
    """Lockstep gives both drives the same timing (the torque received before SYNC k acts over
    k..k+1), the same plant and the same wire resolution: the runs agree to the last digit of
    the wire, not only within a tolerance."""
    foreign, ours = runs
    f, o = foreign["runs"][LAW], ours["runs"][LAW]
    np.testing.assert_allclose(f["rms_s_per_period"], o["rms_s_per_period"], rtol=1e-9)
    np.testing.assert_allclose(f["p_hat_final"], o["p_hat_final"], rtol=1e-9)


def test_slow_sdo_answers(foreign_arm, short_cfg):
    """A drive whose SDO answers take 10 ms (they run beside its cyclic work) is brought up,
    run and left safe; bring-up waits for each answer in turn (about 100 transfers here)."""
    rig = foreign_arm.rig
    for j in rig.joints:
        j.sdo_delay_s = 0.010
    with Master(foreign_arm.bus, master_config(short_cfg)) as master:
        master.bring_up()
        assert all(j.state == State.ENABLED for j in rig.joints)
        for _ in range(3):
            master.exchange(DriveCommands(np.zeros(2)))
    assert not master.shutdown_report.problems, master.shutdown_report
    for j in rig.joints:
        assert j.state == State.SWITCH_ON_DISABLED and j.get(0x1016, 1) == 0


def test_shutdown_with_answers_slower_than_its_timeout_still_disarms_the_consumer(foreign_arm, short_cfg):
    """SDO answers of 150 ms in the shutdown (a drive busy, or a loaded bus), later than the
    shutdown's SDO timeout (0.1 s): every safe-state write is still made, so the drive does not
    fault on the master heartbeat that stops with us (the master used to stop a node's steps at
    the first timeout and left 0x1016:01 armed)."""
    rig = foreign_arm.rig
    with Master(foreign_arm.bus, master_config(short_cfg)) as master:
        master.bring_up()
        master.exchange(DriveCommands(np.zeros(2)))
        for j in rig.joints:
            j.sdo_delay_s = 0.150
    time.sleep(0.2)  # the last answers
    # the answers that come after their timeouts are not taken for the next write's ('0x05040001
    # unexpected answer' on 0x1016:01, before sdo_client dropped them): timeouts, as they were
    text = str(master.shutdown_report)
    assert "0x05040000" in text and "0x05040001" not in text, text
    for j in rig.joints:
        assert j.state == State.SWITCH_ON_DISABLED and j.node.nmt.state == "PRE-OPERATIONAL"
        assert j.get(0x1016, 1) == 0, f"node {j.node.id}: consumer still armed: 0x{j.get(0x1016, 1):08X}"


def test_an_emcy_of_canopens_producer_stops_the_run(foreign_arm, short_cfg):
    """canopen's EmcyProducer frame (8 bytes, code, error register) is decoded by the master's
    EMCY consumer: an RPDO too short for its mapping (sent by a third party) makes the drive
    send EMCY 0x8210, and the master stops in the next cycle naming the node and the code."""
    rig = foreign_arm.rig
    first = rig.joints[0].node.id
    injector = can.Bus(interface="virtual", channel=foreign_arm.channel)
    try:
        with pytest.raises(NodeFaultError) as info:
            with Master(foreign_arm.bus, master_config(short_cfg)) as master:
                master.bring_up()
                master.exchange(DriveCommands(np.zeros(2)))
                cob = master.layout.nodes[first].rpdos[0].cob_id
                master.send_commands(np.zeros(2))
                injector.send(can.Message(arbitration_id=cob, data=b"\x00\x00", is_extended_id=False))
                for _ in range(3):
                    master.exchange(None)
    finally:
        injector.shutdown()
    assert info.value.node_id == first and info.value.code == 0x8210, info.value
    assert "0x8210" in str(info.value)
    rec = [r for r in master.emcy.history if r.emcy.node_id == first][0]
    assert (rec.emcy.code, rec.emcy.error_register) == (0x8210, 0x11)
    assert rig.joints[0].rpdos_refused >= 1
    assert all(j.state == State.SWITCH_ON_DISABLED for j in rig.joints)  # left safe all the same
