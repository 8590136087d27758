"""The master's receive and send through a port's tuples (``BusPort.recv_frame`` giving
``(cob_id, data, timestamp)`` without a ``can.Message``, as the udp_multicast port does, and
``send_frame``): the same log, commands, counters and measurements as through python-can's
messages, frame for frame, against the emulated drives; and the network's counting and
recording of a tuple are those of a message."""

from __future__ import annotations

import dataclasses

import can
import numpy as np

from hilbridge.busport import BusPort
from hilbridge.master import Master
from hilbridge.master.network import Network
from hilbridge.master.recording import FrameRecorder
from hilbridge.signals import DriveCommands

from .test_emulator import NODES, config
from .test_polling import CYCLES, _emulator, _frames


class TuplePort(BusPort):
    """python-can's own path, but every 11-bit classic data frame received is handed over as the
    udp_multicast port hands it: a tuple."""

    kind = "tuples"

    def __init__(self, bus: can.BusABC):
        super().__init__(bus)
        self.tuples = 0

    def recv_frame(self, timeout_s, *, expect_wait=False):
        msg = self.bus.recv(timeout_s)
        if msg is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return msg
        self.tuples += 1
        return msg.arbitration_id, bytes(msg.data), msg.timestamp


def _run(channel, buses, log_path, *, tuples: bool):
    live = []
    with _emulator(channel, buses) as (_, plant, bus):
        cfg = config()
        # a drives' consumer of the master heartbeat of 5 s: a loaded machine stalls a process for
        # longer than the default now and then, and the frames compared are not the heartbeats
        cfg = dataclasses.replace(cfg, bringup=dataclasses.replace(cfg.bringup, consumer_time_s=5.0))
        with Master(bus, cfg, log_path=log_path) as m:
            if tuples:
                m.network.port = port = TuplePort(bus)
            m.bring_up()
            cmd = None
            for _ in range(CYCLES):
                meas = m.exchange(cmd)
                assert m.cycle.last_sample.complete and m.network.paused
                cmd = DriveCommands(5.0 * (1.0 - meas.link_position_rad))
                live.append(meas)
        assert not m.shutdown_report.problems, m.shutdown_report
        if tuples:
            assert port.tuples >= 4 * CYCLES, "the cycle's TPDOs came as tuples"
    return live, m.cycle.counters, m.network.counters, np.array(plant.taus)


def test_tuples_give_what_messages_give(virtual_channel, buses, tmp_path):
    logs = {t: tmp_path / f"tuples{int(t)}.log" for t in (False, True)}
    (live_m, cyc_m, net_m, tau_m), (live_t, cyc_t, net_t, tau_t) = (
        _run(f"{virtual_channel}-{int(t)}", buses, logs[t], tuples=t) for t in (False, True))
    assert _frames(logs[True]) == _frames(logs[False])
    np.testing.assert_array_equal(tau_t, tau_m)
    for field in ("cycles", "missing_tpdos", "late_tpdos", "saturated_commands"):
        assert getattr(cyc_t, field) == getattr(cyc_m, field), field
    # (received, sent, unrouted: the wall-clock heartbeats differ from run to run)
    for field in ("foreign", "callback_errors", "bus_errors"):
        assert getattr(net_t, field) == getattr(net_m, field) == 0, field
    for a, b in zip(live_m, live_t):
        for name in ("link_position_rad", "motor_position_rad", "joint_torque_nm", "statusword"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)


class _Scripted(BusPort):
    """Gives the queued items of ``recv_frame`` as they are; records what is sent."""

    def __init__(self, items):
        super().__init__(can.interfaces.virtual.VirtualBus(channel="port-frames-unused"))
        self.items = list(items)
        self.sent: list[tuple[int, bytes, float]] = []

    def recv_frame(self, timeout_s, *, expect_wait=False):
        return self.items.pop(0) if self.items else None

    def send_frame(self, cob_id, data, timestamp=0.0):
        self.sent.append((cob_id, bytes(data), timestamp))


def test_network_counts_routes_and_records_a_tuple_as_a_message(tmp_path):
    stamp = 1700000000.25
    items = [(0x181, b"\x01\x02", stamp),  # a fast route
             can.Message(arbitration_id=0x181, data=b"\x03", is_extended_id=False, timestamp=stamp + 1),
             (0x701, b"\x05", stamp + 2),  # a subscriber's (heartbeat)
             (0x123, b"", stamp + 3),  # no one's
             can.Message(arbitration_id=0x181, data=b"\x04", is_extended_id=True, timestamp=stamp + 4)]  # foreign
    port = _Scripted(items)
    rec = FrameRecorder(tmp_path / "t.log", channel="can9")
    net = Network(port.bus, recorder=rec)
    net.port = port
    try:
        fast, subs = [], []
        net.route_fast(0x181, lambda cob, data: fast.append((cob, bytes(data))))
        net.subscribe(0x701, lambda frame, t: subs.append((frame.cob_id, frame.data, t)))
        net.start()
        net.pause_thread()
        while net.poll(0.0):
            pass
        from hilbridge.protocol.frames import Frame

        net.send(Frame(0x080, b""))
    finally:
        net.close()
        port.bus.shutdown()
    assert fast == [(0x181, b"\x01\x02"), (0x181, b"\x03")]
    assert subs == [(0x701, b"\x05", stamp + 2)]
    c = net.counters
    assert (c.received, c.unrouted, c.foreign, c.sent) == (5, 1, 1, 1)
    assert port.sent[0][:2] == (0x080, b"")
    lines = (tmp_path / "t.log").read_text().splitlines()
    assert [ln.split()[2:] for ln in lines] == [["181#0102", "R"], ["181#03", "R"], ["701#05", "R"], ["123#", "R"],
                                                 ["00000181#04", "R"], ["080#", "T"]]
    assert lines[0].startswith(f"({stamp:.6f}) can9 ")
    assert lines[-1].startswith(f"({port.sent[0][2]:.6f}) can9 "), "the sent frame's line has its send time"
