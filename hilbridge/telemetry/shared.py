"""The rows of one run in shared memory: written by the control loop, read by the sender process.

One block of ``multiprocessing.shared_memory`` per run, laid out by :class:`Layout` from the
run's cycles N, joints n and unknown parameters m (the same arithmetic on both sides): a header
of int64 counters, then per signal one array of N rows, each 64-byte aligned::

    header   [rows, timing_rows, measured, bound, ...]   int64
    q q_d s tau tau_m      (N, n)  float64     the run's own arrays (RunResult), rebound here
    p_hat                  (N, m)  float64
    e v_est tau_d          (N, n)  float64     the step's (StepInfo), copied by the loop
    torque_clamped desired_clamped (N, n) bool; adapting (N,) bool
    theta tau_dot          (N, n)  float64     RunResult.measured, rebound at the first row
    statusword             (N, n)  int64
    sync_late tpdo_after_sync rpdo_after_sync (N,) float64   the master's timing rows (monitor)

How the loop hands a cycle over (:class:`SharedRows`): the run's own arrays (``rec.q`` ...,
``rec.measured['motor_position_rad']`` ...) are views of this block from before the first
cycle on, so the stores the loop makes anyway are the hand-over; :meth:`SharedRows.put` adds
what only the step knows (five row stores and a flag) and the row counter, a few µs a cycle
(``telemetry_handover_us`` of hilbridge.benchmarks.telemetry). After the run
(:meth:`SharedRows.release_run`) the run's arrays are private copies again: the block lives only
as long as the sender reads it.

Ordering: the loop writes a row, then the counter (an aligned 8-byte store); a reader that sees
the counter sees the row (x86-64 keeps stores in order; the counter is never read before the
rows it covers are written). Only the loop writes the rows and ``rows``; only the monitor
thread writes the timing rows and ``timing_rows``.
"""

from __future__ import annotations

import errno
import math
import mmap
import os
import pickle
import select
import struct
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

#: header slots (int64)
ROWS, TIMING_ROWS, MEASURED, BOUND = 0, 1, 2, 3
HEADER_SLOTS = 8

#: the measured signals the telemetry shows, by their signal-table name, and their bit in MEASURED
MEASURED_SIGNALS = {"motor_position_rad": ("theta", 1), "joint_torque_rate_nm_per_s": ("tau_dot", 2),
                    "statusword": ("statusword", 4)}

#: the run's own arrays rebound into the block (RunResult attribute names)
RUN_ARRAYS = ("q", "s", "tau", "tau_m", "p_hat")


@dataclass(frozen=True)
class Layout:
    """Where each array of a run's block lives: N cycles, n joints, m unknown parameters."""

    n_cycles: int
    n_joints: int
    n_params: int

    def arrays(self) -> dict[str, tuple[tuple[int, ...], Any, Any]]:
        """name -> (shape, dtype, initial value), in block order."""
        N, n, m = self.n_cycles, self.n_joints, self.n_params
        f, b, i = np.float64, np.bool_, np.int64
        nan = math.nan
        return {"q": ((N, n), f, nan), "q_d": ((N, n), f, nan), "s": ((N, n), f, nan), "tau": ((N, n), f, nan),
                "tau_m": ((N, n), f, nan), "p_hat": ((N, m), f, nan),
                "e": ((N, n), f, nan), "v_est": ((N, n), f, nan), "tau_d": ((N, n), f, nan),
                "torque_clamped": ((N, n), b, False), "desired_clamped": ((N, n), b, False), "adapting": ((N,), b, False),
                "theta": ((N, n), f, nan), "tau_dot": ((N, n), f, nan), "statusword": ((N, n), i, -1),
                "sync_late": ((N,), f, nan), "tpdo_after_sync": ((N,), f, nan), "rpdo_after_sync": ((N,), f, nan)}

    def offsets(self) -> tuple[dict[str, int], int]:
        """(name -> byte offset, total bytes); the header at 0."""
        at = _align(HEADER_SLOTS * 8)
        out = {}
        for name, (shape, dtype, _) in self.arrays().items():
            out[name] = at
            at = _align(at + int(np.prod(shape)) * np.dtype(dtype).itemsize)
        return out, at

    def views(self, buf: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(header, arrays) as numpy views of ``buf`` (a shared-memory buffer or an mmap)."""
        offsets, _ = self.offsets()
        header = np.ndarray((HEADER_SLOTS,), dtype=np.int64, buffer=buf)
        arrays = {name: np.ndarray(shape, dtype=dtype, buffer=buf, offset=offsets[name])
                  for name, (shape, dtype, _) in self.arrays().items()}
        return header, arrays


def _align(n: int) -> int:
    return (n + 63) // 64 * 64


class SharedRows:
    """The control side's block of one run (create it before the first cycle: its pages are
    touched here, not in the cyclic phase).

    Args:
        rec: the run's :class:`~hilbridge.experiment.runner.RunResult`, its arrays allocated;
            its arrays ``q, s, tau, tau_m, p_hat`` are rebound to the block (their content copied),
            ``q_d`` copied once.
        n_params: the unknown parameters (columns of ``rec.p_hat``).
    """

    def __init__(self, rec: Any, n_params: int):
        n_cycles, n_joints = rec.q.shape
        self.layout = Layout(int(n_cycles), int(n_joints), int(n_params))
        _, size = self.layout.offsets()
        self.shm = shared_memory.SharedMemory(create=True, size=max(size, 1))
        self.name = self.shm.name
        self.header, self.arrays = self.layout.views(self.shm.buf)
        self.header[:] = 0
        for name, (_, _, value) in self.layout.arrays().items():
            self.arrays[name].fill(value)  # touches every page
        self.arrays["q_d"][:] = rec.q_d
        self.run: Any = rec  # the run whose arrays live here (None once released)
        for name in RUN_ARRAYS:
            shared = self.arrays[name]
            shared[:] = getattr(rec, name)
            setattr(rec, name, shared)
        # what put() stores into, bound once (attribute lookups cost in the loop)
        a = self.arrays
        self._e, self._v_est, self._tau_d = a["e"], a["v_est"], a["tau_d"]
        self._torque_clamped, self._desired_clamped = a["torque_clamped"], a["desired_clamped"]
        self._adapting = a["adapting"].data  # a scalar store into a memoryview: cheaper than numpy's
        self._rows = self.header.data
        self._bound = False

    # --- the loop ---------------------------------------------------------------------------------
    def put(self, k: int, info: Any) -> None:
        """Cycle ``k`` is complete: the step's own signals (``StepInfo``) into its row, then the
        row counter (rows ``[0, k]`` are complete). Called by the loop for each cycle the step ran."""
        if not self._bound:
            self.bind_measured()
        self._e[k] = info.q_error
        self._v_est[k] = info.v_est
        self._tau_d[k] = info.tau_d
        self._torque_clamped[k] = info.torque_clamped
        self._desired_clamped[k] = info.desired_clamped
        self._adapting[k] = bool(info.adapting)
        self._rows[ROWS] = k + 1

    def bind_measured(self) -> None:
        """The measured signals the telemetry shows into the block: ``rec.measured`` allocates them
        at the run's first sample (the link's layout decides which exist), so this runs at the
        first :meth:`put` (rows so far copied) and the loop's later stores land in the block."""
        measured = self.run.measured
        flags = 0
        for signal, (name, bit) in MEASURED_SIGNALS.items():
            private = measured.get(signal)
            if private is None or private.shape != self.arrays[name].shape:
                continue
            shared = self.arrays[name]
            shared[:] = private
            measured[signal] = shared
            flags |= bit
        self.header[MEASURED] = flags
        self.header[BOUND] = 1
        self._bound = True

    # --- after the loop --------------------------------------------------------------------------
    def publish(self, rows: int) -> None:
        """The run's final row count (after its last cycle, or a failure: stale cycles at the end
        are not put)."""
        if not self._bound:
            self.bind_measured()
        self.header[ROWS] = max(int(rows), int(self.header[ROWS]))

    def release_run(self) -> None:
        """The run's arrays private again (copies; a run cut short keeps its rows): the run's
        result outlives the block."""
        rec = self.run
        if rec is None:
            return
        for name in RUN_ARRAYS:
            setattr(rec, name, np.array(getattr(rec, name)))
        for signal in MEASURED_SIGNALS:
            arr = rec.measured.get(signal)
            if arr is not None:
                rec.measured[signal] = np.array(arr)
        self.run = None

    def close(self) -> None:
        """Unmap and remove the block (after the sender has ended)."""
        self.release_run()
        self.header = None  # type: ignore[assignment]
        self.arrays = {}
        self._e = self._v_est = self._tau_d = self._torque_clamped = self._desired_clamped = None  # type: ignore[assignment]
        self._adapting.release()
        self._rows.release()
        try:
            self.shm.close()
        except BufferError:  # a view still held somewhere: the mapping goes with it; the name goes now
            pass
        try:
            self.shm.unlink()
        except FileNotFoundError:
            pass


class SharedReader:
    """The sender's read-only view of a run's block (``/dev/shm/<name>``, mapped directly: an
    attached ``SharedMemory`` would register the block with this process's resource tracker,
    which removes it when this process ends, and warns)."""

    def __init__(self, name: str, layout: Layout):
        self.layout = layout
        _, size = layout.offsets()
        with open(f"/dev/shm/{name.lstrip('/')}", "rb") as f:
            self._map = mmap.mmap(f.fileno(), max(size, 1), prot=mmap.PROT_READ)
        self.header, self.arrays = layout.views(self._map)

    def rows(self) -> int:
        return int(self.header[ROWS])

    def timing_rows(self) -> int:
        return int(self.header[TIMING_ROWS])

    def measured(self) -> int:
        """The MEASURED flags (0 until the loop's first row)."""
        return int(self.header[MEASURED]) if int(self.header[BOUND]) else 0


# --- the messages between the two processes (the sender's stdin): length-prefixed pickles ---------
_LENGTH = struct.Struct(">I")
#: a write of at most this many bytes to a pipe is atomic (POSIX): it goes whole or not at all
ATOMIC_BYTES = getattr(select, "PIPE_BUF", 4096)


def encode(message: object) -> bytes:
    body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _LENGTH.pack(len(body)) + body


def send_nowait(fd: int, message: object) -> bool:
    """``message`` into the pipe ``fd`` (set non-blocking) whole, or not at all (False: the pipe
    is full, the reader is behind or stopped, or gone): the control process never waits for the
    sender. A message must fit :data:`ATOMIC_BYTES`."""
    data = encode(message)
    if len(data) > ATOMIC_BYTES:
        raise ValueError(f"telemetry message of {len(data)} bytes, more than the pipe's atomic {ATOMIC_BYTES}")
    try:
        return os.write(fd, data) == len(data)
    except BlockingIOError:
        return False
    except OSError as err:
        if err.errno in (errno.EPIPE, errno.EBADF):
            return False
        raise


def read_message(stream: Any) -> object | None:
    """The next message from a binary stream (None: end of stream)."""
    head = stream.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        return None
    (length,) = _LENGTH.unpack(head)
    body = stream.read(length)
    if len(body) < length:
        return None
    return pickle.loads(body)


__all__ = ["Layout", "SharedRows", "SharedReader", "MEASURED_SIGNALS", "ROWS", "TIMING_ROWS", "encode",
           "send_nowait", "read_message", "ATOMIC_BYTES"]
