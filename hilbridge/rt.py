"""Real-time means of a Python process, shared by the master (``hilbridge``) and ``firmware-sim``.

- :func:`setup_process`: opt-in SCHED_FIFO priority (``os.sched_setscheduler``), CPU affinity
  (``os.sched_setaffinity``), ``mlockall`` (libc through ctypes) and a 1 ns timer slack
  (``prctl(PR_SET_TIMERSLACK)``); each one that the machine does not permit degrades to a
  one-line warning, never an error. Call it before any thread starts: threads inherit the
  policy, the affinity and the slack of the thread that creates them.
- :func:`wait_until`: sleep, then spin on the clock to a due time. A sleep alone wakes 50-100 µs
  late here (timer slack, scheduler); the spin costs ``spin_s`` of CPU per tick and takes the
  wake-up to within a few µs whenever the scheduler lets the thread run.
- :func:`add_realtime_arguments` / :func:`settings_from_args`: the same three options on every
  command line that runs a cyclic phase (``hilbridge run|demo``, ``firmware-sim``).
- :func:`measure_floor`: the floor of a run, a bare loop that only waits for each tick the same
  way (gc frozen), measured in the same process with the same settings just before the run: what
  the machine itself forces, against which the master's misses and lateness are compared.

Pure Python and the standard library (and numpy for the preallocated arrays): this module is in
the shared core, which the emulated drives may import.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import gc
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: spin before each tick (s): covers the sleep's usual wake-up latency on this machine
DEFAULT_SPIN_S = 0.0002

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK = 29


@dataclass(frozen=True)
class RtSettings:
    """What :func:`setup_process` applies (all opt-in but the timer slack).

    Attributes:
        rt_priority: SCHED_FIFO priority 1..99 (None: keep SCHED_OTHER).
        cpu: the one CPU this process runs on (None: any).
        lock_memory: ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in the cyclic phase.
        timer_slack_ns: the timer slack of the process (Linux default 50 µs; None: keep).
    """

    rt_priority: int | None = None
    cpu: int | None = None
    lock_memory: bool = False
    timer_slack_ns: int | None = 1


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None


def setup_process(settings: RtSettings, *, who: str, warn: Callable[[str], None] | None = None) -> tuple[str, ...]:
    """Apply ``settings`` to the calling thread (and so to every thread it starts later).

    Returns what was applied, one short phrase each (for the run's summary). What is not
    permitted (no CAP_SYS_NICE, no CAP_IPC_LOCK, no such CPU, not Linux) is skipped with one
    line through ``warn`` (default: stderr, prefixed with ``who``).
    """
    def say(text: str) -> None:
        (warn or (lambda t: print(t, file=sys.stderr, flush=True)))(f"[{who}] warning: {text}")

    done: list[str] = []
    if settings.cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.cpu})
            done.append(f"cpu {settings.cpu}")
        except (OSError, AttributeError, ValueError) as err:
            say(f"--cpu {settings.cpu} not applied ({err}); running on any CPU")
    if settings.rt_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.rt_priority))
            done.append(f"SCHED_FIFO {settings.rt_priority}")
        except (OSError, AttributeError, ValueError) as err:
            say(f"--rt-priority {settings.rt_priority} not applied ({err}); running as SCHED_OTHER")
    libc = _libc() if settings.lock_memory or settings.timer_slack_ns is not None else None
    if settings.lock_memory:
        if libc is None or libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            errno = ctypes.get_errno()
            say(f"mlockall not applied ({os.strerror(errno) if errno else 'no libc'}); pages may fault")
        else:
            done.append("mlockall")
    if settings.timer_slack_ns is not None and libc is not None and sys.platform.startswith("linux"):
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(settings.timer_slack_ns), 0, 0, 0) == 0:
            done.append(f"timer slack {settings.timer_slack_ns} ns")
    return tuple(done)


def wait_until(due_s: float, spin_s: float = DEFAULT_SPIN_S, *, clock: Callable[[], float] = time.perf_counter,
               sleep: Callable[[float], None] = time.sleep) -> float:
    """Sleep until ``spin_s`` before ``due_s`` (``clock`` time), then spin to it; returns the
    clock at wake-up (>= ``due_s``)."""
    now = clock()
    left = due_s - spin_s - now
    if left > 0:
        sleep(left)
        now = clock()
    while now < due_s:
        now = clock()
    return now


@dataclass(frozen=True)
class FloorResult:
    """The floor: how late a bare loop wakes for each tick (s arrays; figures in µs in ``summary``)."""

    period_s: float
    late_s: np.ndarray

    @property
    def ticks(self) -> int:
        return len(self.late_s)

    @property
    def late_ticks(self) -> int:
        """Ticks woken more than half a period late (a cycle that would be late or missed)."""
        return int(np.count_nonzero(self.late_s > 0.5 * self.period_s))

    def summary(self) -> dict:
        us = self.late_s * 1e6
        return {"ticks": self.ticks, "duration_s": round(self.ticks * self.period_s, 3),
                "late_ticks": self.late_ticks, "late_fraction": self.late_ticks / max(self.ticks, 1),
                "late_us_p50": float(np.percentile(us, 50)), "late_us_p99": float(np.percentile(us, 99)),
                "late_us_max": float(us.max())}


def measure_floor(period_s: float, duration_s: float, *, spin_s: float = DEFAULT_SPIN_S,
                  clock: Callable[[], float] = time.perf_counter,
                  sleep: Callable[[float], None] = time.sleep) -> FloorResult:
    """Wait for every tick of ``period_s`` for ``duration_s`` and record how late each wake-up is.

    The loop catches up (every tick is waited for, a late one at once): after a stall of d
    seconds about d / period_s ticks are late, as many cycles as a real-time loop loses there.
    The garbage collector is frozen around it, as in the cyclic phase of a run.
    """
    n = max(1, int(round(duration_s / period_s)))
    late = np.zeros(n)  # zeros, not empty: the pages are touched before the loop
    gc.collect()
    gc.freeze()
    try:
        t0 = clock() + period_s
        for k in range(n):
            due = t0 + k * period_s
            late[k] = wait_until(due, spin_s, clock=clock, sleep=sleep) - due
    finally:
        gc.unfreeze()
    return FloorResult(period_s, late)


def _priority(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 99:
        raise argparse.ArgumentTypeError(f"SCHED_FIFO priorities are 1..99, got {value}")
    return value


def add_realtime_arguments(p: argparse.ArgumentParser) -> None:
    """--rt-priority, --cpu, --mlockall on a command line (``hilbridge run|demo``, ``firmware-sim``);
    :func:`settings_from_args` reads them back."""
    p.add_argument("--rt-priority", type=_priority, metavar="N",
                   help="run this process SCHED_FIFO at priority N (1..99; opt-in, needs CAP_SYS_NICE: a "
                        "warning where not permitted)")
    p.add_argument("--cpu", type=int, metavar="N",
                   help="run this process on CPU N only (give firmware-sim the other one; a warning where not "
                        "permitted)")
    p.add_argument("--mlockall", action="store_true",
                   help="lock this process's memory (mlockall): no page faults in the cyclic phase (a warning "
                        "where not permitted)")


def settings_from_args(args: argparse.Namespace) -> RtSettings:
    """The :class:`RtSettings` of the options of :func:`add_realtime_arguments`."""
    return RtSettings(rt_priority=args.rt_priority, cpu=args.cpu, lock_memory=args.mlockall)


__all__ = ["DEFAULT_SPIN_S", "FloorResult", "RtSettings", "add_realtime_arguments", "measure_floor", "settings_from_args",
           "setup_process", "wait_until"]
