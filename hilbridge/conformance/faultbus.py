"""Transport faults as a python-can bus: a wrapper that drops, delays, duplicates and reorders
frames at configured rates, for robustness tests of a master (or of a drive) on any bus.

``FaultyBus(inner, TransportFaults(drop=0.01, ...))`` is a ``can.BusABC``: what is sent goes to
``inner`` and what ``inner`` receives comes out of ``recv``, each frame subject to the faults of
its direction (``rx`` received, ``tx`` sent), decided by a seeded random generator (the same seed,
the same faults for the same frames) and only for frames ``match`` selects (all by default):

* drop: the frame is lost;
* duplicate: it comes (or goes) twice;
* delay: it is held ``delay_s`` seconds (received frames: handed out when due, in order behind
  any earlier held frame; sent frames: sent at the next send or receive once due);
* reorder: it is held back and handed out right after the next frame (or after ``delay_s``
  if none comes, so that it is late but not lost).

``counters`` says what was done. The wrapper owns ``inner`` (``shutdown`` shuts it down).

On python-can's ``udp_multicast`` every sender gets its own frames back, which the master's
``Network`` and the ``DriveHost`` drop only on a bus they know to be ``udp_multicast``: the wrapper
drops them itself (:class:`~hilbridge.protocol.own_echo.OwnEcho`, the frames it actually sent),
before any fault, so that either side can be wrapped on that bus too.
"""

from __future__ import annotations

import random
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can
from can.interfaces.udp_multicast import UdpMulticastBus

from hilbridge.errors import ConfigError
from hilbridge.protocol.own_echo import OwnEcho

MessageMatch = Callable[[can.Message], bool]


@dataclass(frozen=True, slots=True)
class TransportFaults:
    """Rates (0..1, per frame) of each fault, the delay (s), the directions and the seed."""

    drop: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.005
    directions: tuple[str, ...] = ("rx",)
    seed: int = 0
    match: MessageMatch | None = field(default=None, compare=False)
    after_first_sync: bool = False
    """No fault until the first SYNC (COB-ID 0x080) has been received or sent: bring-up by SDO
    untouched, the cyclic phase faulted (where no ``match`` can be switched from outside: a
    drive process)."""

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "delay", "reorder"):
            rate = getattr(self, name)
            if not 0.0 <= rate <= 1.0:
                raise ConfigError(f"{name} rate must be in 0..1, got {rate}", key=name)
        if not self.delay_s >= 0:
            raise ConfigError(f"delay_s must be >= 0, got {self.delay_s}", key="delay_s")
        bad = [d for d in self.directions if d not in ("rx", "tx")]
        if bad:
            raise ConfigError(f"directions are 'rx' and 'tx', got {bad}", key="directions")


@dataclass(slots=True)
class FaultCounters:
    frames: int = 0  # frames the faults were decided for
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0
    reordered: int = 0


class FaultyBus(can.BusABC):
    """``inner`` with transport faults (see the module docstring)."""

    def __init__(self, inner: can.BusABC, faults: TransportFaults, **kwargs):
        super().__init__(channel=getattr(inner, "channel_info", "faulty"), **kwargs)
        self.inner = inner
        self.faults = faults
        self.counters = FaultCounters()
        self._armed = not faults.after_first_sync
        self.channel_info = f"faulty({inner.channel_info})"
        self._rng = random.Random(faults.seed)
        self._rx_held: deque[tuple[float, can.Message]] = deque()  # (due time, message), in order
        # reordered: out right after the next frame, or after delay_s if none comes
        self._rx_behind: tuple[float, can.Message] | None = None
        self._ready: deque[can.Message] = deque()  # received, to hand out in this order
        self._tx_held: deque[tuple[float, can.Message]] = deque()
        self.own_echo: OwnEcho | None = OwnEcho() if isinstance(inner, UdpMulticastBus) else None
        # sends come from several threads (a periodic task's, the caller's): each registered and
        # sent under one lock, so that the copies come back in the registered order
        self._echo_lock = threading.Lock()

    def _send_inner(self, msg: can.Message, timeout: float | None = None) -> None:
        echo = self.own_echo
        if echo is None:
            self.inner.send(msg, timeout)
            return
        with self._echo_lock:
            echo.sent(msg.arbitration_id, bytes(msg.data))
            self.inner.send(msg, timeout)

    # ------------------------------------------------------------------ deciding
    def _fate(self, msg: can.Message, direction: str) -> str:
        f = self.faults
        if not self._armed:
            if msg.arbitration_id != 0x080 or msg.is_extended_id:
                return "pass"
            self._armed = True  # this SYNC is the first frame subject to the faults
        if direction not in f.directions or (f.match is not None and not f.match(msg)):
            return "pass"
        self.counters.frames += 1
        r = self._rng.random()
        for name, rate in (("drop", f.drop), ("duplicate", f.duplicate), ("delay", f.delay), ("reorder", f.reorder)):
            if r < rate:
                return name
            r -= rate
        return "pass"

    # ------------------------------------------------------------------ sending
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._flush_tx()
        fate = self._fate(msg, "tx")
        if fate == "drop":
            self.counters.dropped += 1
            return
        if fate == "delay" or fate == "reorder":  # a sent frame held: out with a later send or receive
            self.counters.delayed += fate == "delay"
            self.counters.reordered += fate == "reorder"
            self._tx_held.append((time.monotonic() + (self.faults.delay_s if fate == "delay" else 0.0), msg))
            return
        self._send_inner(msg, timeout)
        if fate == "duplicate":
            self.counters.duplicated += 1
            self._send_inner(msg, timeout)

    def _flush_tx(self) -> None:
        now = time.monotonic()
        while self._tx_held and self._tx_held[0][0] <= now:
            self._send_inner(self._tx_held.popleft()[1])

    # ------------------------------------------------------------------ receiving
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._flush_tx()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            now = time.monotonic()
            behind = self._rx_behind
            if behind is not None and behind[0] <= now:  # no next frame came in time: out anyway
                self._rx_behind = None
                self._ready.append(behind[1])
            if self._ready:
                return self._ready.popleft(), False
            if self._rx_held and self._rx_held[0][0] <= now:
                return self._rx_held.popleft()[1], False
            wait = None if deadline is None else max(0.0, deadline - now)
            for due_s in ([self._rx_held[0][0]] if self._rx_held else []) + ([behind[0]] if behind else []):
                wait = max(0.0, due_s - now) if wait is None else min(wait, max(0.0, due_s - now))
            msg = self.inner.recv(wait)
            if msg is not None and not self._own(msg):
                self._arrived(msg)
            elif deadline is not None and time.monotonic() >= deadline and not self._ready and not (
                    self._rx_held and self._rx_held[0][0] <= time.monotonic()):
                return None, False

    def _own(self, msg: can.Message) -> bool:
        """A copy of a frame this wrapper sent (udp_multicast), consumed."""
        echo = self.own_echo
        if echo is None or msg.is_extended_id:
            return False
        with self._echo_lock:
            return echo.take(msg.arbitration_id, msg.data)

    def _arrived(self, msg: can.Message) -> None:
        """Queue what ``recv`` hands out for a frame that came from ``inner``."""
        fate = self._fate(msg, "rx")
        behind, self._rx_behind = self._rx_behind, None
        if fate == "drop":
            self.counters.dropped += 1
        elif fate == "duplicate":
            self.counters.duplicated += 1
            self._ready.extend((msg, msg))
        elif fate == "delay":
            self.counters.delayed += 1
            self._rx_held.append((time.monotonic() + self.faults.delay_s, msg))
        elif fate == "reorder" and behind is None:
            self.counters.reordered += 1
            self._rx_behind = (time.monotonic() + self.faults.delay_s, msg)
        else:
            self._ready.append(msg)
        if behind is not None:  # the frame held back goes right after this one
            self._ready.append(behind[1])

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()
