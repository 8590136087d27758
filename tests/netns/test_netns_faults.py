"""The netns tier: transport faults on both sides of a real-time run, and either process killed
in bring-up, in the cyclic phase and in the shutdown, with the drives in their own process on
udp_multicast (hilbridge.conformance.robustness, hilbridge.conformance.killrun)."""

from __future__ import annotations

import signal


import can
import pytest

from hilbridge.conformance.faultbus import FaultyBus, TransportFaults
from hilbridge.conformance.killrun import HEARTBEAT_TIMEOUT_S, Where, kill_run
from hilbridge.conformance.process_campaign import process_scenario
from hilbridge.conformance.scenarios import BusSpec, _faults

#: the reaction of a drive to a lost heartbeat comes at its next timer tick (10 ms in firmware-sim)
#: and the SDO questions of the check take their round trips: the margin over the consumer time
MARGIN_S = 0.5


def test_faultybus_drops_its_own_copies_on_udp_multicast(group_port):
    group, port = group_port
    peer = can.Bus(interface="udp_multicast", channel=group, port=port)
    wrapped = FaultyBus(can.Bus(interface="udp_multicast", channel=group, port=port), TransportFaults())
    try:
        for k in range(5):
            wrapped.send(can.Message(arbitration_id=0x180 + k, data=bytes([k]), is_extended_id=False))
        peer.send(can.Message(arbitration_id=0x201, data=b"\x07", is_extended_id=False))
        got = []
        while (m := wrapped.recv(0.3)) is not None:
            got.append(m.arbitration_id)
        assert got == [0x201]  # none of its own five
        seen = []
        while (m := peer.recv(0.3)) is not None:
            seen.append(m.arbitration_id)
        assert [x for x in seen if x != 0x201] == [0x180, 0x181, 0x182, 0x183, 0x184]
        assert wrapped.own_echo is not None and wrapped.own_echo.dropped == 5
    finally:
        wrapped.shutdown()
        peer.shutdown()


def _ended_by_the_miss_policy_or_completed(o) -> bool:
    return o.ended == "completed" or (o.ended.startswith("BusTimeoutError: nodes [") and "consecutive cycles" in o.ended)


@pytest.mark.parametrize("side", ["master", "drives"])
def test_realtime_faults_on_either_side_are_ridden_out_or_stop_safely(group_port, side):
    """5 ms SYNC period (the machine is shared: 1 ms is the benchmark's business), 600 cycles, 5 %
    of the frames dropped on one side: the run completes (stale cycles held) or the miss policy
    stops it naming the nodes; the drives, asked by SDO afterwards, are safe."""
    group, port = group_port
    where = BusSpec("udp_multicast", group, port)
    kw = ({"faults": _faults(1, drop=0.05)} if side == "master"
          else {"drive_faults": "drop=0.05,directions=rx+tx,seed=1"})
    o = process_scenario(f"drop 5% on the {side}' side", 600, where, period_s=0.005, **kw)
    assert o.faulted_frames > 0, o
    assert _ended_by_the_miss_policy_or_completed(o), o
    assert o.drives_safe, o


def test_realtime_drive_process_killed_mid_run(group_port):
    group, port = group_port
    o = process_scenario("drive process killed at cycle 50", 600, BusSpec("udp_multicast", group, port),
                         period_s=0.005, signal_at=(50, signal.SIGKILL))
    assert o.ended.startswith("BusTimeoutError: nodes [1, 2]") or o.cycles < 50, o  # a stall before 50 ends it too
    if o.cycles >= 50:
        # 50 ms without a sample (bus.max_stale_s) at 5 ms a cycle, and a cycle's slack
        assert o.detected_after_cycles is not None and o.detected_after_cycles <= 12, o


PHASES = ["bringup", "cyclic", "shutdown"]


@pytest.mark.parametrize("phase", PHASES)
def test_master_killed_the_drives_go_safe_within_the_heartbeat_time(group_port, tmp_path, phase):
    group, port = group_port
    r = kill_run(Where("udp_multicast", group, port), "master", phase, tmp_path)
    print(f"\n[netns] {r.line()}")
    assert r.drives_safe_after_s is not None and r.drives_safe_after_s <= HEARTBEAT_TIMEOUT_S + MARGIN_S, r.line()
    assert not r.problems, r.line()
    if r.landed != "bringup":
        # the drives that lost the heartbeat say so in 0x1003
        assert all(c in (0, 0x8130) for c in r.newest_error.values()), r.line()
        assert r.log_cycles > 0 and r.rrd_readable, r.line()
        # telemetry is flushed every 100 ms: a lockstep run does ~100-300 cycles in that time here
        assert r.rrd_last_cycle is not None and r.rrd_last_cycle >= r.log_cycles - 400, r.line()


def test_master_killed_in_bring_up_leaves_its_log_of_bring_up(group_port, tmp_path):
    group, port = group_port
    r = kill_run(Where("udp_multicast", group, port), "master", "bringup", tmp_path)
    assert r.landed == "bringup" and r.log_lines > 0, r.line()


@pytest.mark.parametrize("phase", PHASES)
def test_drives_killed_the_master_stops_naming_them_and_keeps_its_records(group_port, tmp_path, phase):
    group, port = group_port
    r = kill_run(Where("udp_multicast", group, port), "drives", phase, tmp_path)
    print(f"\n[netns] {r.line()}")
    assert not r.problems, r.line()
    assert r.summary_failed is not None, r.line()
    if phase == "shutdown":  # the master was already ending on SIGTERM: it says so
        assert r.master_exit == 143 and "interrupted (SIGTERM)" in r.summary_failed["error"], r.line()
    else:
        assert r.master_exit == 2 and r.master_last_line.startswith("hilbridge: error: "), r.line()
        named = "TPDOs missing" in r.master_last_line or "not found" in r.master_last_line  # the nodes named
        assert named, r.line()
    if r.landed != "bringup":
        assert r.summary_failed["law"] == "adaptive" and r.log_cycles >= r.summary_failed["cycles_completed"], r.line()
        assert r.rrd_readable and r.rrd_last_cycle is not None, r.line()
        assert r.rrd_last_cycle >= r.summary_failed["cycles_completed"] - 1, r.line()

