"""DriveHost on python-can's virtual bus with a tiny fake plant; fault injection."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from firmware_sim.drive import DriveHost
from hilbridge.protocol import codec, pdo
from hilbridge.protocol.constants import NmtCommand
from hilbridge.protocol.frames import Frame, from_message, to_message
from hilbridge.signals import DriveMeasurements

NODES = (1, 2, 3)


class FakePlant:
    """Each joint integrates its torque: q += tau * dt (so the applied torques are visible)."""

    def __init__(self, n: int, *, fail: bool = False):
        self.n_joints = n
        self.q = np.zeros(n)
        self.advances: list[np.ndarray] = []
        self.fail = fail

    def sense(self) -> DriveMeasurements:
        if self.fail:
            raise RuntimeError("sensor cable unplugged")
        return DriveMeasurements(self.q.copy(), self.q.copy(), 0.01 * np.arange(self.n_joints), np.zeros(self.n_joints))

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        self.advances.append(np.array(motor_torque_nm, dtype=float))
        self.q += np.asarray(motor_torque_nm) * period_s


class Peer:
    """The master's side of the bus, frame-level."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus

    def send(self, frame: Frame) -> None:
        self.bus.send(to_message(frame))

    def recv_all(self, wait_s: float = 0.1) -> list[Frame]:
        out, deadline = [], time.monotonic() + wait_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is not None:
                out.append(from_message(msg))
        return out

    def expect(self, pred, wait_s: float = 1.0) -> Frame:
        deadline = time.monotonic() + wait_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is not None and pred(f := from_message(msg)):
                return f
        raise AssertionError("expected frame did not arrive")

    def sdo(self, node: int, frame: Frame) -> Frame:
        self.send(frame)
        return self.expect(lambda f: f.cob_id == 0x580 + node)


@pytest.fixture
def rig(make_bus):
    plant = FakePlant(len(NODES))
    drive_bus, master_bus = make_bus(), make_bus()
    host = DriveHost(drive_bus, plant, NODES, 0.001)
    peer = Peer(master_bus)
    with host:
        yield host, plant, peer
    drive_bus.shutdown()
    master_bus.shutdown()


def enable_all(peer):
    for n in NODES:
        for cw in (0x06, 0x07, 0x0F):
            assert peer.sdo(n, codec.sdo_download_expedited(n, 0x6040, 0, bytes((cw, 0)))).data[0] == 0x60


def test_bootup_on_start(make_bus):
    drive_bus, master_bus = make_bus(), make_bus()
    with DriveHost(drive_bus, FakePlant(3), NODES, 0.001):
        got = Peer(master_bus).recv_all(0.1)
    assert [f for f in got if f.cob_id & 0x780 == 0x700] == [Frame(0x701, b"\0"), Frame(0x702, b"\0"), Frame(0x703, b"\0")]
    drive_bus.shutdown()
    master_bus.shutdown()


def test_lockstep_cycle(rig):
    host, plant, peer = rig
    peer.recv_all(0.05)
    peer.send(codec.encode_nmt(NmtCommand.START, 0))
    enable_all(peer)
    rpdos = [Frame(0x201, pdo.pack(pdo.RPDO_PAIR_FIRST, [100, 0x0F])[:4] + pdo.pack(pdo.RPDO_PAIR_SECOND, [-200, 0x0F])[4:]),
             Frame(0x203, pdo.pack(pdo.RPDO_SINGLE, [50, 0x0F]))]
    for f in rpdos:
        peer.send(f)
    time.sleep(0.05)
    assert plant.advances == []  # lockstep: nothing moves without SYNC
    peer.send(codec.encode_sync())
    got = peer.recv_all(0.1)
    assert sorted(f.cob_id for f in got) == [0x181, 0x182, 0x183, 0x281, 0x282, 0x283]
    assert len(plant.advances) == 1
    np.testing.assert_allclose(plant.advances[0], [1.0, -2.0, 0.5])
    tp = {f.cob_id: f for f in got}
    assert pdo.unpack(pdo.TPDO1_MAPPING, tp[0x183].data)[2] == 2  # 0.02 N m
    assert pdo.unpack(pdo.TPDO2_MAPPING, tp[0x281].data)[1] == 0x0237
    np.testing.assert_allclose(host.applied_torque_nm, [1.0, -2.0, 0.5])


def test_faults_never_crash_the_host(rig):
    host, plant, peer = rig
    peer.recv_all(0.05)
    bus = peer.bus
    bus.send(can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=b"\x01"))  # 29-bit
    bus.send(can.Message(arbitration_id=0x601, is_extended_id=False, is_remote_frame=True))  # RTR
    peer.send(Frame(0x601, b"\x40\x00"))  # short SDO
    peer.send(Frame(0x000, b"\x01"))  # short NMT
    peer.send(Frame(0x080, b"\x01\x02"))  # SYNC with 2 bytes
    peer.send(Frame(0x123, b"\x00"))  # foreign
    peer.send(codec.sdo_upload_request(9, 0x1000, 0))  # SDO to a missing node: no answer
    assert [f for f in peer.recv_all(0.2) if f.cob_id == 0x589] == []
    assert host.counters.foreign == 2
    assert host.counters.malformed == 5
    # mid-transfer abort, then the server still answers
    peer.sdo(1, codec.sdo_upload_request(1, 0x1008, 0))
    peer.send(codec.sdo_abort(1, 0x1008, 0, 0x05040000, from_server=False))
    r = peer.sdo(1, codec.sdo_upload_request(1, 0x1018, 1))
    assert r == Frame(0x581, bytes.fromhex("43181001110A0000"))
    assert not host.counters.errors


def test_plant_failure_faults_the_drives(make_bus):
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3, fail=True)
    peer = Peer(master_bus)
    with DriveHost(drive_bus, plant, NODES, 0.001) as host:
        peer.recv_all(0.05)
        peer.send(codec.encode_nmt(NmtCommand.START, 0))
        peer.send(codec.encode_sync())
        emcy = [codec.decode_emcy(f) for f in peer.recv_all(0.2) if 0x081 <= f.cob_id <= 0x0FF]
        assert sorted(e.node_id for e in emcy) == [1, 2, 3] and {e.code for e in emcy} == {0x5000}
        assert host.counters.plant_errors == 1
        assert all(n.state.name == "FAULT" for n in host.nodes.values())
    drive_bus.shutdown()
    master_bus.shutdown()


def test_heartbeat_producer_over_bus(rig):
    host, plant, peer = rig
    peer.sdo(2, codec.sdo_download_expedited(2, 0x1017, 0, (20).to_bytes(2, "little")))
    got = [f for f in peer.recv_all(0.15) if f.cob_id == 0x702]
    assert 4 <= len(got) <= 9 and all(f.data == b"\x7f" for f in got)


def test_master_heartbeat_loss_over_bus(rig):
    host, plant, peer = rig
    n = 1
    peer.sdo(n, codec.sdo_download_expedited(n, 0x6007, 0, (3).to_bytes(2, "little")))
    peer.sdo(n, codec.sdo_download_expedited(n, 0x1016, 1, ((127 << 16) | 30).to_bytes(4, "little")))
    for cw in (0x06, 0x07, 0x0F):
        peer.sdo(n, codec.sdo_download_expedited(n, 0x6040, 0, bytes((cw, 0))))
    peer.send(codec.encode_heartbeat(127, 5))
    e = peer.expect(lambda f: f.cob_id == 0x081, wait_s=0.5)
    assert codec.decode_emcy(e).code == 0x8130
    assert host.nodes[1].state.name == "QUICK_STOP_ACTIVE"


def test_realtime_clock_advances_without_sync(make_bus):
    drive_bus, master_bus = make_bus(), make_bus()
    plant = FakePlant(3)
    with DriveHost(drive_bus, plant, NODES, 0.002, clock="realtime"):
        time.sleep(0.1)
        Peer(master_bus).send(codec.encode_sync())
        time.sleep(0.02)
    assert 20 <= len(plant.advances) <= 70
    drive_bus.shutdown()
    master_bus.shutdown()


def test_bad_arguments(make_bus):
    bus = make_bus()
    with pytest.raises(ValueError, match="joints"):
        DriveHost(bus, FakePlant(2), NODES, 0.001)
    with pytest.raises(ValueError, match="clock"):
        DriveHost(bus, FakePlant(3), NODES, 0.001, clock="fast")
    bus.shutdown()
