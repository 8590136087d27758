"""DriveHost on python-can's virtual bus with a tiny fake plant, on a fake clock: lockstep and
realtime, heartbeats and timeouts exact in simulated time, fault injection, bad frames."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import can

from firmware_sim.drive import DriveHost
from hilbridge.errors import ConfigError
from hilbridge.protocol import codec, pdo
from hilbridge.protocol.constants import NmtCommand
from hilbridge.protocol.frames import Frame

from .host_rig import WAIT_S, FakeClock, FakePlant, Peer

NODES = (1, 2, 3)
HB_PERIOD_MS = 100


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock(100.0)


@pytest.fixture
def rig(make_bus, clock):
    plant = FakePlant(len(NODES))
    drive_bus, master_bus = make_bus(), make_bus()
    host = DriveHost(drive_bus, plant, NODES, 0.001, tick_s=None, time_fn=clock)
    peer = Peer(master_bus)
    with host:
        yield host, plant, peer
    drive_bus.shutdown()
    master_bus.shutdown()


def enable_all(peer):
    for n in NODES:
        for cw in (0x06, 0x07, 0x0F):
            peer.write(n, 0x6040, 0, bytes((cw, 0)))


def heartbeats(frames, node):
    return [f for f in frames if f.cob_id == 0x700 + node]


def test_bootup_on_start(make_bus, clock):
    drive_bus, master_bus = make_bus(), make_bus()
    peer = Peer(master_bus)
    with DriveHost(drive_bus, FakePlant(3), NODES, 0.001, tick_s=None, time_fn=clock):
        got = peer.drain()  # the boot-ups are sent by start() itself
        assert got == [Frame(0x701, b"\0"), Frame(0x702, b"\0"), Frame(0x703, b"\0")]
        assert peer.settle() == []  # and nothing else, without a tick
    drive_bus.shutdown()
    master_bus.shutdown()


def test_lockstep_cycle(rig):
    host, plant, peer = rig
    peer.drain()
    peer.send(codec.encode_nmt(NmtCommand.START, 0))
    enable_all(peer)
    rpdos = [Frame(0x201, pdo.pack(pdo.RPDO_PAIR_FIRST, [100, 0x0F])[:4] + pdo.pack(pdo.RPDO_PAIR_SECOND, [-200, 0x0F])[4:]),
             Frame(0x203, pdo.pack(pdo.RPDO_SINGLE, [50, 0x0F]))]
    for f in rpdos:
        peer.send(f)
    assert peer.settle() == []
    assert plant.advances == []  # lockstep: nothing moves without SYNC, the RPDOs wait for it
    np.testing.assert_array_equal(host.applied_torque_nm, [0.0, 0.0, 0.0])
    peer.send(codec.encode_sync())
    got = peer.settle()
    assert sorted(f.cob_id for f in got) == [0x181, 0x182, 0x183, 0x281, 0x282, 0x283]
    assert len(plant.advances) == 1
    np.testing.assert_allclose(plant.advances[0], [1.0, -2.0, 0.5])
    tp = {f.cob_id: f for f in got}
    assert pdo.unpack(pdo.TPDO1_MAPPING, tp[0x183].data)[2] == 2  # 0.02 N m
    assert pdo.unpack(pdo.TPDO2_MAPPING, tp[0x281].data)[1] == 0x1237  # bit 12: follows the command (CST)
    np.testing.assert_allclose(host.applied_torque_nm, [1.0, -2.0, 0.5])


def test_faults_never_crash_the_host(rig):
    host, plant, peer = rig
    peer.drain()
    bus = peer.bus
    bus.send(can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=b"\x01"))  # 29-bit
    bus.send(can.Message(arbitration_id=0x601, is_extended_id=False, is_remote_frame=True))  # RTR
    peer.send(Frame(0x601, b"\x40\x00"))  # short SDO
    peer.send(Frame(0x000, b"\x01"))  # short NMT
    peer.send(Frame(0x080, b"\x01\x02"))  # SYNC with 2 bytes
    peer.send(Frame(0x123, b"\x00"))  # foreign
    peer.send(codec.sdo_upload_request(9, 0x1000, 0))  # SDO to a missing node: no answer
    assert peer.settle() == []  # nothing answered any of them
    assert host.counters.foreign == 2
    assert host.counters.malformed == 5
    assert plant.advances == []  # the bad SYNC did not step the plant
    # mid-transfer abort, then the server still answers
    peer.sdo(1, codec.sdo_upload_request(1, 0x1008, 0))
    peer.send(codec.sdo_abort(1, 0x1008, 0, 0x05040000, from_server=False))
    r = peer.sdo(1, codec.sdo_upload_request(1, 0x1018, 1))
    assert r == Frame(0x581, bytes.fromhex("43181001110A0000"))
    assert not host.counters.errors


def test_plant_failure_faults_the_drives(make_bus, clock):
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3, fail=True)
    peer = Peer(master_bus)
    with DriveHost(drive_bus, plant, NODES, 0.001, tick_s=None, time_fn=clock) as host:
        peer.drain()
        peer.send(codec.encode_nmt(NmtCommand.START, 0))
        peer.send(codec.encode_sync())
        emcy = [codec.decode_emcy(f) for f in peer.settle() if 0x081 <= f.cob_id <= 0x0FF]
        assert sorted(e.node_id for e in emcy) == [1, 2, 3] and {e.code for e in emcy} == {0x5000}
        assert host.counters.plant_errors == 1
        assert all(n.state.name == "FAULT" for n in host.nodes.values())
    drive_bus.shutdown()
    master_bus.shutdown()


# ---------------------------------------------------------------------- time, on the fake clock
def test_heartbeat_producer_exact_on_fake_clock(rig, clock):
    host, _, peer = rig
    peer.write(2, 0x1017, 0, HB_PERIOD_MS.to_bytes(2, "little"))
    peer.drain()
    t0 = clock.now_s
    host.tick()  # the first heartbeat goes at once
    assert [f.data for f in heartbeats(peer.settle(), 2)] == [b"\x7f"]
    # Tick every ms, half a ms after the whole ms: float rounding of the due times (100 ms is
    # not a binary fraction) cannot move a heartbeat from one tick to the next.
    sent_at_ms = []
    for i in range(5 * HB_PERIOD_MS + 50):
        clock.set(t0 + (i + 0.5) / 1000)
        host.tick()
        got = heartbeats(peer.drain(), 2)
        assert [f.data for f in got] in ([], [b"\x7f"]), i
        sent_at_ms += [i] * len(got)
    # after advancing k x 100 ms: exactly k more heartbeats, each in the first tick after its time
    assert sent_at_ms == [100, 200, 300, 400, 500]
    assert all(heartbeats(peer.settle(), n) == [] for n in (1, 3))  # the others have 0x1017 = 0


def test_heartbeat_producer_one_heartbeat_after_a_late_tick(rig, clock):
    host, _, peer = rig
    peer.write(1, 0x1017, 0, HB_PERIOD_MS.to_bytes(2, "little"))
    host.tick()
    peer.drain()
    clock.advance(0.35)  # three and a half periods without a tick
    host.tick()
    assert len(heartbeats(peer.settle(), 1)) == 1  # one, not a burst of three
    for _ in range(3):  # and the schedule goes on: one per period
        clock.advance(HB_PERIOD_MS / 1000)
        host.tick()
        assert len(heartbeats(peer.settle(), 1)) == 1


def test_master_heartbeat_loss_exact_on_fake_clock(rig, clock):
    host, _, peer = rig
    n, consumer_ms = 1, 30
    peer.write(n, 0x6007, 0, (3).to_bytes(2, "little"))  # quick stop on connection loss
    peer.write(n, 0x1016, 1, ((127 << 16) | consumer_ms).to_bytes(4, "little"))
    for cw in (0x06, 0x07, 0x0F):
        peer.write(n, 0x6040, 0, bytes((cw, 0)))
    clock.advance(10.0)
    host.tick()
    assert peer.settle() == []  # no heartbeat heard yet: the consumer is not armed
    peer.send(codec.encode_heartbeat(127, 5))
    assert peer.settle() == []  # handled at this fake instant
    t_hb = clock.now_s
    for dt_ms in (1, 10, 29, 29.95):  # before the consumer time: nothing
        clock.set(t_hb + dt_ms / 1000)
        host.tick()
        assert peer.settle() == [], dt_ms
    assert host.nodes[n].state.name == "OPERATION_ENABLED"
    clock.set(t_hb + 0.03005)  # the first tick after it: the EMCY
    host.tick()
    (e,) = [f for f in peer.settle() if f.cob_id == 0x080 + n]
    assert codec.decode_emcy(e).code == 0x8130
    assert host.nodes[n].state.name == "QUICK_STOP_ACTIVE"
    assert host.nodes[n].counters.heartbeat_timeouts == 1
    clock.advance(1.0)
    host.tick()
    assert peer.settle() == []  # once, until the master's heartbeat is heard again


def test_sdo_server_timeout_exact_on_fake_clock(rig, clock):
    host, _, peer = rig
    r = peer.sdo(1, codec.sdo_upload_request(1, 0x1008, 0))  # device name: segmented
    assert codec.decode_sdo(r).kind.name == "UPLOAD_INITIATE_RESPONSE" and not codec.decode_sdo(r).expedited
    t0 = clock.now_s
    clock.set(t0 + 1.0)  # the server's timeout: 1 s idle
    host.tick()
    assert peer.settle(2) == []
    clock.set(t0 + 1.001)
    host.tick()
    (abort,) = peer.settle(2)
    assert abort == codec.sdo_abort(1, 0x1008, 0, 0x05040000, from_server=True)


def test_realtime_clock_advances_without_sync(make_bus, clock):
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3)
    period_s = 0.002
    with DriveHost(drive_bus, plant, NODES, period_s, clock="realtime", tick_s=None, time_fn=clock,
                   hold_until_sync=False) as host:
        t0 = clock.now_s
        peer = Peer(master_bus)
        assert plant.advances == []  # steps only in tick() without the plant thread
        # steps at t0 + k * period (the first at start): ticks half a period off the step times
        clock.set(t0 + 0.099)
        host.tick()
        assert len(plant.advances) == 50
        for k in range(50, 60):
            clock.set(t0 + (k + 0.5) * period_s)
            host.tick()
            assert len(plant.advances) == k + 1
        peer.send(codec.encode_sync())  # SYNC only samples in realtime
        peer.settle()
        assert len(plant.advances) == 60
        assert host.counters.syncs == 1 and host.counters.overruns == 0
        clock.advance(1.0)  # tick() on the caller's clock: every step due, none skipped
        host.tick()
        assert len(plant.advances) == 560 and host.counters.overruns == 0
    drive_bus.shutdown()
    master_bus.shutdown()


def test_realtime_plant_held_until_the_first_sync(make_bus, clock):
    """Realtime: from start (and from hold_plant(), what a reset of the drives does) the plant is
    held at rest until the next SYNC, like a braked arm; then it steps between the SYNCs: the
    step of the first period STEP_PHASE (0.6) of a period after the SYNC."""
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3)
    period_s = 0.002
    with DriveHost(drive_bus, plant, NODES, period_s, clock="realtime", tick_s=None, time_fn=clock) as host:
        peer = Peer(master_bus)
        clock.advance(0.5)  # bring-up takes a while: the arm must not fall meanwhile
        host.tick()
        assert plant.advances == []
        peer.send(codec.encode_sync())
        peer.settle()
        t_sync = clock.now_s
        clock.set(t_sync + 0.25 * period_s)
        host.tick()
        assert plant.advances == []  # the first step is 0.6 period after the SYNC
        clock.set(t_sync + 0.75 * period_s)
        host.tick()
        assert len(plant.advances) == 1
        clock.set(t_sync + 10.75 * period_s)
        host.tick()
        assert len(plant.advances) == 11
        host.hold_plant()
        clock.advance(0.1)
        host.tick()
        assert len(plant.advances) == 11  # held again until the next SYNC
        peer.send(codec.encode_sync())
        peer.settle()
        t_sync = clock.now_s
        clock.set(t_sync + 3.75 * period_s)
        host.tick()
        assert len(plant.advances) == 15
    drive_bus.shutdown()
    master_bus.shutdown()


def test_realtime_plant_grid_follows_the_earliest_sync(make_bus, clock):
    """The step grid is set by the first SYNC after the brakes and moves earlier when one of the
    next SYNCs comes earlier in its period (the first is often the latest: the master's first
    cycle); a late SYNC (past the middle of its period) does not move it, and after the first
    GRID_FOLLOW_SYNCS nothing does (a SYNC handled late looks like an early one of the next tick)."""
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3)
    T = 0.002
    with DriveHost(drive_bus, plant, NODES, T, clock="realtime", tick_s=None, time_fn=clock) as host:
        peer = Peer(master_bus)
        host.tick()
        peer.send(codec.encode_sync())  # the first SYNC, 0.15 T later than the ones after it
        peer.settle()
        t1 = clock.now_s
        clock.set(t1 + 0.65 * T)
        host.tick()
        assert len(plant.advances) == 1  # step 1 at t1 + 0.6 T
        clock.set(t1 + 0.85 * T)
        peer.send(codec.encode_sync())  # 0.15 T earlier in its period: the grid moves by that much
        peer.settle()
        clock.set(t1 + 1.5 * T)
        host.tick()
        assert len(plant.advances) == 2  # step 2 at t1 + 1.45 T (t1 + 1.6 T without the move)
        clock.set(t1 + 2.3 * T)  # the next SYNC 0.45 T late
        host.tick()
        assert len(plant.advances) == 2
        peer.send(codec.encode_sync())  # late: must not move the grid back
        peer.settle()
        clock.set(t1 + 2.5 * T)
        host.tick()
        assert len(plant.advances) == 3  # step 3 at t1 + 2.45 T: the grid stayed
        clock.set(t1 + 3.4 * T)
        host.tick()
        assert len(plant.advances) == 3
        clock.set(t1 + 3.5 * T)
        host.tick()
        assert len(plant.advances) == 4
        # past the first GRID_FOLLOW_SYNCS (three of them are gone), an early-looking SYNC
        # moves nothing: SYNCs at 0.05 T into their period, then one 0.1 T before its tick
        for k in range(4, 4 + DriveHost.GRID_FOLLOW_SYNCS - 3):
            clock.set(t1 + (k - 0.1) * T)
            peer.send(codec.encode_sync())
            peer.settle()
        t0_before = host._plant_t0_s
        clock.set(t1 + (k + 1 - 0.15 - 0.1) * T)  # 0.1 T before the grid's next SYNC instant
        peer.send(codec.encode_sync())
        peer.settle()
        assert host._plant_t0_s == t0_before  # the grid stayed where it was
    drive_bus.shutdown()
    master_bus.shutdown()


def test_realtime_sync_does_the_step_the_plant_thread_has_not(make_bus, clock):
    """A SYNC that comes after a step fell due, with the step not done yet (the plant thread was
    held up: a stall of the process), does it first: it samples the state of its own tick."""
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3)
    T = 0.002
    with DriveHost(drive_bus, plant, NODES, T, clock="realtime", tick_s=None, time_fn=clock) as host:
        peer = Peer(master_bus)
        peer.send(codec.encode_sync())
        peer.settle()
        t1 = clock.now_s
        clock.set(t1 + 1.05 * T)  # step 1 fell due at 0.6 T; nobody called tick()
        assert plant.advances == []
        peer.send(codec.encode_sync())
        peer.settle()
        assert len(plant.advances) == 1  # done by the SYNC, before it sampled
        clock.set(t1 + 1.1 * T)
        host.tick()
        assert len(plant.advances) == 1  # and not again
    drive_bus.shutdown()
    master_bus.shutdown()


def wait_until(cond, what: str) -> None:
    """A bounded wait for something a thread must do (fails after WAIT_S, measures nothing)."""
    done = threading.Event()
    for _ in range(int(WAIT_S / 0.001)):
        if cond():
            return
        done.wait(0.001)
    raise AssertionError(f"{what}: not within {WAIT_S} s")


def test_realtime_plant_thread_skips_when_far_behind(make_bus, clock):
    """The plant thread on a fake clock: it steps only when the clock moves, and far behind it
    steps once and counts an overrun instead of catching up; its grid keeps its phase."""
    drive_bus = make_bus()
    plant = FakePlant(3)
    period_s = 0.002
    with DriveHost(drive_bus, plant, NODES, period_s, clock="realtime", time_fn=clock,
                   hold_until_sync=False) as host:
        wait_until(lambda: len(plant.advances) == 1, "the first step at start")
        clock.advance(1.0 + 0.25 * period_s)  # 500 periods and a quarter: one step for all
        wait_until(lambda: host.counters.overruns == 1, "the overrun")
        assert len(plant.advances) == 2
        clock.advance(0.5 * period_s)  # a quarter of a period before the grid's next step
        host.tick()
        assert len(plant.advances) == 2
        clock.advance(0.5 * period_s)  # past it (t0 + 501 periods): the grid kept its phase
        wait_until(lambda: len(plant.advances) == 3, "the next step")
        clock.advance(period_s / 8)
        host.tick()  # a tick from the test does not step the plant while the thread does
        assert len(plant.advances) == 3 and host.counters.overruns == 1
    drive_bus.shutdown()


# ---------------------------------------------------------------------- the live timer thread
def test_timer_thread_ticks_on_the_wall_clock(make_bus):
    """Without tick_s=None a thread calls tick(): a 10 ms heartbeat comes, again and again. Only
    that it comes is checked (bounded waits), not how many fit in some time."""
    drive_bus, master_bus = make_bus(), make_bus()
    peer = Peer(master_bus)
    with DriveHost(drive_bus, FakePlant(3), NODES, 0.001, tick_s=0.002):
        peer.write(3, 0x1017, 0, (10).to_bytes(2, "little"))
        for _ in range(3):
            peer.expect(lambda f: f == Frame(0x703, b"\x7f"), wait_s=WAIT_S)
    drive_bus.shutdown()
    master_bus.shutdown()


def test_stop_joins_every_thread(make_bus):
    drive_bus = make_bus()
    before = set(threading.enumerate())
    host = DriveHost(drive_bus, FakePlant(3), NODES, 0.002, clock="realtime").start()
    assert {t.name for t in set(threading.enumerate()) - before} >= {"drive-tick", "drive-plant"}
    host.stop()
    host.stop()  # idempotent
    assert not [t for t in threading.enumerate() if t not in before and t.is_alive()]
    drive_bus.shutdown()


def test_bad_arguments(make_bus):
    bus = make_bus()
    with pytest.raises(ValueError, match="joints"):
        DriveHost(bus, FakePlant(2), NODES, 0.001)
    with pytest.raises(ValueError, match="clock"):
        DriveHost(bus, FakePlant(3), NODES, 0.001, clock="fast")
    with pytest.raises(ConfigError, match="tick_s"):
        DriveHost(bus, FakePlant(3), NODES, 0.001, tick_s=0.0)
    bus.shutdown()
