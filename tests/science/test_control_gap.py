"""Cycles without a sample (TPDOs missing, a late SYNC, skipped ticks): the velocity estimate
spans the gap instead of restarting or differencing over one period."""

import numpy as np
import pytest

from hilbridge.control import Desired, initial_state, make_params, missed, step
from hilbridge.signals import DriveMeasurements

T = 0.001
V = np.array([0.8, -0.5])  # rad/s, the arm moving at a constant speed


def _meas(q):
    q = np.asarray(q, dtype=float)
    return DriveMeasurements(q, q.copy(), np.zeros(2), np.zeros(2))  # no torque: q_fine = theta = q


def _desired(q):
    return Desired(np.asarray(q, dtype=float), np.zeros(2), np.zeros(2))


@pytest.mark.parametrize("gap", [1, 2, 5])
def test_velocity_difference_spans_the_gap(cfg2, robot2, gap):
    p = make_params(cfg2, robot2, "nonadaptive")
    assert p.period_s == T
    q0 = np.array([0.3, 0.4])
    _, s1, _ = step(p, initial_state(p), _meas(q0), _desired(q0))
    _, s2, info2 = step(p, s1, _meas(q0 + V * T), _desired(q0))
    v_prev = info2.v_est
    s_gap = missed(s2, gap - 1) if gap > 1 else s2
    assert s_gap.prev_age == gap and s_gap.cycle == s2.cycle + gap - 1
    q_next = q0 + V * T * (1 + gap)
    _, s3, info3 = step(p, s_gap, _meas(q_next), _desired(q0))
    alpha_n = 1.0 - (1.0 - p.velocity_alpha) ** gap
    expected = v_prev + alpha_n * (V - v_prev)  # the speed over the gap, through n periods of the filter
    np.testing.assert_allclose(info3.v_est, expected, rtol=1e-12, atol=1e-12)
    assert s3.prev_age == 1  # the next difference is over one period again
    if gap > 1:
        # what a difference over one period would have given: (gap) times the speed, a spike
        spike = v_prev + p.velocity_alpha * (gap * V - v_prev)
        assert np.all(np.abs(info3.v_est - V) < np.abs(spike - V))


def test_missed_then_steps_equal_a_run_at_the_coarser_period(cfg2, robot2):
    """A gap of n cycles then a step is the filter of n periods: equal to n steps along a line."""
    p = make_params(cfg2, robot2, "nonadaptive")
    q0 = np.array([0.3, 0.4])
    _, s, _ = step(p, initial_state(p), _meas(q0), _desired(q0))
    _, s, _ = step(p, s, _meas(q0 + V * T), _desired(q0))
    along = s
    for k in range(2, 5):  # three steps on the line
        _, along, info_along = step(p, along, _meas(q0 + V * T * k), _desired(q0))
    _, jumped, info_jump = step(p, missed(s, 2), _meas(q0 + V * T * 4), _desired(q0))
    # on a line every difference is V, so both filters converge the same way to V
    np.testing.assert_allclose(info_jump.v_est, info_along.v_est, rtol=1e-12, atol=1e-12)
