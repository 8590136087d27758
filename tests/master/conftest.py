"""Fixtures of the master tests: leak checks for buses, notifiers and threads."""

from __future__ import annotations

import threading
import time

import can
import pytest


@pytest.fixture(autouse=True)
def no_leaks():
    """Fail a test that leaves a thread (notifier, periodic task, emulator), or a notifier, running."""
    before = set(threading.enumerate())
    pairs_before = list(can.Notifier._registry.pairs)
    yield
    deadline = time.monotonic() + 2.0
    while True:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    assert not extra, f"test left threads running: {[t.name for t in extra]}"
    left = [p for p in can.Notifier._registry.pairs if p not in pairs_before and not p.notifier.stopped]
    assert not left, f"test left notifiers running on: {[p.bus.channel_info for p in left]}"


@pytest.fixture
def buses():
    """Factory of buses that must be shut down by the test (fails otherwise, and shuts them down)."""
    made: list[can.BusABC] = []

    def make(bus: can.BusABC) -> can.BusABC:
        made.append(bus)
        return bus

    yield make
    left = [b for b in made if not b._is_shutdown]
    for b in left:
        b.shutdown()
    assert not left, f"test left buses open: {[b.channel_info for b in left]}"


@pytest.fixture
def virtual_channel(request) -> str:
    """A python-can virtual channel name unique to the test."""
    return f"hil-{request.node.nodeid}-{time.monotonic_ns()}"
