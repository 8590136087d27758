"""Closed-loop runs of one control law against drives reached through a ``DriveLink``.

A DriveLink is whatever sits between the controller and the drives: the plant coupled directly
(``DirectLink``) or the CANopen master on a bus. Both have the same timing: the measurements of
cycle k are sampled at the start of period k, the command computed from them is applied from the
start of period k+1 (one period of delay, as over the bus where RPDO data is applied at the next
SYNC).
"""

from __future__ import annotations

import gc
import resource
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from hilbridge.config import HilConfig
from hilbridge.control import Desired, initial_state, make_params, missed, step
from hilbridge.trajectory import SumOfSines
from hilbridge.model.robot import RobotModel
from hilbridge.protocol import signal_table
from hilbridge.signals import DriveCommands, DriveMeasurements, measurement_values


class DriveLink(Protocol):
    """The controller's view of the drives for one cycle."""

    transport: str

    def sample(self) -> DriveMeasurements: ...

    def command(self, commands: DriveCommands) -> None: ...

    def stats(self) -> dict: ...


class DirectLink:
    """The plant coupled directly: ``sample`` senses, then the plant advances one period under the
    command of the previous cycle (zero-order hold)."""

    transport = "direct"

    def __init__(self, plant, period_s: float):
        self.plant = plant
        self.period_s = period_s
        self._pending = np.zeros(plant.n_joints)
        self.cycles = 0

    def sample(self) -> DriveMeasurements:
        meas = self.plant.sense()
        self.plant.advance(self._pending, self.period_s)
        self.cycles += 1
        return meas

    def command(self, commands: DriveCommands) -> None:
        self._pending = np.asarray(commands.motor_torque_nm, dtype=float).copy()

    def stats(self) -> dict:
        return {"frames": 0, "deadline_misses": 0}


@dataclass
class RunResult:
    """Signals of one run, one row per control cycle (arrays (N, n) unless noted)."""

    law: str
    period_s: float
    trajectory_period_s: float
    t: np.ndarray
    q_d: np.ndarray
    q: np.ndarray
    s: np.ndarray
    tau: np.ndarray
    tau_m: np.ndarray
    p_hat: np.ndarray  # (N, m)
    measured: dict[str, np.ndarray] = field(default_factory=dict)
    """Every drive -> master signal the link delivered, by its signal-table name ((N, n) each;
    NaN, or -1 for integer words, where a cycle was stale)."""
    torque_clamped: int = 0
    desired_clamped: int = 0
    adapting_cycles: int = 0
    stale_cycles: int = 0
    wall_time_s: float = 0.0
    link_stats: dict = field(default_factory=dict)
    rows: int = 0
    """Cycles recorded so far (rows ``[0, rows)`` are complete; a telemetry's monitor and sender
    read up to it, :mod:`hilbridge.telemetry.shared`)."""

    @property
    def cycles(self) -> int:
        return len(self.t)

    def cycles_per_period(self) -> int:
        return int(round(self.trajectory_period_s / self.period_s))

    def rms_s_per_period(self) -> list[list[float]]:
        """Per trajectory period, the per-joint RMS of s (rad/s)."""
        c = self.cycles_per_period()
        out = []
        for start in range(0, self.cycles - c + 1, c):
            seg = self.s[start:start + c]
            out.append(np.sqrt(np.nanmean(seg * seg, axis=0)).tolist())  # stale cycles are NaN
        return out

    def p_hat_per_period(self) -> list[list[float]]:
        """p_hat at the end of each trajectory period."""
        c = self.cycles_per_period()
        return [self.p_hat[end - 1].tolist() for end in range(c, self.cycles + 1, c)]


ProgressFn = Callable[[str, int, int], None]


def stderr_progress(label: str, done: int, total: int) -> None:
    """Progress line on stderr: one update per trajectory period."""
    print(f"[hilbridge] {label}: period {done}/{total}", file=sys.stderr, flush=True)



def interrupt_behind(err: BaseException) -> KeyboardInterrupt | None:
    """The interrupt (``KeyboardInterrupt``, or its child for SIGTERM) that ``err`` is or was caused
    by: a signal handler's exception raised while a compiled function (numba's dispatcher) runs
    comes out as ``SystemError(... returned a result with an exception set)`` caused by it."""
    e: BaseException | None = err
    for _ in range(8):  # a short chain: the interrupt and what it came out as
        if e is None:
            return None
        if isinstance(e, KeyboardInterrupt):
            return e
        e = e.__cause__ or e.__context__
    return None

def run_law(cfg: HilConfig, robot: RobotModel, law: str, link: DriveLink, traj: SumOfSines, *,
            periods: int, progress: ProgressFn | None = None) -> RunResult:
    """Run ``law`` for ``periods`` trajectory periods through ``link``; returns the recorded signals.

    The cyclic phase allocates nothing that lives on: the recorded arrays are allocated (and
    their pages touched) before the first cycle, a link with ``prepare(cycles)`` prepares itself
    then (the master: timing rows, its codecs, polling mode), a realtime link also gets the
    control step run once on a made-up sample (the step is pure: nothing of it is kept), and the
    garbage collector is frozen for the loop (``gc.freeze()``: the objects of the set-up are not
    scanned again; the loop's own objects die by reference count, so collections are rare and short).
    """
    params = make_params(cfg, robot, law)  # type: ignore[arg-type]
    state = initial_state(params)
    T = cfg.control.period_s
    per_period = int(round(traj.period_s / T))
    N = per_period * periods
    n, m = robot.n, len(params.unknown_columns)
    times = np.arange(N) * T
    q_d, v_d, a_d = traj.sample(times)
    # full(), not empty(): the pages are touched here, not in the cyclic phase
    rec = RunResult(law=law, period_s=T, trajectory_period_s=traj.period_s, t=times, q_d=q_d,
                    q=np.full((N, n), np.nan), s=np.full((N, n), np.nan), tau=np.full((N, n), np.nan),
                    tau_m=np.full((N, n), np.nan), p_hat=np.full((N, m), np.nan))
    prepare = getattr(link, "prepare", None)
    realtime = getattr(link, "realtime", False)
    # a telemetry (hilbridge.telemetry) reads the rows from shared memory in its own process: the
    # run's arrays are rebound there before the first cycle, the loop only records (and puts the
    # step's own signals, below)
    telemetry = getattr(link, "telemetry", None)
    srows = telemetry.rows(rec, robot) if telemetry is not None else None
    w0 = time.perf_counter()
    if prepare is not None:
        prepare(N)
    w1 = time.perf_counter()
    if realtime:
        _warm_up(params, state, q_d[0], Desired(q_d[0], v_d[0], a_d[0]))
    w2 = time.perf_counter()
    watch = _CyclicWatch() if realtime else None
    clamped = dclamped = adapting = stale = 0
    last_cmd = DriveCommands(np.zeros(n))
    k = 0
    next_report = per_period
    # freeze without a collection first: a full collection here takes about 0.1 s with the GIL
    # held (numpy, pinocchio, python-can objects), long enough to starve the master's heartbeat
    # thread; the little garbage of the set-up frozen with the rest costs nothing
    gc.freeze()
    if watch is not None:
        watch.start()
    if telemetry is not None:
        telemetry.start(rec, robot)
    t0 = time.perf_counter()
    try:
        while k < N:
            meas = link.sample()
            skipped = getattr(link, "skipped", 0)
            if skipped:
                # realtime: the master skipped whole ticks (it stalled); the plant went on, and so
                # does the trajectory: those cycles are missed (NaN rows), and the estimators'
                # next differences span the gap (control.missed)
                hole = min(skipped, N - k)
                rec.p_hat[k:k + hole] = state.p_hat
                stale += hole
                k += hole
                state = missed(state, hole)
                if k >= N:
                    break
            if getattr(link, "stale", False) or getattr(link, "late", False):
                # A sample with missing TPDOs is never fed to the controller nor reused, nor is one
                # whose SYNC left more than half a period after its tick (realtime: the drives
                # sampled the arm about a period away from the instant the controller would take it
                # for, and one such sample differentiated over one period is a velocity spike of
                # the arm's whole speed, enough to saturate the torque). The previous command is
                # held for this cycle, the miss is counted, and the estimators' next differences
                # span the gap (control.missed).
                link.command(last_cmd)
                state = missed(state)
                stale += 1
                _record_measured(rec, k, N, meas)
                rec.p_hat[k] = state.p_hat
            else:
                cmd, state, info = step(params, state, meas, Desired(q_d[k], v_d[k], a_d[k]))
                link.command(cmd)
                last_cmd = cmd
                rec.q[k] = meas.link_position_rad
                rec.s[k] = info.s
                rec.tau[k] = meas.joint_torque_nm
                rec.tau_m[k] = cmd.motor_torque_nm
                _record_measured(rec, k, N, meas)
                rec.p_hat[k] = state.p_hat
                clamped += int(info.torque_clamped.any())
                dclamped += int(info.desired_clamped.any())
                adapting += int(info.adapting)
                if srows is not None:
                    srows.put(k, info)  # the step's signals into the shared rows, then the row counter
            k += 1
            rec.rows = k
            if telemetry is not None:
                telemetry.tick()  # every flush_s: the master's timing rows and counters to the sender
            if progress is not None and k >= next_report:
                progress(law, k // per_period, periods)
                next_report = (k // per_period + 1) * per_period
    except BaseException as err:
        _truncate(rec, k)  # keep what was recorded up to the failure, and hand it to the caller
        interrupt = interrupt_behind(err)
        if interrupt is not None and interrupt is not err:
            # Ctrl-C or SIGTERM inside a compiled function (the numba kernels of the control step):
            # the interpreter reports it as a SystemError caused by the interrupt; the run was
            # interrupted, not broken, and is handed on as such
            interrupt.hilbridge_partial = rec  # type: ignore[attr-defined]
            raise interrupt from None
        err.hilbridge_partial = rec  # type: ignore[attr-defined]  # pickled with the exception
        raise
    finally:
        if watch is not None:
            watch.stop()
        gc.unfreeze()
        rec.torque_clamped, rec.desired_clamped, rec.adapting_cycles = clamped, dclamped, adapting
        rec.stale_cycles = stale
        rec.wall_time_s = time.perf_counter() - t0
        rec.link_stats = link.stats()
        if telemetry is not None:
            telemetry.stop(rec)  # the last rows and the run's statistics; never raises
        if watch is not None and "timing" in rec.link_stats:
            rec.link_stats["timing"]["before_first_sync"] = {
                "prepare_ms": round((w1 - w0) * 1e3, 3), "control_warm_up_ms": round((w2 - w1) * 1e3, 3)}
            rec.link_stats["timing"]["cyclic_phase"] = watch.summary()
    return rec


class _CyclicWatch:
    """What the process did in the cyclic phase that a real-time loop must not: garbage
    collections (count per generation, the longest pause) and page faults (minor, major)."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.longest_pause_s = 0.0
        self._t = 0.0
        self._faults = (0, 0)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t = time.perf_counter()
        else:
            self.collections[info["generation"]] += 1
            self.longest_pause_s = max(self.longest_pause_s, time.perf_counter() - self._t)

    def start(self) -> None:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        self._faults = (usage.ru_minflt, usage.ru_majflt)
        gc.callbacks.append(self._on_gc)

    def stop(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        usage = resource.getrusage(resource.RUSAGE_SELF)
        self._faults = (usage.ru_minflt - self._faults[0], usage.ru_majflt - self._faults[1])

    def summary(self) -> dict:
        return {"gc_collections_per_generation": list(self.collections),
                "gc_longest_pause_ms": round(self.longest_pause_s * 1e3, 3),
                "minor_page_faults": self._faults[0], "major_page_faults": self._faults[1]}


def _warm_up(params, state, q0: np.ndarray, desired: Desired) -> None:
    """Run the control step once on a made-up sample at ``q0`` at rest and drop the result: the
    first call of each numpy and pinocchio path is slower, and a realtime run's first cycle
    must not pay it. The step is pure: ``state`` is not changed and nothing is kept."""
    zeros = np.zeros_like(q0)
    values = {s.name: (q0 if s.name in ("link_position_rad", "motor_position_rad") else zeros)
              for s in signal_table.MEASURED if s.needed and not s.integer}
    step(params, state, DriveMeasurements(**values), desired)


def _record_measured(rec: RunResult, k: int, n_cycles: int, meas: DriveMeasurements) -> None:
    # the signals present are those the link delivers (the layout decides): allocated on first sight
    for name, value in measurement_values(meas).items():
        arr = rec.measured.get(name)
        if arr is None:
            integer = signal_table.BY_NAME[name].integer
            arr = rec.measured[name] = np.full((n_cycles, len(value)), -1 if integer else np.nan,
                                               dtype=np.int64 if integer else float)
        arr[k] = value


def _truncate(rec: RunResult, k: int) -> None:
    for name in ("t", "q_d", "q", "s", "tau", "tau_m", "p_hat"):
        setattr(rec, name, getattr(rec, name)[: max(k, 0)])
    rec.measured = {name: arr[: max(k, 0)] for name, arr in rec.measured.items()}
