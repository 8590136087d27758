"""The pinocchio engine: pinocchio's ABA for the links, the RK4 stages fused into one matrix product.

Why fused: the plant's cost used to be numpy's per-call overhead, not arithmetic (2 joints: about 15
small-array numpy calls per derivative evaluation, 8 evaluations per 1 ms period, each call about
as expensive as the ABA itself). Everything in an RK4 stage except the ABA is linear in

    z = [u | x | xs | s | acc]          (n + 4n + 4n + n + 4n = 14n floats, one buffer)

where u is the held motor torque, x the state at the start of the sub-step, xs the stage's state,
s the stage's joint torque (the ABA's input) and then, after the ABA, its link acceleration, and
acc the running RK4 sum. So one stage is: ``a = aba(q_s, v_s, s)`` written into s, then one
matrix-vector product ``P_i @ z`` giving the next buffer's [x | xs | s | acc]: three Python-level
calls per stage instead of about twenty. Two buffers alternate (numpy's dot cannot write over its
input). The four P_i depend only on the joint constants and the sub-step h (built once per h).

The result equals the stage-by-stage formula to rounding (the products are summed in another
order): tests/science/test_plant.py keeps that formula as the reference and checks 1000 periods.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hilbridge.model.robot import RobotModel

#: classical RK4: (fraction of h at which the next stage is evaluated, weight of this stage's slope)
_RK4 = ((0.5, 1.0 / 6.0), (0.5, 2.0 / 6.0), (1.0, 2.0 / 6.0), (None, 1.0 / 6.0))


class PinocchioEngine:
    """Spong's flexible-joint model of ``robot.true`` (arm + load), RK4 with ``substeps`` per period.

    State x = [q, v, theta, w] (rad, rad/s, link side), 4n floats.
    """

    name = "pinocchio"

    def __init__(self, robot: RobotModel, *, substeps: int):
        n = robot.n
        self.n = n
        self.substeps = int(substeps)
        self._model = robot.true  # read at every call: a test switches its gravity off
        self._data = robot.true.createData()
        self.K = robot.stiffness_nm_per_rad
        self.J = robot.motor_inertia_kg_m2
        self.D = robot.damping_nm_s_per_rad
        self.B = robot.motor_friction_nm_s_per_rad
        self._z = (np.zeros(14 * n), np.zeros(14 * n))
        # per buffer: q_s, v_s, s (ABA inputs), u, the product's output [x | xs | s | acc], xs
        self._views = tuple((z[5 * n:6 * n], z[6 * n:7 * n], z[9 * n:10 * n], z[:n], z[n:], z[5 * n:9 * n])
                            for z in self._z)
        self._cur = 0
        self._plans: dict[float, tuple[np.ndarray, ...]] = {}

    # -- state ----------------------------------------------------------------------------------
    def set_state(self, x: np.ndarray) -> None:
        n = self.n
        x = np.asarray(x, dtype=float)
        tau = self.K * (x[2 * n:3 * n] - x[:n]) + self.D * (x[3 * n:] - x[n:2 * n])
        for z in self._z:
            z[n:5 * n] = x
            z[5 * n:9 * n] = x
            z[9 * n:10 * n] = tau

    def state(self) -> np.ndarray:
        """x = [q, v, theta, w] (a copy)."""
        return self._views[self._cur][5].copy()

    def sample(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """q, v, theta, w as lists of floats (the sensors' fast path)."""
        n = self.n
        x = self._views[self._cur][5].tolist()
        return x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]

    # -- dynamics -------------------------------------------------------------------------------
    def derivative(self, x: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        """x dot at ``x`` under motor torque ``tau_m`` (the model's equations, stage by stage)."""
        n = self.n
        q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        tau = self.K * (th - q) + self.D * (w - v)
        a = pin.aba(self._model, self._data, q, v, tau)
        return np.concatenate([v, a, w, (tau_m - tau - self.B * w) / self.J])

    def accelerations(self, tau_m: np.ndarray) -> np.ndarray:
        """[v dot, w dot] at the current state under motor torque ``tau_m``."""
        n = self.n
        dx = self.derivative(self.state(), tau_m)
        return np.concatenate([dx[n:2 * n], dx[3 * n:]])

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q), the links' gravity torque in N m."""
        return pin.computeGeneralizedGravity(self._model, self._data, np.asarray(q, dtype=float))

    def energy(self) -> float:
        """Links' kinetic + gravity potential energy in J (pinocchio's)."""
        n = self.n
        x = self.state()
        kin = pin.computeKineticEnergy(self._model, self._data, x[:n], x[n:2 * n])
        return float(kin + pin.computePotentialEnergy(self._model, self._data, x[:n]))

    def step(self, u: np.ndarray, period_s: float) -> None:
        """Integrate one period of ``period_s`` under the held motor torque ``u``."""
        plan = self._plans.get(period_s)
        if plan is None:
            plan = self._plans[period_s] = self._plan(period_s / self.substeps)
        views, aba, model, data = self._views, pin.aba, self._model, self._data
        views[0][3][:] = u
        views[1][3][:] = u
        cur = self._cur
        for _ in range(self.substeps):
            for p in plan:
                q, v, s, _, _, _ = views[cur]
                s[:] = aba(model, data, q, v, s)
                z = self._z[cur]
                cur ^= 1
                np.dot(p, z, out=views[cur][4])
        self._cur = cur

    def _plan(self, h: float) -> tuple[np.ndarray, ...]:
        """The four stage matrices P_i (13n x 14n) for the sub-step ``h``."""
        n = self.n
        K, J, D, B = self.K, self.J, self.D, self.B
        U, X, XS, S, ACC = 0, n, 5 * n, 9 * n, 10 * n  # column offsets in z
        rows = np.arange(n)
        # the stage's slope k = [v_s, a, w_s, (u - K (th_s - q_s) - D (w_s - v_s) - B w_s) / J] = L z
        L = np.zeros((4 * n, 14 * n))
        L[rows, XS + n + rows] = 1.0
        L[n + rows, S + rows] = 1.0
        L[2 * n + rows, XS + 3 * n + rows] = 1.0
        w_row = 3 * n + rows
        L[w_row, U + rows] = 1.0 / J
        L[w_row, XS + rows] = K / J
        L[w_row, XS + 2 * n + rows] = -K / J
        L[w_row, XS + n + rows] = D / J
        L[w_row, XS + 3 * n + rows] = -(D + B) / J
        torque = np.zeros((n, 4 * n))  # tau = K (theta - q) + D (w - v) of a state
        torque[rows, rows], torque[rows, 2 * n + rows] = -K, K
        torque[rows, n + rows], torque[rows, 3 * n + rows] = -D, D

        def pick(offset: int) -> np.ndarray:
            e = np.zeros((4 * n, 14 * n))
            e[:, offset:offset + 4 * n] = np.eye(4 * n)
            return e

        plan = []
        for i, (c, weight) in enumerate(_RK4):
            x = pick(XS if i == 0 else X)  # in the first stage xs is x; later the x slot holds it
            acc = (x if i == 0 else pick(ACC)) + weight * h * L
            nxt = acc if c is None else x + c * h * L  # the last stage's sum is the next sub-step's x
            plan.append(np.vstack([acc if c is None else x, nxt, torque @ nxt, acc]))
        return tuple(plan)
