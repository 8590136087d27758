"""The two physics engines (physics.engine): the MuJoCo model of the arm, agreement with the
pinocchio engine open and closed loop, energy, and the config key."""

import dataclasses

import mujoco
import numpy as np
import pytest
import yaml

from firmware_sim.physics import FlexibleJointPlant, build_plant
from firmware_sim.physics.mujoco_engine import ROTOR_BODY_EPS
from hilbridge.benchmarks.physics import AGREEMENT_RAD, max_dq_rad
from hilbridge.config import load_config
from hilbridge.errors import ConfigError


def _damped(robot):
    n = robot.n
    return dataclasses.replace(robot, damping_nm_s_per_rad=np.linspace(2.0, 5.0, n),
                               motor_friction_nm_s_per_rad=np.linspace(1.0, 3.0, n))


def _open_loop(robot, engine, seconds=1.0, period=1e-3):
    plant = FlexibleJointPlant(robot, engine=engine)
    q0 = np.linspace(0.3, 0.9, robot.n)
    plant.reset_at_rest(q0)
    hold = plant.joint_torque()
    xs = []
    for k in range(int(seconds / period)):
        plant.advance(hold + 8.0 * np.sin(2 * np.pi * 1.5 * k * period + np.arange(robot.n)), period)
        xs.append(plant.engine.state())
    return np.array(xs)


@pytest.mark.parametrize("name", ["robot2", "robot7"])
@pytest.mark.parametrize("damped", [False, True])
def test_mujoco_integrates_the_same_model_open_loop(request, name, damped):
    robot = request.getfixturevalue(name)
    if damped:
        robot = _damped(robot)
    a, b = _open_loop(robot, "pinocchio"), _open_loop(robot, "mujoco")
    assert np.max(np.abs(a[:, :robot.n])) > 1e-3  # it moved
    # same equations, same RK4: the engines differ by rounding only (measured about 1e-12)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * np.max(np.abs(a)))


def test_engines_agree_in_closed_loop_under_the_nonadaptive_law(cfg2, robot2):
    # a shortened period (2 s; the benchmark measures the whole 10 s period). Measured here: 5e-14
    # rad in 2 s, 5e-6 rad in 10 s (a quantised sensor reading that flips by one count moves the
    # loop a little); the bound is the contract, far above either
    assert max_dq_rad(cfg2, robot2, 2000) <= AGREEMENT_RAD


def test_mujoco_model_has_rotors_as_armature_and_springs_as_tendons(robot2):
    plant = FlexibleJointPlant(robot2, engine="mujoco")
    m = plant.engine.model
    n = robot2.n
    assert (m.njnt, m.nv, m.ntendon, m.nu) == (2 * n, 2 * n, n, 0)
    assert all(m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in range(2 * n))
    rotor_inertia = m.dof_armature[n:] + ROTOR_BODY_EPS
    np.testing.assert_allclose(rotor_inertia, robot2.motor_inertia_kg_m2, rtol=1e-15)
    np.testing.assert_allclose(m.tendon_stiffness, robot2.stiffness_nm_per_rad)
    np.testing.assert_allclose(m.tendon_lengthspring, 0.0)
    assert m.body("load").mass[0] == pytest.approx(5.1)
    np.testing.assert_allclose(m.opt.gravity, [-9.81, 0.0, 0.0])
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    # each fixed tendon is theta_i - q_i
    for i in range(n):
        adr, num = m.tendon_adr[i], m.tendon_num[i]
        assert sorted(zip(m.wrap_objid[adr:adr + num], m.wrap_prm[adr:adr + num])) == [(i, -1.0), (n + i, 1.0)]


@pytest.mark.parametrize("name", ["robot2", "robot7"])
def test_mujoco_engine_conserves_energy_and_agrees_on_it(request, name):
    robot = request.getfixturevalue(name)
    plants = [FlexibleJointPlant(robot, engine=e) for e in ("pinocchio", "mujoco")]
    rng = np.random.default_rng(0)
    n = robot.n
    q = rng.uniform(-1, 1, n)
    x = np.concatenate([q, rng.uniform(-1, 1, n), q + rng.uniform(-5e-3, 5e-3, n), rng.uniform(-1, 1, n)])
    for p in plants:
        p.engine.set_state(x)
    e0 = [p.energy() for p in plants]
    assert e0[1] == pytest.approx(e0[0], rel=1e-12)  # MuJoCo's energy of the same state
    for _ in range(1000):
        for p in plants:
            p.advance(np.zeros(n), 1e-3)
    assert abs(plants[1].energy() - e0[1]) / abs(e0[1]) < 1e-4


def test_mujoco_torque_rate_with_joint_damping_matches_pinocchio(robot2):
    robot = _damped(robot2)
    rates = []
    for engine in ("pinocchio", "mujoco"):
        plant = FlexibleJointPlant(robot, engine=engine)
        plant.reset_at_rest(np.array([0.6, 0.8]))
        for _ in range(50):
            plant.advance(np.array([30.0, -10.0]), 1e-3)
        rates.append(plant.joint_torque_rate())
    np.testing.assert_allclose(rates[1], rates[0], rtol=1e-9)


def test_build_plant_takes_the_engine_of_the_config(cfg2, robot2):
    for engine in ("pinocchio", "mujoco"):
        cfg = dataclasses.replace(cfg2, physics=dataclasses.replace(cfg2.physics, engine=engine))
        assert build_plant(cfg, robot=robot2).engine.name == engine
    assert build_plant(cfg2, robot=robot2, engine="mujoco").engine.name == "mujoco"


def _config(tmp_path, mutate):
    data = yaml.safe_load(open("configs/lwr2.yaml").read())
    mutate(data)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize("mutate, key, words", [
    (lambda d: d["physics"].update(engine="bullet"), "physics.engine", "must be one of ['pinocchio', 'mujoco']"),
    (lambda d: d["physics"].update(substeps=0), "physics", "substeps must be >= 1"),
    (lambda d: d["physics"].update(timestep_ms=0.5), "physics.timestep_ms", "unknown key"),
    (lambda d: d.update(plant=d.pop("physics")), "plant", "unknown key"),
])
def test_physics_config_errors_name_file_and_key(tmp_path, mutate, key, words):
    p = _config(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert str(p) in msg and key in msg and words in msg, msg


def test_both_bundled_configs_name_an_engine():
    for name in ("lwr2.yaml", "lwr7.yaml"):
        assert load_config(name).physics.engine in ("pinocchio", "mujoco")
