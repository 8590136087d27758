"""The udp_multicast port's receive on a real socket (plain UDP on 127.0.0.1, the same calls): a
look without a wait (poll) finds a queued datagram and says 'nothing' without raising; the usual
frame comes as a tuple and as python-can's message alike; a wait of 0.1 s or more (a blocking
receive under SO_RCVTIMEO, the rest on select) and a shorter one (select) hold their timeout and
return a frame as soon as it comes; a socket python-can put in timeout mode still waits right; a
closed socket is python-can's error. (Multicast itself: tests/netns/test_busport_udp.py.)"""

from __future__ import annotations

import socket
import struct
import threading
import time

import can
import pytest

from hilbridge.busport import UdpMulticastPort, pack_frame


@pytest.fixture
def pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(rx.getsockname())
    port = UdpMulticastPort.__new__(UdpMulticastPort)
    port._setup_receive(rx, 4096, fd_ok=False)
    yield port, rx, tx
    rx.close()
    tx.close()


def _send_later(tx: socket.socket, datagram: bytes, delay_s: float) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(delay_s), tx.send(datagram)))
    t.start()
    return t


def test_a_look_without_a_wait(pair):
    port, _, tx = pair
    assert port.recv_frame(0) is None and port.recv(0.0) is None
    tx.send(pack_frame(0x181, b"\x01\x02", 5.0))
    tx.send(pack_frame(0x1FF, b"", 5.0))
    time.sleep(0.05)
    t0 = time.time()
    cob, data, stamp = port.recv_frame(0)
    assert (cob, bytes(data)) == (0x181, b"\x01\x02") and t0 <= stamp <= time.time()
    msg = port.recv(0)
    assert isinstance(msg, can.Message) and msg.is_rx and (msg.arbitration_id, bytes(msg.data)) == (0x1FF, b"")
    assert isinstance(msg.data, bytearray)
    assert port.recv_frame(0) is None


def test_a_frame_other_than_the_usual_is_pythoncans_message(pair):
    from can.interfaces.udp_multicast.utils import pack_message

    port, _, tx = pair
    tx.send(pack_message(can.Message(arbitration_id=0x1ABCDEF, data=b"\x07", is_extended_id=True, timestamp=1.0)))
    got = port.recv_frame(1.0)
    assert isinstance(got, can.Message) and got.is_extended_id and got.arbitration_id == 0x1ABCDEF


@pytest.mark.parametrize("timeout_s", [0.05, 0.3])  # select alone; a blocking receive, then select
@pytest.mark.parametrize("expect_wait", [False, True])
def test_waits_hold_their_timeout(pair, timeout_s, expect_wait):
    port, rx, _ = pair
    t0 = time.monotonic()
    assert port.recv_frame(timeout_s, expect_wait=expect_wait) is None
    waited = time.monotonic() - t0
    assert timeout_s - 0.002 <= waited < timeout_s + 0.5
    if timeout_s >= 0.1:  # the receive timeout the port set: within the wait, never 0 (forever)
        sec, usec = struct.unpack("@ll", rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, 16))
        assert 0.4 * timeout_s <= sec + usec * 1e-6 <= 0.8 * timeout_s


@pytest.mark.parametrize("timeout_s", [0.08, 2.0])
def test_a_frame_that_comes_during_a_wait_is_returned_at_once(pair, timeout_s):
    port, _, tx = pair
    for expect_wait in (True, False):
        sender = _send_later(tx, pack_frame(0x281, b"\x09", 0.0), 0.03)
        t0 = time.monotonic()
        got = port.recv_frame(timeout_s, expect_wait=expect_wait)
        waited = time.monotonic() - t0
        sender.join()
        assert got is not None and got[:2] == (0x281, b"\x09")
        assert waited < 0.03 + 0.5 and waited < timeout_s + 0.002
    tx.send(pack_frame(0x282, b"", 0.0))
    time.sleep(0.02)
    t0 = time.monotonic()
    assert port.recv_frame(timeout_s, expect_wait=True)[:2] == (0x282, b""), "one already there"
    assert time.monotonic() - t0 < 0.5


def test_a_socket_in_timeout_mode_still_waits_its_own_timeout(pair):
    port, rx, tx = pair
    rx.settimeout(5.0)  # what python-can's send with a timeout does to its socket
    t0 = time.monotonic()
    assert port.recv_frame(0.3) is None
    assert 0.298 <= time.monotonic() - t0 < 0.8
    assert rx.gettimeout() == 5.0, "the port leaves the socket's mode alone"
    sender = _send_later(tx, pack_frame(0x181, b"", 0.0), 0.03)
    assert port.recv_frame(2.0, expect_wait=True)[:2] == (0x181, b"")
    sender.join()


def test_a_closed_socket_is_pythoncans_error(pair):
    port, rx, _ = pair
    rx.close()
    for timeout_s in (0.0, 0.05, 0.3):
        with pytest.raises(can.CanOperationError):
            port.recv_frame(timeout_s, expect_wait=True)
