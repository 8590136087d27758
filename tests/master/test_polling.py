"""Polling mode of the cyclic phase (``MasterConfig.poll_cycle``) against the emulated drives:
same frames, replay and measurements as the threaded mode; faults still raise at the next
cycle; shutdown after polling leaves the drives safe.
"""

from __future__ import annotations

import contextlib
import threading

import can
import numpy as np
import pytest

from hilbridge.errors import DriveFaultError, HilbridgeError
from hilbridge.master import Master, replay
from hilbridge.master.network import Network
from hilbridge.protocol.constants import Cia402State, NmtState
from hilbridge.signals import DriveCommands

from .test_emulator import NODES, FakePlant, config, identity, make_host

CYCLES = 300


@contextlib.contextmanager
def _emulator(channel: str, buses):
    plant = FakePlant(len(NODES))
    drive_bus, master_bus = buses(channel), buses(channel)
    host = make_host(drive_bus, plant)
    host.start()
    try:
        yield host, plant, master_bus
    finally:
        host.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


def _notifier_threads(bus) -> list:
    return [n for n in can.Notifier.find_instances(bus) if not n.stopped]


def _run(channel: str, buses, log_path, *, poll: bool):
    live = []
    with _emulator(channel, buses) as (host, plant, bus):
        with Master(bus, config(poll_cycle=poll), log_path=log_path) as m:
            m.bring_up()
            cmd = None
            for _ in range(CYCLES):
                meas = m.exchange(cmd)
                assert m.cycle.last_sample.complete
                assert m.network.paused is poll
                assert bool(_notifier_threads(bus)) is not poll
                cmd = DriveCommands(5.0 * (1.0 - meas.link_position_rad))
                live.append(meas)
        assert not m.network.paused
        assert not m.shutdown_report.problems, m.shutdown_report
        counters = m.cycle.counters
        taus = np.array(plant.taus)
    return live, counters, taus, m.layout


def _frames(path) -> list[tuple[str, ...]]:
    """Every frame of a candump -L log but the heartbeats (wall-clock timed), without timestamps."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3:
            continue
        cob = int(parts[2].split("#")[0], 16)
        if 0x700 <= cob <= 0x77F:
            continue
        out.append(tuple(parts[2:]))
    return out


def test_polling_same_log_replay_measurements_as_threaded(virtual_channel, buses, tmp_path):
    runs = {}
    for poll in (False, True):
        log = tmp_path / f"poll{int(poll)}.log"
        runs[poll] = (*_run(f"{virtual_channel}-{poll}", buses, log, poll=poll), log)
    (live_t, cnt_t, tau_t, layout, log_t), (live_p, cnt_p, tau_p, _, log_p) = runs[False], runs[True]

    assert _frames(log_p) == _frames(log_t)
    np.testing.assert_array_equal(tau_p, tau_t)
    for field in ("cycles", "missing_tpdos", "late_tpdos", "saturated_commands"):
        assert getattr(cnt_p, field) == getattr(cnt_t, field), field
    assert cnt_p.cycles == CYCLES and cnt_p.missing_tpdos == 0  # late: the TPDOs of the shutdown SYNC

    rep_t, rep_p = replay(log_t, layout), replay(log_p, layout)
    assert len(rep_p.cycles) == len(rep_t.cycles) >= CYCLES
    for k in range(CYCLES):
        for name in ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s", "statusword"):
            a, b, r = (getattr(x, name) for x in (live_t[k], live_p[k], rep_p.cycles[k].measurements))
            np.testing.assert_array_equal(b, a, err_msg=f"{name} cycle {k}")
            np.testing.assert_array_equal(r, b, err_msg=f"replay {name} cycle {k}")


def test_polling_emcy_fault_raises_at_next_cycle(virtual_channel, buses):
    with _emulator(virtual_channel, buses) as (host, _, bus):
        m = None
        with pytest.raises(DriveFaultError) as info:
            with Master(bus, config()) as m:
                m.bring_up()
                for k in range(50):
                    m.exchange(DriveCommands(np.zeros(len(NODES))))
                    assert m.network.paused
                    if k == 5:
                        host.inject_fault(2)
        assert m.cycle.counters.cycles == 6  # the EMCY was there before the next SYNC
        assert "node 2" in str(info.value)
        assert not m.network.paused
        assert "node 2: EMCY" in m.shutdown_report.reason and not m.shutdown_report.problems
        assert host.nodes[1].state == Cia402State.SWITCH_ON_DISABLED
        assert host.nodes[1].nmt_state == NmtState.PRE_OPERATIONAL


def test_shutdown_after_polling_leaves_drives_safe(virtual_channel, buses):
    with _emulator(virtual_channel, buses) as (host, _, bus):
        with Master(bus, config()) as m:
            m.bring_up()
            for _ in range(20):
                m.exchange(DriveCommands(np.full(len(NODES), 2.0)))
            assert m.network.paused and not _notifier_threads(bus)
            assert np.all(host.applied_torque_nm != 0.0)
        assert not m.shutdown_report.problems, m.shutdown_report
        for n in NODES:
            assert host.nodes[n].state == Cia402State.SWITCH_ON_DISABLED
            assert host.nodes[n].nmt_state == NmtState.PRE_OPERATIONAL
        assert np.all(host.applied_torque_nm == 0.0)


@pytest.mark.timing  # the drives' heartbeat consumer while SDO transfers hold the poll loop
def test_sdo_while_polling(virtual_channel, buses):
    """An SDO transfer in the cyclic phase receives by polling (no thread to hand the answer over)."""
    from hilbridge.protocol.constants import OD_CONTROLWORD  # noqa: PLC0415

    with _emulator(virtual_channel, buses) as (host, _, bus):
        with Master(bus, config()) as m:
            m.bring_up()
            m.exchange(None)
            assert m.network.paused
            # the drive's own value, and the one bring-up left there (enable operation)
            assert m.sdos[1].read_uint(OD_CONTROLWORD, 0) == host.nodes[1].store.get(OD_CONTROLWORD) == 0x000F
            assert m.sdos[2].read_uint(0x1018, 1) == identity()[0]
            m.exchange(None)
            assert m.cycle.last_sample.complete


def test_network_pause_resume_poll(virtual_channel, buses):
    a, b = buses(virtual_channel), buses(virtual_channel)
    got = []
    net = Network(a).start()
    try:
        net.subscribe(0x181, lambda f, s: got.append((f, threading.current_thread())))
        with pytest.raises(HilbridgeError, match="paused"):
            net.poll(0.0)
        net.pause_thread()
        net.pause_thread()  # idempotent
        assert net.paused and net.running and not _notifier_threads(a)
        assert net.poll(0.0) is False
        b.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        assert net.poll(1.0) is True
        assert got and got[-1][1] is threading.current_thread()
        assert net.counters.received == 1
        net.resume_thread()
        net.resume_thread()  # idempotent
        assert not net.paused and len(_notifier_threads(a)) == 1
    finally:
        net.close()
        a.shutdown()
        b.shutdown()
