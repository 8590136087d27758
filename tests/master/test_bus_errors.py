"""A failing bus is reported as a bus error (BusError, cause kept), at once, not as a timeout later.

The fake bus receives nothing until it is told to fail; from then on every ``recv`` raises
python-can's ``CanOperationError``, as socketcan does when the interface goes down.
"""

from __future__ import annotations

import pickle
import threading
import time

import can
import pytest

from hilbridge import errors
from hilbridge.errors import BusError, HilbridgeError
from hilbridge.master import Master, MasterConfig, make_layout
from hilbridge.master.bringup import BringUpConfig
from hilbridge.master.cycle import CyclicExchange
from hilbridge.master.network import Network
from hilbridge.master.nmt import NmtMaster
from hilbridge.master.sdo_client import SdoClient
from hilbridge.protocol.constants import NmtCommand

CAUSE = "Error receiving: [Errno 100] Network is down"


class FailingBus(can.BusABC):
    """Receives nothing; after ``fail()`` (or the first send, with ``fail_on_send``) every recv raises."""

    def __init__(self, *, fail_on_send: bool = False, send_error: Exception | None = None):
        super().__init__(channel="failing")
        self.channel_info = "failing"
        self._failing = threading.Event()
        self._fail_on_send = fail_on_send
        self._send_error = send_error
        self.sent: list[can.Message] = []
        self.recv_calls = 0

    def fail(self) -> None:
        self._failing.set()

    def heal(self) -> None:
        self._failing.clear()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._send_error is not None:
            raise self._send_error
        self.sent.append(msg)
        if self._fail_on_send:
            self.fail()

    def _recv_internal(self, timeout: float | None):
        self.recv_calls += 1
        if self._failing.wait(timeout):
            raise can.CanOperationError(CAUSE)
        return None, False


def _assert_bus_error(err: BaseException) -> None:
    assert isinstance(err, BusError) and isinstance(err, HilbridgeError) and isinstance(err, OSError)
    assert isinstance(err.__cause__, can.CanOperationError)
    assert "bus error on failing" in str(err) and "CanOperationError" in str(err) and CAUSE in str(err)


def test_sdo_read_raises_bus_error_at_once_not_a_timeout():
    bus = FailingBus(fail_on_send=True)
    with bus, Network(bus) as net:
        sdo = SdoClient(net, 1, timeout_s=5.0)
        t0 = time.monotonic()
        with pytest.raises(BusError) as info:
            sdo.read(0x1000)
        elapsed = time.monotonic() - t0
        sdo.close()
    _assert_bus_error(info.value)
    assert elapsed < 2.0, f"waited {elapsed:.2f} s: the SDO timeout (5 s), not the bus error, ended the wait"
    assert [m.arbitration_id for m in bus.sent] == [0x601]  # the request; no abort on a dead bus


def test_sdo_read_in_polling_mode_raises_bus_error():
    bus = FailingBus(fail_on_send=True)
    with bus, Network(bus) as net:
        net.pause_thread()
        sdo = SdoClient(net, 1, timeout_s=5.0)
        with pytest.raises(BusError) as info:
            sdo.read(0x1000)
        sdo.close()
    _assert_bus_error(info.value)


def test_error_while_nobody_waits_is_raised_once_by_the_next_wait():
    bus = FailingBus()
    with bus, Network(bus) as net:
        sdo = SdoClient(net, 1, timeout_s=0.05)
        bus.fail()
        deadline = time.monotonic() + 5.0
        while net.counters.bus_errors == 0 and time.monotonic() < deadline:
            time.sleep(0.005)
        bus.heal()
        with pytest.raises(BusError) as info:
            sdo.read(0x1000)
        _assert_bus_error(info.value)
        # reported once: the bus works again, so the next read is an ordinary SDO timeout
        with pytest.raises(HilbridgeError) as again:
            sdo.read(0x1000)
        assert not isinstance(again.value, BusError) and isinstance(again.value, TimeoutError)
        sdo.close()


def test_nmt_wait_raises_bus_error_at_once():
    bus = FailingBus(fail_on_send=True)
    with bus, Network(bus) as net:
        nmt = NmtMaster(net, [1, 2])
        nmt.command(NmtCommand.RESET_COMMUNICATION)
        t0 = time.monotonic()
        with pytest.raises(BusError) as info:
            nmt.wait_bootup([1, 2], 5.0)
        assert time.monotonic() - t0 < 2.0
        nmt.close()
    _assert_bus_error(info.value)


def test_cycle_reports_the_bus_error_not_missing_tpdos():
    bus = FailingBus(fail_on_send=True)
    with bus, Network(bus) as net:
        cycle = CyclicExchange(net, make_layout((1,)), period_s=0.001, deadline_s=0.05)
        with pytest.raises(BusError) as info:
            cycle.sync_and_collect()
        cycle.close()
    _assert_bus_error(info.value)


def test_send_refused_by_the_bus_names_the_frame():
    bus = FailingBus(send_error=can.CanOperationError("Failed to transmit: [Errno 105] No buffer space available"))
    with bus, Network(bus) as net:
        sdo = SdoClient(net, 1, timeout_s=0.05)
        with pytest.raises(BusError) as info:
            sdo.read(0x1000)
        sdo.close()
    text = str(info.value)
    assert "cannot send 601#4000100000000000" in text and "No buffer space available" in text
    assert isinstance(info.value.__cause__, can.CanOperationError)


def test_bring_up_on_a_failing_bus_is_a_bus_error_and_shutdown_says_so():
    bus = FailingBus(fail_on_send=True)
    cfg = MasterConfig(BringUpConfig((1, 2), 0xA11, 1, bootup_timeout_s=5.0), sdo_timeout_s=5.0)
    t0 = time.monotonic()
    with bus:
        with pytest.raises(BusError):
            with Master(bus, cfg) as m:
                m.bring_up()
    assert time.monotonic() - t0 < 3.0
    assert m.shutdown_report is not None and m.shutdown_report.reason.startswith("BusError: bus error on failing")


def test_a_bus_that_stays_broken_does_not_spin_the_notifier():
    bus = FailingBus()
    with bus, Network(bus, poll_s=0.05) as net:
        bus.fail()
        time.sleep(0.3)
        calls = bus.recv_calls
    # one receive per poll_s after an error (about 6 here); a spinning thread makes thousands
    assert calls < 60, calls
    assert net.counters.bus_errors >= 1


@pytest.mark.parametrize("err", [
    BusError("bus error on can0: receive failed"),
    errors.BusOpenError("cannot open the pcan bus on channel 'PCAN_USBBUS1': ..."),
    errors.SdoTimeoutError(1, 0x1000, 0, 0x05040000, "no answer"),
    errors.NodeFaultError(2, 0x2310, "node 2: EMCY 0x2310"),
    errors.UnknownObjectError(1, 0x1234, 5),
    errors.NonFiniteSignalError("tau_m", float("nan"), cycle=7),
    errors.ConfigError("bad", path="x.yaml", key="bus.channel"),
])
def test_errors_cross_from_a_worker_process_as_they_are(err):
    """The demo runs laws in worker processes: an error there is pickled to the parent, and one
    whose __init__ takes node, object and code must not turn into a TypeError on the way."""
    err.hilbridge_partial = "kept"  # what paper.py attaches to a failed run
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is type(err) and str(back) == str(err) and back.__dict__ == err.__dict__
