"""The I/O edge of the emulated drives: one python-can bus, all joints' nodes, one plant.

Frames arrive on the host's receive thread, which calls ``bus.recv`` itself and routes each frame
to the ``DriveNode``s (no ``can.Notifier`` in between: its lock and listener dispatch cost more
than the routing, once per frame); a small timer thread drives heartbeats and timeouts. A
malformed, foreign or unroutable frame is counted and logged, never raised: a drive must not
die of its bus. On python-can's ``udp_multicast`` the copies of the host's own frames do not come
back to it (its port sends from a socket that the bus's socket filters out, :mod:`hilbridge.busport`);
where they do (python-can's own path), they are dropped unseen (:mod:`hilbridge.protocol.own_echo`).

Time: every timestamp the nodes get is ``time_fn()`` (default ``time.monotonic``). With
``tick_s=None`` there is no timer thread (and, in realtime, no plant thread): the caller runs the
time-driven work with :meth:`DriveHost.tick`, so that a test on a fake clock is exact (advance the
clock, call ``tick()``). Transport faults (drop, silence, delay) are ``host.faults``
(:mod:`firmware_sim.drive.fault_hooks`).

Clocks:

* ``lockstep``: the plant moves only on SYNC. On SYNC k the host samples ``plant.sense()``,
  lets every node apply its RPDO data and send its TPDOs, then calls
  ``plant.advance(tau, period_s)`` with the torques for period k..k+1. A slow master slows the
  plant down instead of falling behind it.
* ``realtime``: a thread advances the plant every ``period_s`` of ``time_fn`` time (the wall
  clock by default; with ``tick_s=None``, ``tick()`` makes the steps due) with the latest
  torques; SYNC only samples, exchanges PDOs and updates the torques. Held at rest until the
  first SYNC (``hold_until_sync``), the plant then steps between the SYNCs, :attr:`DriveHost.STEP_PHASE`
  of a period after the earliest SYNC arrival (see ``_sync``): a SYNC up to that late samples the
  state of its own tick, a later one the state of the next (the master sets such a sample aside).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import can
import numpy as np
from can.interfaces.udp_multicast import UdpMulticastBus

from hilbridge.busport import VirtualPort, open_port
from hilbridge.errors import ConfigError, HilbridgeError, StateError, ProtocolError
from hilbridge.protocol import pdo
from hilbridge.protocol.constants import COB_SYNC, Cia402State, EmcyCode
from hilbridge.protocol.frames import Frame, from_message
from hilbridge.protocol.own_echo import OwnEcho
from hilbridge.protocol.profile import DriveBinding
from hilbridge.signals import DriveMeasurements

from .fault_hooks import FaultHooks
from .node import DriveNode, layout_overrides
from .sample import JointSample, joint_samples

#: COB-ID function codes whose node id is the low 7 bits (EMCY, SDO server -> client, heartbeat)
_NODE_TX_FUNCTIONS = (0x080, 0x580, 0x700)
_TPDO_COMM = (0x1800, 0x1801, 0x1802, 0x1803)
#: receive timeout (s): bounds how long ``stop`` waits for the receive thread. 0.1 s: on
#: udp_multicast a wait that long is one blocking receive (hilbridge.busport), where a shorter one
#: is a select and a receive, two system calls for every frame the drives get
_RX_TIMEOUT_S = 0.1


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


class DriveHost:
    """The drives of ``node_ids`` (joint j is ``node_ids[j]``) on ``bus`` around ``plant``.

    Args:
        bus: an open python-can bus; the host does not shut it down.
        plant: the coupled plant (``n_joints == len(node_ids)``).
        node_ids: CANopen node ids, in joint order.
        period_s: control period (s), the plant's step per SYNC.
        clock: "lockstep" or "realtime" (see the module docstring).
        od_path: the EDS (default: the hilbridge joint drive).
        layout: power-on PDO layout per node; default ``pdo.default_layout(node_ids)`` for the
            nodes without a profile of their own; ``{}`` keeps the EDS defaults.
        profiles: per node, its drive profile on its EDS (``HilConfig.drive_bindings()``): the
            node runs that EDS and stores the plant's sample where the profile says. A node with
            a profile other than ``ours`` powers up with its EDS's own PDOs, as a real drive does
            (bring-up configures them, or keeps the fixed ones).
        tick_s: period of the heartbeat/timeout thread (s); None: no timer thread (nor, in
            realtime, plant thread): the caller calls :meth:`tick`.
        time_fn: the clock (s) of every timestamp the nodes get, of the delays of ``faults`` and
            of the realtime plant; a fake clock goes with ``tick_s=None``.

    Attributes:
        faults: the transport fault hooks (:class:`~firmware_sim.drive.fault_hooks.FaultHooks`).
    """

    #: realtime: the plant step covering the period after a SYNC is computed this fraction of a
    #: period after the SYNC's arrival, on the grid of the earliest arrivals. A SYNC comes late or on
    #: time, never early (the master's ticks are exact), so the step sits past the middle: a SYNC
    #: that the master sent up to half a period late (beyond that the master sets its sample aside)
    #: plus 0.1 period of delivery jitter still samples the state of its own tick, and the step
    #: (tens of µs) is done long before the next SYNC.
    STEP_PHASE = 0.6
    #: realtime: the grid follows the earliest of the first this many SYNCs after the brakes, then
    #: stays: a SYNC handled late (this process stalled) looks like an early one of the next tick,
    #: and a grid that kept following such SYNCs would creep earlier until the steps fell before
    #: the SYNCs (every sample a tick ahead, the master none the wiser)
    GRID_FOLLOW_SYNCS = 20

    def __init__(self, bus: can.BusABC, plant: PlantPort, node_ids: Sequence[int], period_s: float, *,
                 clock: Literal["lockstep", "realtime"] = "lockstep", od_path: str | Path | None = None,
                 log: logging.Logger | None = None, layout: Mapping[int, pdo.NodePdos] | None = None,
                 tick_s: float | None = 0.002, time_fn: Callable[[], float] = time.monotonic,
                 hold_until_sync: bool = True, profiles: Mapping[int, DriveBinding] | None = None):
        if clock not in ("lockstep", "realtime"):
            raise ConfigError(f"clock must be 'lockstep' or 'realtime', got {clock!r}", key="clock")
        if period_s <= 0:
            raise ConfigError(f"period_s must be positive, got {period_s}", key="period_s")
        if tick_s is not None and not tick_s > 0:
            raise ConfigError(f"tick_s must be positive or None (no timer thread), got {tick_s}", key="tick_s")
        if plant.n_joints != len(node_ids):
            raise ConfigError(f"plant has {plant.n_joints} joints, {len(node_ids)} node ids given", key="node_ids")
        self.bus, self.plant, self.period_s, self.clock = bus, plant, period_s, clock
        self.port = open_port(bus)  # the cheapest receive and send path of the backend (hilbridge.busport)
        self.node_ids = tuple(node_ids)
        self.log = log or logging.getLogger("firmware_sim.drive")
        profiles = profiles or {}
        if layout is None:
            layout = {n: c for n, c in pdo.default_layout(self.node_ids).items()
                      if n not in profiles or profiles[n].profile.name == "ours"}
        self.nodes = {
            n: DriveNode(n, od_path=profiles[n].eds if n in profiles else od_path,
                         overrides=layout_overrides(layout[n]) if n in layout else None,
                         period_s=period_s, log=self.log, profile=profiles.get(n))
            for n in self.node_ids
        }
        self.counters = HostCounters()
        self.tick_s = tick_s
        self.time_fn = time_fn
        self._lock = threading.RLock()  # nodes and sending
        self._plant_lock = threading.Lock()
        # realtime: the step schedule and the steps (plant thread, tick(), and a SYNC catching up)
        self._step_lock = threading.Lock()
        self._tau = np.zeros(len(self.node_ids))
        self._stop = threading.Event()
        self._wake = threading.Event()  # the timer thread: a delayed frame was held, or stop
        self._threads: list[threading.Thread] = []
        self._rx: threading.Thread | None = None
        # realtime plant steps at t0 + k * period_s (time_fn), counted, not summed: no drift
        self._plant_t0_s: float | None = None
        self._plant_k = 0
        self._sync_grid_s: float | None = None  # realtime: the earliest SYNC arrival phase seen (a time of one)
        self._grid_follows = 0  # realtime: SYNCs left that may still move the grid earlier
        # realtime: the plant is held at rest (a braked arm) from start, and from hold_plant(),
        # until the next SYNC; otherwise it falls under gravity with zero torque during bring-up
        self.hold_until_sync = hold_until_sync
        self._plant_held = False
        # realtime: the joints' sample read right after the last plant step, for the next SYNC
        self._presample: list[dict[str, float]] | None = None
        self._next_inline_tick_s = 0.0  # lockstep, inline delivery: when _on_inline runs tick() next
        self.faults = FaultHooks(self.node_ids, self._source_of, wake=self._wake.set)
        # udp_multicast hands every sender its own frames back: recognised and dropped uncounted
        # (every frame of the host goes out through its port: none comes back where the port filters them)
        self.own_echo: OwnEcho | None = (OwnEcho() if isinstance(bus, UdpMulticastBus) and self.port.echoes_sent
                                         else None)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> DriveHost:
        """Boot every node (boot-up messages), start receiving and the timer (and plant) thread."""
        if self._rx is not None:
            raise StateError("DriveHost already started")
        self._stop.clear()
        now = self.time_fn()
        with self._lock:
            for node in self.nodes.values():
                self._send(node.boot(now), now)
        if self.clock == "realtime":
            self._plant_t0_s, self._plant_k = now, 0
            self._plant_held = self.hold_until_sync
        if self.clock == "lockstep" and isinstance(self.port, VirtualPort):
            # one process, lockstep: the master's frames are handled on its own thread as it sends
            # them (no thread hand-over per frame; see VirtualPort.deliver_inline and _on_inline)
            self._next_inline_tick_s = now
            self.port.deliver_inline(self._on_inline)
        self._rx = threading.Thread(target=self._rx_loop, name="drive-rx", daemon=True)
        self._rx.start()
        if self.tick_s is not None:
            self._spawn(self._tick_loop, "drive-tick")
            if self.clock == "realtime":
                self._spawn(self._plant_loop, "drive-plant")
        return self

    def stop(self) -> None:
        """Stop receiving and join the threads (idempotent). The bus stays open; frames held by
        a delay are discarded (the drives went away)."""
        self._stop.set()
        self._wake.set()
        if isinstance(self.port, VirtualPort):
            self.port.deliver_inline(None)
        if self._rx is not None:
            self._rx.join(timeout=2.0)
            self._rx = None
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._plant_t0_s = None
        self._sync_grid_s = None
        self._presample = None
        self.faults.discard_held()

    def tick(self, now_s: float | None = None) -> None:
        """Run the time-driven work once at ``now_s`` (default ``time_fn()``): send the delayed
        frames due, then each node's heartbeat producer, heartbeat consumer and SDO timeout; in
        realtime without the plant thread (``tick_s=None``), the plant steps due since the last.
        The timer thread calls it every ``tick_s``; a test on a fake clock calls it itself."""
        now = self.time_fn() if now_s is None else now_s
        with self._lock:
            self._send_now(self.faults.release(now))
            for node in self.nodes.values():
                try:
                    self._send(node.tick(now), now)
                except Exception as err:  # noqa: BLE001 - the timer must survive any bug
                    self._error(f"node {node.node_id} tick raised {err!r}")
        if self.clock == "realtime" and self.tick_s is None and self._plant_t0_s is not None:
            self._run_due_steps(now, catch_up=True)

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

    def _source_of(self, frame: Frame) -> int | None:
        """The node that sends frames with this COB-ID (the fault hooks act per node)."""
        cob = frame.cob_id
        for n, node in self.nodes.items():  # TPDO COB-IDs are configurable: ask each dictionary
            for index in _TPDO_COMM:
                value = int(node.store.get(index, 1))
                if not value & 0x80000000 and value & 0x7FF == cob:
                    return n
        n = cob & 0x7F
        if cob & 0x780 in _NODE_TX_FUNCTIONS and n in self.nodes:
            return n
        return None

    def _spawn(self, target, name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # ------------------------------------------------------------------ I/O
    def _error(self, text: str) -> None:
        self.counters.errors.append(text)
        self.log.warning("%s", text)

    def _send(self, frames: list[Frame], now_s: float | None = None) -> None:
        # the fault hooks see every frame a node sends, at the time it sends it
        if self.faults.active and frames:
            frames = self.faults.outgoing(frames, self.time_fn() if now_s is None else now_s)
        self._send_now(frames)

    def _send_now(self, frames: list[Frame]) -> None:
        echo = self.own_echo
        for f in frames:
            if echo is not None:
                echo.sent(f.cob_id, f.data)
            try:
                self.port.send_frame(f.cob_id, f.data)
                self.counters.frames_out += 1
            except (can.CanError, ValueError, OSError) as err:
                self.counters.send_errors += 1
                self._error(f"send {f} failed: {err}")

    def _on_message(self, msg: can.Message) -> None:
        # One lock per frame, taken once: the copies of our own frames (registered by the senders
        # under it), the counters and the nodes. SYNC, the frame of every cycle, is recognised
        # on the message itself, before any Frame is made.
        with self._lock:
            echo = self.own_echo
            cob = msg.arbitration_id
            if echo is not None and not msg.is_extended_id and echo.take(cob, msg.data):
                return
            self.counters.frames_in += 1
            if cob == COB_SYNC and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
                self._handle_sync(msg.data)
                return
            try:
                frame = from_message(msg)
            except ProtocolError as err:
                self._ignore(err)
                return
            self._handle_frame(frame)

    def _on_frame(self, cob: int, data: bytes | bytearray) -> None:
        # An 11-bit classic data frame as the port reads it without a can.Message (udp_multicast:
        # hilbridge.busport.BusPort.recv_frame), handled as _on_message handles its message
        with self._lock:
            echo = self.own_echo
            if echo is not None and echo.take(cob, data):
                return
            self.counters.frames_in += 1
            if cob == COB_SYNC:
                self._handle_sync(data)
                return
            try:
                frame = Frame(cob, bytes(data))  # the port gives 11-bit frames of 0..8 bytes only
            except ProtocolError as err:
                self._ignore(err)
                return
            self._handle_frame(frame)

    def _handle_sync(self, data: bytes | bytearray) -> None:
        # under the lock: a SYNC (0 or 1 data byte: its counter)
        if len(data) > 1:
            self.counters.malformed += 1
            self.log.info("ignored SYNC with %d bytes", len(data))
            return
        try:
            self._sync(self.time_fn(), data[0] if data else None)
        except Exception as err:  # noqa: BLE001 - the receive thread must survive any bug
            self._error(f"SYNC raised {err!r}")

    def _ignore(self, err: ProtocolError) -> None:
        self.counters.malformed += 1
        self.log.info("ignored frame: %s", err)

    def _handle_frame(self, frame: Frame) -> None:
        # under the lock: any frame but SYNC, to the nodes that listen to it
        try:
            self._route(frame, self.time_fn())
        except Exception as err:  # noqa: BLE001 - the receive thread must survive any bug
            self._error(f"frame {frame} raised {err!r}")

    def _on_inline(self, msg: can.Message) -> None:
        # A frame delivered on the sender's thread (lockstep, one process). A master that runs its
        # cycles back to back never blocks, so this host's own threads would get the interpreter
        # and the nodes' lock only now and then (neither is fair): first the frames queued before
        # this one (python-can's own sends, the master's heartbeat task), in the order they
        # came, then the timer work when due, then the frame.
        recv = self.port.recv
        while (queued := recv(0.0)) is not None:
            self._on_message(queued)
        if self.tick_s is not None:
            now = self.time_fn()
            if now >= self._next_inline_tick_s:
                self._next_inline_tick_s = now + self.tick_s
                self.tick(now)
        self._on_message(msg)

    def _route(self, frame: Frame, now: float) -> None:
        takers = [n for n in self.nodes.values() if n.listens_to(frame.cob_id)]
        if not takers:
            self.counters.foreign += 1
            self.log.debug("foreign frame %s", frame)
            return
        bad = False
        hears = self.faults.hears
        for node in takers:
            if not hears(node.node_id):  # silenced: unplugged from the bus
                continue
            before = node.counters.malformed
            self._send(node.handle(frame, now), now)
            bad |= node.counters.malformed != before
        self.counters.malformed += bad  # once per frame, however many nodes saw it

    def _sync(self, now: float, counter: int | None = None) -> None:
        self.counters.syncs += 1
        if self._plant_held:
            # brakes off. The steps fall between the SYNCs: the one covering this period is
            # computed STEP_PHASE of a period after this SYNC, so that every later SYNC samples
            # the state of its own instant (a step due at the SYNC itself would race the sample,
            # which would then be a period old or not by chance) and the receive thread does not
            # wait for a step in progress at a SYNC (the plant's lock and the interpreter's)
            # unless the SYNC is late
            with self._step_lock:  # the plant thread resets a held schedule: not in between
                self._plant_t0_s, self._plant_k = now - (1.0 - self.STEP_PHASE) * self.period_s, 1
                self._sync_grid_s = now
                self._grid_follows = self.GRID_FOLLOW_SYNCS
                self._plant_held = False
        samples: list[JointSample | None] = [None] * len(self.node_ids)
        if self._sync_grid_s is not None and self._plant_t0_s is not None:
            # realtime: the sample under the schedule's lock. A step the plant thread is doing
            # (its count already moved on, its sample not yet taken) is waited for, and the steps
            # due before this SYNC that it has not done (it was held up, e.g. the whole process
            # stalled) are done here first: either way this SYNC would otherwise sample the state
            # of the tick before its own
            with self._step_lock:
                self._follow_earliest_sync(now)
                self._do_due_steps(now)
                self._take_sample(samples)
        else:
            self._take_sample(samples)
        for j, n in enumerate(self.node_ids):
            node = self.nodes[n]
            try:
                self._send(node.on_sync(samples[j], now, counter))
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

    def _take_sample(self, samples: list[JointSample | None]) -> None:
        with self._plant_lock:
            pre, self._presample = self._presample, None
        if pre is not None:  # realtime: sampled right after the last step (see _advance_plant)
            samples[:] = pre
            return
        try:
            with self._plant_lock:
                m = self.plant.sense()
            samples[:] = joint_samples(m, len(self.node_ids))
        except Exception as err:  # noqa: BLE001 - a broken plant is a drive hardware fault, not a crash
            self.counters.plant_errors += 1
            self._error(f"plant.sense() failed: {err!r}")

    def _follow_earliest_sync(self, now: float) -> None:
        """Realtime: move the plant's step grid earlier when one of the first GRID_FOLLOW_SYNCS
        SYNCs after a hold comes earlier in its period than any before (the first is often the
        latest of all: the master's first cycle). Arrivals up to 0.2 period before the grid count
        as early; anything else is a late SYNC, which must not move the grid."""
        assert self._sync_grid_s is not None and self._plant_t0_s is not None
        if self._grid_follows <= 0:
            return
        self._grid_follows -= 1
        T = self.period_s
        x = (now - self._sync_grid_s) / T
        phase_s = (x - math.floor(x + 0.2)) * T  # in [-0.2 T, 0.8 T)
        if phase_s < 0.0:  # (under the schedule's lock, taken by the caller)
            self._sync_grid_s += phase_s
            self._plant_t0_s += phase_s

    # ------------------------------------------------------------------ threads
    def _rx_loop(self) -> None:
        recv, handle, handle_frame = self.port.recv_frame, self._on_message, self._on_frame
        stopped = self._stop.is_set
        while not stopped():
            try:
                # wait before looking: the next frame is rarely there yet when one has just been
                # handled (the RPDOs come long after the TPDOs, the SYNC long after the RPDOs)
                got = recv(_RX_TIMEOUT_S, expect_wait=True)
            except Exception as err:  # noqa: BLE001 - the drives outlive a bus error
                self._error(f"receive error: {err!r}")
                self._stop.wait(_RX_TIMEOUT_S)  # a bus that stays broken must not spin a core
                continue
            if got is None:
                continue
            if isinstance(got, tuple):  # the usual frame, no can.Message made (the port's fast path)
                handle_frame(got[0], got[1])
            else:
                handle(got)

    def _tick_loop(self) -> None:
        assert self.tick_s is not None
        next_tick_s = self.time_fn() + self.tick_s
        while not self._stop.is_set():
            # wake at the next tick or when the earliest delayed frame is due, whichever is first
            self._wake.clear()
            now = self.time_fn()
            due = self.faults.next_due_s()
            wait_s = next_tick_s - now if due is None else min(next_tick_s, due) - now
            if wait_s > 0 and self._wake.wait(wait_s):
                continue  # a frame was held (or stop): compute the wait again
            now = self.time_fn()
            if now >= next_tick_s:
                self.tick(now)
                next_tick_s = max(next_tick_s + self.tick_s, now)
            else:
                with self._lock:
                    self._send_now(self.faults.release(now))

    def _advance_plant(self) -> None:
        # Realtime: the sensors are read right after the step, not at the SYNC. The plant does not
        # move between its steps, which fall between the SYNCs (STEP_PHASE), so this is the state of
        # the next SYNC's instant, and reading it here takes the sensor models and the sample's
        # conversion off the path from the SYNC to the TPDOs. A step after it replaces it; a SYNC
        # finding none (the first after a hold, a failed read) reads the sensors itself.
        try:
            with self._plant_lock:
                self._presample = None
                self.plant.advance(self._tau.copy(), self.period_s)
        except Exception as err:  # noqa: BLE001
            self.counters.plant_errors += 1
            self._error(f"plant.advance() failed: {err!r}")
            return
        try:
            with self._plant_lock:
                self._presample = joint_samples(self.plant.sense(), len(self.node_ids))
        except Exception:  # noqa: BLE001 - the SYNC reads the sensors itself and reports the failure
            pass

    def hold_plant(self) -> None:
        """Realtime: hold the plant at rest until the next SYNC (brakes on: what a reset of the
        drives means for the arm). A no-op in lockstep, where the plant moves only on SYNC."""
        with self._plant_lock:
            self._presample = None  # the plant was reset or is held: the next SYNC reads the sensors
        if self.clock == "realtime" and self.hold_until_sync:
            self._plant_held = True

    def _plant_steps_due(self, now: float, *, catch_up: bool = False) -> int:
        """Realtime: how many plant steps are due at ``now`` (steps at t0 + k * period_s, the
        first at start). The plant thread, far behind (over 10 periods): one step, counted as an
        overrun, and the schedule goes on from now on its own grid rather than catching up; ``tick()`` on a
        caller's clock (``catch_up``) makes every step due, since the caller chose the time."""
        assert self._plant_t0_s is not None
        if self._plant_held:  # braked: no step, and the schedule starts again at the SYNC
            self._plant_t0_s, self._plant_k = now, 1
            return 0
        due = int((now - self._plant_t0_s) // self.period_s) + 1 - self._plant_k
        if due > 10 and not catch_up:
            # one step for the whole gap, and the schedule goes on from now on its own grid (the
            # SYNCs' phase: restarting it at now would put the steps anywhere between the SYNCs)
            self.counters.overruns += 1
            self._plant_k += due
            return 1
        due = max(due, 0)
        self._plant_k += due
        return due

    def _run_due_steps(self, now: float, *, catch_up: bool = False) -> None:
        # one schedule, three callers (the plant thread, tick(), a SYNC): each step is done once
        with self._step_lock:
            if self._plant_t0_s is not None:
                self._do_due_steps(now, catch_up=catch_up)

    def _do_due_steps(self, now: float, *, catch_up: bool = False) -> None:
        # the steps due at now (see _plant_steps_due); the caller holds the schedule's lock
        for _ in range(self._plant_steps_due(now, catch_up=catch_up)):
            self._advance_plant()

    def _plant_loop(self) -> None:
        while not self._stop.is_set():
            self._run_due_steps(self.time_fn())
            assert self._plant_t0_s is not None
            delay = self._plant_t0_s + self._plant_k * self.period_s - self.time_fn()
            if delay > 0:
                self._stop.wait(delay)
