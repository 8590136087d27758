"""Fixtures of the master tests: leak checks for buses, notifiers and threads."""

from __future__ import annotations

import threading
import time

import pytest

from .leaks import TrackedBus, new_threads, open_buses, running_notifiers


@pytest.fixture(autouse=True)
def made_buses() -> list[TrackedBus]:
    """The buses this test made through ``buses`` (for the leak checks)."""
    return []


@pytest.fixture(autouse=True)
def no_leaks(made_buses):
    """Fail a test that leaves a thread (notifier, periodic task, emulator) running, or a
    notifier on one of its buses not stopped."""
    before = set(threading.enumerate())
    yield
    extra = new_threads(before)
    assert not extra, f"test left threads running: {[t.name for t in extra]}"
    left = [b.channel_info for b in made_buses if running_notifiers([b])]
    assert not left, f"test left notifiers running on: {left}"


@pytest.fixture
def buses(made_buses, virtual_channel):
    """Factory of virtual buses (on the test's channel unless given) that the test must shut
    down (fails otherwise, and shuts them down)."""

    def make(channel: str | None = None) -> TrackedBus:
        bus = TrackedBus(channel or virtual_channel)
        made_buses.append(bus)
        return bus

    yield make
    left = open_buses(made_buses)
    for b in left:
        b.shutdown()
    assert not left, f"test left buses open: {[b.channel_info for b in left]}"


@pytest.fixture
def virtual_channel(request) -> str:
    """A python-can virtual channel name unique to the test."""
    return f"hil-{request.node.nodeid}-{time.monotonic_ns()}"
