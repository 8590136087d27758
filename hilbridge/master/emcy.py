"""EMCY consumer (CiA 301 §7.2.7): decodes the drives' emergency messages and keeps the history.

Frames arrive on the notifier thread; the cycle asks for new faults at the start of each cycle
(:meth:`EmcyConsumer.raise_if_fault`) so that a fault stops the run in the control thread, with
the node and the error code, and never inside a callback.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass

from hilbridge.errors import NodeFaultError, ProtocolError
from hilbridge.protocol import codec
from hilbridge.protocol.codec import Emcy
from hilbridge.protocol.constants import EmcyCode, FunctionCode
from hilbridge.protocol.frames import Frame

from .network import Network


@dataclass(frozen=True, slots=True)
class EmcyRecord:
    """One received emergency message and its receive time (s, bus timestamp)."""

    emcy: Emcy
    stamp_s: float

    def describe(self) -> str:
        try:
            name = EmcyCode(self.emcy.code).name
        except ValueError:
            name = "unknown"
        return (f"node {self.emcy.node_id}: EMCY 0x{self.emcy.code:04X} ({name}), "
                f"error register 0x{self.emcy.error_register:02X}")


class EmcyConsumer:
    """Keeps every EMCY of the watched nodes; error code 0 (error reset) clears nothing but is kept."""

    def __init__(self, network: Network, node_ids: Iterable[int]):
        self.network = network
        self.node_ids = tuple(node_ids)
        self._lock = threading.Lock()
        self.history: list[EmcyRecord] = []
        self._unhandled: list[EmcyRecord] = []
        for n in self.node_ids:
            network.subscribe(FunctionCode.EMCY + n, self._on_emcy)

    def close(self) -> None:
        for n in self.node_ids:
            self.network.unsubscribe(FunctionCode.EMCY + n, self._on_emcy)

    def _on_emcy(self, frame: Frame, stamp: float) -> None:
        try:
            emcy = codec.decode_emcy(frame)
        except ProtocolError:
            return
        rec = EmcyRecord(emcy, stamp)
        with self._lock:
            self.history.append(rec)
            if emcy.code != EmcyCode.NO_ERROR:
                self._unhandled.append(rec)

    @property
    def pending(self) -> bool:
        """A fault EMCY came that :meth:`raise_if_fault` has not reported yet (read without the
        lock: the cycle asks this every cycle, and a list's truth is one atomic read)."""
        return bool(self._unhandled)

    def take_faults(self) -> list[EmcyRecord]:
        """The fault EMCYs received since the last call."""
        with self._lock:
            out, self._unhandled = self._unhandled, []
        return out

    def raise_if_fault(self) -> None:
        """Raise :class:`NodeFaultError` (a ``DriveFaultError``) for the first fault EMCY not yet reported."""
        faults = self.take_faults()
        if faults:
            first = faults[0]
            more = f" (+{len(faults) - 1} more)" if len(faults) > 1 else ""
            raise NodeFaultError(first.emcy.node_id, first.emcy.code, first.describe() + more)
