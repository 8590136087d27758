"""The per-joint arithmetic of the control step, compiled (numba), around pinocchio's calls.

Why compiled: every gain of the paper is diagonal, so all the step's arithmetic outside pinocchio
is per joint, a few dozen elementwise operations on vectors of 2 or 7 entries. As numpy calls each
costs its dispatch (0.2-1 µs here, loaded) and not its arithmetic: about 55 of them were still
more than half of the step once the mass matrix, np.diag and np.clip were gone; these two loops
over the joints, one before and one after pinocchio's four calls, made the step 2-2.5 times
faster again (measured stage by stage in one run, docs/performance.md; the step itself against
pinocchio's floor: ``hilbridge.benchmarks.controller``).

Both kernels are pure: fresh output arrays, inputs untouched. They do the IEEE operations of the
numpy expressions they replace in the same order (numba without fastmath), so the step equals
the straightforward form within rounding (tests/science/test_control_reference.py).

The signatures are explicit, so the kernels are compiled (or loaded from numba's cache) once at
import and a call with other types is a TypeError instead of a compilation in the middle of a run;
``step`` hands them C-contiguous float64 arrays.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numba import njit

from hilbridge.model.dynamics import PLUS_SCALE


class LawCode(IntEnum):
    """The law as the kernels see it."""

    BASELINE = 0
    NONADAPTIVE = 1
    ADAPTIVE = 2


# Rows of the per-joint constants of ``references`` (ControllerParams.derived.joint_refs).
K, Q_LO, Q_HI, V_LO, V_HI, LAMBDA = range(6)
# Rows of the per-joint constants of ``torques`` (ControllerParams.derived.joint_torques).
J_EFF, KP, EPS_KD, TAU_LO, TAU_HI, J_FF = range(6)
# Rows of the output of ``references``: the signals of (23, 24) and the arguments of pinocchio's
# calls in the two-call form of hilbridge.model.dynamics (w+ / sqrt 2, w-, b / 2, a_r / 2).
Q_FINE, V_EST, Q_ERROR, V_R, A_R, S, B, W_PLUS, W_MINUS, B_HALF, A_R_HALF = range(11)
REFERENCE_ROWS = 11
# Rows of the output of ``torques``.
TAU_D, TAU_M, TAU_CMD = range(3)

_F1 = "float64[::1]"
_F2 = "float64[:, ::1]"


@njit(f"Tuple((float64[:, ::1], boolean[::1], boolean))({_F1}, {_F1}, {_F1}, {_F1}, {_F1}, {_F1}, {_F1}, "
      f"{_F1}, {_F1}, boolean, {_F2}, float64, float64)", cache=True)
def references(q, theta, tau, tau_dot, q_d, v_d, a_d, v_prev, q_fine_prev, first, c, period_s, alpha):
    """Velocity estimate, clamped desired state, errors and reference signals, per joint.

    Returns (rows of the signals, desired clamped per joint, all inputs finite). ``first``: no
    previous sample, the velocity estimate stays ``v_prev``.
    """
    n = q.shape[0]
    out = np.empty((REFERENCE_ROWS, n))
    clamped = np.empty(n, dtype=np.bool_)
    finite = True
    for j in range(n):
        finite = finite and (np.isfinite(q[j]) and np.isfinite(theta[j]) and np.isfinite(tau[j])
                             and np.isfinite(tau_dot[j]) and np.isfinite(q_d[j]) and np.isfinite(v_d[j])
                             and np.isfinite(a_d[j]))
        lam = c[LAMBDA, j]
        q_fine = theta[j] - tau[j] / c[K, j]
        if first:
            v_est = v_prev[j]
        else:
            v_est = v_prev[j] + alpha * ((q_fine - q_fine_prev[j]) / period_s - v_prev[j])
        qd = min(max(q_d[j], c[Q_LO, j]), c[Q_HI, j])
        vd = min(max(v_d[j], c[V_LO, j]), c[V_HI, j])
        clamped[j] = qd != q_d[j] or vd != v_d[j]
        e = q[j] - qd
        v_r = vd - lam * e
        a_r = a_d[j] - lam * (v_est - vd)
        s = v_est - v_r
        b = a_r - lam * s
        out[Q_FINE, j] = q_fine
        out[V_EST, j] = v_est
        out[Q_ERROR, j] = e
        out[V_R, j] = v_r
        out[A_R, j] = a_r
        out[S, j] = s
        out[B, j] = b
        out[W_PLUS, j] = PLUS_SCALE * (v_est + v_r)
        out[W_MINUS, j] = 0.5 * (v_est - v_r)
        out[B_HALF, j] = 0.5 * b
        out[A_R_HALF, j] = 0.5 * a_r
    return out, clamped, finite


@njit(f"Tuple((float64[:, ::1], boolean[::1], float64[::1], boolean, boolean))({_F1}, {_F1}, {_F2}, {_F2}, "
      f"intp[::1], {_F2}, {_F1}, {_F1}, {_F1}, {_F2}, int64, float64, {_F1})", cache=True)
def torques(t_plus, t_minus, y_plus, y_minus, columns, refs, tau, tau_dot, p_hat, c, law, dead_zone_c0,
            period_ka):
    """Desired and motor torque, the clamped command and the adaptation, per joint.

    ``t_plus``, ``t_minus``: the two RNEA calls, ``2 t_plus - t_minus = M b + C v_r + g``;
    ``y_plus`` (the unknown columns only), ``y_minus`` (all columns): the two regressor calls at
    a_r, ``Y_m2 = 2 y_plus - y_minus[:, columns]`` (adaptive law only, else any (n, 0) arrays).
    Returns (rows tau_d, tau_m, tau_cmd; torque clamped per joint; new p_hat; adapting; tau_m finite).
    """
    n = t_plus.shape[0]
    m = columns.shape[0] if law == LawCode.ADAPTIVE else 0
    out = np.empty((3, n))
    clamped = np.empty(n, dtype=np.bool_)
    y2 = np.empty((n, m))
    for i in range(n):
        for k in range(m):
            y2[i, k] = 2.0 * y_plus[i, k] - y_minus[i, columns[k]]
    finite = True
    for j in range(n):
        tau_d = 2.0 * t_plus[j] - t_minus[j] + c[J_EFF, j] * refs[B, j]
        if c[J_FF, j] != 0.0:  # the baseline at the paper's K_s: the rest of its J a_r feed-forward
            tau_d += c[J_FF, j] * refs[A_R, j]
        model = 0.0
        for k in range(m):
            model += y2[j, k] * p_hat[k]
        tau_d += model
        if law == LawCode.BASELINE:
            tau_m = tau_d - c[EPS_KD, j] * tau_dot[j]
        else:
            tau_m = tau_d - c[KP, j] * (tau[j] - tau_d) - c[EPS_KD, j] * tau_dot[j]
        finite = finite and np.isfinite(tau_m)
        tau_cmd = min(max(tau_m, c[TAU_LO, j]), c[TAU_HI, j])
        out[TAU_D, j] = tau_d
        out[TAU_M, j] = tau_m
        out[TAU_CMD, j] = tau_cmd
        clamped[j] = tau_cmd != tau_m
    p_new = p_hat.copy()
    adapting = False
    if m > 0:
        ss = 0.0
        for j in range(n):
            ss += refs[S, j] * refs[S, j]
        if ss > dead_zone_c0:
            adapting = True
            for k in range(m):
                g = 0.0
                for j in range(n):
                    g += y2[j, k] * refs[S, j]
                p_new[k] = p_hat[k] - period_ka[k] * g
    return out, clamped, p_new, adapting, finite


def compiled(kernel):
    """The one compiled version of ``kernel`` (its signature is explicit), called without numba's
    dispatch: the dispatcher types every argument on every call to pick the version (13 arrays
    and numbers here; what that bought: docs/performance.md). Wrong argument types are
    still a TypeError (the compiled entry cannot unbox them). The dispatcher itself where numba
    keeps no single compiled version."""
    try:
        (result,) = kernel.overloads.values()
        return result.entry_point
    except (AttributeError, ValueError):
        return kernel


references_compiled = compiled(references)
torques_compiled = compiled(torques)
