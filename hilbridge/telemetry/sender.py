"""The sender: the process that turns one run's shared rows into rerun, off the control process.

Started by :class:`hilbridge.telemetry.stream.RunTelemetry` (``python -m hilbridge.telemetry.sender``)
before the drives are brought up, so that its imports (rerun, pyarrow: a second or more of CPU on
a loaded machine) and its sink (the ``.rrd`` part, or the gRPC connection to a viewer) are ready
before the first cycle. It lowers itself first: SCHED_OTHER at nice :data:`NICE`, on every CPU
but those its parent (the control process) is pinned to (``--cpu``), so that it never takes the
control thread's CPU nor, as a thread of the control process did, its interpreter lock.

What it reads: the run's rows in shared memory (:mod:`.shared`, the row counter polled every
``flush_s``) and the messages on its stdin (length-prefixed pickles, :func:`.shared.read_message`):

- ``{"spec", "law", "cfg", "flush_s", "ppid"}`` first (what to send, where);
- ``("attach", name, (N, n, m), params, p_true, bus)``: the run's block (``bus``: the link has a
  master: the bus and drive panels); the static parts are sent then;
- ``("bus", t_s, frames, cycles, misses, nmt, rows)``: the master's counters (the monitor thread);
- ``("event", level, text, rows)``: EMCY, SDO aborts, notes;
- ``("finish",)``: the run is over: send what is left, flush, end.

It writes one line at a time on stdout: ``ready``, ``failed TEXT`` (then it ends: the control
side says once that the telemetry is off), ``done ROWS CPU_S`` (its CPU time from the attach on). When its stdin ends without a
``finish`` or its parent is gone (the control process killed), it sends every row the loop
wrote and ends the same way: the recording is complete up to the failure. SIGINT and SIGTERM
are ignored (a Ctrl-C reaches the whole process group): the control process tells it when to end.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from .shared import Layout, SharedReader, read_message

#: the sender's niceness: below the master's other threads and the emulated drives
NICE = 10


def lower_priority() -> None:
    """This process off the real-time policy, niced, and off the CPUs its parent is pinned to
    (where another is left). Called before any thread is started (threads inherit it)."""
    with contextlib.suppress(AttributeError, OSError, ValueError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, 0, max(os.getpriority(os.PRIO_PROCESS, 0), NICE))
    with contextlib.suppress(AttributeError, OSError, ValueError):
        every = set(range(os.cpu_count() or 1))
        parent = os.sched_getaffinity(os.getppid())
        others = every - parent if parent != every else every
        os.sched_setaffinity(0, others or every)


def say_line(text: str) -> None:
    sys.stdout.write(text.replace("\n", " ") + "\n")
    sys.stdout.flush()


class Sender:
    """One law's rows -> rerun (the work the control process's telemetry thread did before)."""

    def __init__(self, init: dict):
        import rerun as rr

        from hilbridge.protocol import busload

        from .robot3d import robot3d_for

        self.spec = init["spec"]
        self.law: str = init["law"]
        cfg = init["cfg"]
        self.flush_s = float(init["flush_s"])
        self.bus = False  # the link has a master (bus and drive panels): said by the attach
        self.ppid = int(init["ppid"])
        self.period_s = float(cfg.control.period_s)
        self.joint_names = tuple(j.name for j in cfg.robot.joints)
        self.node_ids = tuple(cfg.node_ids)
        self.adaptive = self.law == "adaptive"  # the other laws keep p_hat at zero: no adaptation panel
        rate_hz = 1.0 / self.period_s
        self._budget = busload.budget_for_layout(cfg.pdo_layout(), rate_hz, cfg.bus.bitrate_bit_per_s)
        self._frames_per_cycle = len(self._budget.rows)
        self._limit_percent = float(cfg.bus.pdo.load_limit_percent)
        self._bitrate = float(cfg.bus.bitrate_bit_per_s)
        self.rec = rr.RecordingStream(self.spec.application_id, recording_id=self.spec.recording_id,
                                      send_properties=False)
        if self.spec.mode == "save":
            from pathlib import Path

            self.rec.save(Path(self.spec.target) / f"{self.law}.rrd")
        else:
            self.rec.connect_grpc(self.spec.target)
        self.robot3d = robot3d_for(self.law, cfg)
        if self.robot3d is not None:
            # at once, not at the attach: a run that never gets to its cycles (a master killed in
            # bring-up) still leaves a recording that opens, with the robot in it
            self.robot3d.log_static(self.rec)
        self.reader: SharedReader | None = None
        self.cpu_at_attach_s: float | None = None  # the process's CPU time (s) when the run's rows came
        self.params: tuple[str, ...] = ()
        self.p_true: np.ndarray | None = None
        self.sent = 0
        self.timing_sent = 0
        self._states: dict[int, str | None] = {}
        self._nmt: dict[int, int] = {}
        self._bus_prev: tuple[float, int, int] | None = None

    # --- messages -------------------------------------------------------------------------------
    def attach(self, name: str, layout: tuple[int, int, int], params: list[str], p_true: list[float],
               bus: bool) -> None:
        from . import columns as col

        self.bus = bool(bus)
        self.cpu_at_attach_s = time.process_time()
        self.reader = SharedReader(name, Layout(*layout))
        self.params = tuple(params)
        self.p_true = np.asarray(p_true, dtype=float)
        col.log_series_names(self.rec, self.law, self.joint_names, self.params if self.adaptive else (), bus=self.bus)

    def handle(self, msg: Any) -> bool:
        """One message; False: the run is over (finish, or the end of the stream)."""
        if msg is None or msg[0] == "finish":
            return False
        kind = msg[0]
        if kind == "attach":
            self.attach(*msg[1:])
        elif kind == "bus":
            self.send_bus(*msg[1:])
        elif kind == "event":
            self.send_event(*msg[1:])
        return True

    # --- the rows -------------------------------------------------------------------------------
    def send_rows(self) -> None:
        """The rows the loop completed since the last call, every entity in one Arrow batch."""
        from . import columns as col
        from . import entities as ent

        r = self.reader
        if r is None:
            return
        a, b = self.sent, min(r.rows(), r.layout.n_cycles)
        if b > a:
            x = r.arrays
            rows = slice(a, b)
            cycles = np.arange(a, b, dtype=np.int64)
            block = col.Block(cycles, self.period_s)
            measured = r.measured()
            signals = {name: x[name][rows] for name in ("q", "q_d", "s", "tau", "tau_m", "e", "v_est", "tau_d")}
            signals.update(torque=x["torque_clamped"][rows], desired=x["desired_clamped"][rows])
            if measured & 1:
                signals["theta"] = x["theta"][rows]
            if measured & 2:
                signals["tau_dot"] = x["tau_dot"][rows]
            col.add_joints(block, self.law, self.joint_names, signals)
            if self.adaptive:
                col.add_adaptation(block, self.law, self.params, x["p_hat"][rows], self.p_true, x["adapting"][rows])
            block.send(self.rec)
            if measured & 4:
                col.send_drive_states(self.rec, self.law, self.node_ids, cycles, self.period_s,
                                      x["statusword"][rows], self._states)
            if self.robot3d is not None:
                self.robot3d.send_block(self.rec, cycles, self.period_s, x["q"][rows], signals.get("theta"))
            self.sent = b
        if self.bus:  # the master's timing rows, as far as the monitor has copied them
            ta, tb = self.timing_sent, min(r.timing_rows(), self.sent)
            if tb > ta:
                x = r.arrays
                block = col.Block(np.arange(ta, tb, dtype=np.int64), self.period_s)
                block.scalars(ent.bus(self.law, "sync_late_us"), x["sync_late"][ta:tb] * 1e6)
                block.scalars(ent.bus(self.law, "tpdo_arrival_us"),
                              np.stack([x["tpdo_after_sync"][ta:tb], x["rpdo_after_sync"][ta:tb]], axis=1) * 1e6)
                block.send(self.rec)
                self.timing_sent = tb

    # --- the bus panel and events ---------------------------------------------------------------
    def send_bus(self, t_s: float, frames: int, n_cycles: int, misses: tuple, nmt: dict, rows: int) -> None:
        """One row at the loop's cycle of the snapshot: frames/s and the load since the last
        snapshot, the misses so far; the drives' NMT states where they changed."""
        import rerun as rr

        from hilbridge.protocol import busload

        from . import columns as col
        from . import entities as ent

        law, cycle = self.law, max(int(rows) - 1, 0)
        block = col.Block(np.array([cycle]), self.period_s)
        prev, self._bus_prev = self._bus_prev, (t_s, frames, n_cycles)
        if prev is not None and t_s > prev[0]:
            dt, df, dc = t_s - prev[0], frames - prev[1], n_cycles - prev[2]
            # bits: the layout's worst case for the cyclic frames, a full 8-byte frame for any other
            other = max(df - dc * self._frames_per_cycle, 0)
            bits = dc * self._budget.bits_per_cycle + other * busload.classic_frame_bits(8)
            block.scalars(ent.bus(law, "frames_per_s"), np.array([df / dt]))
            block.scalars(ent.bus(law, "load_percent"), np.array([[100.0 * bits / (dt * self._bitrate),
                                                                   100.0 * self._budget.load, self._limit_percent]]))
        block.scalars(ent.bus(law, "misses"), np.array([misses], dtype=float))
        block.send(self.rec)
        at = col.index_columns(np.array([cycle]), self.period_s)
        for node, state in nmt.items():
            if state is None or self._nmt.get(node) == state:
                continue
            self._nmt[node] = state
            self.rec.send_columns(ent.drive(law, node, "nmt"), indexes=at,
                                  columns=rr.StateChange.columns(state=[col.nmt_name(int(state))]))

    def send_event(self, level: str, text: str, rows: int) -> None:
        import rerun as rr

        from . import columns as col
        from . import entities as ent

        at = col.index_columns(np.array([max(int(rows) - 1, 0)]), self.period_s)
        self.rec.send_columns(ent.events(self.law), indexes=at, columns=rr.TextLog.columns(text=[text], level=[level]))

    # --- the process ----------------------------------------------------------------------------
    def parent_gone(self) -> bool:
        return os.getppid() != self.ppid

    def run(self, inbox: "queue.Queue[Any]") -> None:
        """Until the run is over: every ``flush_s`` the messages that came, then the new rows;
        at the end everything the loop wrote, and the stream flushed."""
        going = True
        while going:
            try:
                msgs = [inbox.get(timeout=self.flush_s)]
            except queue.Empty:
                msgs = []
            while True:
                try:
                    msgs.append(inbox.get_nowait())
                except queue.Empty:
                    break
            for msg in msgs:
                if not self.handle(msg):
                    going = False
                    break
            if self.parent_gone():
                going = False
            self.send_rows()
        self.send_rows()  # what the loop wrote up to its end (or its failure)
        self.rec.flush(timeout_sec=10.0)


def _read_stdin(stream: Any, inbox: "queue.Queue[Any]") -> None:
    while True:
        try:
            msg = read_message(stream)
        except Exception:  # noqa: BLE001 - a broken stream ends the run's messages
            msg = None
        inbox.put(msg)
        if msg is None:
            return


def main() -> int:
    lower_priority()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    stdin = sys.stdin.buffer
    init = read_message(stdin)
    if not isinstance(init, dict):
        return 2  # the control side went away before it said what to send
    try:
        sender = Sender(init)
    except Exception as err:  # noqa: BLE001 - said by the control side, once
        say_line(f"failed {type(err).__name__}: {err}")
        return 0
    say_line("ready")
    inbox: queue.Queue[Any] = queue.Queue()
    threading.Thread(target=_read_stdin, args=(stdin, inbox), name="telemetry-inbox", daemon=True).start()
    try:
        sender.run(inbox)
    except Exception as err:  # noqa: BLE001 - a viewer gone, a full disk: said by the control side
        say_line(f"failed {type(err).__name__}: {err}")
        return 0
    # the CPU time of the run's part (from the attach on): its imports and sink are before the run
    since = sender.cpu_at_attach_s if sender.cpu_at_attach_s is not None else time.process_time()
    say_line(f"done {sender.sent} {time.process_time() - since:.6f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
