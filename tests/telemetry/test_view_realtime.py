"""``hilbridge view`` of a realtime log: the cycles are put on the master's ticks (skipped ticks
move the trajectory on) and the samples the live run set aside (stale, late SYNC, TPDOs past the
deadline) are set aside again, so the controller run again follows the live one through them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hilbridge.config import load_config
from hilbridge.experiment.runner import run_law
from hilbridge.master.replay import ReplayedCycle, ReplayedRun
from hilbridge.signals import DriveCommands
from hilbridge.telemetry import view

from science.test_runner_misses import ScriptedLink, make_parts

T = 0.001


def test_ticks_follow_the_masters_rule():
    # ticks 0 1 2, tick 3 0.6 late, tick 4 0.3 late, then a stall: the next SYNC at 7.3 skips 5 and 6;
    # tick 8 0.97 late (not a whole period: sent late, not skipped), tick 9 on time
    sent_at = [0.0, 1.0, 2.0, 3.6, 4.3, 7.3, 8.97, 9.0]
    ticks, late = view.realtime_ticks(100.0 + np.array(sent_at) * T, T)
    assert ticks.tolist() == [0, 1, 2, 3, 4, 7, 8, 9]
    np.testing.assert_allclose(late / T, [0, 0, 0, 0.6, 0.3, 0.3, 0.97, 0], atol=1e-6)
    assert view.realtime_ticks(np.array([]), T)[0].size == 0


class _Recording(ScriptedLink):
    """ScriptedLink that also reports late samples and keeps every sample, as a log would."""

    def __init__(self, plant, period_s, script, late: set[int]):
        super().__init__(plant, period_s, script)
        self.late_at = late
        self.late = False
        self.samples: list = []

    def sample(self):
        self.late = self.cycles in self.late_at
        meas = super().sample()
        self.samples.append(meas)
        return meas


def test_recompute_on_the_ticks_follows_the_live_run_through_skips_and_late_samples():
    cfg, robot, traj, plant = make_parts(0.5)
    script = {30: (True, 0), 60: (False, 2), 61: (True, 0), 200: (False, 5)}
    late = {90, 91, 300}
    link = _Recording(plant, cfg.control.period_s, script, late)
    res = run_law(cfg, robot, "adaptive", link, traj, periods=1)
    # the log of that run: one cycle per sample, the command sent after it
    skips = np.array([script.get(i, (False, 0))[1] for i in range(len(link.samples))])
    ticks = np.arange(len(link.samples)) + np.cumsum(skips)
    stale = np.array([script.get(i, (False, 0))[0] for i in range(len(link.samples))])
    cycles = tuple(ReplayedCycle(i, i * T, m, np.full(robot.n, not stale[i]), DriveCommands(c), np.zeros(robot.n))
                   for i, (m, c) in enumerate(zip(link.samples, link.commands)))
    run = ReplayedRun(cycles, 0, 0)
    aside = stale | np.isin(np.arange(len(cycles)), sorted(late))
    out = view.recompute(cfg, robot, "adaptive", traj, run, ticks=ticks, aside=aside)
    used = ~aside
    sent = np.array(link.commands)
    # every command the live run computed, computed again exactly; the held ones are not recomputed
    np.testing.assert_array_equal(out["tau_m_recomputed"][used], sent[used])
    assert np.isnan(out["tau_m_recomputed"][aside]).all()
    np.testing.assert_array_equal(out["s"][used], res.s[ticks[used]])
    assert out["p_hat"][-1] == pytest.approx(res.p_hat[-1], abs=0)
    # without the ticks and the late samples it parts from the live run at the first of them
    naive = view.recompute(cfg, robot, "adaptive", traj, run)
    first = min(min(late), min(k for k, (_, s) in script.items() if s))
    assert not np.array_equal(naive["tau_m_recomputed"][first + 1:][used[first + 1:]], sent[first + 1:][used[first + 1:]])


def test_set_aside_reads_the_masters_rules_from_the_stamps():
    cfg = load_config()
    n = 2

    def cyc(i, at, fresh=True, tau=None):
        cmd = np.full(n, np.nan) if tau is None else np.full(n, tau)
        return ReplayedCycle(i, 50.0 + at * T, None, np.full(n, fresh), DriveCommands(cmd), np.zeros(n))  # type: ignore[arg-type]

    # cycle 1: its TPDOs came 0.95 ms after the SYNC (deadline 0.8 ms); 2: SYNC 0.7 period late;
    # 3: stale; then 4 and 5 skipped (6.2 is over a period past tick 4); 6 and 7 within the
    # stamps' uncertainty of half a period late (0.55, 0.45): the command after 6 repeats the one
    # before (held: set aside), the one after 7 is new (used)
    run = ReplayedRun((cyc(0, 0.0), cyc(1, 1.0), cyc(2, 2.7), cyc(3, 3.1, fresh=False), cyc(4, 6.2, tau=1.0),
                       cyc(5, 7.55, tau=1.0), cyc(6, 8.45, tau=2.0), cyc(7, 9.0, tau=2.5)), 0, 0)
    tpdo_us = np.array([300.0, 950.0, 300.0, np.nan, 300.0, 300.0, 300.0, 300.0])
    realtime = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, clock="realtime", realtime_deadline_s=None))
    ticks, aside = view.set_aside(realtime, run, tpdo_us)
    assert ticks.tolist() == [0, 1, 2, 3, 6, 7, 8, 9]
    assert aside.tolist() == [False, True, True, True, False, True, False, False]
    ticks, aside = view.set_aside(cfg, run, tpdo_us)  # lockstep: one cycle per SYNC, only stale set aside
    assert cfg.bus.clock == "lockstep"
    assert ticks.tolist() == list(range(8)) and aside.tolist() == [False, False, False, True] + [False] * 4


def test_the_grid_moves_to_the_syncs_on_time():
    # the first SYNC's stamp 40 us late by its own path, the others on their ticks: the lateness
    # is read against the grid of the SYNCs on time, not against the first one
    stamps = 100.0 + np.arange(50) * T
    stamps[0] += 40e-6
    stamps[30] += 0.3 * T
    ticks, late = view.realtime_ticks(stamps, T)
    assert ticks.tolist() == list(range(50))
    assert late[0] == pytest.approx(40e-6, abs=1e-9) and late[30] == pytest.approx(0.3 * T, abs=1e-9)
    assert np.abs(np.delete(late, [0, 30])).max() < 1e-9


def test_ticks_skipped_leaves_out_the_shutdown_sync():
    # ticks 0 1 2 5 6 (three skipped before the 4th SYNC), then the shutdown's SYNC 40 ticks on,
    # with no command after it (it applies the drives' quick stop): the gap before it is no skip
    ticks = np.array([0, 1, 2, 5, 6, 46])
    commands = np.array([[1.0, 2.0]] * 5 + [[np.nan, np.nan]])
    assert view.ticks_skipped(ticks, commands) == 2
    # a last SYNC that has a command is a cycle of the run: its gap counts
    assert view.ticks_skipped(ticks, np.ones((6, 2))) == 41
    assert view.ticks_skipped(ticks[:1], commands[:1]) == 0
