"""The three control laws of the paper, for any number of joints, as one pure step function.

Notation (link side, SI): q link position (rad), v its velocity, tau the joint torque from the
torque sensor (N m), tau_dot its rate, tau_m the motor torque command, J the motor inertias,
K_p, eps K_d, Lambda, K_a the gains. Reference velocity and error (23, 24):

    v_r = v_d - Lambda (q - q_d),  a_r = a_d - Lambda (v - v_d),  s = v - v_r

- ``baseline`` (16): tau_m = tau_rigid - eps K_d tau_dot, tau_rigid the Slotine-Li law on the
  rigid model (13) (M + J) q'' + C q' + g, with K_s = (M_known + J) Lambda.
- ``nonadaptive`` (21, 25): tau_d = -K_s s + Y_m p with the unknown parameters set to zero (as in
  the paper's experiment); tau_m = tau_d - K_p (tau - tau_d) - eps K_d tau_dot,
  A(q) = M(q) + (I + K_p)^-1 J, K_s = A_known(q) Lambda.
- ``adaptive`` (26-28): tau_d = -K_s s + Y_m1 p_known + Y_m2 p_hat;
  p_hat_dot = -K_a Y_m2^T s when ||s||^2 > c0, else 0 (dead zone); integrated by forward Euler.

The velocity v is estimated from the motor encoder and the torque sensor, q_fine = theta - tau/K,
differentiated and low-passed: the motor encoder is 160x finer than the link encoder (DLR
practice), and the link encoder gives the absolute position q used in s.

``step`` is pure: (params, state, measurements, desired) -> (command, new state, info). The only
mutable object it touches is pinocchio's scratch Data inside ``params.dynamics``.

How the step is kept cheap (issue 8; ``hilbridge.benchmarks.controller`` measures it): with
``b = a_r - Lambda s`` the terms ``-A Lambda s + (M a_r + C v_r + g) + J a_r`` of (16, 25, 27) are
``(M b + C v_r + g) + J b`` (linear in the acceleration), two RNEA calls and no mass matrix; the
adaptive law's regressor is only its unknown columns Y_m2 (two regressor calls); constants that do
not change between cycles (limits, (I + K_p)^-1 J, T K_a) are computed once in ``ControllerParams``;
the inputs are checked for NaN/inf in one reduction over all of them (each signal is looked at, to
name it, only when that fails). The results equal the straightforward form within rounding
(tests/science/test_control_reference.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hilbridge.config import HilConfig
from hilbridge.errors import ConfigError, NonFiniteSignalError
from hilbridge.model.dynamics import Dynamics
from hilbridge.model.robot import RobotModel
from hilbridge.signals import DriveCommands, DriveMeasurements

LAWS = ("baseline", "nonadaptive", "adaptive")
Law = Literal["baseline", "nonadaptive", "adaptive"]


@dataclass(frozen=True)
class ControllerParams:
    """Everything constant of a controller (arrays per joint; Ka per unknown parameter)."""

    law: Law
    period_s: float
    dynamics: Dynamics
    stiffness_nm_per_rad: np.ndarray
    motor_inertia_kg_m2: np.ndarray
    kp: np.ndarray
    eps_kd_s: np.ndarray
    lambda_per_s: np.ndarray
    ka: np.ndarray
    dead_zone_c0: float
    unknown_columns: tuple[int, ...]
    torque_limit_nm: np.ndarray
    position_limit_rad: np.ndarray
    velocity_limit_rad_per_s: np.ndarray
    velocity_alpha: float
    p_known: np.ndarray
    derived: _Derived = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # set here, not passed in: always consistent with the fields (also after dataclasses.replace)
        object.__setattr__(self, "derived", _derive(self))


@dataclass(frozen=True)
class _Derived:
    """Constants of ``step`` computed once from ``ControllerParams`` (same arithmetic as in the loop)."""

    q_lo: np.ndarray
    q_hi: np.ndarray
    v_lo: np.ndarray
    v_hi: np.ndarray
    tau_lo: np.ndarray
    tau_hi: np.ndarray
    j_eff: np.ndarray  # J (baseline) or (I + K_p)^-1 J (the others), diagonal
    period_ka: np.ndarray  # T K_a
    columns: np.ndarray  # unknown_columns as an index array


def _derive(p: ControllerParams) -> _Derived:
    J = p.motor_inertia_kg_m2
    return _Derived(
        q_lo=p.position_limit_rad[:, 0].copy(), q_hi=p.position_limit_rad[:, 1].copy(),
        v_lo=-p.velocity_limit_rad_per_s, v_hi=p.velocity_limit_rad_per_s,
        tau_lo=-p.torque_limit_nm, tau_hi=p.torque_limit_nm,
        j_eff=J if p.law == "baseline" else J / (1.0 + p.kp),
        period_ka=p.period_s * p.ka,
        columns=np.asarray(p.unknown_columns, dtype=np.intp))


@dataclass(frozen=True)
class ControllerState:
    """What the controller carries from one cycle to the next."""

    p_hat: np.ndarray
    q_fine_prev: np.ndarray | None
    v_est: np.ndarray
    cycle: int = 0


@dataclass(frozen=True, slots=True)
class Desired:
    """Desired link trajectory at this cycle: position (rad), velocity (rad/s), acceleration (rad/s^2)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass(frozen=True, slots=True)
class StepInfo:
    """Signals of one step, for logging and metrics."""

    s: np.ndarray
    q_error: np.ndarray
    v_est: np.ndarray
    tau_d: np.ndarray
    torque_clamped: np.ndarray
    desired_clamped: np.ndarray
    adapting: bool


def make_params(cfg: HilConfig, robot: RobotModel, law: Law, *, dynamics: Dynamics | None = None) -> ControllerParams:
    """Controller constants from the config; the controller only sees the known model."""
    if law not in LAWS:
        raise ConfigError(f"unknown law {law!r}; choose from {list(LAWS)}", key="law")
    dyn = dynamics or Dynamics(robot.known)
    c = cfg.control
    alpha = 1.0 - math.exp(-2.0 * math.pi * c.velocity_filter_hz * c.period_s)
    return ControllerParams(
        law=law,
        period_s=c.period_s,
        dynamics=dyn,
        stiffness_nm_per_rad=robot.stiffness_nm_per_rad,
        motor_inertia_kg_m2=robot.motor_inertia_kg_m2,
        kp=np.asarray(c.kp, dtype=float),
        eps_kd_s=np.asarray(c.eps_kd_s, dtype=float),
        lambda_per_s=np.asarray(c.lambda_per_s, dtype=float),
        ka=c.ka_scale * np.asarray(c.ka_published, dtype=float),
        dead_zone_c0=c.dead_zone_c0_rad2_per_s2,
        unknown_columns=tuple(dyn.unknown_columns(robot.unknown_index)),
        torque_limit_nm=robot.torque_limit_nm,
        position_limit_rad=robot.position_limit_rad,
        velocity_limit_rad_per_s=robot.velocity_limit_rad_per_s,
        velocity_alpha=alpha,
        p_known=dyn.parameters(),
    )


def initial_state(params: ControllerParams, p_hat0: np.ndarray | None = None) -> ControllerState:
    m = len(params.unknown_columns)
    p0 = np.zeros(m) if p_hat0 is None else np.asarray(p_hat0, dtype=float).copy()
    return ControllerState(p_hat=p0, q_fine_prev=None, v_est=np.zeros(params.dynamics.n))


_INPUT_NAMES = ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s",
                "desired.q", "desired.v", "desired.a")


def _all_finite(x: np.ndarray) -> bool:
    # one C-level reduction: a NaN or inf anywhere makes the sum NaN or inf. A sum that overflows
    # from finite values is a false alarm, which _raise_non_finite below sorts out.
    return math.isfinite(np.add.reduce(x))


def _raise_non_finite(signals: tuple[tuple[str, np.ndarray], ...], cycle: int) -> None:
    """Raise NonFiniteSignalError for the first non-finite entry of the first signal that has one."""
    for name, x in signals:
        bad = ~np.isfinite(np.asarray(x, dtype=float))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise NonFiniteSignalError(f"{name}[{i}]", float(np.asarray(x)[i]), cycle=cycle)


def step(params: ControllerParams, state: ControllerState, meas: DriveMeasurements,
         desired: Desired) -> tuple[DriveCommands, ControllerState, StepInfo]:
    """One control cycle of ``params.law``: (16) baseline, (21, 25) nonadaptive, (26-28) adaptive.

    Raises NonFiniteSignalError naming the signal on NaN/inf (measurements, desired, motor torque).
    """
    k = state.cycle
    c = params.derived
    q = np.asarray(meas.link_position_rad, dtype=float)
    tau = np.asarray(meas.joint_torque_nm, dtype=float)
    tau_dot = np.asarray(meas.joint_torque_rate_nm_per_s, dtype=float)
    theta = np.asarray(meas.motor_position_rad, dtype=float)
    inputs = (q, theta, tau, tau_dot, desired.q, desired.v, desired.a)
    if not _all_finite(np.concatenate(inputs)):
        _raise_non_finite(tuple(zip(_INPUT_NAMES, inputs)), k)

    # Velocity estimate (see module docstring).
    q_fine = theta - tau / params.stiffness_nm_per_rad
    if state.q_fine_prev is None:
        v_est = state.v_est
    else:
        raw = (q_fine - state.q_fine_prev) / params.period_s
        v_est = state.v_est + params.velocity_alpha * (raw - state.v_est)

    # Desired state kept inside the position and velocity limits (clamped and reported);
    # maximum-then-minimum is what np.clip does, without its Python-level dispatch.
    qd = np.minimum(np.maximum(desired.q, c.q_lo), c.q_hi)
    vd = np.minimum(np.maximum(desired.v, c.v_lo), c.v_hi)
    desired_clamped = (qd != desired.q) | (vd != desired.v)

    # (23, 24)
    lam = params.lambda_per_s
    e = q - qd
    v_r = vd - lam * e
    a_r = desired.a - lam * (v_est - vd)
    s = v_est - v_r
    b = a_r - lam * s  # -A Lambda s + M a_r + J a_r = M b + J b

    dyn = params.dynamics
    p_hat = state.p_hat
    adapting = False
    # tau_d = -K_s s + (M_known a_r + C v_r + g) + J_eff a_r [+ Y_m2 p_hat], K_s = (M_known + J_eff) Lambda
    tau_d = dyn.slotine_li_torque(q, v_est, v_r, b)
    tau_d += c.j_eff * b
    if params.law == "baseline":  # (16): tau_d is tau_rigid
        tau_m = tau_d - params.eps_kd_s * tau_dot
    else:  # (21, 25), (26, 27)
        y2 = None
        if params.law == "adaptive":
            y2 = dyn.slotine_li_regressor(q, v_est, v_r, a_r, c.columns)
            tau_d += y2 @ p_hat
        tau_m = tau_d - params.kp * (tau - tau_d) - params.eps_kd_s * tau_dot
        if y2 is not None and float(s @ s) > params.dead_zone_c0:  # (28) with its dead zone
            p_hat = p_hat - c.period_ka * (y2.T @ s)
            adapting = True

    if not _all_finite(tau_m):
        _raise_non_finite((("motor_torque_nm", tau_m),), k)
    tau_cmd = np.minimum(np.maximum(tau_m, c.tau_lo), c.tau_hi)
    new_state = ControllerState(p_hat=p_hat, q_fine_prev=q_fine, v_est=v_est, cycle=k + 1)
    info = StepInfo(s=s, q_error=e, v_est=v_est, tau_d=tau_d, torque_clamped=tau_cmd != tau_m,
                    desired_clamped=desired_clamped, adapting=adapting)
    return DriveCommands(motor_torque_nm=tau_cmd), new_state, info
