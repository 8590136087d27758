"""The master through python-can's virtual bus against the emulated drives (``DriveHost``), with
transport faults from the host's fault hooks (drop, silence, delay).

The drives run on a fake clock without their timer thread: they answer every frame at once
(python-can's notifier thread) and nothing of theirs depends on wall time; what a test needs of
time (a delayed frame going out) it makes happen with ``clock.advance`` and ``host.tick()``. The
master keeps its own wall clock (SYNC timing, deadlines), which is what is tested here.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from firmware_sim.drive import DriveHost
from hilbridge.errors import BringUpError, BusTimeoutError, DriveFaultError, NodeFaultError
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig, replay
from hilbridge.protocol.constants import Cia402State, NmtState
from hilbridge.protocol.frames import Frame
from hilbridge.signals import DriveCommands, DriveMeasurements

from .test_emulator import identity

NODES = (1, 2, 3)
PERIOD_S = 0.001
#: lockstep deadline of the tests that expect a TPDO *not* to come: long enough that a TPDO which
#: can come (from a drive without a fault) always does, on a loaded machine too
MISS_DEADLINE_S = 0.2


class FakeClock:
    """The drives' clock (s): moves only when the test says so."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        self.now_s += dt_s


class IntegratorPlant:
    """PlantPort: q' = tau per joint (unit gain), motor = q + 0.001 rad, joint torque half the
    applied torque, torque rate 1 N m/s. ``sensed`` keeps what each SYNC sampled."""

    def __init__(self, n: int):
        self.n_joints = n
        self.q = np.zeros(n)
        self.tau = np.zeros(n)
        self.sensed: list[DriveMeasurements] = []

    def sense(self) -> DriveMeasurements:
        m = DriveMeasurements(link_position_rad=self.q.copy(), motor_position_rad=self.q + 0.001,
                              joint_torque_nm=0.5 * self.tau, joint_torque_rate_nm_per_s=np.ones(self.n_joints))
        self.sensed.append(m)
        return m

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        self.tau = np.array(motor_torque_nm, dtype=float)
        self.q += self.tau * period_s


def is_tpdo(frame: Frame) -> bool:
    return frame.cob_id & 0x780 in (0x180, 0x280, 0x380, 0x480)


@pytest.fixture
def rig(buses):
    clock = FakeClock()
    plant = IntegratorPlant(len(NODES))
    drive_bus, bus = buses(), buses()
    host = DriveHost(drive_bus, plant, NODES, PERIOD_S, tick_s=None, time_fn=clock).start()
    try:
        yield host, plant, clock, bus
    finally:
        host.stop()
        bus.shutdown()
        drive_bus.shutdown()


def config(mode=ClockMode.LOCKSTEP, nodes=NODES, **kw):
    # the drives answer at once; the long timeouts are for a loaded machine (only the test with a
    # silent node waits the boot-up timeout out)
    kw.setdefault("sdo_timeout_s", 2.0)
    vendor, product = identity()
    return MasterConfig(BringUpConfig(tuple(nodes), vendor, product, bootup_timeout_s=2.0), mode=mode, **kw)


def control(meas) -> DriveCommands:
    return DriveCommands(2.0 * (1.0 - meas.link_position_rad))  # drive q towards 1 rad


def states(host, nodes=NODES):
    return [host.nodes[n].state for n in nodes]


def test_bringup_cycles_shutdown_record_replay(rig, tmp_path):
    host, plant, _, bus = rig
    log = tmp_path / "run.log"
    live_meas, live_cmd = [], []
    with Master(bus, config(), log_path=log) as m:
        report = m.bring_up()
        assert report.enabled == set(NODES) and report.booted == set(NODES)
        assert states(host) == [Cia402State.OPERATION_ENABLED] * 3
        cmd = None
        for _ in range(300):
            meas = m.exchange(cmd)
            assert m.cycle.last_sample.complete
            cmd = control(meas)
            live_meas.append(meas)
            live_cmd.append(cmd)
        m.send_commands(cmd.motor_torque_nm)
    assert "normal end" in m.shutdown_report.reason and not m.shutdown_report.problems
    assert states(host) == [Cia402State.SWITCH_ON_DISABLED] * 3
    assert all(host.nodes[n].nmt_state == NmtState.PRE_OPERATIONAL for n in NODES)
    assert plant.q.min() > 0.3  # the loop did move the plant, every joint
    assert m.cycle.counters.missing_tpdos == 0
    # what the master measured is what the drives sampled (to the wire's resolution)
    for k in (0, 100, 299):
        np.testing.assert_allclose(live_meas[k].link_position_rad, plant.sensed[k].link_position_rad, atol=1e-5)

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
    host, _, _, bus = rig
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
    assert states(host) == [Cia402State.SWITCH_ON_DISABLED] * 3


def test_log_readable_before_close(rig, tmp_path):
    # flushed per cycle: a reader sees every cycle so far while the run is still going
    _, _, _, bus = rig
    log = tmp_path / "live.log"
    with Master(bus, config(), log_path=log) as m:
        m.bring_up()
        cmd = None
        for _ in range(20):
            cmd = control(m.exchange(cmd))
        m.send_commands(cmd.motor_torque_nm)
        assert len(replay(log, m.layout).cycles) == 20


def test_emcy_fault_raises_at_next_cycle_and_shuts_down(rig):
    host, _, _, bus = rig
    with pytest.raises(NodeFaultError) as info:
        with Master(bus, config()) as m:
            m.bring_up()
            cmd = None
            for k in range(100):
                cmd = control(m.exchange(cmd))
                if k == 10:
                    host.inject_fault(2, 0x2310)
    assert info.value.node_id == 2 and info.value.code == 0x2310
    assert isinstance(info.value, DriveFaultError)
    assert "node 2" in str(info.value) and "0x2310" in str(info.value)
    assert m.cycle.counters.cycles == 11  # raised before the next SYNC: the EMCY was there before it
    assert m.emcy.history and m.emcy.history[0].emcy.code == 0x2310
    assert "NodeFaultError" in m.shutdown_report.reason
    assert host.nodes[2].nmt_state == NmtState.PRE_OPERATIONAL


def test_node_that_does_not_answer_fails_bringup(rig):
    host, _, _, bus = rig
    host.faults.silence(3)
    with pytest.raises(BringUpError) as info:
        with Master(bus, config(sdo_timeout_s=0.05)) as m:
            m.bring_up()
    assert "nodes [3] not found" in str(info.value) and "0x1000" in str(info.value)
    assert m.report.booted == {1, 2}
    assert host.faults.counters.unheard > 0 and host.nodes[3].counters.sdo_requests == 0


def test_realtime_missing_tpdos_counted_and_stale(rig):
    host, _, _, bus = rig
    # a long period and deadline: the misses are the drops', never a loaded machine's
    with Master(bus, config(ClockMode.REALTIME, period_s=0.1, deadline_s=0.09, max_consecutive_misses=5)) as m:
        m.bring_up()
        cmd = None
        for _ in range(5):
            cmd = control(m.exchange(cmd))
        rule = host.faults.drop(is_tpdo, count=2 * 2 * len(NODES))  # the TPDOs of the next two SYNCs
        samples = []
        for _ in range(6):
            m.send_commands(cmd.motor_torque_nm)
            samples.append(m.sync_and_collect())
        assert [s.complete for s in samples] == [False, False, True, True, True, True]
        assert samples[0].stale_nodes == samples[1].stale_nodes == NODES
        assert np.isnan(samples[0].measurements.link_position_rad).all()  # never the old value
        assert m.cycle.counters.missing_tpdos == 2 * 2 * len(NODES)
        assert rule.dropped == 12 and not rule.active


def test_one_missing_tpdo_marks_only_its_joint(rig):
    host, _, _, bus = rig
    with Master(bus, config(deadline_s=MISS_DEADLINE_S)) as m:
        m.bring_up()
        m.exchange(None)
        host.faults.drop(lambda f: f.cob_id == 0x282, count=1)  # node 2's TPDO2, once
        sample = m.sync_and_collect()
        assert sample.stale_nodes == (2,)
        assert np.isnan(sample.measurements.joint_torque_rate_nm_per_s[1])  # TPDO2's signal
        assert np.isfinite(sample.measurements.link_position_rad).all()  # TPDO1 of every node came
        assert m.cycle.counters.missing_tpdos == 1
        assert m.sync_and_collect().complete


def test_consecutive_misses_stop_the_run(rig):
    host, _, _, bus = rig
    with pytest.raises(BusTimeoutError, match=r"nodes \[1, 2, 3\].*3 consecutive"):
        with Master(bus, config(deadline_s=0.02)) as m:
            m.bring_up()
            first = m.sync_and_collect(deadline_s=MISS_DEADLINE_S)
            assert first.complete
            cmd = control(first.measurements)
            host.faults.drop(is_tpdo)
            for _ in range(10):
                cmd = control(m.exchange(cmd)) if not np.isnan(cmd.motor_torque_nm).any() else DriveCommands(np.zeros(3))
    assert m.cycle.counters.cycles == 4  # one good cycle, then three missed in a row


def test_delayed_tpdos_are_late_not_taken_for_the_next_cycle(rig):
    host, plant, clock, bus = rig
    with Master(bus, config(deadline_s=MISS_DEADLINE_S)) as m:
        m.bring_up()
        for _ in range(3):
            m.exchange(DriveCommands(np.full(3, 1.0)))  # the plant moves every cycle
        host.faults.delay(1, 0.005)
        m.send_commands(np.full(3, 1.0))
        held = m.sync_and_collect()  # node 1's TPDOs are held: the drives' clock does not move
        assert held.stale_nodes == (1,) and host.faults.held == 2
        host.faults.delay(1, None)
        clock.advance(0.005)
        host.tick()  # now they go out, after the master's deadline
        assert host.faults.held == 0
        m.send_commands(np.full(3, 1.0))
        late_before = m.cycle.counters.late_tpdos
        sample = m.sync_and_collect()
        assert m.cycle.counters.late_tpdos == late_before + 2  # counted as late, before this SYNC
        assert sample.complete
        # node 1's values are this SYNC's, not the held ones of the previous SYNC
        q1 = sample.measurements.link_position_rad[0]
        assert q1 == pytest.approx(plant.sensed[-1].link_position_rad[0], abs=1e-5)
        assert abs(q1 - plant.sensed[-2].link_position_rad[0]) > 1e-4


def test_ctrl_c_leaves_drives_safe_and_says_why(rig):
    host, _, _, bus = rig
    with pytest.raises(KeyboardInterrupt):
        with Master(bus, config()) as m:
            m.bring_up()
            cmd = control(m.exchange(None))
            m.send_commands(cmd.motor_torque_nm)
            raise KeyboardInterrupt
    assert m.shutdown_report.reason == "interrupted (Ctrl-C)"
    assert states(host) == [Cia402State.SWITCH_ON_DISABLED] * 3
    assert all(host.nodes[n].nmt_state == NmtState.PRE_OPERATIONAL for n in NODES)
    assert m.shutdown("later") == "interrupted (Ctrl-C)"  # idempotent
    assert m.network.closed


@pytest.mark.timing  # 20 ms SDO timeouts against the live node
def test_shutdown_survives_a_dead_node(rig, tmp_path):
    host, _, _, bus = rig
    log = tmp_path / "dead.log"
    with Master(bus, config(shutdown_sdo_timeout_s=0.02), log_path=log) as m:
        m.bring_up()
        m.exchange(None)
        host.faults.silence(2)
        reason = m.shutdown("test: node 2 died")
    run = replay(log, m.layout)
    assert run.cycles[0].fresh.tolist() == [True, True, True]
    assert run.cycles[-1].fresh.tolist() == [True, False, True]  # the shutdown SYNC: node 2 sent nothing
    assert reason.startswith("test: node 2 died") and "node 2" in reason and "0x6040" in reason
    assert "node 1" not in reason and "node 3" not in reason
    assert states(host, (1, 3)) == [Cia402State.SWITCH_ON_DISABLED] * 2
    assert host.nodes[2].state == Cia402State.OPERATION_ENABLED  # it heard nothing of the shutdown
