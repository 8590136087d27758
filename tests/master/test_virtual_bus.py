"""The master through python-can's virtual bus against the minimal test drive (threads, timing)."""

from __future__ import annotations

import can
import numpy as np
import pytest

from hilbridge.errors import BringUpError, BusTimeoutError, DriveFaultError, NodeFaultError
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig, replay
from hilbridge.protocol.constants import Cia402State, NmtState
from hilbridge.signals import DriveCommands

from .minidrive import PRODUCT, VENDOR, MiniDrive

NODES = (1, 2, 3)


@pytest.fixture
def rig(virtual_channel, buses):
    drive = MiniDrive(virtual_channel, NODES)
    bus = buses(can.Bus(interface="virtual", channel=virtual_channel))
    yield drive, bus
    bus.shutdown()
    drive.close()


def config(mode=ClockMode.LOCKSTEP, nodes=NODES, **kw):
    return MasterConfig(BringUpConfig(tuple(nodes), VENDOR, PRODUCT, bootup_timeout_s=0.3), mode=mode, **kw)


def control(meas) -> DriveCommands:
    return DriveCommands(2.0 * (1.0 - meas.link_position_rad))  # drive q towards 1 rad


def test_bringup_cycles_shutdown_record_replay(rig, tmp_path):
    drive, bus = rig
    log = tmp_path / "run.log"
    live_meas, live_cmd = [], []
    with Master(bus, config(), log_path=log) as m:
        report = m.bring_up()
        assert report.enabled == set(NODES) and report.booted == set(NODES)
        assert all(drive.state[n] == Cia402State.OPERATION_ENABLED for n in NODES)
        cmd = None
        for _ in range(300):
            meas = m.exchange(cmd)
            assert m.cycle.last_sample.complete
            cmd = control(meas)
            live_meas.append(meas)
            live_cmd.append(cmd)
        m.send_commands(cmd.motor_torque_nm)
    assert "normal end" in m.shutdown_report.reason and not m.shutdown_report.problems
    assert all(drive.state[n] == Cia402State.SWITCH_ON_DISABLED for n in NODES)
    assert all(drive.nmt[n] == NmtState.PRE_OPERATIONAL for n in NODES)
    assert drive.q[1] > 0.3  # the loop did move the trivial plant
    assert m.cycle.counters.missing_tpdos == 0

    run = replay(log, m.layout)
    assert len(run.cycles) >= 300  # + the shutdown SYNC
    for k in range(300):
        c = run.cycles[k]
        for field in ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s", "statusword"):
            np.testing.assert_array_equal(getattr(c.measurements, field), getattr(live_meas[k], field))
        # commands are quantised to 0.01 N m on the wire
        np.testing.assert_allclose(c.commands.motor_torque_nm, live_cmd[k].motor_torque_nm, atol=0.005)
        assert (c.controlword == 0x0F).all()
    # the log has the bring-up and the sent frames too (T), readable with python-can
    msgs = list(can.LogReader(str(log)))
    assert any(not msg.is_rx and msg.arbitration_id == 0x000 for msg in msgs)
    assert any(not msg.is_rx and msg.arbitration_id == 0x77F for msg in msgs)
    assert run.frames_before_first_sync > 0


def test_log_complete_when_run_dies_midway(rig, tmp_path):
    drive, bus = rig
    log = tmp_path / "crash.log"
    with pytest.raises(ZeroDivisionError):
        with Master(bus, config(), log_path=log) as m:
            m.bring_up()
            cmd = None
            for k in range(50):
                cmd = control(m.exchange(cmd))
                if k == 40:
                    1 / 0
    assert "ZeroDivisionError" in m.shutdown_report.reason
    run = replay(log, m.layout)
    assert len(run.cycles) >= 41
    assert all(c.fresh.all() for c in run.cycles[:41])
    assert drive.state[1] == Cia402State.SWITCH_ON_DISABLED


def test_log_readable_before_close(rig, tmp_path):
    # flushed per cycle: a reader sees every cycle so far while the run is still going
    drive, bus = rig
    log = tmp_path / "live.log"
    with Master(bus, config(), log_path=log) as m:
        m.bring_up()
        cmd = None
        for _ in range(20):
            cmd = control(m.exchange(cmd))
        m.send_commands(cmd.motor_torque_nm)
        assert len(replay(log, m.layout).cycles) == 20


def test_emcy_fault_raises_at_next_cycle_and_shuts_down(rig):
    drive, bus = rig
    with pytest.raises(NodeFaultError) as info:
        with Master(bus, config()) as m:
            m.bring_up()
            cmd = None
            for k in range(100):
                cmd = control(m.exchange(cmd))
                if k == 10:
                    drive.inject_fault(2, 0x2310)
    assert info.value.node_id == 2 and info.value.code == 0x2310
    assert isinstance(info.value, DriveFaultError)
    assert "node 2" in str(info.value) and "0x2310" in str(info.value)
    assert m.emcy.history and m.emcy.history[0].emcy.code == 0x2310
    assert "NodeFaultError" in m.shutdown_report.reason
    assert drive.nmt[2] == NmtState.PRE_OPERATIONAL


def test_node_that_does_not_answer_fails_bringup(rig):
    drive, bus = rig
    drive.silent.add(3)
    with pytest.raises(BringUpError) as info:
        with Master(bus, config(sdo_timeout_s=0.05)) as m:
            m.bring_up()
    assert "nodes [3] not found" in str(info.value) and "0x1000" in str(info.value)
    assert m.report.booted == {1, 2}


def test_realtime_missing_tpdos_counted_and_stale(rig):
    drive, bus = rig
    with Master(bus, config(ClockMode.REALTIME, period_s=0.004, max_consecutive_misses=5)) as m:
        m.bring_up()
        cmd = None
        for _ in range(5):
            cmd = control(m.exchange(cmd))
        drive.drop = 2  # the next two SYNCs get no TPDOs
        samples = []
        for _ in range(6):
            m.send_commands(cmd.motor_torque_nm)
            samples.append(m.sync_and_collect())
        stale = [s for s in samples if not s.complete]
        assert len(stale) == 2
        assert stale[0].stale_nodes == NODES
        assert np.isnan(stale[0].measurements.link_position_rad).all()  # never the old value
        assert m.cycle.counters.missing_tpdos == 2 * 2 * len(NODES)
        assert samples[-1].complete


def test_consecutive_misses_stop_the_run(rig):
    drive, bus = rig
    with pytest.raises(BusTimeoutError, match=r"nodes \[1, 2, 3\].*3 consecutive"):
        with Master(bus, config(deadline_s=0.02)) as m:
            m.bring_up()
            cmd = control(m.exchange(None))
            drive.drop = 10
            for _ in range(10):
                cmd = control(m.exchange(cmd)) if not np.isnan(cmd.motor_torque_nm).any() else DriveCommands(np.zeros(3))


def test_ctrl_c_leaves_drives_safe_and_says_why(rig):
    drive, bus = rig
    with pytest.raises(KeyboardInterrupt):
        with Master(bus, config()) as m:
            m.bring_up()
            cmd = control(m.exchange(None))
            m.send_commands(cmd.motor_torque_nm)
            raise KeyboardInterrupt
    assert m.shutdown_report.reason == "interrupted (Ctrl-C)"
    assert all(drive.state[n] == Cia402State.SWITCH_ON_DISABLED for n in NODES)
    assert all(drive.nmt[n] == NmtState.PRE_OPERATIONAL for n in NODES)
    assert m.shutdown("later") == "interrupted (Ctrl-C)"  # idempotent
    assert m.network.closed


def test_shutdown_survives_a_dead_node(rig):
    drive, bus = rig
    with Master(bus, config(shutdown_sdo_timeout_s=0.02)) as m:
        m.bring_up()
        m.exchange(None)
        drive.silent.add(2)
        reason = m.shutdown("test: node 2 died")
    assert reason.startswith("test: node 2 died") and "node 2" in reason and "0x6040" in reason
    assert drive.state[1] == Cia402State.SWITCH_ON_DISABLED and drive.state[3] == Cia402State.SWITCH_ON_DISABLED
