"""Live telemetry of one run: a thread that sends the run's new rows to rerun, off the control thread.

The control loop (:func:`hilbridge.experiment.runner.run_law`) records every cycle into rows
allocated before the first cycle and publishes how many are complete (``RunResult.rows``, an
index that only grows). :class:`RunTelemetry` wakes every ``flush_s`` (100 ms), reads the rows
written since its last visit and sends them with ``rr.send_columns`` (one call per entity);
it also samples what the master counts (frames, misses, the timing rows, EMCY, SDO aborts,
the drives' NMT states) for the bus panel. The control thread pays the row stores it pays
anyway, the extra :class:`~hilbridge.experiment.runner.StepRows` stores and one integer store
a cycle, nothing else: it never waits for this thread nor for rerun. A failure here (a viewer
gone, a full disk) turns the telemetry off with one line on stderr; the run goes on.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

import numpy as np
import rerun as rr

from hilbridge.protocol import busload, codec
from hilbridge.protocol.constants import FunctionCode, describe
from hilbridge.protocol.frames import Frame
from hilbridge.rerunio import background_thread_settings

from . import columns as col
from . import entities as ent
from .robot3d import Robot3D


def say(text: str) -> None:
    print(f"[hilbridge] {text}", file=sys.stderr, flush=True)


def _yield() -> None:
    """Let go of the interpreter lock between the steps of a flush: the cycle thread, if it
    waits for it, takes it now instead of after the interpreter's switch interval (5 ms), so
    that a flush delays a cycle by one step's Python work at most, not by the whole flush's."""
    time.sleep(0)


def warm_up() -> None:
    """Every kind of call a flush makes, once, into a throwaway recording in memory: the first
    flush of a process pays rerun's and pyarrow's lazy imports and first calls (tens of ms here,
    holding the interpreter lock); made before the drives are brought up, no cycle pays them."""
    rec = rr.RecordingStream("hilbridge-warm-up", send_properties=False)
    rec.memory_recording()
    cycles = np.arange(3, dtype=np.int64)
    block = col.Block(cycles, 0.001)
    block.scalars("warm_up/scalars", np.zeros((3, 2)))
    block.transforms("warm_up/transform", np.zeros(3), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)), "a", "b")
    block.send(rec)
    rec.send_columns("warm_up/state", indexes=col.index_columns(cycles[:1], 0.001),
                     columns=rr.StateChange.columns(state=["x"]))
    rec.send_columns("warm_up/events", indexes=col.index_columns(cycles[:1], 0.001),
                     columns=rr.TextLog.columns(text=["x"], level=["INFO"]))
    rec.flush(timeout_sec=5.0)
    rec.disconnect()


class RunTelemetry:
    """Sends one law's run to a rerun recording stream from a background thread.

    Args:
        rec: the recording stream (its sink chosen by :mod:`hilbridge.telemetry.options`).
        law: the law's name, the first element of every entity path.
        cfg: the run's config (period, joints, bus budget).
        link: the DriveLink; a ``BusLink`` (with ``master``) adds the bus and drive panels.
        robot3d: the arm to animate (None: no 3D view).
        flush_s: how often the thread sends what came (s).
    """

    def __init__(self, rec: rr.RecordingStream, law: str, cfg: Any, link: Any, *, robot3d: Robot3D | None = None,
                 flush_s: float = 0.1):
        self.rec = rec
        self.law = law
        self.period_s = float(cfg.control.period_s)
        self.joint_names: tuple[str, ...] = tuple(j.name for j in cfg.robot.joints)
        self.node_ids: tuple[int, ...] = tuple(cfg.node_ids)
        self.master = getattr(link, "master", None)
        self.robot3d = robot3d
        self.flush_s = flush_s
        self.adaptive = law == "adaptive"  # the other laws keep p_hat at zero: no adaptation panel
        self.sent = 0  # rows sent so far
        self.failed: str | None = None
        self.thread_cpu_s = 0.0  # CPU time of the telemetry thread (s), once it has ended
        self._run: Any = None
        self._params: tuple[str, ...] = ()
        self._p_true: np.ndarray | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._states: dict[int, str | None] = {}
        self._nmt: dict[int, int] = {}
        self._emcy_seen = 0
        self._events: list[tuple[str, str]] = []  # (level, text) from the network's threads
        self._events_lock = threading.Lock()
        self._bus_prev: tuple[float, int, int] | None = None
        rate_hz = 1.0 / self.period_s
        self._budget = busload.budget_for_layout(cfg.pdo_layout(), rate_hz, cfg.bus.bitrate_bit_per_s)
        self._frames_per_cycle = len(self._budget.rows)
        self._limit_percent = float(cfg.bus.pdo.load_limit_percent)
        self._bitrate = float(cfg.bus.bitrate_bit_per_s)
        if self.master is not None:
            for n in self.node_ids:  # SDO aborts, both directions (the client's own are recorded as sent)
                self.master.network.subscribe(FunctionCode.SDO_TX + n, self._on_sdo)

    # --- called by the run (control thread) ---------------------------------------------------
    def start(self, run: Any, robot: Any) -> None:
        """Before the first cycle: the static parts, then the thread. Never raises."""
        try:
            self._run = run
            self._params = tuple(robot.unknown_names)
            self._p_true = np.asarray(robot.p_true_unknown, dtype=float)
            col.log_series_names(self.rec, self.law, self.joint_names, self._params if self.adaptive else (),
                                 bus=self.master is not None)
            if self.robot3d is not None:
                self.robot3d.log_static(self.rec)
            self._bus_prev = self._bus_now()
        except Exception as err:  # noqa: BLE001 - telemetry never stops a run
            self._fail(err)
            return
        self._thread = threading.Thread(target=self._loop, name=f"telemetry-{self.law}", daemon=True)
        self._thread.start()

    #: rows of the kept step infos copied at a time (StepRows.fill is Python per row: a few µs each)
    FILL_ROWS = 32

    #: the longest the end of a run waits for the thread's last flush (s): a viewer that stopped
    #: reading must not hold the command up (the thread is a daemon)
    STOP_TIMEOUT_S = 30.0

    def stop(self, run: Any) -> None:
        """After the last cycle (or a failure): the thread sends the last rows and ends. Never raises."""
        self._run = run
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.STOP_TIMEOUT_S)
            if self._thread.is_alive() and self.failed is None:
                self.failed = "the viewer did not take the last rows in time"
                say(f"{self.law}: telemetry: {self.failed} ({self.sent} of {int(run.rows)} cycles sent)")

    def close(self, note: str | None = None) -> None:
        """After the master's shutdown: the last events (``note``: the shutdown report), then
        flush the stream (at most 10 s: a viewer that went away does not hold the command up)."""
        if self.master is not None:
            for n in self.node_ids:
                self.master.network.unsubscribe(FunctionCode.SDO_TX + n, self._on_sdo)
        if self.failed is None:
            try:
                if note:
                    self._event("INFO", note)
                self._send_events(np.array([max(self.sent - 1, 0)]))
                self.rec.flush(timeout_sec=10.0)
            except Exception as err:  # noqa: BLE001
                self._fail(err)

    # --- the thread ---------------------------------------------------------------------------
    def _loop(self) -> None:
        background_thread_settings(holds_interpreter=True)  # never at the cycle thread's priority, on its CPU
        cpu0 = time.thread_time()
        try:
            while not self._stop.wait(self.flush_s):
                if not self._flush_once():
                    return
            self._flush_once()
        finally:
            self.thread_cpu_s = time.thread_time() - cpu0

    def _flush_once(self) -> bool:
        if self.failed is not None:
            return False
        try:
            self._send_rows()
            return True
        except Exception as err:  # noqa: BLE001 - telemetry never stops a run
            self._fail(err)
            return False

    def _fail(self, err: BaseException) -> None:
        if self.failed is None:
            self.failed = f"{type(err).__name__}: {err}"
            say(f"{self.law}: telemetry off: {self.failed}")

    def _send_rows(self) -> None:
        run = self._run
        a, b = self.sent, min(int(run.rows), len(run.q))
        if b <= a:
            return
        cycles = np.arange(a, b, dtype=np.int64)
        block = col.Block(cycles, self.period_s)
        rows = slice(a, b)
        meas = run.measured
        signals = {"q": run.q[rows], "q_d": run.q_d[rows], "s": run.s[rows], "tau": run.tau[rows],
                   "tau_m": run.tau_m[rows]}
        if "motor_position_rad" in meas:
            signals["theta"] = meas["motor_position_rad"][rows]
        if "joint_torque_rate_nm_per_s" in meas:
            signals["tau_dot"] = meas["joint_torque_rate_nm_per_s"][rows]
        srows = run.step_rows
        adapting = None
        if srows is not None:
            for c in range(a, b, self.FILL_ROWS):  # in slices: the lock let go between them
                srows.fill(c, min(c + self.FILL_ROWS, b))
                _yield()
            signals.update(e=srows.q_error[rows], v_est=srows.v_est[rows], tau_d=srows.tau_d[rows],
                           torque=srows.torque_clamped[rows], desired=srows.desired_clamped[rows])
            adapting = srows.adapting[rows]
        col.add_joints(block, self.law, self.joint_names, signals, between=_yield)
        if self.adaptive:
            col.add_adaptation(block, self.law, self._params, run.p_hat[rows], self._p_true, adapting)
        timing = self.master.cycle.timing if self.master is not None else None
        if timing is not None and timing.n >= b:  # the master writes a cycle's timing row before the run's row
            law = self.law
            block.scalars(ent.bus(law, "sync_late_us"), timing.sync_late_s[rows] * 1e6)
            block.scalars(ent.bus(law, "tpdo_arrival_us"),
                          np.stack([timing.tpdo_after_sync_s[rows], timing.rpdo_after_sync_s[rows]], axis=1) * 1e6)
        _yield()
        block.send(self.rec)
        _yield()
        if "statusword" in meas:
            col.send_drive_states(self.rec, self.law, self.node_ids, cycles, self.period_s, meas["statusword"][rows],
                                  self._states)
        if self.robot3d is not None:
            self.robot3d.send_block(self.rec, cycles, self.period_s, run.q[rows], signals.get("theta"))
            _yield()
        self.sent = b
        self._send_bus(int(cycles[-1]))

    # --- the bus panel --------------------------------------------------------------------------
    def _bus_now(self) -> tuple[float, int, int]:
        if self.master is None:
            return (time.perf_counter(), 0, 0)
        n = self.master.network.counters
        return (time.perf_counter(), int(n.sent + n.received), int(self.master.cycle.counters.cycles))

    def _send_bus(self, cycle: int) -> None:
        """One row at ``cycle`` per flush: frames/s and the load since the last flush, the misses so far."""
        master = self.master
        if master is None:
            return
        law, block = self.law, col.Block(np.array([cycle]), self.period_s)
        now = self._bus_now()
        prev, self._bus_prev = self._bus_prev, now
        if prev is not None and now[0] > prev[0]:
            dt, frames, n_cycles = now[0] - prev[0], now[1] - prev[1], now[2] - prev[2]
            # bits: the layout's worst case for the cyclic frames, a full 8-byte frame for any other
            other = max(frames - n_cycles * self._frames_per_cycle, 0)
            bits = n_cycles * self._budget.bits_per_cycle + other * busload.classic_frame_bits(8)
            block.scalars(ent.bus(law, "frames_per_s"), np.array([frames / dt]))
            block.scalars(ent.bus(law, "load_percent"), np.array([[100.0 * bits / (dt * self._bitrate),
                                                                   100.0 * self._budget.load, self._limit_percent]]))
        c = master.cycle.counters
        block.scalars(ent.bus(law, "misses"), np.array(
            [[c.missing_tpdos, c.late_tpdos, c.late_syncs, c.skipped_ticks, c.stale_cycles]], dtype=float))
        block.send(self.rec)
        self._send_nmt(np.array([cycle]))
        self._send_events(np.array([cycle]))

    def _send_nmt(self, at: np.ndarray) -> None:
        assert self.master is not None
        for n in self.node_ids:
            seen = self.master.nmt.last_seen(n)
            if seen is None or self._nmt.get(n) == int(seen.state):
                continue
            self._nmt[n] = int(seen.state)
            self.rec.send_columns(ent.drive(self.law, n, "nmt"), indexes=col.index_columns(at, self.period_s),
                                  columns=rr.StateChange.columns(state=[col.nmt_name(int(seen.state))]))

    # --- events: EMCY (the master's history), SDO aborts (seen here), notes -----------------------
    def _on_sdo(self, frame: Frame, _stamp: float) -> None:
        # the network's thread (or the cycle's poll): decode only aborts, keep the text for the thread
        if not frame.data or frame.data[0] != 0x80:
            return
        try:
            msg = codec.decode_sdo(frame)
        except Exception:  # noqa: BLE001 - a malformed frame is the SDO client's to report
            return
        self._event("ERROR", f"node {msg.node_id}: SDO abort 0x{msg.index:04X}:{msg.sub:02X} "
                             f"0x{msg.abort_code:08X} ({describe(msg.abort_code)})")

    def _event(self, level: str, text: str) -> None:
        with self._events_lock:
            self._events.append((level, text))

    def _send_events(self, at: np.ndarray) -> None:
        if self.master is not None:
            history = self.master.emcy.history
            for rec in history[self._emcy_seen:]:
                self._event("WARN" if rec.emcy.code == 0 else "ERROR", rec.describe())
            self._emcy_seen = len(history)
        with self._events_lock:
            events, self._events = self._events, []
        for level, text in events:
            self.rec.send_columns(ent.events(self.law), indexes=col.index_columns(at, self.period_s),
                                  columns=rr.TextLog.columns(text=[text], level=[level]))


__all__ = ["RunTelemetry", "say", "warm_up"]
