"""Rigid-body dynamics of the link side and the Slotine-Li regressor, on pinocchio.

Conventions: q, v (= q dot) in rad and rad/s, link side; torques in N m. ``M(q)`` is the link
inertia matrix, ``C(q, v)`` the Coriolis matrix from Christoffel symbols (so M_dot - 2C is
skew-symmetric), ``g(q)`` gravity. The regressor Y(q, v, a) of pinocchio gives
``M a + C(q, v) v + g = Y pi`` with pi the 10 inertial parameters per body (pinocchio order,
about each joint frame origin).

The Slotine-Li regressor Y_m(q, v, v_r, a_r) satisfies ``M a_r + C(q, v) v_r + g = Y_m pi``. With
Christoffel symbols C(q, a) b is symmetric in a and b, hence, with ``h(w) = C(q, w) w`` and
``w+- = (v +- v_r) / 2``, ``C(q, v) v_r = h(w+) - h(w-)`` for any number of joints. RNEA (and the
joint-torque regressor) give ``rnea(q, w, a) = M a + h(w) + g``; h is quadratic
(``h(w / sqrt 2) = h(w) / 2``) and the terms are linear in a, so two calls give the whole term:

    M a_r + C(q, v) v_r + g = 2 rnea(q, w+ / sqrt 2, a_r / 2) - rnea(q, w-, 0)

(gravity counted 2 - 1 = 1 times). Equal to the three-call form
``rnea(q, 0, a_r) + 1/4 [h(v + v_r) - h(v - v_r)]`` within rounding; one pinocchio call fewer
per cycle (tests/science/test_dynamics.py checks both against the Coriolis matrix).

The data objects are scratch space for pinocchio; no method keeps state between calls.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

# w+ / sqrt 2 = (v + v_r) / (2 sqrt 2)
PLUS_SCALE = 0.5 / math.sqrt(2.0)


class Dynamics:
    """Dynamics of one pinocchio model (use ``RobotModel.known`` for the controller)."""

    def __init__(self, model: pin.Model):
        self.model = model
        self.data = model.createData()
        self.n = model.nv
        self.zero = np.zeros(self.n)  # a zero velocity or acceleration (not to be modified)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle only

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return pin.computeCoriolisMatrix(self.model, self.data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def forward(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Link acceleration (rad/s^2) under joint torque tau (articulated-body algorithm)."""
        return pin.aba(self.model, self.data, q, v, tau)

    def energy(self, q: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        """(kinetic, potential) energy of the links in J."""
        kin = pin.computeKineticEnergy(self.model, self.data, q, v)
        pot = pin.computePotentialEnergy(self.model, self.data, q)
        return float(kin), float(pot)

    def parameters(self) -> np.ndarray:
        """The model's inertial parameters pi (10 per joint, pinocchio order)."""
        return np.concatenate([np.asarray(self.model.inertias[j].toDynamicParameters())
                               for j in range(1, self.model.njoints)])

    def regressor(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Y(q, v, a) with ``M a + C(q, v) v + g = Y pi``; shape (n, 10 n)."""
        return pin.computeJointTorqueRegressor(self.model, self.data, q, v, a).copy()

    def slotine_li_regressor(self, q: np.ndarray, v: np.ndarray, v_r: np.ndarray, a_r: np.ndarray,
                             columns: np.ndarray | None = None) -> np.ndarray:
        """Y_m with ``M(q) a_r + C(q, v) v_r + g(q) = Y_m pi``; shape (n, 10 n), or (n, len(columns))
        with only the given columns (two regressor calls, see the module docstring)."""
        y1 = pin.computeJointTorqueRegressor(self.model, self.data, q, PLUS_SCALE * (v + v_r), 0.5 * a_r)
        if columns is None:
            y = 2.0 * y1  # a new array: pinocchio's next call overwrites y1
            y -= pin.computeJointTorqueRegressor(self.model, self.data, q, 0.5 * (v - v_r), self.zero)
            return y
        y = y1.take(columns, axis=1)
        y *= 2.0
        y -= pin.computeJointTorqueRegressor(self.model, self.data, q, 0.5 * (v - v_r), self.zero).take(columns, axis=1)
        return y

    def slotine_li_torque(self, q: np.ndarray, v: np.ndarray, v_r: np.ndarray, a_r: np.ndarray) -> np.ndarray:
        """``M a_r + C(q, v) v_r + g`` for the model's own parameters (two RNEA calls)."""
        t = 2.0 * pin.rnea(self.model, self.data, q, PLUS_SCALE * (v + v_r), 0.5 * a_r)
        t -= pin.rnea(self.model, self.data, q, 0.5 * (v - v_r), self.zero)
        return t

    def unknown_columns(self, unknown_index: tuple[int, ...], joint: int | None = None) -> list[int]:
        """Regressor columns of the given parameters of one joint's body (default: the last)."""
        j = (self.model.njoints - 2) if joint is None else joint
        return [10 * j + i for i in unknown_index]
