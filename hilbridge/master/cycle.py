"""The cyclic exchange: SYNC -> all TPDOs of this SYNC (with a deadline) -> caller -> RPDOs.

Two clock modes:

- ``LOCKSTEP``: the SYNC goes out as soon as the previous cycle's RPDOs are out; the emulator
  advances simulated time by one period per SYNC, so wall time does not matter.
- ``REALTIME``: the SYNC goes out on the wall clock, tick k at ``t0 + k * period_s``
  (``time.perf_counter``): the cycle sleeps (receiving, in polling mode) until ``spin_s`` before
  the tick and spins on the clock to it (:func:`hilbridge.rt.wait_until`). A SYNC later than
  half a period is counted late and its sample says so (``late``: the drives sampled nearer the
  next tick; the controller does not take it for this one); a tick missed entirely (the cycle
  came a whole period after it) is skipped and counted, and the next sample says how many were
  skipped (``ticks_skipped``).

A TPDO that does not arrive before the deadline is never replaced by an older one: the sample
has NaN for its signals and ``fresh[j] = False`` and the caller decides. The miss policy
(:meth:`CyclicExchange.raise_if_missing`, applied by :meth:`CyclicExchange.exchange` and by the
experiment's ``BusLink``): while a joint is stale the caller holds its last command (the
drives hold the last RPDO too); the run stops with :class:`BusTimeoutError` (and the master's
exit puts every drive in a safe state) once a joint has missed

- lockstep: ``max_consecutive_misses`` cycles in a row (each waited ``deadline_s`` for);
- realtime: ``max_consecutive_misses`` cycles in a row **and** ``max_stale_s`` of wall time
  since its last fresh sample (at 1 kHz the time decides: 50 ms = 50 cycles, so a host hiccup
  of a few ms holds the command for a few cycles instead of stopping the run).

A realtime sample whose SYNC left over half a period after its tick (``CycleSample.late``) is
set aside by the caller too, and the policy counts it as a miss of every joint.

Receiving: with the network's notifier thread running, the TPDOs are collected by the thread and
the cycle waits on an event (one thread hand-off per cycle). With the thread paused
(:meth:`Network.pause_thread`, what :class:`~hilbridge.master.master.Master` does for the cyclic
phase) the cycle receives itself with :meth:`Network.poll`: before the SYNC it dispatches what is
queued (late TPDOs, EMCY, heartbeats: with the window closed, so they count and are recorded
before the SYNC as the thread would have; in realtime while it waits and spins for the tick, up
to :attr:`CyclicExchange.POLL_GUARD_S` before it, so that the SYNC leaves at the tick), and after
the SYNC it polls until all TPDOs are in or the deadline passes. The TPDOs take the network's fast route in polling mode (stored in a slot
per TPDO, no ``Frame`` made); the decode is the layout's compiled decoder. The clock is read once
after the SYNC and again only after a poll that returned without completing the set (each read
is a syscall under User-Mode Linux).

Timing (:meth:`CyclicExchange.start_timing`): per cycle the SYNC lateness, the TPDO arrival after
the SYNC and the master's CPU time, into arrays allocated before the first SYNC.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from hilbridge.errors import BusTimeoutError, ConfigError, NodeFaultError, ProtocolError
from hilbridge.fastinit import fast_init
from hilbridge.protocol import codec
from hilbridge.protocol.cia402 import Command, state_from_statusword
from hilbridge.protocol.constants import Cia402State
from hilbridge.protocol.frames import Frame
from hilbridge.rt import DEFAULT_SPIN_S, wait_until
from hilbridge.signals import DriveCommands, DriveMeasurements

from .emcy import EmcyConsumer
from .layout import CycleLayout, DecodedCycle
from .network import Network
from .timing import CycleTiming


class ClockMode(IntEnum):
    """How SYNC is timed."""

    LOCKSTEP = 0
    REALTIME = 1


@fast_init
@dataclass(frozen=True, slots=True)
class CycleSample:
    """The measurements of one SYNC.

    Attributes:
        cycle: SYNC number, 0 for the first.
        sync_time_s: ``time.perf_counter()`` when the SYNC was sent (s).
        measurements: SI, link side; NaN where a TPDO was missing.
        fresh: bool per joint: all TPDOs of the joint arrived before the deadline.
        node_ids: joint order of the arrays.
        complete: every joint is fresh.
        ticks_skipped: realtime: ticks skipped right before this SYNC (the cycle before it came a
            whole period late or more); 0 in lockstep.
        late: realtime: the SYNC left more than half a period after its tick, so the drives
            sampled the arm nearer the next tick than its own (a drive samples when the SYNC comes;
            the emulator steps its plant between the ticks, see ``firmware_sim.drive.host``): not a
            sample of this cycle's instant, which the controller must not take for one (the
            runner holds the last command instead). Always False in lockstep.
    """

    cycle: int
    sync_time_s: float
    measurements: DriveMeasurements
    fresh: np.ndarray
    node_ids: tuple[int, ...]
    complete: bool = True
    ticks_skipped: int = 0
    late: bool = False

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
    late_cycles: int = 0  # realtime: complete samples of such a SYNC (the runner sets them aside)
    skipped_ticks: int = 0  # realtime: ticks missed entirely
    saturated_commands: int = 0
    stale_cycles: int = 0  # cycles with at least one joint stale
    longest_stale_s: float = 0.0  # the longest a joint went without a fresh sample (SYNC to SYNC)
    consecutive_misses: dict[int, int] = field(default_factory=dict)


_FAULT_STATES = (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE)
#: the master's CPU time per cycle is measured on every CPU_EVERY-th timed cycle (see sync_and_collect)
CPU_EVERY = 8


class CyclicExchange:
    """Runs the SYNC/TPDO/RPDO cycle of a started, enabled set of drives.

    Args:
        network: the started network.
        layout: the cyclic frames (see :func:`hilbridge.master.layout.make_layout`).
        period_s: the control period (s); the SYNC period in realtime mode.
        mode: lockstep or realtime.
        emcy: consulted at every cycle; a fault EMCY raises :class:`NodeFaultError`.
        deadline_s: default wait for the TPDOs after the SYNC (s); lockstep default 1 s,
            realtime default :attr:`REALTIME_DEADLINE` of the period.
        max_consecutive_misses: the miss policy (see the module docstring), in cycles.
        max_stale_s: the miss policy in realtime, in time (s); 0: cycles only.
        spin_s: realtime: spin on the clock this long before each tick (s).
        clock: the clock of the ticks and stamps (s); ``time.perf_counter``.
    """

    #: realtime: the default TPDO deadline after the SYNC, as a fraction of the period. The RPDOs
    #: computed from the TPDOs leave before the next SYNC (this thread sends both, in order, so a
    #: drive always has them at that SYNC); the control step and the send must fit the rest.
    REALTIME_DEADLINE = 0.8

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
        max_stale_s: float = 0.0,
        spin_s: float = DEFAULT_SPIN_S,
        clock: Callable[[], float] = time.perf_counter,
    ):
        if period_s <= 0:
            raise ConfigError(f"period_s must be positive, got {period_s}", key="period_s")
        if max_stale_s < 0:
            raise ConfigError(f"max_stale_s must be >= 0, got {max_stale_s}", key="max_stale_s")
        self.network = network
        self.period_s = period_s
        self.mode = ClockMode(mode)
        self.emcy = emcy
        self.deadline_s = deadline_s if deadline_s is not None else (
            1.0 if self.mode == ClockMode.LOCKSTEP else self.REALTIME_DEADLINE * period_s)
        self.max_consecutive_misses = max_consecutive_misses
        self.max_stale_s = max_stale_s
        self.spin_s = spin_s
        self._clock = clock
        self.last_sample: CycleSample | None = None
        self.timing: CycleTiming | None = None
        #: a check of each sample after the statusword check, raising to stop the run (the master
        #: sets it: hilbridge.master.plausibility.TorqueMonitor); None: none
        self.plausibility: Callable[[CycleSample], None] | None = None
        self._open = False  # collection window between SYNC and deadline
        self._all_in = threading.Event()
        self._lock = threading.Lock()
        self._cycle = -1
        self._t0: float | None = None
        self._tick = 0
        self._due = math.nan  # the tick of the SYNC being prepared (realtime)
        self._woke = math.nan  # when the wait for that tick ended (realtime)
        self._t_sync = math.nan  # when the backend took the last SYNC (clock)
        self._skipped = 0  # ticks skipped before the SYNC being prepared
        self._t_prev_sync: float | None = None
        self._cpu_row = -1  # the timing row whose RPDO send is still to be added to its CPU time
        self._cpu_sampled = False  # that row's CPU time is measured (every CPU_EVERY-th cycle)
        self._sync_frame: Frame = codec.encode_sync()
        self._fault_word: dict[int, bool] = {}  # statusword -> reports Fault (a handful of values in a run)
        self._cobs: tuple[int, ...] = ()
        self.layout = layout  # subscribes (see the setter)
        self.counters = CycleCounters(consecutive_misses={n: 0 for n in layout.node_ids})

    # --- the layout (replaced once after bring-up: the drives' rated values scale some signals) ---
    @property
    def layout(self) -> CycleLayout:
        return self._layout

    @layout.setter
    def layout(self, layout: CycleLayout) -> None:
        if layout.decode_slots is None or layout.encode_values is None:
            raise ProtocolError("layout without its compiled cycle codec (use make_layout)")
        self._layout = layout
        cobs = tuple(p.cob_id for p in layout.tpdos)
        if cobs != self._cobs:
            self.close()
            self._cobs = cobs
            for k, cob in enumerate(cobs):
                self.network.subscribe(cob, self._on_tpdo)
                self.network.route_fast(cob, self._store)  # polling: on the cycle's own thread, no lock
        self._slot_of = {cob: k for k, cob in enumerate(cobs)}
        self._slots: list[bytes | bytearray | None] = [None] * len(cobs)
        self._no_slots = (None,) * len(cobs)
        self._n_in = 0
        self._n_expected = len(cobs)
        self._decode: Callable[[Sequence[bytes | bytearray | None]], DecodedCycle] = layout.decode_slots
        self._encode = layout.encode_values
        self._rpdo_cobs = tuple(p.cob_id for p in layout.rpdos)
        self._enable = [int(Command.ENABLE_OPERATION)] * layout.n_joints
        self._misses = [0] * layout.n_joints  # consecutive, per joint (mirrored in counters.consecutive_misses)
        self._fresh_until = [0.0] * layout.n_joints  # SYNC time of the last fresh sample, during a miss run
        self._stale_s = [0.0] * layout.n_joints
        self._no_fresh = (False,) * layout.n_joints  # a late sample: no joint has a usable one

    def close(self) -> None:
        for cob in self._cobs:
            self.network.unsubscribe(cob, self._on_tpdo)
            self.network.route_fast(cob, None)
        self._cobs = ()

    def start_timing(self, capacity: int) -> CycleTiming:
        """Record the timing of the next ``capacity`` cycles into arrays allocated now."""
        self.timing = CycleTiming(capacity)
        return self.timing

    # --- receiving --------------------------------------------------------------------------
    def _on_tpdo(self, frame: Frame, _stamp: float) -> None:
        # notifier thread
        with self._lock:
            self._store(frame.cob_id, frame.data)

    def _store(self, cob_id: int, data: bytes | bytearray) -> None:
        if not self._open:
            self.counters.late_tpdos += 1
            return
        k = self._slot_of[cob_id]
        if self._slots[k] is None:  # the first after the SYNC, as the replay does
            self._slots[k] = data
            self._n_in += 1
            if self._n_in == self._n_expected and not self.network.paused:
                self._all_in.set()

    def _stamp_sync(self) -> None:
        self._t_sync = self._clock()

    def _open_window(self) -> None:
        # runs under the network lock right before the SYNC leaves: no TPDO can slip in between
        if self.network.paused:  # polling: only this thread stores TPDOs
            self._slots[:] = self._no_slots
            self._n_in = 0
            self._open = True
            return
        with self._lock:
            self._slots[:] = self._no_slots
            self._n_in = 0
            self._open = True
            self._all_in.clear()

    #: polling mode: at most this many queued frames are dispatched before a SYNC (bounds a flood)
    MAX_DRAIN = 256

    def _drain(self) -> None:
        # polling mode, window closed: dispatch what came since the last cycle (late TPDOs, EMCY, ...)
        poll = self.network.poll
        for _ in range(self.MAX_DRAIN):
            if not poll(0.0):
                return

    # --- the tick (realtime) ----------------------------------------------------------------------
    def _next_due(self, now: float) -> float:
        """The tick of the next SYNC; skips (and counts) the ticks already a whole period past."""
        if self._t0 is None:
            self._t0, self._tick = now, 0
            return now
        tick = next_tick(self._t0, self._tick, now, self.period_s)
        skipped = tick - self._tick - 1
        if skipped:
            self.counters.skipped_ticks += skipped
            self._skipped = skipped
        self._tick = tick
        return self._t0 + tick * self.period_s

    def next_tick_s(self) -> float | None:
        """Realtime: the time of the next tick on the cycle's clock, as things stand (s); None in
        lockstep and before the first SYNC."""
        if self.mode != ClockMode.REALTIME or self._t0 is None:
            return None
        return self._t0 + (self._tick + 1) * self.period_s

    def _wait_for_tick(self) -> None:
        # notifier thread running: sleep, then spin to the tick
        self._due = due = self._next_due(self._clock())
        self._woke = wait_until(due, self.spin_s, clock=self._clock)

    #: realtime, polling: the spin to the tick stops looking at the bus this long before it (s):
    #: a look is a system call or two (tens of µs on a loaded virtual machine), and the SYNC must
    #: not wait for one
    POLL_GUARD_S = 50e-6

    def _wait_for_tick_polling(self) -> None:
        # Receive while waiting for the tick (frames are handled as they come, window closed)
        # until spin_s before it; spin to it, still receiving until POLL_GUARD_S before it, then
        # on the clock alone. Nothing is received between the tick and the SYNC: the SYNC's own
        # path is the send (it was a drain of the socket too, which cost as much as the send).
        # A frame that comes within the guard is handled after the SYNC, as one that comes right
        # after it would be: an EMCY or heartbeat as usual; a TPDO of the previous cycle that late
        # (over 0.95 period after its SYNC) is taken for this cycle's, the ambiguity every master
        # has about a frame at the SYNC, now widened by the guard.
        clock = self._clock
        now = clock()
        self._due = due = self._next_due(now)
        wake = due - self.spin_s
        poll = self.network.poll
        while now < wake:
            poll(wake - now)
            now = clock()
        last_look = due - self.POLL_GUARD_S
        drained = 0
        while now < last_look and drained < self.MAX_DRAIN:
            drained += poll(0.0)
            now = clock()
        while now < due:
            now = clock()
        self._woke = now

    # --- the cycle ----------------------------------------------------------------------------
    def sync_and_collect(self, deadline_s: float | None = None) -> CycleSample:
        """Send SYNC, wait up to ``deadline_s`` after it for every TPDO of this SYNC, decode.

        Raises:
            NodeFaultError: a fault EMCY came in, or a statusword says Fault.
        """
        network = self.network
        polling = network.paused
        realtime = self.mode == ClockMode.REALTIME
        timing = self.timing
        # the CPU time on every CPU_EVERY-th timed cycle only: a thread CPU clock read is a system
        # call (no vDSO), 5-20 us each on a loaded virtual machine, and four a cycle cost more
        # than the work they would measure
        cpu_now = timing is not None and timing.n % CPU_EVERY == 0
        cpu0 = 0.0
        # realtime: from the tick to the SYNC only the send (the SYNC's lateness is the figure the
        # issue bounds). The heartbeat that falls due and the CPU clock's read come after it: each
        # is a system call, and before the SYNC they were most of its path's p99 (a send every
        # 100th cycle, a read every CPU_EVERY-th; docs/performance.md)
        if polling:
            if realtime:
                self._wait_for_tick_polling()
            else:
                cpu0 = time.thread_time() if cpu_now else 0.0
                self._drain()
                network.service_periodic()  # the master's heartbeat, from this thread (see there)
            if self.emcy is not None and self.emcy.pending:
                self.emcy.raise_if_fault()
        else:
            if self.emcy is not None and self.emcy.pending:
                self.emcy.raise_if_fault()
            if realtime:
                self._wait_for_tick()
            else:
                cpu0 = time.thread_time() if cpu_now else 0.0
        # the SYNC's time is taken as soon as the backend has it (_stamp_sync), before the
        # network records it: the recording is bookkeeping, not the SYNC's path to the drives
        network.send(self._sync_frame, before_send=self._open_window, after_send=self._stamp_sync)
        clock = self._clock
        t_sync = self._t_sync
        self._cycle += 1
        wait = self.deadline_s if deadline_s is None else deadline_s
        if realtime:
            if cpu_now:
                # the cycle's CPU time counts its SYNC's path too: that path, from the wake-up to
                # the SYNC out, is work with no wait in it, taken here by its wall time
                cpu0 = time.thread_time() - (t_sync - self._woke)
            if polling:
                network.service_periodic()  # the master's heartbeat, while the drives answer
            network.flush()  # the log up to this SYNC (see send_commands), while the drives answer
        if polling:
            self._collect_polling(t_sync + wait, wait)
        else:
            self._all_in.wait(max(0.0, t_sync + wait - clock()))
        if timing is not None:
            t_done = clock()
        if polling:
            self._open = False
        else:
            with self._lock:
                self._open = False
        network.raise_if_bus_error()  # a receive error on the notifier thread is the reason, not a missing TPDO
        counters = self.counters
        counters.cycles += 1
        n_in = self._n_in
        decoded = self._decode(self._slots)  # the window is closed: the slots stay until the next SYNC
        skipped, self._skipped = self._skipped, 0
        late = realtime and t_sync - self._due > 0.5 * self.period_s
        if late:
            counters.late_syncs += 1
            counters.late_cycles += decoded.complete  # set aside by the controller (stale ones count as stale)
        sample = CycleSample(self._cycle, t_sync, decoded.measurements, decoded.fresh, self._layout.node_ids,
                             decoded.complete, skipped, late)
        if decoded.complete and not late:
            if self._any_misses:
                self._reset_misses()
        else:
            if not decoded.complete:
                counters.missing_tpdos += self._n_expected - n_in
                counters.stale_cycles += 1
            # a late sample is set aside like a stale one (no joint has a usable sample): the miss
            # policy counts it, in cycles and in time, so a run of late SYNCs (the master stalling
            # again and again) cannot hold the last command for longer than a run of missing TPDOs
            self._count_misses(self._no_fresh if late else decoded.fresh, t_sync)
        self._t_prev_sync = t_sync
        self.last_sample = sample
        if timing is not None:
            k = timing.n
            if k < timing.capacity:
                if realtime:
                    timing.sync_late_s[k] = t_sync - self._due
                    timing.woke_late_s[k] = self._woke - self._due
                if decoded.complete:
                    timing.tpdo_after_sync_s[k] = t_done - t_sync
                if cpu_now:
                    timing.cpu_s[k] = time.thread_time() - cpu0
                self._cpu_sampled = cpu_now
                timing.n = k + 1
                self._cpu_row = k
            else:
                timing.dropped += 1
        if self.emcy is not None and self.emcy.pending:
            self.emcy.raise_if_fault()
        self._check_statuswords(sample, decoded.statuswords)
        if self.plausibility is not None:
            self.plausibility(sample)
        return sample

    @property
    def _any_misses(self) -> bool:
        return any(self._misses)

    def _reset_misses(self) -> None:
        for j, n in enumerate(self._layout.node_ids):
            self._misses[j] = 0
            self._stale_s[j] = 0.0
            self.counters.consecutive_misses[n] = 0

    def _count_misses(self, fresh: Sequence[bool] | np.ndarray, t_sync: float) -> None:
        # per joint: a fresh sample ends its run of misses, any other cycle lengthens it
        counters = self.counters
        prev = self._t_prev_sync if self._t_prev_sync is not None else t_sync
        for j, n in enumerate(self._layout.node_ids):
            if fresh[j]:
                self._misses[j] = 0
                self._stale_s[j] = 0.0
            else:
                if self._misses[j] == 0:
                    self._fresh_until[j] = prev  # the SYNC of its last fresh sample
                self._misses[j] += 1
                self._stale_s[j] = stale = t_sync - self._fresh_until[j]
                if stale > counters.longest_stale_s:
                    counters.longest_stale_s = stale
            counters.consecutive_misses[n] = self._misses[j]

    def _collect_polling(self, t_end: float, left: float) -> None:
        # receive on this thread until every TPDO of this SYNC is in or t_end passes
        poll = self.network.poll
        clock = self._clock
        expected = self._n_expected
        first = True  # right after the SYNC the answers are rarely in yet: wait before looking
        while left > 0.0:
            poll(left, expect_wait=first)
            first = False
            if self._n_in == expected:
                return
            left = t_end - clock()

    def _check_statuswords(self, sample: CycleSample, words: tuple[int, ...]) -> None:
        memo = self._fault_word
        for n, ok, word in zip(sample.node_ids, sample.fresh, words):
            if not ok:
                continue
            fault = memo.get(word)
            if fault is None:
                fault = memo[word] = state_from_statusword(word) in _FAULT_STATES
            if fault:
                raise NodeFaultError(n, None, f"node {n}: statusword 0x{word:04X} reports Fault at cycle {sample.cycle}")

    def send_commands(self, tau_m_nm: Sequence[float] | np.ndarray, controlwords: Sequence[int] | None = None) -> None:
        """Send the RPDOs: motor torque per joint (N m, link side) and controlwords (default: enable operation)."""
        timing = self.timing
        cpu_now = timing is not None and self._cpu_row >= 0 and self._cpu_sampled
        cpu0 = time.thread_time() if cpu_now else 0.0
        n = self._layout.n_joints
        cws = self._enable if controlwords is None else [int(c) for c in controlwords]
        taus = tau_m_nm.tolist() if isinstance(tau_m_nm, np.ndarray) and tau_m_nm.ndim == 1 \
            else np.asarray(tau_m_nm, dtype=float).reshape(-1).tolist()
        if len(taus) != n or len(cws) != n:
            raise ProtocolError(f"{n} joints, got {len(taus)} torques and {len(cws)} controlwords")
        datas, saturated = self._encode(taus, cws)
        if saturated:
            self.counters.saturated_commands += saturated.bit_count()
        send = self.network.send
        for cob, data in zip(self._rpdo_cobs, datas):
            send(Frame(cob, data))
        if self.mode == ClockMode.LOCKSTEP:
            self.network.flush()  # the log is complete up to this cycle, whatever happens next
        # realtime: the flush (the lines formatted, a write) is done right after the next SYNC,
        # while the drives work on their answer: off the path from the TPDOs to the RPDOs and
        # off the path to the next tick
        if timing is not None and self._cpu_row >= 0:
            if cpu_now:
                timing.cpu_s[self._cpu_row] += time.thread_time() - cpu0
            timing.rpdo_after_sync_s[self._cpu_row] = self._clock() - self._t_prev_sync  # type: ignore[operator]
            self._cpu_row = -1

    def exchange(self, commands: DriveCommands | None) -> DriveMeasurements:
        """Send ``commands`` (if any), then SYNC and collect, with the miss policy.

        Raises:
            BusTimeoutError: see :meth:`raise_if_missing`.
        """
        if commands is not None:
            self.send_commands(commands.motor_torque_nm)
        sample = self.sync_and_collect()
        self.raise_if_missing(sample)
        return sample.measurements

    def raise_if_missing(self, sample: CycleSample) -> None:
        """The miss policy (see the module docstring): raise once a joint missed its TPDOs
        ``max_consecutive_misses`` cycles in a row and, in realtime, for ``max_stale_s`` since its
        last fresh sample. Before that a miss is the caller's to handle: the sample is stale.

        Raises:
            BusTimeoutError: naming the nodes, the cycle, the deadline and the time without a sample.
        """
        if sample.complete and not sample.late:
            return
        realtime = self.mode == ClockMode.REALTIME
        worst = [n for j, n in enumerate(self._layout.node_ids)
                 if self._misses[j] >= self.max_consecutive_misses
                 and (not realtime or self._stale_s[j] >= self.max_stale_s)]
        if worst:
            stale_ms = max(self._stale_s[self._layout.node_ids.index(n)] for n in worst) * 1e3
            what = "TPDOs missing" if not sample.complete else "samples set aside (SYNCs late or TPDOs missing)"
            rule = (f"{self.max_consecutive_misses} consecutive cycles and {stale_ms:.1f} ms without a fresh sample "
                    f"(bus.max_stale_s {self.max_stale_s * 1e3:g} ms)" if realtime
                    else f"{self.max_consecutive_misses} consecutive cycles")
            hint = ("; in realtime mode this means the drives or this machine stalled for longer than the "
                    "miss policy allows (see 'hilbridge bench', --rt-priority, --cpu): a longer "
                    "bus.max_stale_s, a longer period, or lockstep" if realtime else "")
            raise BusTimeoutError(
                f"nodes {worst}: {what} in {rule} (last at cycle {sample.cycle}, deadline "
                f"{self.deadline_s * 1e3:.1f} ms){hint}")


def next_tick(t0_s: float, tick: int, now_s: float, period_s: float) -> int:
    """The tick of the SYNC after the one of ``tick`` (ticks at ``t0_s + k * period_s``) when the
    master starts waiting for it at ``now_s``: the next tick, unless ``now_s`` is over a whole
    period past it; then the ticks gone by are skipped rather than sent late in a burst. The
    master's rule, also read back from a log's stamps by ``hilbridge view``."""
    tick += 1
    due = t0_s + tick * period_s
    if now_s > due + period_s:
        tick += int((now_s - due) // period_s)
    return tick


def safe_commands(n_joints: int, command: int = Command.QUICK_STOP) -> tuple[np.ndarray, list[int]]:
    """Zero torque and the given controlword for every joint (used by shutdown)."""
    return np.zeros(n_joints), [int(command)] * n_joints


__all__ = ["ClockMode", "CycleSample", "CycleCounters", "CyclicExchange", "next_tick", "safe_commands"]
