"""The cyclic exchange: SYNC -> all TPDOs of this SYNC (with a deadline) -> caller -> RPDOs.

Two clock modes:

- ``LOCKSTEP``: the SYNC goes out as soon as the previous cycle's RPDOs are out; the emulator
  advances simulated time by one period per SYNC, so wall time does not matter.
- ``REALTIME``: the SYNC goes out on the wall clock, tick k at ``t0 + k * period_s``
  (``time.perf_counter`` and sleep to the tick); a SYNC later than half a period is counted, a
  tick missed entirely is skipped and counted.

A TPDO that does not arrive before the deadline is never replaced by an older one: the sample
has NaN for its signals and ``fresh[j] = False`` and the caller decides. :meth:`exchange`
applies the default policy: stop with :class:`BusTimeoutError` after ``max_consecutive_misses``
missed cycles of a joint in a row.

Receiving: with the network's notifier thread running, the TPDOs are collected by the thread and
the cycle waits on an event (one thread hand-off per cycle). With the thread paused
(:meth:`Network.pause_thread`, what :class:`~hilbridge.master.master.Master` does for the cyclic
phase) the cycle receives itself with :meth:`Network.poll`: before the SYNC it dispatches what is
queued (late TPDOs, EMCY, heartbeats: with the window closed, so they count and are recorded
before the SYNC as the thread would have), and after the SYNC it polls until all TPDOs are in or
the deadline passes. The clock is read once after the SYNC and again only after a poll that
returned without completing the set (each read is a syscall under User-Mode Linux).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from hilbridge.errors import BusTimeoutError, ConfigError, NodeFaultError
from hilbridge.protocol import codec
from hilbridge.protocol.cia402 import Command, state_from_statusword
from hilbridge.protocol.constants import Cia402State
from hilbridge.protocol.frames import Frame
from hilbridge.signals import DriveCommands, DriveMeasurements

from .emcy import EmcyConsumer
from .layout import CycleLayout, decode_tpdos, encode_rpdos
from .network import Network


class ClockMode(IntEnum):
    """How SYNC is timed."""

    LOCKSTEP = 0
    REALTIME = 1


@dataclass(frozen=True, slots=True)
class CycleSample:
    """The measurements of one SYNC.

    Attributes:
        cycle: SYNC number, 0 for the first.
        sync_time_s: ``time.perf_counter()`` when the SYNC was sent (s).
        measurements: SI, link side; NaN where a TPDO was missing.
        fresh: bool per joint: all TPDOs of the joint arrived before the deadline.
        node_ids: joint order of the arrays.
    """

    cycle: int
    sync_time_s: float
    measurements: DriveMeasurements
    fresh: np.ndarray
    node_ids: tuple[int, ...]

    @property
    def complete(self) -> bool:
        return bool(self.fresh.all())

    @property
    def stale_nodes(self) -> tuple[int, ...]:
        return tuple(n for n, ok in zip(self.node_ids, self.fresh) if not ok)


@dataclass(slots=True)
class CycleCounters:
    """Timing and completeness statistics of a run."""

    cycles: int = 0
    missing_tpdos: int = 0  # TPDOs not there by the deadline
    late_tpdos: int = 0  # TPDOs that came after the deadline, before the next SYNC (discarded)
    late_syncs: int = 0  # realtime: SYNC sent more than half a period after its tick
    skipped_ticks: int = 0  # realtime: ticks missed entirely
    saturated_commands: int = 0
    consecutive_misses: dict[int, int] = field(default_factory=dict)


class CyclicExchange:
    """Runs the SYNC/TPDO/RPDO cycle of a started, enabled set of drives.

    Args:
        network: the started network.
        layout: the cyclic frames (see :func:`hilbridge.master.layout.make_layout`).
        period_s: the control period (s); the SYNC period in realtime mode.
        mode: lockstep or realtime.
        emcy: consulted at every cycle; a fault EMCY raises :class:`NodeFaultError`.
        deadline_s: default wait for the TPDOs after the SYNC (s); lockstep default 1 s,
            realtime default half a period.
        max_consecutive_misses: the default policy of :meth:`exchange`.
    """

    def __init__(
        self,
        network: Network,
        layout: CycleLayout,
        *,
        period_s: float,
        mode: ClockMode = ClockMode.LOCKSTEP,
        emcy: EmcyConsumer | None = None,
        deadline_s: float | None = None,
        max_consecutive_misses: int = 3,
    ):
        if period_s <= 0:
            raise ConfigError(f"period_s must be positive, got {period_s}", key="period_s")
        self.network = network
        self.layout = layout
        self.period_s = period_s
        self.mode = ClockMode(mode)
        self.emcy = emcy
        self.deadline_s = deadline_s if deadline_s is not None else (1.0 if self.mode == ClockMode.LOCKSTEP else 0.5 * period_s)
        self.max_consecutive_misses = max_consecutive_misses
        self.counters = CycleCounters(consecutive_misses={n: 0 for n in layout.node_ids})
        self.last_sample: CycleSample | None = None
        self._expected = frozenset(layout.tpdo_cobs)
        self._got: dict[int, bytes] = {}
        self._open = False  # collection window between SYNC and deadline
        self._all_in = threading.Event()
        self._lock = threading.Lock()
        self._cycle = -1
        self._t0: float | None = None
        self._tick = 0
        self._sync_frame: Frame = codec.encode_sync()
        for cob in self._expected:
            network.subscribe(cob, self._on_tpdo)

    def close(self) -> None:
        for cob in self._expected:
            self.network.unsubscribe(cob, self._on_tpdo)

    def _on_tpdo(self, frame: Frame, _stamp: float) -> None:
        with self._lock:
            if not self._open:
                self.counters.late_tpdos += 1
                return
            self._got.setdefault(frame.cob_id, frame.data)  # first after the SYNC, as the replay does
            if len(self._got) == len(self._expected):
                self._all_in.set()

    def _open_window(self) -> None:
        # runs under the network lock right before the SYNC leaves: no TPDO can slip in between
        with self._lock:
            self._got = {}
            self._open = True
            self._all_in.clear()

    # --- the cycle ------------------------------------------------------------------------------
    #: polling mode: at most this many queued frames are dispatched before a SYNC (bounds a flood)
    MAX_DRAIN = 256

    def _drain(self) -> None:
        # polling mode, window closed: dispatch what came since the last cycle (late TPDOs, EMCY, ...)
        poll = self.network.poll
        for _ in range(self.MAX_DRAIN):
            if not poll(0.0):
                return

    def _wait_for_tick(self, polling: bool = False) -> None:
        now = time.perf_counter()
        if self._t0 is None:
            self._t0, self._tick = now, 0
            if polling:
                self._drain()
            return
        self._tick += 1
        due = self._t0 + self._tick * self.period_s
        if now > due + self.period_s:
            # a whole tick was missed: skip it rather than send a burst of SYNCs
            skipped = int((now - due) // self.period_s)
            self.counters.skipped_ticks += skipped
            self._tick += skipped
            due = self._t0 + self._tick * self.period_s
        if due > now:
            if not polling:
                time.sleep(due - now)
                return
            # receive while waiting for the tick: frames are handled as they come, window closed
            left = due - now
            while self.network.poll(left):
                left = due - time.perf_counter()
                if left <= 0:
                    break
            return
        if now - due > 0.5 * self.period_s:
            self.counters.late_syncs += 1
        if polling:
            self._drain()

    def sync_and_collect(self, deadline_s: float | None = None) -> CycleSample:
        """Send SYNC, wait up to ``deadline_s`` after it for every TPDO of this SYNC, decode.

        Raises:
            NodeFaultError: a fault EMCY came in, or a statusword says Fault.
        """
        network = self.network
        polling = network.paused
        if polling:
            if self.mode == ClockMode.REALTIME:
                self._wait_for_tick(polling=True)
            else:
                self._drain()
            if self.emcy is not None:
                self.emcy.raise_if_fault()
        else:
            if self.emcy is not None:
                self.emcy.raise_if_fault()
            if self.mode == ClockMode.REALTIME:
                self._wait_for_tick()
        wait = self.deadline_s if deadline_s is None else deadline_s
        network.send(self._sync_frame, before_send=self._open_window)
        t_sync = time.perf_counter()
        self._cycle += 1
        if polling:
            self._collect_polling(t_sync + wait, wait)
        else:
            self._all_in.wait(max(0.0, t_sync + wait - time.perf_counter()))
        with self._lock:
            self._open = False
            frames = dict(self._got)
        network.raise_if_bus_error()  # a receive error on the notifier thread is the reason, not a missing TPDO
        self.counters.cycles += 1
        self.counters.missing_tpdos += len(self._expected) - len(frames)
        decoded = decode_tpdos(self.layout, frames)
        for n, ok in zip(self.layout.node_ids, decoded.fresh):
            self.counters.consecutive_misses[n] = 0 if ok else self.counters.consecutive_misses[n] + 1
        sample = CycleSample(self._cycle, t_sync, decoded.measurements, decoded.fresh, self.layout.node_ids)
        self.last_sample = sample
        if self.emcy is not None:
            self.emcy.raise_if_fault()
        self._check_statuswords(sample)
        return sample

    def _collect_polling(self, t_end: float, left: float) -> None:
        # receive on this thread until every TPDO of this SYNC is in or t_end (perf_counter) passes
        poll = self.network.poll
        all_in = self._all_in
        while left > 0.0:
            poll(left)
            if all_in.is_set():
                return
            left = t_end - time.perf_counter()

    def _check_statuswords(self, sample: CycleSample) -> None:
        sw = sample.measurements.statusword
        for n, ok, word in zip(sample.node_ids, sample.fresh, sw):
            if ok and state_from_statusword(int(word)) in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
                raise NodeFaultError(n, None, f"node {n}: statusword 0x{int(word):04X} reports Fault at cycle {sample.cycle}")

    def send_commands(self, tau_m_nm: Sequence[float] | np.ndarray, controlwords: Sequence[int] | None = None) -> None:
        """Send the RPDOs: motor torque per joint (N m, link side) and controlwords (default: enable operation)."""
        n = self.layout.n_joints
        cws = [int(Command.ENABLE_OPERATION)] * n if controlwords is None else [int(c) for c in controlwords]
        encoded = encode_rpdos(self.layout, np.asarray(tau_m_nm, dtype=float).reshape(-1).tolist(), cws)
        self.counters.saturated_commands += int(encoded.saturated.sum())
        for cob, data in encoded.frames.items():
            self.network.send(Frame(cob, data))
        self.network.flush()  # the log is complete up to this cycle, whatever happens next

    def exchange(self, commands: DriveCommands | None) -> DriveMeasurements:
        """Send ``commands`` (if any), then SYNC and collect, with the default miss policy.

        Raises:
            BusTimeoutError: a joint missed its TPDOs ``max_consecutive_misses`` cycles in a row.
        """
        if commands is not None:
            self.send_commands(commands.motor_torque_nm)
        sample = self.sync_and_collect()
        self.raise_if_missing(sample)
        return sample.measurements

    def raise_if_missing(self, sample: CycleSample) -> None:
        """The default miss policy: raise once a joint missed its TPDOs ``max_consecutive_misses``
        cycles in a row (a single miss is the caller's to handle: the sample is marked stale).

        Raises:
            BusTimeoutError: naming the nodes, the cycle and the deadline.
        """
        worst = [n for n, k in self.counters.consecutive_misses.items() if k >= self.max_consecutive_misses]
        if worst:
            hint = ("; in realtime mode this means the cycle takes longer than the period on this machine "
                    "(see 'hilbridge bench'): use lockstep or a longer period"
                    if self.mode == ClockMode.REALTIME else "")
            raise BusTimeoutError(
                f"nodes {worst}: TPDOs missing in {self.max_consecutive_misses} consecutive cycles "
                f"(last at cycle {sample.cycle}, deadline {self.deadline_s * 1e3:.1f} ms){hint}")


def safe_commands(n_joints: int, command: int = Command.QUICK_STOP) -> tuple[np.ndarray, list[int]]:
    """Zero torque and the given controlword for every joint (used by shutdown)."""
    return np.zeros(n_joints), [int(command)] * n_joints


__all__ = ["ClockMode", "CycleSample", "CycleCounters", "CyclicExchange", "safe_commands"]
