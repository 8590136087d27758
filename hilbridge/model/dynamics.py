"""Rigid-body dynamics of the link side and the Slotine-Li regressor, on pinocchio.

Conventions: q, v (= q dot) in rad and rad/s, link side; torques in N m. ``M(q)`` is the link
inertia matrix, ``C(q, v)`` the Coriolis matrix from Christoffel symbols (so M_dot - 2C is
skew-symmetric), ``g(q)`` gravity. The regressor Y(q, v, a) of pinocchio gives
``M a + C(q, v) v + g = Y pi`` with pi the 10 inertial parameters per body (pinocchio order,
about each joint frame origin).

The Slotine-Li regressor Y_m(q, v, v_r, a_r) satisfies ``M a_r + C(q, v) v_r + g = Y_m pi``. With
Christoffel symbols C(q, a) b is symmetric in a and b, hence
``C(q, v) v_r = 1/4 [h(v + v_r) - h(v - v_r)]`` with ``h(w) = C(q, w) w``, which three calls of the
joint-torque regressor give for any number of joints (gravity cancels in the difference).

The data objects are scratch space for pinocchio; no method keeps state between calls.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


class Dynamics:
    """Dynamics of one pinocchio model (use ``RobotModel.known`` for the controller)."""

    def __init__(self, model: pin.Model):
        self.model = model
        self.data = model.createData()
        self.n = model.nv
        self._zero = np.zeros(self.n)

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

    def slotine_li_regressor(self, q: np.ndarray, v: np.ndarray, v_r: np.ndarray, a_r: np.ndarray) -> np.ndarray:
        """Y_m with ``M(q) a_r + C(q, v) v_r + g(q) = Y_m pi``; shape (n, 10 n)."""
        y = self.regressor(q, self._zero, a_r)  # M a_r + g
        y += 0.25 * self.regressor(q, v + v_r, self._zero)
        y -= 0.25 * self.regressor(q, v - v_r, self._zero)
        return y

    def slotine_li_torque(self, q: np.ndarray, v: np.ndarray, v_r: np.ndarray, a_r: np.ndarray) -> np.ndarray:
        """``M a_r + C(q, v) v_r + g`` for the model's own parameters (three RNEA calls)."""
        t = self.rnea(q, self._zero, a_r)
        t += 0.25 * (pin.nonLinearEffects(self.model, self.data, q, v + v_r)
                     - pin.nonLinearEffects(self.model, self.data, q, v - v_r))
        return t

    def unknown_columns(self, unknown_index: tuple[int, ...], joint: int | None = None) -> list[int]:
        """Regressor columns of the given parameters of one joint's body (default: the last)."""
        j = (self.model.njoints - 2) if joint is None else joint
        return [10 * j + i for i in unknown_index]
