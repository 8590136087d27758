"""A scripted fake ``can.BusABC``: checks every sent frame byte for byte, injects the replies.

A script is a list of ``Tx`` (a frame the master must send next) and ``Rx`` (a frame the bus
delivers). ``Rx`` steps at the start are delivered at once; the ``Rx`` steps right after a ``Tx``
are delivered when that ``Tx`` matches. A mismatch raises ``AssertionError`` in ``send`` (the
caller's thread) and is kept in ``errors``. Frames with an id in ``ignore_tx`` (e.g. the master
heartbeat) are accepted anywhere and not checked.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from dataclasses import dataclass

import can


@dataclass(frozen=True)
class Tx:
    cob_id: int
    data: bytes

    def __str__(self) -> str:
        return f"{self.cob_id:03X}#{self.data.hex().upper()}"


@dataclass(frozen=True)
class Rx:
    cob_id: int
    data: bytes


def tx(cob_id: int, hexdata: str = "") -> Tx:
    return Tx(cob_id, bytes.fromhex(hexdata))


def rx(cob_id: int, hexdata: str = "") -> Rx:
    return Rx(cob_id, bytes.fromhex(hexdata))


class ScriptedBus(can.BusABC):
    def __init__(self, script: list[Tx | Rx], *, ignore_tx: frozenset[int] = frozenset(), **kwargs):
        super().__init__(channel="scripted", **kwargs)
        self.channel_info = "scripted"
        self._script: deque[Tx | Rx] = deque(script)
        self._rx: queue.Queue[can.Message] = queue.Queue()
        self._lock = threading.Lock()
        self.ignore_tx = ignore_tx
        self.errors: list[str] = []
        self.sent: list[Tx] = []
        self._deliver_rx()

    def _deliver_rx(self) -> None:
        while self._script and isinstance(self._script[0], Rx):
            step = self._script.popleft()
            self._rx.put(can.Message(arbitration_id=step.cob_id, data=step.data, is_extended_id=False))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        got = Tx(msg.arbitration_id, bytes(msg.data))
        with self._lock:
            self.sent.append(got)
            if got.cob_id in self.ignore_tx:
                return
            if not self._script:
                self.errors.append(f"unexpected extra frame {got}")
                raise AssertionError(self.errors[-1])
            want = self._script[0]
            if want != got:
                self.errors.append(f"sent {got}, script expects {want} (frame {len(self.sent)})")
                raise AssertionError(self.errors[-1])
            self._script.popleft()
            self._deliver_rx()

    def _recv_internal(self, timeout: float | None):
        try:
            return self._rx.get(timeout=timeout if timeout is not None else None), False
        except queue.Empty:
            return None, False

    @property
    def remaining(self) -> list[Tx | Rx]:
        with self._lock:
            return list(self._script)

    def assert_done(self) -> None:
        assert not self.errors, self.errors
        assert not self.remaining, f"script not finished, next: {[str(s) for s in self.remaining[:5]]}"
