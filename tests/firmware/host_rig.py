"""What the DriveHost tests share: a fake clock, a fake plant and the master's side of the bus.

No test here counts frames in a wall-clock window. The host runs on a fake clock without its
timer thread (``tick_s=None``); time moves only when a test calls ``clock.advance`` and then
``host.tick()``. Frames from the peer are handled on python-can's notifier thread, in order, so
``Peer.settle`` (an SDO upload whose answer comes after everything sent before it was handled)
tells exactly what the host sent in reply to the frames before it.
"""

from __future__ import annotations

import can
import numpy as np

from hilbridge.protocol import codec
from hilbridge.protocol.frames import Frame, from_message, to_message
from hilbridge.signals import DriveMeasurements

#: bound of every wait for a frame that must come (a failure, not a measurement window)
WAIT_S = 5.0


class FakeClock:
    """A clock that moves only when told (s)."""

    def __init__(self, start_s: float = 0.0):
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> float:
        self.now_s += dt_s
        return self.now_s

    def set(self, now_s: float) -> float:
        self.now_s = now_s
        return now_s


class FakePlant:
    """PlantPort. Each joint integrates its torque: q += tau * dt (so the applied torques are
    visible); joint torque 0.01 N m times the joint index."""

    def __init__(self, n: int, *, fail: bool = False):
        self.n_joints = n
        self.q = np.zeros(n)
        self.advances: list[np.ndarray] = []
        self.fail = fail

    def sense(self) -> DriveMeasurements:
        if self.fail:
            raise RuntimeError("sensor cable unplugged")
        return DriveMeasurements(link_position_rad=self.q.copy(), motor_position_rad=self.q.copy(),
                                 joint_torque_nm=0.01 * np.arange(self.n_joints),
                                 joint_torque_rate_nm_per_s=np.zeros(self.n_joints))

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        self.advances.append(np.array(motor_torque_nm, dtype=float))
        self.q += np.asarray(motor_torque_nm) * period_s


def is_barrier_answer(frame: Frame, node: int) -> bool:
    return frame.cob_id == 0x580 + node and frame.data[1:4] == b"\x00\x10\x00"


class Peer:
    """The master's side of the bus, frame-level."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus

    def send(self, frame: Frame) -> None:
        self.bus.send(to_message(frame))

    def drain(self) -> list[Frame]:
        """The frames already received (no waiting)."""
        out = []
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            out.append(from_message(msg))
        return out

    def expect(self, pred, wait_s: float = WAIT_S) -> tuple[Frame, list[Frame]]:
        """The first frame for which ``pred`` holds, and the frames before it."""
        before = []
        while (msg := self.bus.recv(timeout=wait_s)) is not None:
            frame = from_message(msg)
            if pred(frame):
                return frame, before
            before.append(frame)
        raise AssertionError(f"expected frame did not arrive within {wait_s} s; got {[str(f) for f in before]}")

    def settle(self, node: int = 1) -> list[Frame]:
        """Everything the host sent in reply to the frames sent so far (ends with an SDO upload of
        0x1000 to ``node``, whose answer is not returned)."""
        self.send(codec.sdo_upload_request(node, 0x1000, 0))
        return self.expect(lambda f: is_barrier_answer(f, node))[1]

    def sdo(self, node: int, frame: Frame) -> Frame:
        self.send(frame)
        return self.expect(lambda f: f.cob_id == 0x580 + node)[0]

    def write(self, node: int, index: int, sub: int, data: bytes) -> None:
        r = self.sdo(node, codec.sdo_download_expedited(node, index, sub, data))
        assert r.data[0] == 0x60, f"write 0x{index:04X}:{sub} refused: {r}"
