"""DriveHost's transport fault hooks (``host.faults``): drop, silence, delay; exact on a fake
clock, and the delay once with the live timer thread."""

from __future__ import annotations

import time

import pytest

from firmware_sim.drive import DriveHost
from hilbridge.errors import ConfigError
from hilbridge.protocol import codec
from hilbridge.protocol.constants import NmtCommand, NmtState
from hilbridge.protocol.frames import Frame

from .host_rig import WAIT_S, FakeClock, FakePlant, Peer, is_barrier_answer

NODES = (1, 2, 3)


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock(50.0)


@pytest.fixture
def rig(make_bus, clock):
    drive_bus, master_bus = make_bus(), make_bus()
    host = DriveHost(drive_bus, FakePlant(len(NODES)), NODES, 0.001, tick_s=None, time_fn=clock)
    peer = Peer(master_bus)
    with host:
        peer.drain()  # the boot-ups
        yield host, peer
    drive_bus.shutdown()
    master_bus.shutdown()


def upload(node: int, index: int = 0x1018, sub: int = 1) -> Frame:
    return codec.sdo_upload_request(node, index, sub)


def cobs(frames) -> list[int]:
    return [f.cob_id for f in frames]


def start_and_sync(peer) -> list[Frame]:
    peer.send(codec.encode_nmt(NmtCommand.START, 0))
    peer.send(codec.encode_sync())
    return peer.settle(3)


# ---------------------------------------------------------------------- drop
def test_drop_the_next_n_matching_frames(rig):
    host, peer = rig
    rule = host.faults.drop(lambda f: f.cob_id == 0x581, count=2)
    for _ in range(3):
        peer.send(upload(1))
    peer.send(upload(2))
    got = peer.settle(3)
    assert cobs(got) == [0x581, 0x582]  # the third answer of node 1, and node 2's
    assert rule.dropped == 2 and rule.remaining == 0 and not rule.active
    assert host.faults.counters.dropped == 2 and not host.faults.active
    assert host.nodes[1].counters.sdo_requests == 3  # the node answered; the bus lost it


def test_drop_every_frame_of_one_node_until_cancelled(rig):
    host, peer = rig
    rule = host.faults.drop(node_id=2)
    assert sorted(cobs(start_and_sync(peer))) == [0x181, 0x183, 0x281, 0x283]
    peer.send(upload(2))
    assert peer.settle(1) == []
    assert rule.dropped == 3 and rule.remaining is None and rule.active
    rule.cancel()
    rule.cancel()  # idempotent
    peer.send(codec.encode_sync())
    assert sorted(cobs(peer.settle(3))) == [0x181, 0x182, 0x183, 0x281, 0x282, 0x283]


def test_drop_finds_the_node_of_a_moved_tpdo(rig):
    """TPDO COB-IDs are configurable: the hooks ask each node's dictionary, not 0x180 + id."""
    host, peer = rig
    peer.write(1, 0x1800, 1, (0x80000000 | 0x1A5).to_bytes(4, "little"))  # disable and move
    peer.write(1, 0x1800, 1, (0x1A5).to_bytes(4, "little"))
    assert 0x1A5 in cobs(start_and_sync(peer))
    host.faults.drop(node_id=1)
    peer.send(codec.encode_sync())
    assert sorted(cobs(peer.settle(3))) == [0x182, 0x183, 0x282, 0x283]


# ---------------------------------------------------------------------- silence
def test_silenced_node_hears_and_sends_nothing_until_unsilenced(rig, clock):
    host, peer = rig
    peer.write(2, 0x1017, 0, (100).to_bytes(2, "little"))
    host.tick()
    assert cobs(peer.settle(1)) == [0x702]
    host.faults.silence(2)
    assert host.faults.is_silenced(2)
    requests = host.nodes[2].counters.sdo_requests
    peer.send(upload(2))
    peer.send(codec.encode_nmt(NmtCommand.START, 0))  # node 2 does not hear it
    peer.send(codec.encode_sync())
    clock.advance(0.5)
    host.tick()  # its heartbeat is due: not sent
    got = peer.settle(1)
    assert sorted(cobs(got)) == [0x181, 0x183, 0x281, 0x283]
    assert host.nodes[2].nmt_state is NmtState.PRE_OPERATIONAL
    assert host.nodes[2].counters.sdo_requests == requests
    assert host.faults.counters.silenced_out == 1  # the heartbeat
    assert host.faults.counters.unheard == 2  # the SDO request and the NMT command (SYNC is the plant's)
    host.faults.unsilence(2)
    host.faults.unsilence(2)  # idempotent
    assert not host.faults.is_silenced(2) and not host.faults.active
    assert peer.sdo(2, upload(2)).cob_id == 0x582
    peer.send(codec.encode_nmt(NmtCommand.START, 2))
    peer.send(codec.encode_sync())
    assert sorted(cobs(peer.settle(1))) == [0x181, 0x182, 0x183, 0x281, 0x282, 0x283]


def test_silenced_node_is_still_stepped_by_sync(rig):
    """Documented: in lockstep SYNC steps every drive with the plant; a silenced one runs on,
    unheard."""
    host, peer = rig
    start_and_sync(peer)
    host.faults.silence(1)
    before = host.nodes[1].counters.syncs
    peer.send(codec.encode_sync())
    assert sorted(cobs(peer.settle(2))) == [0x182, 0x183, 0x282, 0x283]
    assert host.nodes[1].counters.syncs == before + 1
    assert host.faults.counters.silenced_out == 2  # its TPDO1 and TPDO2


# ---------------------------------------------------------------------- delay
def test_delay_holds_frames_for_exactly_the_delay_on_the_fake_clock(rig, clock):
    host, peer = rig
    host.faults.delay(1, 0.010)
    t0 = clock.now_s
    peer.send(upload(1, 0x1018, 1))
    peer.send(upload(1, 0x1018, 2))
    assert peer.settle(2) == []  # both answers held
    assert host.faults.held == 2 and host.faults.next_due_s() == pytest.approx(t0 + 0.010)
    clock.set(t0 + 0.0099)
    host.tick()
    assert peer.drain() == []
    clock.set(t0 + 0.0101)
    host.tick()
    got = peer.drain()
    assert [codec.decode_sdo(f).sub for f in got] == [1, 2]  # in the order sent
    assert host.faults.held == 0 and host.faults.counters.delayed == 2


def test_delay_end_keeps_order_of_held_and_later_frames(rig, clock):
    host, peer = rig
    host.faults.delay(1, 0.010)
    t0 = clock.now_s
    peer.send(upload(1, 0x1018, 1))
    peer.settle(2)
    host.faults.delay(1, None)  # frames held keep their due time ...
    peer.send(upload(1, 0x1018, 2))
    assert peer.settle(2) == []  # ... and the next one queues behind them
    assert host.faults.held == 2
    clock.set(t0 + 0.011)
    host.tick()
    assert [codec.decode_sdo(f).sub for f in peer.drain()] == [1, 2]
    assert not host.faults.active
    assert peer.sdo(1, upload(1, 0x1018, 3)).cob_id == 0x581  # no delay any more


def test_delay_of_one_node_leaves_the_others_alone(rig, clock):
    host, peer = rig
    host.faults.delay(2, 0.005)
    got = start_and_sync(peer)
    assert sorted(cobs(got)) == [0x181, 0x183, 0x281, 0x283]
    clock.advance(0.005)
    host.tick()
    assert sorted(cobs(peer.drain())) == [0x182, 0x282]


def test_stop_discards_held_frames(make_bus, clock):
    drive_bus, master_bus = make_bus(), make_bus()
    host = DriveHost(drive_bus, FakePlant(3), NODES, 0.001, tick_s=None, time_fn=clock).start()
    peer = Peer(master_bus)
    peer.drain()
    host.faults.delay(1, 1.0)
    peer.send(upload(1))
    peer.settle(2)
    assert host.faults.held == 1
    host.stop()
    assert host.faults.held == 0
    assert peer.drain() == []
    drive_bus.shutdown()
    master_bus.shutdown()


def test_delay_with_the_live_timer_thread(make_bus):
    """With the timer thread the held frame goes out when due: the thread wakes for it, not at
    its next tick (10 s away here, so the frame could not come otherwise)."""
    drive_bus, master_bus = make_bus(), make_bus()
    peer = Peer(master_bus)
    delay_s = 0.2
    with DriveHost(drive_bus, FakePlant(3), NODES, 0.001, tick_s=10.0) as host:
        peer.drain()
        host.faults.delay(3, delay_s)
        t0 = time.monotonic()
        peer.send(upload(3))
        answer, _ = peer.expect(lambda f: f.cob_id == 0x583, wait_s=WAIT_S)
        assert time.monotonic() - t0 >= delay_s  # never before it is due
        assert answer.data[0] == 0x43 and host.faults.counters.delayed == 1
        host.faults.clear()
        peer.send(upload(3))
        peer.expect(lambda f: f.cob_id == 0x583, wait_s=WAIT_S)
    drive_bus.shutdown()
    master_bus.shutdown()


# ---------------------------------------------------------------------- the API
def test_clear_turns_every_hook_off(rig):
    host, peer = rig
    host.faults.drop(lambda f: True)
    host.faults.silence(1)
    host.faults.delay(3, 0.5)
    host.faults.clear()
    assert not host.faults.active
    for n in NODES:
        peer.send(upload(n))
    got = peer.settle(1)
    assert sorted(cobs(got)) == [0x581, 0x582, 0x583]


def test_bad_hook_arguments(rig):
    host, _ = rig
    with pytest.raises(ConfigError, match="node id 9"):
        host.faults.silence(9)
    with pytest.raises(ConfigError, match="node id 9"):
        host.faults.drop(node_id=9)
    with pytest.raises(ConfigError, match="count"):
        host.faults.drop(count=0)
    with pytest.raises(ConfigError, match="delay_s"):
        host.faults.delay(1, 0.0)
    assert not host.faults.active


def test_barrier_answer_is_recognised():
    # the rig's barrier (an upload of 0x1000) is told apart from other SDO answers of the node
    assert is_barrier_answer(codec.sdo_upload_response_expedited(1, 0x1000, 0, b"\x92\x01\x02\x00"), 1)
    assert not is_barrier_answer(codec.sdo_upload_response_expedited(1, 0x1018, 1, b"\x00\x00\x00\x00"), 1)
