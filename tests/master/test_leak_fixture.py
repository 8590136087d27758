"""The leak checks of conftest catch what they are meant to catch (checked by hand, not by pytest's teardown)."""

from __future__ import annotations

import can

from hilbridge.master.network import Network

from .scripted import ScriptedBus


def test_network_close_stops_notifier_and_periodic_threads():
    import threading

    before = set(threading.enumerate())
    with ScriptedBus([], ignore_tx=frozenset({0x77F})) as bus:
        net = Network(bus).start()
        from hilbridge.protocol.frames import Frame

        net.send_periodic(Frame(0x77F, b"\x05"), 0.01)
        assert len(set(threading.enumerate()) - before) == 2  # notifier + cyclic task
        net.close()
        net.close()  # idempotent
    assert not [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert not [p for p in can.Notifier._registry.pairs if p.bus is bus]
