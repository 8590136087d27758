"""The leak checks of conftest catch what they are meant to catch (checked here by calling them,
not by pytest's teardown), and the master's network leaves nothing behind."""

from __future__ import annotations

import threading

import can

from hilbridge.master.network import Network
from hilbridge.protocol.frames import Frame

from .leaks import TrackedBus, new_threads, open_buses, running_notifiers
from .scripted import ScriptedBus


def test_checks_see_an_open_bus_a_running_notifier_and_a_thread(virtual_channel):
    before = set(threading.enumerate())
    bus = TrackedBus(virtual_channel)
    try:
        assert open_buses([bus]) == [bus]
        notifier = can.Notifier(bus, [], timeout=0.01)
        assert running_notifiers([bus]) == [notifier]
        assert len(new_threads(before, grace_s=0.0)) == 1  # the notifier's thread
        notifier.stop()
        assert running_notifiers([bus]) == []
        assert new_threads(before) == []
    finally:
        bus.shutdown()
    assert open_buses([bus]) == []
    bus.shutdown()  # idempotent, still shut down
    assert bus.shut_down


def test_network_close_stops_notifier_and_periodic_threads():
    before = set(threading.enumerate())
    with ScriptedBus([], ignore_tx=frozenset({0x77F})) as bus:
        net = Network(bus).start()
        net.send_periodic(Frame(0x77F, b"\x05"), 0.01)
        assert len(new_threads(before, grace_s=0.0)) == 2  # notifier + cyclic task
        assert len(running_notifiers([bus])) == 1
        net.close()
        net.close()  # idempotent
    assert new_threads(before) == []
    assert running_notifiers([bus]) == []
