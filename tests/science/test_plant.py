"""The flexible-joint plant: energy, zero-order hold, the closed boundary layer (22)."""

import dataclasses

import numpy as np
import pytest

from firmware_sim.physics import DriveSensors, FlexibleJointPlant, PlantState, build_plant

from .plant_reference import ReferencePlant, ReferenceSensors


def _perturbed(plant, seed=0):
    rng = np.random.default_rng(seed)
    n = plant.n_joints
    q = rng.uniform(-1, 1, n)
    plant.set_state(PlantState(q, rng.uniform(-1, 1, n), q + rng.uniform(-5e-3, 5e-3, n), rng.uniform(-1, 1, n)))


def _energy_drift(robot, substeps, seconds=2.0, period=1e-3):
    plant = FlexibleJointPlant(robot, period_substeps=substeps)
    _perturbed(plant)
    e0 = plant.energy()
    for _ in range(int(seconds / period)):
        plant.advance(np.zeros(plant.n_joints), period)
    return abs(plant.energy() - e0) / abs(e0)


@pytest.mark.parametrize("name", ["robot2", "robot7"])
def test_unforced_undamped_plant_conserves_energy_to_rk4_order(request, name):
    robot = request.getfixturevalue(name)
    coarse = _energy_drift(robot, 2)
    fine = _energy_drift(robot, 4)
    assert coarse < 1e-4
    # RK4: halving the step divides the error by about 2^4 (at least 8 allowing for round-off)
    assert fine < coarse / 8 or fine < 1e-11


@pytest.mark.parametrize("engine", ["pinocchio", "mujoco"])
def test_zero_order_hold_static_equilibrium(robot2, engine):
    """At rest with the springs pre-loaded for gravity and tau_m = tau, nothing moves (both engines)."""
    plant = FlexibleJointPlant(robot2, engine=engine)
    q0 = np.array([0.6, 0.8])
    plant.reset_at_rest(q0)
    tau = plant.joint_torque()
    for _ in range(500):
        plant.advance(tau, 1e-3)
    np.testing.assert_allclose(plant.state.q, q0, atol=1e-9)


def test_closed_boundary_layer_eigenvalues_match_equation_22(cfg2, robot2):
    """Small-signal test: linearise the plant with the torque loop (21) closed (exact torque and
    rate, tau_d held) about rest; the non-zero eigenvalues are those of (22) in real time:
    y'' + K J^-1 (eps K_d) y' + K J^-1 (I + J M^-1 + K_p) y = 0."""
    robot = dataclasses.replace(robot2)
    robot.true.gravity.linear[:] = 0.0  # (22) neglects the gravity gradient; exact without gravity
    try:
        plant = FlexibleJointPlant(robot)
        n = plant.n_joints
        kp = np.asarray(cfg2.control.kp)
        ekd = np.asarray(cfg2.control.eps_kd_s)
        K, J = robot.stiffness_nm_per_rad, robot.motor_inertia_kg_m2
        q0 = np.array([0.6, 0.8])
        tau_d = np.zeros(n)

        def closed(x):
            q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
            tau = K * (th - q)
            tau_dot = K * (w - v)
            tau_m = tau_d - kp * (tau - tau_d) - ekd * tau_dot
            return plant.engine.derivative(x, tau_m)

        x0 = np.concatenate([q0, np.zeros(3 * n)])
        x0[2 * n:3 * n] = q0
        h = 1e-7
        A = np.column_stack([(closed(x0 + h * e) - closed(x0 - h * e)) / (2 * h) for e in np.eye(4 * n)])
        got = np.linalg.eigvals(A)
        got = np.sort_complex(got[np.abs(got) > 1.0])

        from hilbridge.model import Dynamics

        M = Dynamics(robot.true).mass_matrix(q0)
        stiff = np.diag(K / J) @ (np.eye(n) + np.diag(J) @ np.linalg.inv(M) + np.diag(kp))
        B = np.block([[np.zeros((n, n)), np.eye(n)], [-stiff, -np.diag(K / J * ekd)]])
        want = np.sort_complex(np.linalg.eigvals(B))
        assert len(got) == 2 * n
        np.testing.assert_allclose(got, want, rtol=1e-5)
        assert np.all(want.real < 0)
    finally:
        robot.true.gravity.linear[:] = cfg2.robot.gravity_m_per_s2


def test_sensors_quantise_and_estimate_rate(cfg2, robot2):
    plant = build_plant(cfg2, robot=robot2)
    plant.reset_at_rest(np.array([0.6, 0.8]))
    m = plant.sense()
    res = cfg2.sensors.link_encoder_resolution_rad
    np.testing.assert_allclose(np.round(m.link_position_rad / res) * res, m.link_position_rad, atol=1e-15)
    np.testing.assert_allclose(m.link_position_rad, [0.6, 0.8], atol=res)
    # a constant torque ramp of 100 N m/s is estimated by the drive to within the noise
    z = dataclasses.replace(cfg2.sensors, torque_noise_nm=0.0, torque_resolution_nm=0.0)
    s = DriveSensors(z, 2, period_s=1e-3)
    st = plant.state
    for k in range(200):
        out = s.sample(st.q, st.theta, np.array([100.0, -50.0]) * k * 1e-3, np.zeros(2))
    np.testing.assert_allclose(out.joint_torque_rate_nm_per_s, [100.0, -50.0], rtol=1e-6)


# -- the fast plant against the reference kept in tests/science/plant_reference.py ----------------

def _reference_inputs(robot, plant, steps):
    hold = plant.joint_torque()
    return [hold + 8.0 * np.sin(2 * np.pi * 1.5 * k * 1e-3 + np.arange(robot.n)) for k in range(steps)]


@pytest.mark.parametrize("name", ["robot2", "robot7"])
@pytest.mark.parametrize("damped", [False, True])
def test_fused_rk4_equals_the_stage_by_stage_reference(request, name, damped):
    robot = request.getfixturevalue(name)
    if damped:
        robot = dataclasses.replace(robot, damping_nm_s_per_rad=np.full(robot.n, 3.0),
                                    motor_friction_nm_s_per_rad=np.full(robot.n, 2.0))
    new, ref = FlexibleJointPlant(robot), ReferencePlant(robot)
    q0 = np.linspace(0.3, 0.9, robot.n)
    new.reset_at_rest(q0)
    ref.reset_at_rest(q0)
    np.testing.assert_array_equal(new.engine.state(), ref.x)
    got, want = [], []
    for u in _reference_inputs(robot, new, 1000):
        new.advance(u, 1e-3)
        ref.advance(u, 1e-3)
        got.append(new.engine.state())
        want.append(ref.x)
    got, want = np.array(got), np.array(want)
    # the compiled stages do the reference's operations in its order: bit for bit today; the
    # contract is rtol 1e-9 of each quantity's size over the run (velocities cross zero)
    assert np.array_equal(got, want)
    n = robot.n
    for block in range(4):
        g, w = got[:, block * n:(block + 1) * n], want[:, block * n:(block + 1) * n]
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-9 * np.max(np.abs(w)))
    np.testing.assert_allclose(new.joint_torque(), ref.joint_torque(), rtol=1e-9)
    np.testing.assert_allclose(new.joint_torque_rate(), ref.joint_torque_rate(), rtol=1e-6, atol=1e-9)


def _noisy(cfg, **extra):
    return dataclasses.replace(cfg.sensors, link_encoder_noise_rad=1e-4, motor_encoder_noise_rad=2e-5,
                               torque_noise_nm=0.02, motor_current_noise_a=0.05, link_encoder_offset_rad=1e-3,
                               torque_offset_nm=0.1, **extra)


@pytest.mark.parametrize("which", ["default", "all noisy", "motor noise only", "unquantised"])
def test_sensors_equal_the_reference_sample_for_sample(cfg2, which):
    """Same numbers, same noise draws in the same order (the draws are taken in blocks)."""
    sc = {"default": cfg2.sensors, "all noisy": _noisy(cfg2),
          "motor noise only": dataclasses.replace(cfg2.sensors, torque_noise_nm=0.0, motor_encoder_noise_rad=1e-5),
          "unquantised": _noisy(cfg2, link_encoder_resolution_rad=0.0, torque_resolution_nm=0.0)}[which]
    new, ref = DriveSensors(sc, 2, period_s=1e-3), ReferenceSensors(sc, 2, period_s=1e-3)
    new.reset([1.0, -2.0])
    ref.reset(np.array([1.0, -2.0]))
    rng = np.random.default_rng(5)
    for k in range(1500):  # past one block of draws (1024)
        q, th, tau, u = (rng.uniform(-3, 3, 2) for _ in range(4))
        a = new.sample(q.tolist(), th.tolist(), tau.tolist(), u.tolist() if k % 3 else None)
        b = ref.sample(q, th, tau, u if k % 3 else None)
        for field in ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=f"{field} at {k}")
        if k % 3:
            np.testing.assert_array_equal(a.motor_current_a, b.motor_current_a)
        else:
            assert a.motor_current_a is None


def test_sensors_pass_a_non_finite_value_on(cfg2):
    s = DriveSensors(cfg2.sensors, 2, period_s=1e-3)
    m = s.sample([float("nan"), 0.5], [float("inf"), 0.5], [1.0, 2.0], [0.0, 0.0])
    assert np.isnan(m.link_position_rad[0]) and np.isinf(m.motor_position_rad[0])
    assert np.isfinite(m.link_position_rad[1]) and np.isfinite(m.joint_torque_nm).all()


@pytest.mark.parametrize("engine", ["pinocchio", "mujoco"])
def test_plant_with_sensors_measures_as_the_reference(cfg2, robot2, engine):
    sc = _noisy(cfg2)
    cfg = dataclasses.replace(cfg2, sensors=sc)
    new = build_plant(cfg, robot=robot2, engine=engine)
    ref = ReferencePlant(robot2, sensors=ReferenceSensors(sc, 2, period_s=1e-3))
    q0 = np.array([0.6, 0.8])
    new.reset_at_rest(q0)
    ref.reset_at_rest(q0)
    for u in _reference_inputs(robot2, new, 500):
        a, b = new.sense(), ref.sense()
        for field in ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s",
                      "motor_current_a"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=1e-9)
        new.advance(u, 1e-3)
        ref.advance(u, 1e-3)
