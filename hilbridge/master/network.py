"""The master's side of the bus: one python-can ``Notifier`` and routing of frames by COB-ID.

The ``Network`` owns neither the bus (it is injected; whoever built it shuts it down) nor any
global state. It owns the notifier thread, the periodic tasks it started and the recorder, and
releases all three in :meth:`Network.close`.

Every frame goes through one lock, sent and received alike: received frames are recorded and
then handed to the subscribers of their COB-ID while the lock is held, and a sent frame is put
on the bus and recorded under the same lock. The log therefore has the frames in the order the
master handled them, which makes the replay rebuild exactly the per-cycle grouping of the run.
Subscriber callbacks run on the notifier thread and must only store the frame (no I/O).

Errors of the bus itself (``bus.recv`` raising python-can's ``CanOperationError`` or anything
else on the notifier thread, which python-can's ``Notifier`` hands to the listener's
``on_error``) are kept as :class:`BusError` and raised by the next operation that waits on the
bus (:meth:`Network.raise_if_bus_error`; the SDO client and the NMT waits are woken for it), so
that a dead bus reads as what it is and not as an SDO timeout later. ``bus.send`` failures raise
:class:`BusError` naming the frame at once.

Polling mode (the cyclic phase): :meth:`Network.pause_thread` stops the notifier thread and
:meth:`Network.poll` then receives on the calling thread, dispatching exactly like the thread
(recording, counters, subscribers); :meth:`Network.resume_thread` starts the thread again. This
saves the thread hand-off per received frame, which costs 1-2 ms under User-Mode Linux.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
from can.interfaces.udp_multicast import UdpMulticastBus

from hilbridge.busport import make_message, open_port
from hilbridge.errors import BusError, HilbridgeError, MasterStateError
from hilbridge.protocol.frames import Frame, from_message, to_message
from hilbridge.protocol.own_echo import OwnEcho

from .recording import FrameRecorder

log = logging.getLogger(__name__)

#: A subscriber gets the frame and its receive time (s, python-can timestamp of the bus).
Subscriber = Callable[[Frame, float], None]
#: A fast route gets the COB-ID and the payload (see :meth:`Network.route_fast`).
FastRoute = Callable[[int, "bytes | bytearray"], None]


@dataclass(slots=True)
class NetworkCounters:
    """What the network saw that no subscriber wanted or could parse (diagnostics only)."""

    received: int = 0
    sent: int = 0
    foreign: int = 0  # error, remote, 29-bit frames: not part of this protocol
    unrouted: int = 0  # valid frames with no subscriber
    callback_errors: int = 0
    bus_errors: int = 0  # exceptions of bus.recv (each one is also kept, see Network.raise_if_bus_error)


@dataclass(slots=True, eq=False)
class Periodic:
    """A periodic frame of :meth:`Network.send_periodic` (the handle to stop it with)."""

    frame: Frame
    period_s: float
    task: can.broadcastmanager.CyclicSendTaskABC | None = None  # python-can's, while the thread runs
    due_s: float = 0.0  # paused: when service_periodic sends it next (time.monotonic)


class _Listener(can.Listener):
    """The network as python-can's ``Notifier`` sees it: frames and receive errors."""

    def __init__(self, on_message: Callable[[can.Message], None], on_error: Callable[[Exception], None],
                 pause_s: float):
        self._on_message = on_message
        self._on_error = on_error
        self._pause_s = pause_s

    def on_message_received(self, msg: can.Message) -> None:
        self._on_message(msg)

    def on_error(self, exc: Exception) -> None:
        self._on_error(exc)
        # the notifier calls recv again at once: a bus that stays broken must not spin a core
        time.sleep(self._pause_s)


class Network:
    """Routes received frames by COB-ID to subscribers and sends frames, recording both ways.

    Args:
        bus: an open python-can bus (virtual, socketcan, ... or a scripted fake in tests).
        recorder: optional candump recorder that receives every frame sent and received.
        poll_s: receive timeout of the notifier thread (s); bounds how long ``close`` waits.
    """

    def __init__(self, bus: can.BusABC, *, recorder: FrameRecorder | None = None, poll_s: float = 0.05):
        self.bus = bus
        # the polling receive and every send take the cheapest path the backend allows
        # (hilbridge.busport); the notifier thread receives through python-can itself
        self.port = open_port(bus)
        self.recorder = recorder
        #: flush the recorder after every frame (bring-up: a process killed there leaves its log
        #: complete up to the kill); the master's cyclic phase turns it off for good and flushes
        #: once a cycle, where the cycle has time for it (see CyclicExchange), and the shutdown's
        #: frames are written when the recorder closes
        self.flush_each_frame = True
        self.counters = NetworkCounters()
        self._poll_s = poll_s
        self._lock = threading.RLock()
        self._subscribers: dict[int, list[Subscriber]] = {}
        self._fast: dict[int, FastRoute] = {}  # polling mode: COB-ID -> the cycle's own receiver
        self._notifier: can.Notifier | None = None
        self._tasks: list[can.broadcastmanager.CyclicSendTaskABC] = []
        self._periodic: list[Periodic] = []  # every periodic frame, running or due
        self._due: list[Periodic] = []  # paused: the periodic frames service_periodic sends
        self._closed = False
        self._paused = False  # notifier stopped on purpose: only poll() receives
        self.last_callback_error: BaseException | None = None
        self._listener = _Listener(self._on_message, self._on_bus_error, poll_s)
        # udp_multicast hands every sender its own frames back: recognised and dropped unseen (the
        # port's own sends do not come back where it filters them; python-can's periodic tasks do)
        self.own_echo: OwnEcho | None = OwnEcho() if isinstance(bus, UdpMulticastBus) else None
        # the first bus error not yet raised to a waiter; its own lock, never held while taking another
        self._error_lock = threading.Lock()
        self._bus_error: BusError | None = None
        self._error_watchers: list[Callable[[], None]] = []

    # --- life cycle -------------------------------------------------------------------------
    def start(self) -> "Network":
        """Start the notifier thread; returns self so that ``with Network(bus).start():`` works."""
        if self._closed:
            raise MasterStateError("network already closed")
        if self._notifier is None and not self._paused:
            self._notifier = can.Notifier(self.bus, [self._listener], timeout=self._poll_s)
        return self

    def pause_thread(self) -> None:
        """Stop (and join) the notifier thread: from now on only :meth:`poll` receives; idempotent.

        Takes up to ``poll_s`` (the thread finishes its current receive). Must not be called
        from a subscriber callback.
        """
        if self._closed:
            return
        self._paused = True
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(timeout=max(1.0, 10 * self._poll_s))
        now = time.monotonic()
        for p in self._periodic:  # from now on sent by service_periodic (see there)
            if p.task is not None:
                self._tasks.remove(p.task)
                self._stop_task(p.task)
                p.task = None
                p.due_s = now + p.period_s
                self._due.append(p)

    def resume_thread(self) -> None:
        """Start the notifier thread again after :meth:`pause_thread`; idempotent, no-op when closed."""
        if not self._paused or self._closed:
            return
        self._paused = False
        self._notifier = can.Notifier(self.bus, [self._listener], timeout=self._poll_s)
        for p in self._due:
            p.task = self._start_task(p)
        self._due.clear()

    @property
    def paused(self) -> bool:
        """The notifier thread is paused: frames are received only by :meth:`poll`."""
        return self._paused

    def poll(self, timeout_s: float, *, expect_wait: bool = False) -> bool:
        """Receive at most one frame on the calling thread (wait up to ``timeout_s``) and dispatch it.

        Only while the thread is paused (see :meth:`pause_thread`). Returns whether a frame came.
        The frame is handled exactly as the notifier thread would (recording, counters, subscribers).
        ``expect_wait``: nothing is likely to be there yet (:meth:`BusPort.recv`).

        Raises:
            BusError: ``bus.recv`` failed (now, or on the notifier thread before it was paused).
        """
        if not self._paused or self._closed:
            raise MasterStateError("poll() needs a paused, open network (the notifier thread receives otherwise)")
        if self._bus_error is not None:
            self.raise_if_bus_error()
        try:
            got = self.port.recv_frame(timeout_s, expect_wait=expect_wait)
        except Exception as exc:  # noqa: BLE001 - whatever the backend raises, it is the bus failing
            self.counters.bus_errors += 1
            raise self._bus_error_of(exc) from exc
        if got is None:
            return False
        msg: can.Message
        if isinstance(got, tuple):  # the port's usual frame, an 11-bit data frame with no Message made
            cob, data, stamp = got
            route = self._fast.get(cob)
            if route is not None:  # the cycle's TPDOs, four or more a cycle
                self._route(route, cob, data, stamp, None)
                return True
            msg = make_message(cob, data, stamp, is_rx=True)
        else:
            msg = got
            route = self._fast.get(msg.arbitration_id)
            if route is not None and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame) \
                    and len(msg.data) <= 8:
                self._route(route, msg.arbitration_id, msg.data, msg.timestamp, msg)
                return True
        self._on_message(msg)
        return True

    def _route(self, route: FastRoute, cob: int, data: bytes | bytearray, stamp: float, msg: can.Message | None) -> None:
        # the cyclic TPDOs: recorded and counted as in _on_message, handed over without a Frame (and
        # without a can.Message unless recorded). Never one of our own frames (a fast route is a
        # COB-ID this master does not send), so the loopback filter of _on_message has nothing to
        # drop here.
        with self._lock:
            if self.recorder is not None:
                if msg is None:
                    msg = make_message(cob, data, stamp, is_rx=True)
                msg.is_rx = True
                self.recorder.write(msg)
            self.counters.received += 1
            try:
                route(cob, data)
            except Exception as exc:  # noqa: BLE001 - as for the subscribers
                self.counters.callback_errors += 1
                self.last_callback_error = exc
                log.exception("fast route of 0x%03X failed", cob)

    def close(self) -> None:
        """Stop the periodic tasks and the notifier, flush and close the recorder; idempotent."""
        if self._closed:
            return
        self._closed = True
        for task in self._tasks:
            self._stop_task(task)
        self._tasks.clear()
        self._due.clear()
        for p in self._periodic:
            p.task = None
        if self._notifier is not None:
            self._notifier.stop(timeout=max(1.0, 10 * self._poll_s))
            self._notifier = None
        with self._lock:
            if self.recorder is not None:
                self.recorder.close()

    def __enter__(self) -> "Network":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def running(self) -> bool:
        """Started and not closed: frames are being received and routed (by the thread or by poll)."""
        return (self._notifier is not None or self._paused) and not self._closed

    # --- errors of the bus -------------------------------------------------------------------
    def _bus_error_of(self, exc: BaseException) -> BusError:
        return BusError(f"bus error on {self.bus.channel_info}: receive failed: {type(exc).__name__}: {exc}")

    def _on_bus_error(self, exc: Exception) -> None:
        # notifier thread: keep the first error until a waiter raises it, then wake the waiters
        err = self._bus_error_of(exc)
        err.__cause__ = exc
        with self._error_lock:
            self.counters.bus_errors += 1
            if self._bus_error is None:
                self._bus_error = err
            watchers = tuple(self._error_watchers)
        log.debug("bus error kept: %s", err)
        for wake in watchers:
            wake()

    def raise_if_bus_error(self) -> None:
        """Raise the bus error kept since the last call, if any (once: it is then cleared).

        Raises:
            BusError: ``bus.recv`` failed on the notifier thread; its ``__cause__`` is python-can's exception.
        """
        with self._error_lock:
            err, self._bus_error = self._bus_error, None
        if err is not None:
            raise err

    def watch_bus_errors(self, wake: Callable[[], None]) -> None:
        """Call ``wake()`` (on the notifier thread, no lock held) when a bus error is kept: a waiter
        wakes up and calls :meth:`raise_if_bus_error`. ``wake`` must only signal, not block."""
        with self._error_lock:
            self._error_watchers.append(wake)

    def unwatch_bus_errors(self, wake: Callable[[], None]) -> None:
        with self._error_lock:
            if wake in self._error_watchers:
                self._error_watchers.remove(wake)

    # --- routing ----------------------------------------------------------------------------
    def subscribe(self, cob_id: int, callback: Subscriber) -> None:
        """Call ``callback(frame, timestamp_s)`` for every received frame with this COB-ID."""
        with self._lock:
            self._subscribers.setdefault(cob_id, []).append(callback)

    def route_fast(self, cob_id: int, callback: FastRoute | None) -> None:
        """In polling mode, hand every standard data frame of ``cob_id`` to ``callback(cob_id, data)``
        (``data`` python-can's bytearray, not to be changed) instead of the subscribers: recorded
        and counted the same, without making a :class:`Frame` (the cycle's TPDOs, four or more a
        cycle). Only for a COB-ID this master never sends. None removes the route."""
        with self._lock:
            if callback is None:
                self._fast.pop(cob_id, None)
            else:
                self._fast[cob_id] = callback

    def unsubscribe(self, cob_id: int, callback: Subscriber) -> None:
        with self._lock:
            subs = self._subscribers.get(cob_id, [])
            if callback in subs:
                subs.remove(callback)

    def _on_message(self, msg: can.Message) -> None:
        # Runs on the notifier thread (or in poll): must never raise (the notifier would die silently).
        # No is_rx filter: python-can's socketcan reports is_rx=False for frames of other sockets on
        # some kernels (seen under User-Mode Linux 7.2). The master's bus must not receive its own
        # frames (python-can's default, receive_own_messages=False); they are recorded on send.
        # udp_multicast receives them all the same: their copies are dropped here, not counted,
        # not recorded (see hilbridge.protocol.own_echo).
        msg.is_rx = True  # so the recording marks it received (R), whatever the backend said
        with self._lock:
            echo = self.own_echo
            if echo is not None and not msg.is_extended_id and echo.take(msg.arbitration_id, msg.data):
                return
            if self.recorder is not None:
                self.recorder.write(msg)
                if self.flush_each_frame:
                    self.recorder.flush()
            self.counters.received += 1
            try:
                frame = from_message(msg)
            except HilbridgeError:
                self.counters.foreign += 1
                return
            subs = self._subscribers.get(frame.cob_id)
            if not subs:
                self.counters.unrouted += 1
                return
            stamp = msg.timestamp if msg.timestamp else time.time()
            for callback in tuple(subs):
                try:
                    callback(frame, stamp)
                except Exception as exc:  # noqa: BLE001 - keep the notifier alive, report below
                    self.counters.callback_errors += 1
                    self.last_callback_error = exc
                    log.exception("subscriber of 0x%03X failed", frame.cob_id)

    # --- sending ----------------------------------------------------------------------------
    def send(self, frame: Frame, *, before_send: Callable[[], None] | None = None,
             after_send: Callable[[], None] | None = None) -> None:
        """Put one frame on the bus and record it (``T``).

        ``before_send`` runs under the routing lock right before the frame goes out: the cycle
        uses it to open the collection window of a SYNC so that no reply can slip in between.
        ``after_send`` runs right after the backend took the frame, before the bookkeeping and
        the recording: the cycle takes the SYNC's time there.

        Raises:
            BusError: the bus refused the frame (python-can's ``CanError`` is the cause).
        """
        if self._closed:
            raise MasterStateError(f"network closed, cannot send {frame}")
        cob, data, stamp = frame.cob_id, frame.data, time.time()
        with self._lock:
            if before_send is not None:
                before_send()
            if self.own_echo is not None and self.port.echoes_sent:
                self.own_echo.sent(cob, data)
            try:
                self.port.send_frame(cob, data, stamp)  # a Frame is valid: no can.Message needed to send it
            except (can.CanError, OSError) as exc:
                raise BusError(f"bus error on {self.bus.channel_info}: cannot send {frame}: "
                               f"{type(exc).__name__}: {exc}") from exc
            if after_send is not None:
                after_send()
            self.counters.sent += 1
            if self.recorder is not None:
                self.recorder.write(make_message(cob, data, stamp, is_rx=False))
                if self.flush_each_frame:
                    self.recorder.flush()

    def send_periodic(self, frame: Frame, period_s: float) -> "Periodic":
        """Send ``frame`` every ``period_s`` seconds (recorded too): with python-can's cyclic task
        while the notifier thread runs, from :meth:`service_periodic` on the polling thread while
        it is paused (see there).

        Stopped by :meth:`stop_periodic` or :meth:`close`.
        """
        if self._closed:
            raise MasterStateError(f"network closed, cannot start periodic {frame}")
        p = Periodic(frame, period_s)
        if self._paused:
            p.due_s = time.monotonic() + period_s
            self._due.append(p)
        else:
            p.task = self._start_task(p)
        self._periodic.append(p)
        return p

    def _start_task(self, p: "Periodic") -> can.broadcastmanager.CyclicSendTaskABC:
        msg = to_message(p.frame)
        msg.is_rx = False
        task = self.bus.send_periodic(msg, p.period_s, store_task=False, modifier_callback=self._record_periodic)
        self._tasks.append(task)
        return task

    def stop_periodic(self, p: "Periodic") -> None:
        if p in self._periodic:
            self._periodic.remove(p)
        if p in self._due:
            self._due.remove(p)
        if p.task is not None:
            if p.task in self._tasks:
                self._tasks.remove(p.task)
            self._stop_task(p.task)
            p.task = None

    def service_periodic(self, now_s: float | None = None) -> None:
        """While paused: send the periodic frames that are due (``now_s``: ``time.monotonic()``).

        The polling thread calls this once a cycle. In the cyclic phase the periodic frames (the
        master's heartbeat) go out from that thread, between its cycles, and not from python-can's
        task thread: a master that runs its cycles back to back (lockstep in one process) would
        hold this network's lock nearly all the time, and the task thread, which takes it for every
        frame it records, would starve (the lock is not fair) until the drives' heartbeat consumer
        gives up. A frame late by a whole period or more is sent once, not in a burst."""
        if not self._due:
            return
        now = time.monotonic() if now_s is None else now_s
        for p in self._due:
            if now >= p.due_s:
                p.due_s = max(p.due_s + p.period_s, now)
                self.send(p.frame)

    def _record_periodic(self, msg: can.Message) -> None:
        # python-can calls this right before each periodic send; stamp it like a send
        msg.timestamp = time.time()
        with self._lock:
            if self.own_echo is not None:  # python-can sends it after this returns, outside our lock
                self.own_echo.sent_unordered(msg.arbitration_id, bytes(msg.data))
            self.counters.sent += 1
            if self.recorder is not None:
                self.recorder.write(msg)
                if self.flush_each_frame:
                    self.recorder.flush()

    @staticmethod
    def _stop_task(task: can.broadcastmanager.CyclicSendTaskABC) -> None:
        task.stop()
        thread = getattr(task, "thread", None)  # ThreadBasedCyclicSendTask does not join on stop
        if isinstance(thread, threading.Thread) and thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def flush(self) -> None:
        """Flush the recorder (the cycle calls this once per cycle)."""
        if self.recorder is None:  # (set once, before the network starts: no lock needed to read it)
            return
        with self._lock:
            if self.recorder is not None:
                self.recorder.flush()
