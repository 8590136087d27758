"""The I/O edge of the emulated drives: one python-can bus, all joints' nodes, one plant.

Frames arrive through a ``can.Notifier`` (python-can's receive thread) and are routed to the
``DriveNode``s; a small timer thread drives heartbeats and timeouts. A malformed, foreign or
unroutable frame is counted and logged, never raised: a drive must not die of its bus.

Clocks:

* ``lockstep``: the plant moves only on SYNC. On SYNC k the host samples ``plant.sense()``,
  lets every node apply its RPDO data and send its TPDOs, then calls
  ``plant.advance(tau, period_s)`` with the torques for period k..k+1. A slow master slows the
  plant down instead of falling behind it.
* ``realtime``: a thread advances the plant every ``period_s`` of wall-clock time with the
  latest torques; SYNC only samples, exchanges PDOs and updates the torques.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import can
import numpy as np

from hilbridge.errors import HilbridgeError, ProtocolError
from hilbridge.protocol import pdo
from hilbridge.protocol.constants import COB_SYNC, Cia402State, EmcyCode
from hilbridge.protocol.frames import Frame, from_message, to_message
from hilbridge.signals import DriveMeasurements

from .node import DriveNode, JointSample, layout_overrides


class PlantPort(Protocol):
    """The plant as the drives see it (implemented by ``firmware_sim.physics``)."""

    n_joints: int

    def sense(self) -> DriveMeasurements: ...

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None: ...


@dataclass(slots=True)
class HostCounters:
    """Bus-level counts; ``errors`` keeps the last 100 messages."""

    frames_in: int = 0
    frames_out: int = 0
    syncs: int = 0
    foreign: int = 0
    malformed: int = 0
    send_errors: int = 0
    plant_errors: int = 0
    overruns: int = 0
    errors: deque = field(default_factory=lambda: deque(maxlen=100))


class _Listener(can.Listener):
    def __init__(self, host: DriveHost):
        self._host = host

    def on_message_received(self, msg: can.Message) -> None:
        self._host._on_message(msg)

    def on_error(self, exc: Exception) -> None:
        self._host._error(f"receive error: {exc!r}")


class DriveHost:
    """The drives of ``node_ids`` (joint j is ``node_ids[j]``) on ``bus`` around ``plant``.

    Args:
        bus: an open python-can bus; the host does not shut it down.
        plant: the coupled plant (``n_joints == len(node_ids)``).
        node_ids: CANopen node ids, in joint order.
        period_s: control period (s), the plant's step per SYNC.
        clock: "lockstep" or "realtime" (see the module docstring).
        od_path: the EDS (default: the hilbridge joint drive).
        layout: power-on PDO layout per node; default ``pdo.default_layout(node_ids)``;
            ``{}`` keeps the EDS defaults.
        tick_s: period of the heartbeat/timeout thread (s).
    """

    def __init__(self, bus: can.BusABC, plant: PlantPort, node_ids: Sequence[int], period_s: float, *,
                 clock: Literal["lockstep", "realtime"] = "lockstep", od_path: str | Path | None = None,
                 log: logging.Logger | None = None, layout: Mapping[int, pdo.NodePdos] | None = None,
                 tick_s: float = 0.002):
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be 'lockstep' or 'realtime', got {clock!r}")
        if period_s <= 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        if plant.n_joints != len(node_ids):
            raise ValueError(f"plant has {plant.n_joints} joints, {len(node_ids)} node ids given")
        self.bus, self.plant, self.period_s, self.clock = bus, plant, period_s, clock
        self.node_ids = tuple(node_ids)
        self.log = log or logging.getLogger("firmware_sim.drive")
        layout = pdo.default_layout(self.node_ids) if layout is None else layout
        self.nodes = {
            n: DriveNode(n, od_path=od_path, overrides=layout_overrides(layout[n]) if n in layout else None,
                         period_s=period_s, log=self.log)
            for n in self.node_ids
        }
        self.counters = HostCounters()
        self.tick_s = tick_s
        self._lock = threading.RLock()  # nodes and sending
        self._plant_lock = threading.Lock()
        self._tau = np.zeros(len(self.node_ids))
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._notifier: can.Notifier | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> DriveHost:
        """Boot every node (boot-up messages), start receiving and the timer (and plant) thread."""
        if self._notifier is not None:
            raise RuntimeError("DriveHost already started")
        self._stop.clear()
        now = time.monotonic()
        with self._lock:
            for node in self.nodes.values():
                self._send(node.boot(now))
        self._notifier = can.Notifier(self.bus, [_Listener(self)], timeout=0.05)
        self._spawn(self._tick_loop, "drive-tick")
        if self.clock == "realtime":
            self._spawn(self._plant_loop, "drive-plant")
        return self

    def stop(self) -> None:
        """Stop receiving and join the threads (idempotent). The bus stays open."""
        self._stop.set()
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()

    def __enter__(self) -> DriveHost:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def applied_torque_nm(self) -> np.ndarray:
        """The motor torques (N m) applied over the present period, joint order."""
        with self._lock:
            return np.array([self.nodes[n].applied_torque_nm for n in self.node_ids])

    def inject_fault(self, node_id: int, code: int = EmcyCode.GENERIC) -> None:
        """Fault injection: drive ``node_id`` raises a fault with EMCY ``code`` (sent at once)."""
        with self._lock:
            self._send(self.nodes[node_id].inject_fault(code))

    def _spawn(self, target, name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # ------------------------------------------------------------------ I/O
    def _error(self, text: str) -> None:
        self.counters.errors.append(text)
        self.log.warning("%s", text)

    def _send(self, frames: list[Frame]) -> None:
        for f in frames:
            try:
                self.bus.send(to_message(f))
                self.counters.frames_out += 1
            except (can.CanError, ValueError, OSError) as err:
                self.counters.send_errors += 1
                self._error(f"send {f} failed: {err}")

    def _on_message(self, msg: can.Message) -> None:
        self.counters.frames_in += 1
        try:
            frame = from_message(msg)
        except ProtocolError as err:
            self.counters.malformed += 1
            self.log.info("ignored frame: %s", err)
            return
        now = time.monotonic()
        try:
            with self._lock:
                if frame.cob_id == COB_SYNC:
                    if len(frame.data) > 1:
                        self.counters.malformed += 1
                        self.log.info("ignored SYNC with %d bytes", len(frame.data))
                        return
                    self._sync(now)
                    return
                takers = [n for n in self.nodes.values() if n.listens_to(frame.cob_id)]
                if not takers:
                    self.counters.foreign += 1
                    self.log.debug("foreign frame %s", frame)
                    return
                bad = False
                for node in takers:
                    before = node.counters.malformed
                    self._send(node.handle(frame, now))
                    bad |= node.counters.malformed != before
                self.counters.malformed += bad  # once per frame, however many nodes saw it
        except Exception as err:  # noqa: BLE001 - the receive thread must survive any bug
            self._error(f"frame {frame} raised {err!r}")

    def _sync(self, now: float) -> None:
        self.counters.syncs += 1
        samples: list[JointSample | None] = [None] * len(self.node_ids)
        try:
            with self._plant_lock:
                m = self.plant.sense()
            q, theta, tau_j, dtau = (np.asarray(a, dtype=float).tolist() for a in (
                m.link_position_rad, m.motor_position_rad, m.joint_torque_nm, m.joint_torque_rate_nm_per_s))
            for j in range(len(self.node_ids)):
                samples[j] = JointSample(q[j], theta[j], tau_j[j], dtau[j])
        except Exception as err:  # noqa: BLE001 - a broken plant is a drive hardware fault, not a crash
            self.counters.plant_errors += 1
            self._error(f"plant.sense() failed: {err!r}")
        for j, n in enumerate(self.node_ids):
            node = self.nodes[n]
            try:
                self._send(node.on_sync(samples[j], now))
            except HilbridgeError as err:  # e.g. a non-finite sample
                self._error(f"node {n}: {err}")
                self._send(node.inject_fault(EmcyCode.DEVICE_HARDWARE))
            if samples[j] is None and node.state is not Cia402State.FAULT:
                self._send(node.inject_fault(EmcyCode.DEVICE_HARDWARE))
        tau = np.array([self.nodes[n].applied_torque_nm for n in self.node_ids])
        if self.clock == "lockstep":
            try:
                with self._plant_lock:
                    self.plant.advance(tau, self.period_s)
            except Exception as err:  # noqa: BLE001
                self.counters.plant_errors += 1
                self._error(f"plant.advance() failed: {err!r}")
        else:
            self._tau = tau

    # ------------------------------------------------------------------ threads
    def _tick_loop(self) -> None:
        while not self._stop.wait(self.tick_s):
            now = time.monotonic()
            with self._lock:
                for node in self.nodes.values():
                    try:
                        self._send(node.tick(now))
                    except Exception as err:  # noqa: BLE001
                        self._error(f"node {node.node_id} tick raised {err!r}")

    def _plant_loop(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                with self._plant_lock:
                    self.plant.advance(self._tau.copy(), self.period_s)
            except Exception as err:  # noqa: BLE001
                self.counters.plant_errors += 1
                self._error(f"plant.advance() failed: {err!r}")
            next_s += self.period_s
            delay = next_s - time.monotonic()
            if delay < -10 * self.period_s:  # far behind: count it and do not try to catch up
                self.counters.overruns += 1
                next_s = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)
