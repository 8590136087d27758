"""The three control laws of the paper, for any number of joints, as one pure step function.

Notation (link side, SI): q link position (rad), v its velocity, tau the joint torque from the
torque sensor (N m), tau_dot its rate, tau_m the motor torque command, J the motor inertias,
K_p, eps K_d, Lambda, K_a the gains. Reference velocity and error (23, 24):

    v_r = v_d - Lambda (q - q_d),  a_r = a_d - Lambda (v - v_d),  s = v - v_r

- ``baseline`` (16): tau_m = tau_rigid - eps K_d tau_dot, tau_rigid the Slotine-Li law on the
  rigid model (13) (M + J) q'' + C q' + g, with K_s = (M_known + J) Lambda (``control.baseline_ks:
  rigid``) or, for the equal-gain comparison, the paper's K_s = (M_known + (I + K_p)^-1 J) Lambda
  (``paper``): then tau_rigid = (M b + C v_r + g) + J_ks b + (J - J_ks) a_r.
- ``nonadaptive`` (21, 25): tau_d = -K_s s + Y_m p with the unknown parameters set to zero (as in
  the paper's experiment); tau_m = tau_d - K_p (tau - tau_d) - eps K_d tau_dot,
  A(q) = M(q) + (I + K_p)^-1 J, K_s = A_known(q) Lambda.
- ``adaptive`` (26-28): tau_d = -K_s s + Y_m1 p_known + Y_m2 p_hat;
  p_hat_dot = -K_a Y_m2^T s when ||s||^2 > c0, else 0 (dead zone); integrated by forward Euler,
  p_hat[k+1] = p_hat[k] - T K_a Y_m2^T s[k]. ``ControllerParams.ka`` is the continuous-time gain
  in SI units (1/s per unit of the parameter); ``control.ka_reading`` says how the published
  numbers become it: ``per_sample`` K_a / T (the update per sample without the time step: at
  1 kHz 1000x the SI reading), ``continuous_si`` K_a itself (docs/science.md).

Without a joint torque sensor (a drive profile without ``joint_torque_nm``, e.g. ``generic_cia402``)
tau is estimated from the motor side, tau_hat = K (theta - q) with the model's joint stiffness K,
and tau_dot by the backward difference of tau_hat through the velocity filter
(``ControllerParams.torque_sensor``, :func:`estimate_torque`). The law (21) then loses its torque
feedback: K_p (tau - tau_d) feeds back the encoders' deflection times an assumed K (its error and
the link encoder's resolution times K), not a measured torque, and q_fine = theta - tau_hat/K is q.

The velocity v is estimated from the motor encoder and the torque sensor, q_fine = theta - tau/K,
differentiated and low-passed: the motor encoder is 160x finer than the link encoder (DLR
practice), and the link encoder gives the absolute position q used in s.

``step`` is pure: (params, state, measurements, desired) -> (command, new state, info). The only
mutable object it touches is pinocchio's scratch Data inside ``params.dynamics``.

How the step is kept cheap (issue 8; ``hilbridge.benchmarks.controller`` measures it): with
``b = a_r - Lambda s`` the terms ``-A Lambda s + (M a_r + C v_r + g) + J a_r`` of (16, 25, 27) are
``(M b + C v_r + g) + J b`` (linear in the acceleration): two RNEA calls and no mass matrix; the
adaptive law's Y_m2 comes from two regressor calls (the two-call form of ``hilbridge.model.dynamics``).
All the rest is per joint (diagonal gains) and runs in two compiled loops (``kernels``), one before
and one after pinocchio, with the constants that do not change between cycles (limits,
(I + K_p)^-1 J, T K_a) computed once in ``ControllerParams``; the inputs are checked for NaN/inf in
the first loop, and each signal is looked at, to name it, only when that check fails. The results
equal the straightforward form within rounding (tests/science/test_control_reference.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np
import pinocchio as pin

from hilbridge.config import HilConfig
from hilbridge.errors import ConfigError, NonFiniteSignalError
from hilbridge.fastinit import fast_init
from hilbridge.model.dynamics import Dynamics
from hilbridge.model.robot import RobotModel
from hilbridge.signals import DriveCommands, DriveMeasurements

from hilbridge.control import kernels
from hilbridge.control.kernels import LawCode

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
    baseline_ks: str = "rigid"
    """K_s of the baseline: ``rigid`` (M_known + J) Lambda, ``paper`` (M_known + (I + K_p)^-1 J) Lambda."""
    torque_sensor: np.ndarray | None = None
    """Per joint, whether its drive measures the joint torque; None: all do. Where not, tau and
    tau_dot are estimated from the motor side (:func:`estimate_torque`)."""
    derived: _Derived = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # set here, not passed in: always consistent with the fields (also after dataclasses.replace)
        object.__setattr__(self, "derived", _derive(self))


@dataclass(frozen=True)
class _Derived:
    """Constants of ``step`` computed once from ``ControllerParams`` (same arithmetic as in the loop)."""

    law_code: LawCode
    joint_refs: np.ndarray  # rows kernels.K .. LAMBDA: stiffness, position and velocity limits, Lambda
    joint_torques: np.ndarray  # rows kernels.J_EFF .. J_FF: J or (I + K_p)^-1 J, K_p, eps K_d, torque limits, J - J_EFF
    period_ka: np.ndarray  # T K_a
    columns: np.ndarray  # unknown_columns as an index array
    no_columns: np.ndarray  # (n, 0): the regressor arguments of the laws without adaptation


def _derive(p: ControllerParams) -> _Derived:
    J = p.motor_inertia_kg_m2
    vmax, lim = p.velocity_limit_rad_per_s, p.torque_limit_nm
    refs = np.empty((6, len(J)))
    refs[kernels.K], refs[kernels.Q_LO], refs[kernels.Q_HI] = (
        p.stiffness_nm_per_rad, p.position_limit_rad[:, 0], p.position_limit_rad[:, 1])
    refs[kernels.V_LO], refs[kernels.V_HI], refs[kernels.LAMBDA] = -vmax, vmax, p.lambda_per_s
    torques = np.empty((6, len(J)))
    j_ks = J if p.law == "baseline" and p.baseline_ks == "rigid" else J / (1.0 + p.kp)
    torques[kernels.J_EFF] = j_ks
    torques[kernels.KP], torques[kernels.EPS_KD] = p.kp, p.eps_kd_s
    torques[kernels.TAU_LO], torques[kernels.TAU_HI] = -lim, lim
    # the baseline's feed-forward keeps the full J a_r whatever its K_s (16): the rest of J
    torques[kernels.J_FF] = (J - j_ks) if p.law == "baseline" else 0.0
    return _Derived(
        law_code=LawCode[p.law.upper()], joint_refs=refs, joint_torques=torques,
        period_ka=np.ascontiguousarray(p.period_s * p.ka, dtype=float),
        columns=np.asarray(p.unknown_columns, dtype=np.intp), no_columns=np.empty((len(J), 0)))


@fast_init
@dataclass(frozen=True)
class ControllerState:
    """What the controller carries from one cycle to the next."""

    p_hat: np.ndarray
    q_fine_prev: np.ndarray | None
    v_est: np.ndarray
    cycle: int = 0
    torque_est: tuple[np.ndarray, np.ndarray] | None = None
    """(tau_hat, tau_dot_hat) of the previous cycle (joints without a torque sensor), N m and N m/s."""
    prev_age: int = 1
    """Periods from the sample of ``q_fine_prev`` (and ``torque_est``) to the next step's sample:
    1, or more after cycles whose sample the controller did not get (:func:`missed`)."""


def missed(state: ControllerState, cycles: int = 1) -> ControllerState:
    """The state after ``cycles`` cycles without a sample for the controller (its TPDOs missing,
    its SYNC late, ticks skipped): nothing is integrated, and the next step's velocity and
    torque-rate differences span the whole gap, ``prev_age`` periods, instead of one (a restart
    would keep the last estimate, a difference over one period would be off by the gap)."""
    return replace(state, prev_age=state.prev_age + cycles, cycle=state.cycle + cycles)


@fast_init
@dataclass(frozen=True, slots=True)
class Desired:
    """Desired link trajectory at this cycle: position (rad), velocity (rad/s), acceleration (rad/s^2)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


class StepInfo(NamedTuple):
    """Signals of one step, for logging and metrics (immutable; a NamedTuple because one is made
    every cycle and it costs a quarter of a frozen dataclass, measured)."""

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
        ka=ka_continuous(cfg),
        dead_zone_c0=c.dead_zone_c0_rad2_per_s2,
        unknown_columns=tuple(dyn.unknown_columns(robot.unknown_index)),
        torque_limit_nm=robot.torque_limit_nm,
        position_limit_rad=robot.position_limit_rad,
        velocity_limit_rad_per_s=robot.velocity_limit_rad_per_s,
        velocity_alpha=alpha,
        p_known=dyn.parameters(),
        baseline_ks=c.baseline_ks,
        torque_sensor=None if all(sensors := cfg.torque_sensors()) else np.array(sensors, dtype=bool),
    )


def ka_continuous(cfg: HilConfig) -> np.ndarray:
    """K_a of the continuous law (27) in SI units, from the published numbers as
    ``control.ka_reading`` reads them, times ``control.ka_scale``."""
    c = cfg.control
    published = c.ka_scale * np.asarray(c.ka_published, dtype=float)
    return published / c.period_s if c.ka_reading == "per_sample" else published


def initial_state(params: ControllerParams, p_hat0: np.ndarray | None = None) -> ControllerState:
    m = len(params.unknown_columns)
    p0 = np.zeros(m) if p_hat0 is None else np.asarray(p_hat0, dtype=float).copy()
    return ControllerState(p_hat=p0, q_fine_prev=None, v_est=np.zeros(params.dynamics.n))


_INPUT_NAMES = ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s",
                "desired.q", "desired.v", "desired.a")


def _raise_non_finite(signals: tuple[tuple[str, np.ndarray], ...], cycle: int) -> None:
    """Raise NonFiniteSignalError for the first non-finite entry of the first signal that has one."""
    for name, x in signals:
        bad = ~np.isfinite(x)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise NonFiniteSignalError(f"{name}[{i}]", float(x[i]), cycle=cycle)


def _f64(x: np.ndarray) -> np.ndarray:
    # the kernels' argument type; no copy when x is one already
    return np.ascontiguousarray(x, dtype=np.float64)


def torque_sensor_note(torque_sensors: tuple[bool, ...], node_ids: tuple[int, ...]) -> str | None:
    """One line for the run's output when a joint has no torque sensor (None when all have one)."""
    without = [n for n, has in zip(node_ids, torque_sensors) if not has]
    if not without:
        return None
    return (f"nodes {without} have no joint torque sensor (their drive profile maps none): the controller "
            f"estimates tau = K (theta - q) from the motor side, so the paper's law (21) loses its torque "
            f"feedback there (K_p (tau - tau_d) feeds back the encoders' deflection times the model's K)")


def estimate_torque(params: ControllerParams, state: ControllerState, meas: DriveMeasurements,
                    dt_s: float | None = None, alpha: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """tau and tau_dot per joint: measured where ``params.torque_sensor``, else from the motor side,
    tau_hat = K (theta - q) (N m), tau_dot_hat its backward difference over the period through the
    velocity filter (N m/s; 0 at the first cycle); ``dt_s``, ``alpha``: the difference's time and the
    filter's gain when they span more than one period (:func:`missed`). Returns (tau, tau_dot, the
    estimator's state)."""
    sensor = params.torque_sensor
    assert sensor is not None
    K = params.stiffness_nm_per_rad
    tau_hat = K * (np.asarray(meas.motor_position_rad, dtype=float) - np.asarray(meas.link_position_rad, dtype=float))
    if state.torque_est is None:
        rate = np.zeros_like(tau_hat)
    else:
        prev, prev_rate = state.torque_est
        dt = params.period_s if dt_s is None else dt_s
        a = params.velocity_alpha if alpha is None else alpha
        rate = prev_rate + a * ((tau_hat - prev) / dt - prev_rate)
    tau = np.where(sensor, np.asarray(meas.joint_torque_nm, dtype=float), tau_hat)
    tau_dot = np.where(sensor, np.asarray(meas.joint_torque_rate_nm_per_s, dtype=float), rate)
    return tau, tau_dot, (tau_hat, rate)


def step(params: ControllerParams, state: ControllerState, meas: DriveMeasurements,
         desired: Desired) -> tuple[DriveCommands, ControllerState, StepInfo]:
    """One control cycle of ``params.law``: (16) baseline, (21, 25) nonadaptive, (26-28) adaptive.

    Raises NonFiniteSignalError naming the signal on NaN/inf (measurements, desired, motor torque).
    The arrays returned are new, not to be modified in place (the state and the info share some).
    """
    k = state.cycle
    c = params.derived
    age = state.prev_age
    # the differences of the estimators span the gap since the last sample the controller had,
    # through the first-order filter of that many periods: alpha_n = 1 - (1 - alpha)^n
    dt_s, alpha = ((params.period_s, params.velocity_alpha) if age == 1 else
                   (age * params.period_s, 1.0 - (1.0 - params.velocity_alpha) ** age))
    torque_est = None
    if params.torque_sensor is None:
        tau_in, tau_dot_in = meas.joint_torque_nm, meas.joint_torque_rate_nm_per_s
    else:  # joints without a torque sensor: tau from the motor side (the module docstring)
        tau_in, tau_dot_in, torque_est = estimate_torque(params, state, meas, dt_s, alpha)
    inputs = (_f64(meas.link_position_rad), _f64(meas.motor_position_rad), _f64(tau_in),
              _f64(tau_dot_in), _f64(desired.q), _f64(desired.v), _f64(desired.a))
    q, _, tau, tau_dot, _, _, _ = inputs
    first = state.q_fine_prev is None
    v_prev = _f64(state.v_est)
    # velocity estimate, clamped desired state (reported), (23, 24) and b = a_r - Lambda s
    refs, desired_clamped, finite = kernels.references_compiled(
        *inputs, v_prev, v_prev if state.q_fine_prev is None else _f64(state.q_fine_prev), first,
        c.joint_refs, dt_s, alpha)
    if not finite:
        _raise_non_finite(tuple(zip(_INPUT_NAMES, inputs)), k)

    # M b + C v_r + g = 2 rnea(q, w+ / sqrt 2, b / 2) - rnea(q, w-, 0) (hilbridge.model.dynamics)
    model, data, zero = params.dynamics.model, params.dynamics.data, params.dynamics.zero
    w_plus, w_minus = refs[kernels.W_PLUS], refs[kernels.W_MINUS]
    t_plus = pin.rnea(model, data, q, w_plus, refs[kernels.B_HALF]).copy()  # the next call may reuse it
    t_minus = pin.rnea(model, data, q, w_minus, zero)
    if c.law_code == LawCode.ADAPTIVE:  # Y_m2 at a_r, the same way
        y_plus = pin.computeJointTorqueRegressor(model, data, q, w_plus, refs[kernels.A_R_HALF]).take(c.columns, axis=1)
        y_minus = pin.computeJointTorqueRegressor(model, data, q, w_minus, zero)
    else:
        y_plus = y_minus = c.no_columns
    # tau_d = -K_s s + (M_known a_r + C v_r + g) + J_eff a_r [+ Y_m2 p_hat], K_s = (M_known + J_eff) Lambda;
    # tau_m (16) or (21, 25, 27); p_hat (28) with its dead zone
    out, torque_clamped, p_hat, adapting, finite = kernels.torques_compiled(
        t_plus, t_minus, y_plus, y_minus, c.columns, refs, tau, tau_dot, _f64(state.p_hat), c.joint_torques,
        int(c.law_code), params.dead_zone_c0, c.period_ka)
    if not finite:
        _raise_non_finite((("motor_torque_nm", out[kernels.TAU_M]),), k)

    v_est = state.v_est if first else refs[kernels.V_EST]
    new_state = ControllerState(p_hat=p_hat, q_fine_prev=refs[kernels.Q_FINE], v_est=v_est, cycle=k + 1,
                                torque_est=torque_est)
    info = StepInfo(s=refs[kernels.S], q_error=refs[kernels.Q_ERROR], v_est=v_est, tau_d=out[kernels.TAU_D],
                    torque_clamped=torque_clamped, desired_clamped=desired_clamped, adapting=adapting)
    return DriveCommands(motor_torque_nm=out[kernels.TAU_CMD]), new_state, info
