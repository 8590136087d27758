"""The plant and sensors as they were before the fused RK4 (issue 8), kept as the reference that
the fast engines are tested against: same equations, one Python-level derivative per RK4 stage,
numpy on every small array. Not used by the emulator.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from hilbridge.config import SensorsConfig
from hilbridge.model.robot import RobotModel
from hilbridge.signals import DriveMeasurements


def quantize(x: np.ndarray, resolution: float) -> np.ndarray:
    if resolution <= 0.0:
        return x
    return np.round(x / resolution) * resolution


class ReferenceSensors:
    """firmware_sim.physics.sensors.DriveSensors before issue 8."""

    def __init__(self, cfg: SensorsConfig, n: int, *, period_s: float):
        self.cfg = cfg
        self.n = n
        self.period_s = period_s
        self._rng = np.random.default_rng(cfg.seed)
        self._current_rng = np.random.default_rng([cfg.seed, 0x6078])
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.torque_rate_filter_hz * period_s)
        self._last_tau: np.ndarray | None = None
        self._rate = np.zeros(n)

    def reset(self, tau_dot: np.ndarray) -> None:
        self._rng = np.random.default_rng(self.cfg.seed)
        self._current_rng = np.random.default_rng([self.cfg.seed, 0x6078])
        self._last_tau = None
        self._rate = np.asarray(tau_dot, dtype=float).copy()

    def _noise(self, std: float) -> np.ndarray | float:
        return self._rng.normal(0.0, std, self.n) if std > 0.0 else 0.0

    def sample(self, q: np.ndarray, theta: np.ndarray, tau: np.ndarray,
               motor_torque_nm: np.ndarray | None = None) -> DriveMeasurements:
        c = self.cfg
        qm = quantize(q + c.link_encoder_offset_rad + self._noise(c.link_encoder_noise_rad),
                      c.link_encoder_resolution_rad)
        th = quantize(theta + c.motor_encoder_offset_rad + self._noise(c.motor_encoder_noise_rad),
                      c.motor_encoder_resolution_rad)
        t = quantize(tau + c.torque_offset_nm + self._noise(c.torque_noise_nm), c.torque_resolution_nm)
        if self._last_tau is not None:
            raw = (t - self._last_tau) / self.period_s
            self._rate = self._rate + self._alpha * (raw - self._rate)
        self._last_tau = t
        current = None
        if motor_torque_nm is not None:
            current = np.asarray(motor_torque_nm, dtype=float) / c.motor_torque_constant_nm_per_a
            if c.motor_current_noise_a > 0.0:
                current = current + self._current_rng.normal(0.0, c.motor_current_noise_a, self.n)
        return DriveMeasurements(link_position_rad=qm, motor_position_rad=th, joint_torque_nm=t,
                                 joint_torque_rate_nm_per_s=self._rate.copy(), motor_current_a=current)


class ReferencePlant:
    """firmware_sim.physics.plant.FlexibleJointPlant before issue 8 (pinocchio, RK4, zero-order hold)."""

    def __init__(self, robot: RobotModel, *, period_substeps: int = 2, sensors: ReferenceSensors | None = None):
        self.n_joints = robot.n
        self.substeps = int(period_substeps)
        self._model = robot.true
        self._data = robot.true.createData()
        self.K = robot.stiffness_nm_per_rad
        self.J = robot.motor_inertia_kg_m2
        self.D = robot.damping_nm_s_per_rad
        self.B = robot.motor_friction_nm_s_per_rad
        self.sensors = sensors
        self.x = np.zeros(4 * robot.n)
        self._tau_m = np.zeros(robot.n)

    def joint_torque(self) -> np.ndarray:
        n, x = self.n_joints, self.x
        return self.K * (x[2 * n:3 * n] - x[:n]) + self.D * (x[3 * n:] - x[n:2 * n])

    def joint_torque_rate(self) -> np.ndarray:
        n, x = self.n_joints, self.x
        dx = self.deriv(x, np.zeros(n))
        return self.K * (x[3 * n:] - x[n:2 * n]) + self.D * (dx[3 * n:] - dx[n:2 * n])

    def reset_at_rest(self, q0: np.ndarray) -> None:
        q0 = np.asarray(q0, dtype=float)
        g = pin.computeGeneralizedGravity(self._model, self._data, q0)
        n = self.n_joints
        self.x = np.concatenate([q0, np.zeros(n), q0 + g / self.K, np.zeros(n)])
        self._tau_m = np.zeros(n)
        if self.sensors is not None:
            self.sensors.reset(self.joint_torque_rate())

    def deriv(self, x: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        n = self.n_joints
        q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        tau = self.K * (th - q) + self.D * (w - v)
        a = pin.aba(self._model, self._data, q, v, tau)
        return np.concatenate([v, a, w, (tau_m - tau - self.B * w) / self.J])

    def advance(self, motor_torque_nm: np.ndarray, period_s: float) -> None:
        u = np.asarray(motor_torque_nm, dtype=float)
        h = period_s / self.substeps
        x = self.x
        f = self.deriv
        for _ in range(self.substeps):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.x = x
        self._tau_m = u.copy()

    def sense(self) -> DriveMeasurements:
        n, x = self.n_joints, self.x
        tau = self.joint_torque()
        if self.sensors is None:
            return DriveMeasurements(link_position_rad=x[:n].copy(), motor_position_rad=x[2 * n:3 * n].copy(),
                                     joint_torque_nm=tau, joint_torque_rate_nm_per_s=self.joint_torque_rate())
        return self.sensors.sample(x[:n].copy(), x[2 * n:3 * n].copy(), tau, self._tau_m)
