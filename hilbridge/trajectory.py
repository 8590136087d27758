"""The paper's desired trajectory: per joint a sum of three sinusoids, exactly periodic.

    q_d,j(t) = c_j + sum_i a_ij (1 - cos(2 pi k_ij t / T))

with distinct integer harmonics k_ij of 1/T drawn from 1..harmonics_max and signed amplitudes
a_ij, all from a seeded generator. The form starts at rest (q_d' (0) = 0) at q_d(0) = c and is
periodic with period T. The draw is scaled down until the whole period stays inside the joint
position and velocity limits and the torque a rigid model needs (true load included, with motor
inertias) stays inside the torque limits, each with a margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from hilbridge.config import TrajectoryConfig
from hilbridge.errors import ConfigError
from hilbridge.model.robot import RobotModel

LIMIT_MARGIN = 0.8
"""Fraction of each limit the trajectory may use, leaving room for the feedback."""


@dataclass(frozen=True)
class SumOfSines:
    """q_d(t) for all joints; arrays of shape (n,) and (n, 3)."""

    center_rad: np.ndarray
    amplitude_rad: np.ndarray
    harmonics: np.ndarray
    period_s: float

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, v_d, a_d) at time t in s."""
        w = 2.0 * np.pi * self.harmonics / self.period_s
        c, s = np.cos(w * t), np.sin(w * t)
        a = self.amplitude_rad
        q = self.center_rad + np.sum(a * (1.0 - c), axis=1)
        v = np.sum(a * w * s, axis=1)
        acc = np.sum(a * w * w * c, axis=1)
        return q, v, acc

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised over times: arrays of shape (len(times), n)."""
        w = 2.0 * np.pi * self.harmonics / self.period_s  # (n, 3)
        ph = times[:, None, None] * w[None]
        a = self.amplitude_rad[None]
        q = self.center_rad[None] + np.sum(a * (1.0 - np.cos(ph)), axis=2)
        v = np.sum(a * w[None] * np.sin(ph), axis=2)
        acc = np.sum(a * (w * w)[None] * np.cos(ph), axis=2)
        return q, v, acc


def make_trajectory(cfg: TrajectoryConfig, robot: RobotModel, *, source: str = "") -> SumOfSines:
    """Draw the seeded trajectory and scale it into the limits (see module docstring)."""
    n = robot.n
    rng = np.random.default_rng(cfg.seed)
    harmonics = np.stack([rng.choice(np.arange(1, cfg.harmonics_max + 1), size=3, replace=False)
                          for _ in range(n)]).astype(float)
    raw = rng.uniform(0.3, 1.0, size=(n, 3)) * rng.choice([-1.0, 1.0], size=(n, 3))
    # peak deviation of sum a_i (1 - cos) is at most 2 sum |a_i|: normalise to the requested bound
    amp = raw / (2.0 * np.sum(np.abs(raw), axis=1, keepdims=True)) * np.asarray(cfg.amplitude_rad)[:, None]
    center = np.asarray(cfg.center_rad, dtype=float)
    lo, hi = robot.position_limit_rad[:, 0], robot.position_limit_rad[:, 1]
    if np.any(center < lo) or np.any(center > hi):
        raise ConfigError(f"center_rad {center.tolist()} is outside the position limits", path=source,
                          key="trajectory.center_rad")
    scale = 1.0
    for _ in range(60):
        traj = SumOfSines(center, amp * scale, harmonics, cfg.period_s)
        if _within_limits(traj, robot):
            return traj
        scale *= 0.9
    raise ConfigError("no trajectory of this shape fits the joint limits; lower amplitude_rad or move center_rad",
                      path=source, key="trajectory")


def _within_limits(traj: SumOfSines, robot: RobotModel) -> bool:
    times = np.linspace(0.0, traj.period_s, 2001)
    q, v, a = traj.sample(times)
    lo, hi = robot.position_limit_rad[:, 0], robot.position_limit_rad[:, 1]
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if np.any(np.abs(q - mid) > LIMIT_MARGIN * half):
        return False
    if np.any(np.abs(v) > LIMIT_MARGIN * robot.velocity_limit_rad_per_s):
        return False
    model, data = robot.true, robot.true.createData()
    for k in range(0, len(times), 10):
        tau = pin.rnea(model, data, q[k], v[k], a[k]) + robot.motor_inertia_kg_m2 * a[k]
        if np.any(np.abs(tau) > LIMIT_MARGIN * robot.torque_limit_nm):
            return False
    return True
