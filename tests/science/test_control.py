"""The control laws as pure functions: limits, non-finite signals, purity."""

import numpy as np
import pytest

from hilbridge.control import Desired, initial_state, make_params, step
from hilbridge.errors import HilbridgeError, NonFiniteSignalError
from hilbridge.signals import DriveMeasurements


def _meas(q, tau=(10.0, 5.0)):
    q = np.asarray(q, dtype=float)
    tau = np.asarray(tau, dtype=float)
    return DriveMeasurements(q, q + tau / 1e4, tau, np.zeros(2))


def _desired(q):
    return Desired(np.asarray(q, dtype=float), np.zeros(2), np.zeros(2))


@pytest.mark.parametrize("law", ["baseline", "nonadaptive", "adaptive"])
def test_step_is_pure(cfg2, robot2, law):
    p = make_params(cfg2, robot2, law)
    s0 = initial_state(p)
    m, d = _meas([0.5, 0.7]), _desired([0.6, 0.8])
    a = step(p, s0, m, d)
    b = step(p, s0, m, d)
    np.testing.assert_array_equal(a[0].motor_torque_nm, b[0].motor_torque_nm)
    assert s0.cycle == 0 and a[1].cycle == 1
    np.testing.assert_array_equal(s0.p_hat, 0.0)


@pytest.mark.parametrize("signal,index", [("link_position_rad", 0), ("joint_torque_nm", 1),
                                          ("joint_torque_rate_nm_per_s", 1), ("motor_position_rad", 0)])
def test_non_finite_measurement_names_the_signal(cfg2, robot2, signal, index):
    p = make_params(cfg2, robot2, "adaptive")
    m = _meas([0.5, 0.7])
    bad = {f: np.array(getattr(m, f), dtype=float) for f in
           ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s")}
    bad[signal][index] = np.nan
    with pytest.raises(NonFiniteSignalError, match=rf"{signal}\[{index}\]") as info:
        step(p, initial_state(p), DriveMeasurements(**bad), _desired([0.6, 0.8]))
    assert isinstance(info.value, HilbridgeError) and isinstance(info.value, FloatingPointError)


def test_torque_beyond_limit_is_clamped_and_reported(cfg2, robot2):
    p = make_params(cfg2, robot2, "nonadaptive")
    cmd, _, info = step(p, initial_state(p), _meas([0.5, 0.7]), _desired([1.9, -1.9]))  # huge error
    np.testing.assert_array_less(np.abs(cmd.motor_torque_nm), robot2.torque_limit_nm + 1e-12)
    assert info.torque_clamped.all()


def test_desired_beyond_position_limit_is_clamped_and_reported(cfg2, robot2):
    p = make_params(cfg2, robot2, "nonadaptive")
    _, _, info = step(p, initial_state(p), _meas([0.5, 0.7]), _desired([5.0, 0.8]))
    assert info.desired_clamped.tolist() == [True, False]


def test_dead_zone_stops_adaptation(cfg2, robot2):
    p = make_params(cfg2, robot2, "adaptive")
    st = initial_state(p)
    q = np.array([0.6, 0.8])
    tau = np.array([-30.0, -10.0])
    # two identical samples: zero velocity, zero error -> ||s||^2 = 0 <= c0, no update
    _, st, info = step(p, st, _meas(q, tau), _desired(q))
    _, st, info = step(p, st, _meas(q, tau), _desired(q))
    assert not info.adapting
    np.testing.assert_array_equal(st.p_hat, 0.0)
    _, st2, info = step(p, st, _meas(q, tau), _desired(q + 0.1))  # now s = Lambda e is large
    assert info.adapting and np.any(st2.p_hat != 0.0)


@pytest.mark.parametrize("signal,index", [("q", 1), ("v", 0), ("a", 1)])
def test_non_finite_desired_names_the_signal(cfg2, robot2, signal, index):
    p = make_params(cfg2, robot2, "adaptive")
    d = {f: np.array([0.6, 0.8]) for f in ("q", "v", "a")}
    d[signal][index] = np.inf
    with pytest.raises(NonFiniteSignalError, match=rf"desired\.{signal}\[{index}\]"):
        step(p, initial_state(p), _meas([0.5, 0.7]), Desired(**d))


def test_finite_inputs_that_overflow_the_torque_name_it(cfg2, robot2):
    p = make_params(cfg2, robot2, "nonadaptive")
    m = _meas([0.5, 0.7], tau=(1.7e308, 5.0))  # K_p (tau - tau_d) overflows
    with pytest.raises(NonFiniteSignalError, match=r"motor_torque_nm\[0\]"):
        step(p, initial_state(p), m, _desired([0.6, 0.8]))


def test_views_and_integer_arrays_are_accepted_and_inputs_left_unchanged(cfg2, robot2):
    p = make_params(cfg2, robot2, "adaptive")
    block = np.array([[0.5, 0.0, 0.7, 0.0], [10.0, 0.0, 5.0, 0.0]])
    q, tau = block[0, ::2], block[1, ::2]  # strided views, as a decoder may hand them over
    meas = DriveMeasurements(q, q + tau / 1e4, tau, np.zeros(2, dtype=int))
    desired = _desired([0.6, 0.8])
    before = [np.array(x, copy=True) for x in (q, tau, desired.q, desired.v, desired.a)]
    s0 = initial_state(p)
    cmd, s1, _ = step(p, s0, meas, desired)
    _, s2, _ = step(p, s1, meas, desired)
    ref = step(p, s0, _meas([0.5, 0.7]), desired)[0]
    np.testing.assert_array_equal(cmd.motor_torque_nm, ref.motor_torque_nm)
    for b, x in zip(before, (q, tau, desired.q, desired.v, desired.a)):
        np.testing.assert_array_equal(b, x)
    assert s1.cycle == 1 and s2.cycle == 2 and s0.q_fine_prev is None
