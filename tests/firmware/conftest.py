"""Fixtures: a booted drive node, and leak checks for buses and threads."""

from __future__ import annotations

import threading
import uuid

import pytest
from can.interfaces.virtual import VirtualBus

from firmware_sim.drive import DriveNode
from hilbridge.protocol.frames import Frame


class Script:
    """A scripted conversation with one node: ``exchange(rx) == [tx...]`` byte for byte."""

    def __init__(self, node: DriveNode):
        self.node = node
        self.now = 0.0

    def rx(self, frame: Frame) -> list[Frame]:
        return self.node.handle(frame, self.now)

    def one(self, frame: Frame) -> Frame:
        out = self.rx(frame)
        assert len(out) == 1, [str(f) for f in out]
        return out[0]

    def sync(self, sample=None) -> list[Frame]:
        return self.node.on_sync(sample, self.now)

    def tick(self, dt: float) -> list[Frame]:
        self.now += dt
        return self.node.tick(self.now)


@pytest.fixture
def node() -> DriveNode:
    n = DriveNode(5)
    assert n.boot(0.0) == [Frame(0x705, b"\x00")]
    return n


@pytest.fixture
def script(node) -> Script:
    return Script(node)


class TrackedBus(VirtualBus):
    """python-can's virtual bus that remembers whether it was shut down (python-can keeps that
    in a private attribute, so the tests keep their own)."""

    def __init__(self, channel: str):
        super().__init__(channel=channel, receive_own_messages=False)
        self.shut_down = False

    def shutdown(self) -> None:
        self.shut_down = True
        super().shutdown()


@pytest.fixture
def make_bus(request):
    """Virtual buses with a channel unique to the test; fails the test if one is left open."""
    buses: list[TrackedBus] = []
    channel = f"test-{request.node.name}-{uuid.uuid4().hex[:8]}"

    def make() -> TrackedBus:
        bus = TrackedBus(channel)
        buses.append(bus)
        return bus

    yield make
    left = [b for b in buses if not b.shut_down]
    for b in left:
        b.shutdown()
    assert not left, f"{len(left)} bus(es) left open"


@pytest.fixture(autouse=True)
def no_thread_leak():
    before = set(threading.enumerate())
    yield
    leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    for t in leaked:
        t.join(timeout=1.0)
    leaked = [t for t in leaked if t.is_alive()]
    assert not leaked, f"threads left running: {[t.name for t in leaked]}"
