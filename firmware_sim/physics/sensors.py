"""Drive sensor models: link encoder, motor encoder, joint torque sensor and the torque rate.

Each sensor reads ``quantize(true + offset + noise, resolution)`` (resolution 0: no quantisation).
The motor current is what a drive's current sensor reads of the applied motor torque,
``tau_m / k_t`` (link side, ``motor_torque_constant_nm_per_a``) plus noise; its noise has a
generator of its own so that mapping it or not leaves the other sensors' noise unchanged.
The torque rate is what a drive computes: the backward difference of its own torque samples over
the control period, through a first-order low-pass (cut-off ``torque_rate_filter_hz``); with
``torque_rate_filter_hz`` very high and no noise it approaches the exact rate one period late.
"""

from __future__ import annotations

import math

import numpy as np

from hilbridge.config import SensorsConfig
from hilbridge.signals import DriveMeasurements


def quantize(x: np.ndarray, resolution: float) -> np.ndarray:
    """Round to the nearest multiple of ``resolution`` (unchanged when resolution is 0)."""
    if resolution <= 0.0:
        return x
    return np.round(x / resolution) * resolution


class DriveSensors:
    """Sensor models of all joints (stateful: noise generator and the torque-rate filter)."""

    def __init__(self, cfg: SensorsConfig, n: int, *, period_s: float):
        self.cfg = cfg
        self.n = n
        self.period_s = period_s
        self._rng = np.random.default_rng(cfg.seed)
        self._current_rng = np.random.default_rng([cfg.seed, 0x6078])
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.torque_rate_filter_hz * period_s)
        self._last_tau: np.ndarray | None = None
        self._rate = np.zeros(n)

    def reset(self, state, tau: np.ndarray, tau_dot: np.ndarray) -> None:
        self._rng = np.random.default_rng(self.cfg.seed)
        self._current_rng = np.random.default_rng([self.cfg.seed, 0x6078])
        self._last_tau = None
        self._rate = np.asarray(tau_dot, dtype=float).copy()

    def _noise(self, std: float) -> np.ndarray | float:
        return self._rng.normal(0.0, std, self.n) if std > 0.0 else 0.0

    def sample(self, state, tau: np.ndarray, tau_dot: np.ndarray,
               motor_torque_nm: np.ndarray | None = None) -> DriveMeasurements:
        """The sensors now: plant ``state``, joint torque ``tau`` (N m) and its rate (N m/s), and the
        motor torque applied over the period that ends now (N m, link side; None: no current)."""
        c = self.cfg
        q = quantize(state.q + c.link_encoder_offset_rad + self._noise(c.link_encoder_noise_rad),
                     c.link_encoder_resolution_rad)
        th = quantize(state.theta + c.motor_encoder_offset_rad + self._noise(c.motor_encoder_noise_rad),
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
        return DriveMeasurements(link_position_rad=q, motor_position_rad=th, joint_torque_nm=t,
                                 joint_torque_rate_nm_per_s=self._rate.copy(), motor_current_a=current)
