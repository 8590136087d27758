"""Drive sensor models: link encoder, motor encoder, joint torque sensor and the torque rate.

Each sensor reads ``quantize(true + offset + noise, resolution)`` (resolution 0: no quantisation).
The motor current is what a drive's current sensor reads of the applied motor torque,
``tau_m / k_t`` (link side, ``motor_torque_constant_nm_per_a``) plus noise; its noise has a
generator of its own so that mapping it or not leaves the other sensors' noise unchanged.
The torque rate is what a drive computes: the backward difference of its own torque samples over
the control period, through a first-order low-pass (cut-off ``torque_rate_filter_hz``); with
``torque_rate_filter_hz`` very high and no noise it approaches the exact rate one period late.

Why compiled: with a handful of joints numpy's per-call cost was all of the work (a ``np.round``
of two elements costs as much as a pinocchio ABA; about 20 calls per sample). One compiled loop
(``_read``, numba) does the sample's arithmetic in the IEEE operations and the order of the array
formulas, ``np.rint`` being numpy's ``np.round``, so the readings are the same numbers (tested
against the former sensors, tests/science/plant_reference.py). Measured against the numpy form in
one run each (a loaded machine, so ratios): 4.1x faster with 2 joints (57 -> 14 µs), 4.1x with 7
(31 -> 7.6 µs); the same arithmetic on Python floats was only 2.4x (30 -> 12.5 µs).
The noise is drawn ahead in blocks (``_Draws``): the same standard normal draws in the same order
as one ``normal(0, std, n)`` call per noisy sensor and sample (numpy's normal is 0 + std z).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from hilbridge.config import SensorsConfig
from hilbridge.signals import DriveMeasurements

# Rows of the constants of ``_read``: link encoder, motor encoder, torque sensor as (offset,
# noise std, resolution), then (k_t, current noise std, filter alpha), then (period_s, 0, 0).
_CURRENT, _PERIOD = 3, 4
# Rows of the filter state: the torque rate, the last torque sample.
_RATE, _LAST = 0, 1


def quantize(x: np.ndarray, resolution: float) -> np.ndarray:
    """Round to the nearest multiple of ``resolution`` (unchanged when resolution is 0)."""
    if resolution <= 0.0:
        return x
    return np.round(x / resolution) * resolution


@njit("void(float64[::1], float64[::1], float64[::1], float64[::1], float64[:, ::1], float64[::1], int64, "
      "float64[::1], int64, float64[:, ::1], boolean, boolean, float64[:, ::1])", cache=True, error_model="numpy")
def _read(q, theta, tau, tau_m, c, noise, i0, current_noise, ci0, filt, have_last, with_current,
          out):  # pragma: no cover - compiled (numba); tested through DriveSensors
    """Into the rows of ``out``: link position, motor position, joint torque, torque rate, motor
    current (row 4 only ``with_current``). Noise from ``noise[i0:]``, link then motor then
    torque, noisy sensors only; the current's from ``current_noise[ci0:]``. Updates the filter
    state ``filt``. (The caller allocates ``out``: a kernel that returns a new array pays for
    boxing it; numpy's error model: a division by zero is inf, as in numpy.)"""
    n = q.shape[0]
    k = i0
    for ch in range(3):
        src = q if ch == 0 else (theta if ch == 1 else tau)
        offset, std, resolution = c[ch, 0], c[ch, 1], c[ch, 2]
        for j in range(n):
            if std > 0.0:
                x = src[j] + offset + std * noise[k]
                k += 1
            else:
                x = src[j] + offset + 0.0
            out[ch, j] = np.rint(x / resolution) * resolution if resolution > 0.0 else x
    alpha, period = c[_CURRENT, 2], c[_PERIOD, 0]
    for j in range(n):
        if have_last:
            filt[0, j] = filt[0, j] + alpha * ((out[2, j] - filt[1, j]) / period - filt[0, j])
        filt[1, j] = out[2, j]
        out[3, j] = filt[0, j]
    if with_current:
        kt, std = c[_CURRENT, 0], c[_CURRENT, 1]
        for j in range(n):
            out[4, j] = tau_m[j] / kt + std * current_noise[ci0 + j] if std > 0.0 else tau_m[j] / kt


class _Draws:
    """A generator's standard normal draws, drawn ahead in blocks of ``block``: one numpy call
    per block instead of one per sample; the draws and their order are those of one
    ``standard_normal(k)`` call per sample."""

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self._rng, self._block = rng, block
        self.ahead = np.zeros(0)
        self._next = 0

    def take(self, k: int) -> int:
        """Where the next ``k`` draws start in ``ahead``."""
        i = self._next
        if i + k > len(self.ahead):
            self.ahead = np.concatenate([self.ahead[i:], self._rng.standard_normal(max(k, self._block))])
            i = 0
        self._next = i + k
        return i


class DriveSensors:
    """Sensor models of all joints (stateful: noise generators and the torque-rate filter)."""

    def __init__(self, cfg: SensorsConfig, n: int, *, period_s: float):
        self.cfg = cfg
        self.n = n
        self.period_s = period_s
        c = cfg
        channels = ((c.link_encoder_offset_rad, c.link_encoder_noise_rad, c.link_encoder_resolution_rad),
                    (c.motor_encoder_offset_rad, c.motor_encoder_noise_rad, c.motor_encoder_resolution_rad),
                    (c.torque_offset_nm, c.torque_noise_nm, c.torque_resolution_nm))
        alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.torque_rate_filter_hz * period_s)
        self._c = np.array([*channels, (c.motor_torque_constant_nm_per_a, c.motor_current_noise_a, alpha),
                            (period_s, 0.0, 0.0)], dtype=float)
        self._draws = n * sum(1 for _, std, _ in channels if std > 0.0)
        self._current_draws = n if c.motor_current_noise_a > 0.0 else 0
        self._no_current = np.zeros(n)
        self.reset(np.zeros(n))

    def reset(self, joint_torque_rate_nm_per_s: ArrayLike) -> None:
        """Restart the noise streams; the torque-rate filter starts at the given rate (N m/s)."""
        self._rng = _Draws(np.random.default_rng(self.cfg.seed))
        self._current_rng = _Draws(np.random.default_rng([self.cfg.seed, 0x6078]))
        self._filter = np.zeros((2, self.n))
        self._filter[_RATE] = joint_torque_rate_nm_per_s
        self._have_last = False

    def sample(self, q: ArrayLike, theta: ArrayLike, tau: ArrayLike,
               motor_torque_nm: ArrayLike | None = None) -> DriveMeasurements:
        """The sensors now: link and motor positions (rad), joint torque (N m) and the motor torque
        applied over the period that ends now (N m, link side; None: no current measured)."""
        i0 = self._rng.take(self._draws)
        with_current = motor_torque_nm is not None
        ci0 = self._current_rng.take(self._current_draws) if with_current else 0
        u = motor_torque_nm if motor_torque_nm is not None else self._no_current
        f64 = np.ascontiguousarray  # the same array when it is one already (the plant's)
        rows = np.empty((5, self.n))
        _read(f64(q, dtype=float), f64(theta, dtype=float), f64(tau, dtype=float), f64(u, dtype=float), self._c,
              self._rng.ahead, i0, self._current_rng.ahead, ci0, self._filter, self._have_last, with_current, rows)
        self._have_last = True
        return DriveMeasurements(link_position_rad=rows[0], motor_position_rad=rows[1], joint_torque_nm=rows[2],
                                 joint_torque_rate_nm_per_s=rows[3], motor_current_a=rows[4] if with_current else None)
