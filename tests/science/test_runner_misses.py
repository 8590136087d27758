"""The runner's side of the miss policy, on the plant coupled directly (no bus, no clock): a stale
sample holds the last command and is never fed to the controller; ticks skipped by a realtime
master move the trajectory on, recorded as missed cycles; the timing reaches summary.json."""

from __future__ import annotations

import dataclasses

import numpy as np

from firmware_sim.physics import build_plant
from hilbridge.config import load_config
from hilbridge.experiment.runner import DirectLink, run_law
from hilbridge.experiment.timing import timing_checks, timing_summary
from hilbridge.model import build_robot
from hilbridge.trajectory import make_trajectory


class ScriptedLink(DirectLink):
    """DirectLink that reports, per sample, the link's ``stale`` / ``skipped`` of a script."""

    realtime = True  # the runner warms the step up, as for a realtime bus link

    def __init__(self, plant, period_s, script: dict[int, tuple[bool, int]]):
        super().__init__(plant, period_s)
        self.script = script
        self.stale = False
        self.skipped = 0
        self.commands: list[np.ndarray] = []
        self.prepared: int | None = None

    def prepare(self, cycles: int) -> None:
        self.prepared = cycles

    def sample(self):
        self.stale, self.skipped = self.script.get(self.cycles, (False, 0))
        for _ in range(self.skipped):  # the plant moved on during the skipped ticks
            self.plant.advance(self._pending, self.period_s)
        meas = super().sample()
        if self.stale:
            meas = dataclasses.replace(meas, link_position_rad=np.full_like(meas.link_position_rad, np.nan))
        return meas

    def command(self, commands):
        self.commands.append(np.array(commands.motor_torque_nm))
        super().command(commands)


def make_parts(trajectory_period_s: float):
    """The default config with a shorter trajectory, its robot, trajectory and plant at rest."""
    cfg = load_config()
    cfg = dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=trajectory_period_s))
    robot = build_robot(cfg)
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    plant = build_plant(cfg, robot=robot)
    plant.reset_at_rest(traj(0.0)[0])
    return cfg, robot, traj, plant


def _run(script):
    cfg, robot, traj, plant = make_parts(2.0)
    link = ScriptedLink(plant, cfg.control.period_s, script)
    return run_law(cfg, robot, "adaptive", link, traj, periods=1), link


def test_stale_holds_the_last_command_and_skips_are_missed_cycles():
    res, link = _run({20: (True, 0), 21: (True, 0), 40: (False, 3)})
    assert link.prepared == 2000
    assert res.cycles == 2000  # the trajectory's cycles: the skipped ticks are in it, not added
    assert res.stale_cycles == 2 + 3
    # samples 20 and 21 are stale: never fed to the controller, the command of cycle 19 is held
    assert np.isnan(res.s[20:22]).all() and np.isnan(res.q[20:22]).all()
    np.testing.assert_array_equal(link.commands[20], link.commands[19])
    np.testing.assert_array_equal(link.commands[21], link.commands[19])
    # sample 40 came after 3 skipped ticks: rows 40..42 are missed, the sample is row 43
    assert np.isnan(res.s[40:43]).all() and np.isfinite(res.s[43]).all()
    assert np.isfinite(res.p_hat).all()  # p_hat is held over the missed rows
    assert len(link.commands) == 2000 - 3  # one command per sample
    assert np.isfinite(res.s[:20]).all() and np.isfinite(res.s[44:]).all()


def test_timing_checks_against_the_floor():
    floor = {"ticks": 5000, "late_ticks": 10, "late_us_p99": 100.0}
    run = {"skipped_ticks": 30, "stale_cycles": 15, "sync_late_us": {"p50": 3.0, "p99": 240.0, "max": 3000.0}}
    checks = timing_checks(floor, run, 60000)
    assert [c["passed"] for c in checks] == [True, True]  # 45 <= 2 x 10/5000 x 60000 = 240; 240 <= 250
    run["stale_cycles"] = 300
    run["sync_late_us"]["p99"] = 260.0
    assert [c["passed"] for c in timing_checks(floor, run, 60000)] == [False, False]
    assert timing_checks(None, run, 60000) == []
    out = timing_summary({"floor": floor}, {"adaptive": run}, {"adaptive": 60000})
    assert out["floor"] == floor and out["runs"]["adaptive"] is run and len(out["checks"]["adaptive"]) == 2


def test_an_interrupt_inside_a_compiled_function_is_an_interrupt_with_the_rows(monkeypatch):
    """Ctrl-C during a numba kernel of the control step comes out of it as SystemError('...
    returned a result with an exception set') caused by the KeyboardInterrupt. The run is
    interrupted, not broken: run_law raises the KeyboardInterrupt with the rows up to it (the
    demo's worker had lost an interrupted law's rows to this: 'not run')."""
    import hilbridge.experiment.runner as runner

    cfg = load_config()
    robot = build_robot(cfg)
    traj = make_trajectory(cfg.trajectory, robot)
    plant = build_plant(cfg, robot=robot)
    plant.reset_at_rest(traj(0.0)[0])
    real_step, calls = runner.step, [0]

    def step(*args):
        calls[0] += 1
        if calls[0] == 120:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as ki:
                raise SystemError("CPUDispatcher(<function references>) returned a result with an exception set") from ki
        return real_step(*args)

    monkeypatch.setattr(runner, "step", step)
    try:
        run_law(cfg, robot, "adaptive", DirectLink(plant, cfg.control.period_s), traj, periods=1)
    except KeyboardInterrupt as err:
        rec = err.hilbridge_partial
    else:
        raise AssertionError("no interrupt")
    assert 100 <= rec.rows <= 120 and rec.rows == len(rec.q)
