"""Closed-loop runs of one control law against drives reached through a ``DriveLink``.

A DriveLink is whatever sits between the controller and the drives: the plant coupled directly
(``DirectLink``) or the CANopen master on a bus. Both have the same timing: the measurements of
cycle k are sampled at the start of period k, the command computed from them is applied from the
start of period k+1 (one period of delay, as over the bus where RPDO data is applied at the next
SYNC).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol

import numpy as np

from hilbridge.config import HilConfig
from hilbridge.control import Desired, initial_state, make_params, step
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


def run_law(cfg: HilConfig, robot: RobotModel, law: str, link: DriveLink, traj: SumOfSines, *,
            periods: int, progress: ProgressFn | None = None) -> RunResult:
    """Run ``law`` for ``periods`` trajectory periods through ``link``; returns the recorded signals."""
    params = make_params(cfg, robot, law)  # type: ignore[arg-type]
    state = initial_state(params)
    T = cfg.control.period_s
    per_period = int(round(traj.period_s / T))
    N = per_period * periods
    n, m = robot.n, len(params.unknown_columns)
    times = np.arange(N) * T
    q_d, v_d, a_d = traj.sample(times)
    rec = RunResult(law=law, period_s=T, trajectory_period_s=traj.period_s, t=times, q_d=q_d,
                    q=np.empty((N, n)), s=np.empty((N, n)), tau=np.empty((N, n)), tau_m=np.empty((N, n)),
                    p_hat=np.empty((N, m)))
    t0 = time.perf_counter()
    clamped = dclamped = adapting = stale = 0
    last_cmd = DriveCommands(np.zeros(n))
    k = -1
    try:
        for k in range(N):
            meas = link.sample()
            if getattr(link, "stale", False):
                # A sample with missing TPDOs is never fed to the controller nor reused: the
                # previous command is held for this cycle, the miss is counted, and the velocity
                # estimator restarts (its difference would span two periods).
                link.command(last_cmd)
                state = replace(state, q_fine_prev=None, cycle=state.cycle + 1)
                stale += 1
                for arr in (rec.q, rec.s, rec.tau, rec.tau_m):
                    arr[k] = np.nan
                _record_measured(rec, k, N, meas)
                rec.p_hat[k] = state.p_hat
                continue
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
            if progress is not None and (k + 1) % per_period == 0:
                progress(law, (k + 1) // per_period, periods)
    except BaseException as err:
        _truncate(rec, k)  # keep what was recorded up to the failure, and hand it to the caller
        err.hilbridge_partial = rec  # type: ignore[attr-defined]  # pickled with the exception
        raise
    finally:
        rec.torque_clamped, rec.desired_clamped, rec.adapting_cycles = clamped, dclamped, adapting
        rec.stale_cycles = stale
        rec.wall_time_s = time.perf_counter() - t0
        rec.link_stats = link.stats()
    return rec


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
