import numpy as np

from hilbridge.trajectory import LIMIT_MARGIN, make_trajectory


def test_trajectory_periodic_at_rest_inside_limits(cfg2, robot2):
    traj = make_trajectory(cfg2.trajectory, robot2)
    q0, v0, _ = traj(0.0)
    qT, vT, aT = traj(traj.period_s)
    np.testing.assert_allclose(v0, 0.0, atol=1e-15)
    np.testing.assert_allclose(q0, cfg2.trajectory.center_rad)
    np.testing.assert_allclose(qT, q0, atol=1e-12)
    np.testing.assert_allclose(traj(0.0)[2], aT, atol=1e-9)
    assert traj.harmonics.shape == (2, 3)
    for row in traj.harmonics:
        assert len(set(row)) == 3  # three distinct sinusoids per joint
    t = np.linspace(0, traj.period_s, 5000)
    q, v, _ = traj.sample(t)
    assert np.all(np.abs(v) <= LIMIT_MARGIN * robot2.velocity_limit_rad_per_s + 1e-12)
    assert np.all(q > robot2.position_limit_rad[:, 0]) and np.all(q < robot2.position_limit_rad[:, 1])


def test_trajectory_seeded(cfg2, robot2):
    a = make_trajectory(cfg2.trajectory, robot2)
    b = make_trajectory(cfg2.trajectory, robot2)
    np.testing.assert_array_equal(a.amplitude_rad, b.amplitude_rad)
    import dataclasses

    c = make_trajectory(dataclasses.replace(cfg2.trajectory, seed=8), robot2)
    assert not np.array_equal(a.amplitude_rad, c.amplitude_rad)
