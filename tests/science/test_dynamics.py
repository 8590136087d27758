"""The regressor and the dynamics against pinocchio's own algorithms, for 2 and 7 joints."""

import numpy as np
import pinocchio as pin
import pytest

from hilbridge.model import Dynamics


@pytest.fixture(params=["robot2", "robot7"])
def robot(request):
    return request.getfixturevalue(request.param)


def _random_state(n, seed):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.5, 1.5, n) for _ in range(4)]


@pytest.mark.parametrize("seed", range(5))
def test_regressor_reproduces_rnea(robot, seed):
    for model in (robot.known, robot.true):
        d = Dynamics(model)
        q, v, a, _ = _random_state(d.n, seed)
        tau = pin.rnea(model, model.createData(), q, v, a)
        np.testing.assert_allclose(d.regressor(q, v, a) @ d.parameters(), tau, atol=1e-11, rtol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_slotine_li_regressor_matches_coriolis_matrix(robot, seed):
    d = Dynamics(robot.true)
    q, v, vr, ar = _random_state(d.n, seed)
    ref = d.mass_matrix(q) @ ar + d.coriolis_matrix(q, v) @ vr + d.gravity(q)
    np.testing.assert_allclose(d.slotine_li_regressor(q, v, vr, ar) @ d.parameters(), ref, atol=1e-11)
    np.testing.assert_allclose(d.slotine_li_torque(q, v, vr, ar), ref, atol=1e-11)


def test_known_plus_unknown_columns_give_the_true_model(robot):
    """Y_m1 p_known + Y_m2 p_unknown (load) = the true model's M a_r + C v_r + g."""
    known, true = Dynamics(robot.known), Dynamics(robot.true)
    q, v, vr, ar = _random_state(known.n, 11)
    Y = known.slotine_li_regressor(q, v, vr, ar)
    cols = known.unknown_columns(robot.unknown_index)
    full = Y @ known.parameters() + Y[:, cols] @ robot.p_true_unknown
    ref = true.mass_matrix(q) @ ar + true.coriolis_matrix(q, v) @ vr + true.gravity(q)
    np.testing.assert_allclose(full, ref, atol=1e-11)


def test_mdot_minus_2c_is_skew_symmetric(robot):
    d = Dynamics(robot.true)
    q, v, _, _ = _random_state(d.n, 3)
    h = 1e-6
    mdot = (d.mass_matrix(q + h * v) - d.mass_matrix(q - h * v)) / (2 * h)
    n = mdot - 2 * d.coriolis_matrix(q, v)
    np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7)
    assert np.max(np.abs(n)) > 1e-3  # not trivially zero


def test_paper_unknowns_are_the_load(robot2):
    assert robot2.unknown_names == ("m", "mc_x", "mc_y", "I_zz")
    m, mcx, mcy, izz = robot2.p_true_unknown
    assert m == pytest.approx(5.1)
    # centre of mass 0.468 + 0.05 m along the forearm: first moment m x
    assert mcx == pytest.approx(5.1 * 0.518)
    assert mcy == pytest.approx(0.0)
    assert izz == pytest.approx(0.051 + 5.1 * 0.518 ** 2)
