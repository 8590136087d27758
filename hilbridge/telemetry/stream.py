"""Live telemetry of one run, the control process's side: shared rows, a monitor, the sender process.

The control loop (:func:`hilbridge.experiment.runner.run_law`) records every cycle into rows
allocated before the first cycle. With a telemetry those rows live in shared memory
(:class:`~hilbridge.telemetry.shared.SharedRows`: the run's own arrays rebound there, the step's
signals copied by ``put``, a row counter), and a separate process, the sender
(:mod:`hilbridge.telemetry.sender`, spawned before the drives are brought up, niced, off the
control CPU), reads the new rows every ``flush_s`` (100 ms) and does all the rerun work: the
Arrow batches, ``send_columns``, the 3D view, the file or the viewer. The control thread never
calls rerun, never waits for the sender, and no longer shares its interpreter lock with the
flushes (0.1-0.6 ms each: a thread of the control process holding the lock that long delayed
cycles, docs/telemetry.md).

What stays in the control process is :class:`RunTelemetry`'s round, every ``flush_s``: it copies
the master's timing rows into the shared block and sends the master's counters (frames, misses,
the drives' NMT states), the EMCY and SDO-abort events as small messages on the sender's stdin,
never blocking (a full pipe: the counters wait for the next round). The loop runs it itself
(:meth:`RunTelemetry.tick`, once a cycle after its command; in real time only in a cycle with
:data:`RunTelemetry.ROUND_MIN_S` left before the next tick). It was a thread of its own: the
cycle thread then waited for the interpreter lock whenever the round held it, at any instant of
the cycle, also right before a tick (the real-time run with telemetry missed several times as
many cycles as without, docs/telemetry.md).

A failure of the sender (a viewer gone, a full disk, the process killed) turns the telemetry off
with one line on stderr; the run goes on. A failure of the run (an exception, Ctrl-C, the
control process killed) leaves the sender to send every row the loop wrote, then end: the
recording is complete up to the failure.
"""

from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from typing import Any

from hilbridge.protocol import codec
from hilbridge.protocol.constants import FunctionCode, describe
from hilbridge.protocol.frames import Frame

from .shared import ROWS, TIMING_ROWS, SharedRows, encode, send_nowait


def say(text: str) -> None:
    print(f"[hilbridge] {text}", file=sys.stderr, flush=True)


class SenderProcess:
    """The sender process of one law: started now (its imports and sink get ready while the
    drives are brought up), told what to send on its stdin, heard on its stdout.

    Args:
        spec: the :class:`~hilbridge.telemetry.options.TelemetrySpec` (the sink).
        law: the law's name; cfg: the run's config (pickled to the sender).
        flush_s: how often it sends what came (s).
    """

    def __init__(self, spec: Any, law: str, cfg: Any, *, flush_s: float):
        self.law = law
        self.proc = subprocess.Popen([sys.executable, "-m", "hilbridge.telemetry.sender"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, close_fds=True)
        assert self.proc.stdin is not None and self.proc.stdout is not None
        init = {"spec": spec, "law": law, "cfg": cfg, "flush_s": flush_s, "ppid": os.getpid()}
        self.proc.stdin.write(encode(init))  # before the pipe goes non-blocking: it may be larger than one write
        self.proc.stdin.flush()
        self._in = self.proc.stdin.fileno()
        self._out = self.proc.stdout.fileno()
        os.set_blocking(self._in, False)
        os.set_blocking(self._out, False)
        self._buf = b""
        self.ready = False
        self.failed: str | None = None  # what the sender said went wrong
        self.done: tuple[int, float] | None = None  # (rows sent, its CPU time s) when it ended normally

    @property
    def pid(self) -> int:
        return self.proc.pid

    def send(self, msg: object) -> bool:
        """A message, or False (the pipe full, or the sender gone): never waits."""
        if self.proc.stdin is None or self.proc.stdin.closed:
            return False
        return send_nowait(self._in, msg)

    def poll(self) -> None:
        """Read what the sender said (its stdout lines) without waiting."""
        if self.proc.stdout is None or self.proc.stdout.closed:
            return
        while True:
            try:
                chunk = os.read(self._out, 4096)
            except BlockingIOError:
                break
            except OSError:
                chunk = b""
            if not chunk:
                break
            self._buf += chunk
        *lines, self._buf = self._buf.split(b"\n")
        for raw in lines:
            line = raw.decode(errors="replace")
            if line == "ready":
                self.ready = True
            elif line.startswith("failed "):
                self.failed = line[len("failed "):]
            elif line.startswith("done "):
                sent, cpu = line.split()[1:3]
                self.done = (int(sent), float(cpu))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_ready(self, timeout_s: float) -> bool:
        """Until the sender is ready, has failed or ended, or ``timeout_s`` (s) passed."""
        end = time.monotonic() + timeout_s
        while True:
            self.poll()
            if self.ready or self.failed is not None or not self.alive():
                return self.ready
            left = end - time.monotonic()
            if left <= 0:
                return False
            select.select([self._out], [], [], min(left, 0.1))

    def finish(self, timeout_s: float) -> bool:
        """Tell the sender the run is over (a ``finish`` and the end of its stdin), wait until it
        has sent the rest and ended (at most ``timeout_s``); False: it has not ended (it is left
        to :meth:`kill`)."""
        self.send(("finish",))
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except OSError:  # the sender gone: what it did not read is lost with it
                pass
        end = time.monotonic() + timeout_s
        while self.alive() and time.monotonic() < end:
            self.poll()
            select.select([self._out], [], [], 0.05)
        self.poll()
        return not self.alive()

    def kill(self) -> None:
        if self.alive():
            try:
                os.kill(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


class RunTelemetry:
    """One law's run: the shared rows, the monitor thread, the sender process.

    Args:
        sender: the law's :class:`SenderProcess` (started before the drives were brought up).
        law: the law's name, the first element of every entity path.
        cfg: the run's config (period, joints, nodes).
        link: the DriveLink; a ``BusLink`` (with ``master``) adds the bus and drive panels.
        flush_s: how often the monitor samples the master and the sender sends (s).
    """

    #: the longest the end of a run waits for the sender's last rows (s): a viewer that stopped
    #: reading must not hold the command up (the sender is then killed)
    STOP_TIMEOUT_S = 30.0
    #: the longest the first cycle waits for the sender's imports and sink (s); past it the run
    #: starts anyway (the sender reads from row 0 whenever it comes)
    READY_TIMEOUT_S = 30.0

    def __init__(self, sender: SenderProcess, law: str, cfg: Any, link: Any, *, flush_s: float = 0.1):
        self.sender = sender
        self.law = law
        self.node_ids: tuple[int, ...] = tuple(cfg.node_ids)
        self.master = getattr(link, "master", None)
        self.flush_s = flush_s
        self.shared: SharedRows | None = None
        self.failed: str | None = None
        self.sent = 0  # rows the sender sent (known once it has ended)
        self.sender_cpu_s = 0.0  # the sender process's CPU time (s), once it has ended
        self._rows_total = 0
        self._next_round_s = math.inf  # perf_counter time of the next round (tick); set by start
        self._lock = threading.Lock()  # the round: the loop's tick, or the end of the run
        self._events: deque[tuple[str, str]] = deque()  # (level, text) not yet handed to the sender
        self._events_lock = threading.Lock()
        self._emcy_seen = 0
        self._timing_copied = 0
        if self.master is not None:
            for n in self.node_ids:  # SDO aborts, both directions (the client's own are recorded as sent)
                self.master.network.subscribe(FunctionCode.SDO_TX + n, self._on_sdo)

    # --- called by the run (control thread) ---------------------------------------------------
    def rows(self, rec: Any, robot: Any) -> SharedRows | None:
        """Before the first cycle: the run's rows into shared memory, the sender told where. The
        loop calls ``put(k, info)`` on what this returns; None: telemetry off (said). Never raises."""
        if self.failed is not None:
            return None
        try:
            if not self.sender.wait_ready(self.READY_TIMEOUT_S):
                self._check_sender()
                if self.failed is not None:
                    return None
            names = list(robot.unknown_names)
            self.shared = SharedRows(rec, len(names))
            layout = self.shared.layout
            p_true = [float(v) for v in robot.p_true_unknown]
            if not self.sender.send(("attach", self.shared.name, (layout.n_cycles, layout.n_joints, layout.n_params),
                                     names, p_true, self.master is not None)):
                raise RuntimeError("the sender took no message")
            return self.shared
        except Exception as err:  # noqa: BLE001 - telemetry never stops a run
            self._fail(f"{type(err).__name__}: {err}")
            return None

    def start(self, run: Any, robot: Any) -> None:
        """Before the first cycle: the first round (the first bus row's differences start there).
        Never raises."""
        if self.shared is None or self.failed is not None:
            return
        self._safe_round()
        self._next_round_s = time.perf_counter() + self.flush_s

    #: real time: a round (tens of µs, more on a loaded machine) only in a cycle that has at least
    #: this long left before the next tick; otherwise it waits for the next cycle (s)
    ROUND_MIN_S = 300e-6

    def tick(self) -> None:
        """Once a cycle, after the command: every ``flush_s`` the round (the master's timing rows
        and counters, the events) on the loop's own thread. Never raises."""
        now = time.perf_counter()
        if now < self._next_round_s:
            return
        cycle = self.master.cycle if self.master is not None else None
        due = cycle.next_tick_s() if cycle is not None else None
        if due is not None and due - now < self.ROUND_MIN_S:
            return  # too close to the next tick: a later cycle
        self._next_round_s = now + self.flush_s
        self._safe_round()

    def _safe_round(self) -> None:
        try:
            self._round()
        except Exception as err:  # noqa: BLE001 - telemetry never stops a run
            self._fail(f"{type(err).__name__}: {err}")

    def stop(self, run: Any) -> None:
        """After the last cycle (or a failure): the final row count, the last round, the run's
        arrays private again. Never raises."""
        self._next_round_s = math.inf
        shared = self.shared
        if shared is None:
            return
        try:
            self._rows_total = int(run.rows)
            shared.publish(self._rows_total)
            self._round()
        except Exception as err:  # noqa: BLE001
            self._fail(f"{type(err).__name__}: {err}")
        finally:
            shared.release_run()

    def close(self, note: str | None = None) -> None:
        """After the master's shutdown: the last events (``note``: the shutdown report), then the
        sender sends the rest and ends (at most :data:`STOP_TIMEOUT_S`). Never raises."""
        if self.master is not None:
            for n in self.node_ids:
                self.master.network.unsubscribe(FunctionCode.SDO_TX + n, self._on_sdo)
        try:
            if note and self.failed is None:
                self._event("INFO", note)
                self._send_events()
            ended = self.sender.finish(self.STOP_TIMEOUT_S)
            if not ended and self.failed is None:
                self._fail(f"the viewer did not take the last rows in time (the sender had not ended "
                           f"{self.STOP_TIMEOUT_S:g} s after the run; {self._rows_total} cycles)")
            self._check_sender()
            if self.sender.done is not None:
                self.sent, self.sender_cpu_s = self.sender.done
        except Exception as err:  # noqa: BLE001
            self._fail(f"{type(err).__name__}: {err}")
        finally:
            self.sender.kill()
            if self.shared is not None:
                self.shared.close()

    # --- the round ----------------------------------------------------------------------------
    def _round(self) -> None:
        """What the sender cannot read itself: the master's timing rows (into the block), its
        counters and the events (messages)."""
        with self._lock:
            self._check_sender()
            if self.failed is not None or self.shared is None:
                return
            master = self.master
            if master is None:
                return
            shared = self.shared
            rows = int(shared.header[ROWS])
            timing = master.cycle.timing
            if timing is not None:
                a, b = self._timing_copied, min(int(timing.n), rows, shared.layout.n_cycles)
                if b > a:
                    x = shared.arrays
                    x["sync_late"][a:b] = timing.sync_late_s[a:b]
                    x["tpdo_after_sync"][a:b] = timing.tpdo_after_sync_s[a:b]
                    x["rpdo_after_sync"][a:b] = timing.rpdo_after_sync_s[a:b]
                    shared.header[TIMING_ROWS] = b
                    self._timing_copied = b
            n, c = master.network.counters, master.cycle.counters
            nmt = {}
            for node in self.node_ids:
                seen = master.nmt.last_seen(node)
                nmt[node] = None if seen is None else int(seen.state)
            self.sender.send(("bus", time.perf_counter(), int(n.sent + n.received), int(c.cycles),
                              (c.missing_tpdos, c.late_tpdos, c.late_syncs, c.skipped_ticks, c.stale_cycles), nmt, rows))
            history = master.emcy.history
            for record in history[self._emcy_seen:]:
                self._event("WARN" if record.emcy.code == 0 else "ERROR", record.describe())
            self._emcy_seen = len(history)
            self._send_events()

    def _send_events(self) -> None:
        rows = int(self.shared.header[ROWS]) if self.shared is not None and self.shared.header is not None else 0
        with self._events_lock:
            while self._events:
                level, text = self._events[0]
                if not self.sender.send(("event", level, text[:2000], rows)):
                    break  # the pipe is full: the next round
                self._events.popleft()

    def _check_sender(self) -> None:
        """Say once when the sender failed or ended before its time."""
        if self.failed is not None:
            return
        self.sender.poll()
        if self.sender.failed is not None:
            self._fail(self.sender.failed)
        elif not self.sender.alive() and self.sender.done is None:
            self.sender.poll()
            if self.sender.failed is not None:
                self._fail(self.sender.failed)
            elif self.sender.done is None:
                self._fail(f"the sender process {self.sender.pid} ended (exit status {self.sender.proc.returncode})")

    def _fail(self, text: str) -> None:
        if self.failed is None:
            self.failed = text
            say(f"{self.law}: telemetry off: {text}")

    # --- events: SDO aborts (seen here), notes ------------------------------------------------
    def _on_sdo(self, frame: Frame, _stamp: float) -> None:
        # the network's thread (or the cycle's poll): decode only aborts, keep the text for the monitor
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


__all__ = ["RunTelemetry", "SenderProcess", "say"]
