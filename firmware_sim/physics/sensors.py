"""Drive sensor models: link encoder, motor encoder, joint torque sensor and the torque rate.

Each sensor reads ``quantize(true + offset + noise, resolution)`` (resolution 0: no quantisation).
The motor current is what a drive's current sensor reads of the applied motor torque,
``tau_m / k_t`` (link side, ``motor_torque_constant_nm_per_a``) plus noise; its noise has a
generator of its own so that mapping it or not leaves the other sensors' noise unchanged.
The torque rate is what a drive computes: the backward difference of its own torque samples over
the control period, through a first-order low-pass (cut-off ``torque_rate_filter_hz``); with
``torque_rate_filter_hz`` very high and no noise it approaches the exact rate one period late.

Why plain floats: with a handful of joints numpy's per-call cost is most of the work (a
``np.round`` of two elements costs as much as a pinocchio ABA), so the arithmetic runs on Python
floats, in the same IEEE operations in the same order as the array formulas (the results are the
same numbers), and the noise of all noisy sensors is drawn in one call: the same standard normal
draws in the same order as one ``normal(0, std, n)`` per sensor, link, motor, torque.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hilbridge.config import SensorsConfig
from hilbridge.signals import DriveMeasurements


def quantize(x: np.ndarray, resolution: float) -> np.ndarray:
    """Round to the nearest multiple of ``resolution`` (unchanged when resolution is 0)."""
    if resolution <= 0.0:
        return x
    return np.round(x / resolution) * resolution


def _read(values: list[float], offsets: list[float], stds: list[float], noise: list[float],
          resolutions: list[float]) -> list[float]:
    # quantize(x + offset + std z, resolution) elementwise: round() is round-half-even like
    # np.round, and int * float is the float product (the ints of round() are exact), so these are
    # the numbers of the array formula; a NaN or inf goes through numpy and stays one
    try:
        return [round((x + o + s * z) / r) * r if r > 0.0 else x + o + s * z
                for x, o, s, z, r in zip(values, offsets, stds, noise, resolutions)]
    except (ValueError, OverflowError):
        raw = np.asarray(values) + np.asarray(offsets) + np.asarray(stds) * np.asarray(noise)
        res = np.asarray(resolutions)
        return np.where(res > 0.0, np.round(raw / np.where(res > 0.0, res, 1.0)) * res, raw).tolist()


class _Draws:
    """A generator's standard normal draws, drawn ahead in blocks: one numpy call per
    ``block`` draws instead of one per sample (a call costs as much as the rest of a sample);
    the draws and their order are those of one ``standard_normal(k)`` call per sample."""

    def __init__(self, rng: np.random.Generator, block: int = 1024):
        self._rng, self._block = rng, block
        self._ahead: list[float] = []
        self._next = 0

    def take(self, k: int) -> list[float]:
        i = self._next
        if i + k > len(self._ahead):
            self._ahead = self._ahead[i:] + self._rng.standard_normal(max(k, self._block)).tolist()
            i = 0
        self._next = i + k
        return self._ahead[i:i + k]


class DriveSensors:
    """Sensor models of all joints (stateful: noise generators and the torque-rate filter)."""

    def __init__(self, cfg: SensorsConfig, n: int, *, period_s: float):
        self.cfg = cfg
        self.n = n
        self.period_s = period_s
        c = cfg
        # per element of [q, theta, tau] (3n): offset, noise std, resolution
        channels = ((c.link_encoder_offset_rad, c.link_encoder_noise_rad, c.link_encoder_resolution_rad),
                    (c.motor_encoder_offset_rad, c.motor_encoder_noise_rad, c.motor_encoder_resolution_rad),
                    (c.torque_offset_nm, c.torque_noise_nm, c.torque_resolution_nm))
        self._offsets = [o for o, _, _ in channels for _ in range(n)]
        self._stds = [s for _, s, _ in channels for _ in range(n)]
        self._resolutions = [r for _, _, r in channels for _ in range(n)]
        self._noisy = tuple(s > 0.0 for _, s, _ in channels)
        self._draws = n * sum(self._noisy)
        self._quiet = [0.0] * n  # the 'noise' of a channel without noise (adds 0.0, as before)
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.torque_rate_filter_hz * period_s)
        self.reset(np.zeros(n))

    def reset(self, joint_torque_rate_nm_per_s: Sequence[float] | np.ndarray) -> None:
        """Restart the noise streams; the torque-rate filter starts at the given rate (N m/s)."""
        self._rng = _Draws(np.random.default_rng(self.cfg.seed))
        self._current_rng = _Draws(np.random.default_rng([self.cfg.seed, 0x6078]))
        self._last_tau: list[float] | None = None
        self._rate = [float(r) for r in joint_torque_rate_nm_per_s]

    def _noise(self) -> list[float]:
        """3n standard normal draws or zeros, link, motor, torque: the draws of the former one
        call per noisy sensor, in its order (numpy's normal(0, s, n) is 0 + s z of these)."""
        n = self.n
        if not self._draws:
            return self._quiet * 3
        z = self._rng.take(self._draws)
        if self._draws == 3 * n:
            return z
        out: list[float] = []
        for noisy in self._noisy:
            if noisy:
                out += z[:n]
                z = z[n:]
            else:
                out += self._quiet
        return out

    def sample(self, q: Sequence[float], theta: Sequence[float], tau: Sequence[float],
               motor_torque_nm: Sequence[float] | None = None) -> DriveMeasurements:
        """The sensors now: link and motor positions (rad), joint torque (N m) and the motor torque
        applied over the period that ends now (N m, link side; None: no current measured)."""
        n = self.n
        read = _read([*q, *theta, *tau], self._offsets, self._stds, self._noise(), self._resolutions)
        t = read[2 * n:]
        if self._last_tau is not None:
            a, p = self._alpha, self.period_s
            self._rate = [r + a * ((ti - li) / p - r) for r, ti, li in zip(self._rate, t, self._last_tau)]
        self._last_tau = t
        read += self._rate
        if motor_torque_nm is not None:
            kt, std = self.cfg.motor_torque_constant_nm_per_a, self.cfg.motor_current_noise_a
            if std > 0.0:
                read += [u / kt + std * e for u, e in zip(motor_torque_nm, self._current_rng.take(n))]
            else:
                read += [u / kt for u in motor_torque_nm]
        # one array, one row per signal: one numpy call instead of one per signal
        rows = np.array(read).reshape(-1, n)
        return DriveMeasurements(link_position_rad=rows[0], motor_position_rad=rows[1], joint_torque_nm=rows[2],
                                 joint_torque_rate_nm_per_s=rows[3],
                                 motor_current_a=rows[4] if motor_torque_nm is not None else None)
