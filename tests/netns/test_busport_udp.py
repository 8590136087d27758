"""hilbridge.busport on real udp_multicast sockets: a port and plain python-can buses of one group
exchange the same frames both ways, the port's own frames do not come back to its bus, the
timeouts hold, and a closed socket is python-can's error."""

from __future__ import annotations

import time

import can
import pytest

from hilbridge.busport import GENERIC_ENV, UdpMulticastPort, open_port


def _bus(group_port):
    group, port = group_port
    return can.Bus(interface="udp_multicast", channel=group, port=port)


def _recv_all(port_or_bus, n, timeout_s=2.0):
    out, t0 = [], time.monotonic()
    while len(out) < n and time.monotonic() - t0 < timeout_s:
        m = port_or_bus.recv(0.1)
        if m is not None:
            out.append(m)
    return out


def test_port_and_python_can_exchange_the_same_frames(group_port):
    a, b = _bus(group_port), _bus(group_port)
    try:
        port = open_port(a)
        assert isinstance(port, UdpMulticastPort)
        frames = [(0x000, b"\x81\x00"), (0x080, b""), (0x181, bytes(range(8))), (0x7FF, b"\xff")]
        for cob, data in frames:
            port.send_frame(cob, data)
        port.send(can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True))  # python-can's path
        got = _recv_all(b, len(frames) + 1)
        assert [(m.arbitration_id, bytes(m.data)) for m in got[:-1]] == frames
        assert got[-1].is_extended_id and got[-1].arbitration_id == 0x1ABCDEF
        # the port's own frames do not come back to its bus (they leave from the port's socket,
        # which the bus's socket filters out); what the bus sends itself (python-can) still does
        assert port.echoes_sent is False
        assert _recv_all(port, 1, timeout_s=0.3) == []
        assert _recv_all(a, 1, timeout_s=0.3) == [], "python-can's own recv of the bus: filtered too"
        a.send(can.Message(arbitration_id=0x123, data=b"\x05", is_extended_id=False))
        back = _recv_all(port, 1)
        assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(0x123, b"\x05")]
        assert [(m.arbitration_id, bytes(m.data)) for m in _recv_all(b, 1)] == [(0x123, b"\x05")]
        for cob, data in frames:
            b.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        got = _recv_all(port, len(frames))
        assert [(m.arbitration_id, bytes(m.data), m.is_rx) for m in got] == [(c, d, True) for c, d in frames]
        assert all(abs(m.timestamp - time.time()) < 5 for m in got), "receive time, wall clock"
    finally:
        a.shutdown()
        b.shutdown()


def test_one_port_per_bus_and_python_cans_path_still_hears_itself(group_port, monkeypatch):
    a, b = _bus(group_port), _bus(group_port)
    try:
        port = open_port(a)
        assert open_port(a) is port, "one sending socket and one filter per bus"
        assert open_port(b) is not port
        monkeypatch.setenv(GENERIC_ENV, "generic")
        generic = open_port(b)
        assert not isinstance(generic, UdpMulticastPort) and generic.echoes_sent
        generic.send_frame(0x181, b"\x01\x02")
        assert [(m.arbitration_id, bytes(m.data)) for m in _recv_all(b, 1)] == [(0x181, b"\x01\x02")]
        assert [(m.arbitration_id, bytes(m.data)) for m in _recv_all(port, 1)] == [(0x181, b"\x01\x02")]
    finally:
        a.shutdown()
        b.shutdown()


def test_port_timeouts(group_port):
    a = _bus(group_port)
    try:
        port = open_port(a)
        assert port.recv(0) is None
        t0 = time.monotonic()
        assert port.recv(0.05) is None
        assert 0.04 <= time.monotonic() - t0 < 1.0
        t0 = time.monotonic()
        assert port.recv(0.05, expect_wait=True) is None  # waits first, the same timeout
        assert 0.04 <= time.monotonic() - t0 < 1.0
        b = _bus(group_port)
        try:
            b.send(can.Message(arbitration_id=0x181, data=b"\x07", is_extended_id=False))
            m = port.recv(2.0, expect_wait=True)  # a frame already there: returned, not waited past
            assert m is not None and (m.arbitration_id, bytes(m.data)) == (0x181, b"\x07")
        finally:
            b.shutdown()
    finally:
        a.shutdown()
    with pytest.raises(can.CanOperationError):
        port.recv(0)
