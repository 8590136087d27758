"""Leak bookkeeping of the master tests, with python-can's public API only: buses that know they
were shut down, notifiers found by ``can.Notifier.find_instances``, threads by ``threading``."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import can
from can.interfaces.virtual import VirtualBus


class TrackedBus(VirtualBus):
    """python-can's virtual bus that remembers whether it was shut down (python-can keeps that
    in a private attribute, so the tests keep their own)."""

    def __init__(self, channel: str, **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.shut_down = False

    def shutdown(self) -> None:
        self.shut_down = True
        super().shutdown()


def open_buses(buses: Iterable[TrackedBus]) -> list[TrackedBus]:
    return [b for b in buses if not b.shut_down]


def running_notifiers(buses: Iterable[can.BusABC]) -> list[can.Notifier]:
    """Notifiers on these buses not stopped (a stopped notifier unregisters itself)."""
    return [n for b in buses for n in can.Notifier.find_instances(b) if not n.stopped]


def new_threads(before: set[threading.Thread], grace_s: float = 2.0) -> list[threading.Thread]:
    """Threads started since ``before`` still alive after ``grace_s`` (a stopping thread may need
    a moment to end: each is joined, and the wait ends as soon as none is left)."""
    deadline = time.monotonic() + grace_s
    extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    for t in extra:
        t.join(timeout=max(0.0, deadline - time.monotonic()))
    return [t for t in extra if t.is_alive()]
