"""The control side of the live telemetry: the shared rows the loop writes, the sender process
that reads them, and what happens when either side stops early."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from firmware_sim.physics import build_plant
from hilbridge.config import load_config
from hilbridge.experiment.runner import DirectLink, run_law
from hilbridge.model import build_robot
from hilbridge.telemetry import columns
from hilbridge.telemetry import entities as ent
from hilbridge.telemetry import readback
from hilbridge.telemetry.options import TelemetrySpec, open_run
from hilbridge.telemetry.shared import ROWS, SharedReader, SharedRows
from hilbridge.telemetry.stream import RunTelemetry
from hilbridge.trajectory import make_trajectory


def _setup(trajectory_period_s: float = 0.5):
    cfg = load_config()
    cfg = dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=trajectory_period_s))
    robot = build_robot(cfg)
    return cfg, robot, make_trajectory(cfg.trajectory, robot, source=cfg.source_path)


class _Link(DirectLink):
    """The plant coupled directly; ``on_cycle(k)`` before each sample (a test's hook)."""

    def __init__(self, cfg, robot, traj, on_cycle=None):
        plant = build_plant(cfg, robot=robot)
        plant.reset_at_rest(traj(0.0)[0])
        super().__init__(plant, cfg.control.period_s)
        self.on_cycle = on_cycle

    def sample(self):
        if self.on_cycle is not None:
            self.on_cycle(self.cycles)
        return super().sample()


def _run(tmp_path, on_cycle=None, periods=1):
    cfg, robot, traj = _setup()
    link = _Link(cfg, robot, traj, on_cycle)
    tel = open_run(TelemetrySpec("save", str(tmp_path), recording_id="test"), "adaptive", cfg, link)
    assert tel is not None
    link.telemetry = tel
    return cfg, robot, traj, link, tel


def test_the_loop_writes_its_rows_into_the_shared_block_and_gets_them_back_private(tmp_path):
    cfg, robot, traj = _setup()
    link = _Link(cfg, robot, traj)
    rec = run_law(cfg, robot, "adaptive", link, traj, periods=1)  # the reference, without telemetry
    seen = {}

    def look(k):
        if k == 300:  # mid-run: the run's arrays are views of the block, its rows there as written
            tel = link2.telemetry
            r = SharedReader(tel.shared.name, tel.shared.layout)
            seen["rows"] = r.rows()
            seen["q"] = np.array(r.arrays["q"][:300])
            seen["theta"] = np.array(r.arrays["theta"][:300])
            seen["e"] = np.array(r.arrays["e"][:300])
            seen["q_is_shared"] = tel.shared.run.q.base is not None and not tel.shared.run.q.flags.owndata

    _, _, _, link2, tel = _run(tmp_path, look)
    got = run_law(cfg, robot, "adaptive", link2, traj, periods=1)
    tel.close()
    assert seen["rows"] == 300 and seen["q_is_shared"]
    np.testing.assert_array_equal(seen["q"], rec.q[:300])
    np.testing.assert_array_equal(seen["theta"], rec.measured["motor_position_rad"][:300])
    assert np.all(np.isfinite(seen["e"]))
    # after the run: the same values, in the run's own memory (the block is gone)
    assert got.q.flags.owndata and got.measured["motor_position_rad"].flags.owndata
    np.testing.assert_array_equal(got.q, rec.q)
    np.testing.assert_array_equal(got.p_hat, rec.p_hat)
    assert tel.sent == rec.cycles and tel.failed is None
    assert not Path(f"/dev/shm/{tel.shared.name}").exists()


def test_put_copies_the_steps_signals_and_counts_the_row():
    cfg, robot, traj = _setup()
    n = robot.n
    rec = type("R", (), {})()
    rec.q = np.full((10, n), np.nan)
    rec.q_d, rec.s, rec.tau, rec.tau_m = np.zeros((10, n)), rec.q.copy(), rec.q.copy(), rec.q.copy()
    rec.p_hat, rec.measured = np.full((10, 3), np.nan), {"statusword": np.full((10, n), -1, dtype=np.int64)}
    rec.measured["statusword"][0] = 0x637
    shared = SharedRows(rec, 3)
    try:
        info = type("I", (), dict(q_error=np.arange(n) + 1.0, v_est=np.arange(n) + 2.0, tau_d=np.arange(n) + 3.0,
                                  torque_clamped=np.array([True] + [False] * (n - 1)),
                                  desired_clamped=np.zeros(n, bool), adapting=True))()
        shared.put(0, info)
        x = shared.arrays
        assert shared.header[ROWS] == 1 and shared.header[2] == 4  # one row, the statusword bound
        np.testing.assert_array_equal(x["e"][0], info.q_error)
        np.testing.assert_array_equal(x["tau_d"][0], info.tau_d)
        assert x["torque_clamped"][0, 0] and x["adapting"][0] and not x["adapting"][1]
        assert x["statusword"][0, 0] == 0x637 and rec.measured["statusword"] is x["statusword"]
        assert np.isnan(x["e"][1]).all()  # a row not put (stale, or not yet) stays NaN
        shared.publish(4)
        assert shared.header[ROWS] == 4
    finally:
        shared.close()
    assert rec.q.flags.owndata and rec.measured["statusword"].flags.owndata


def test_a_failure_of_the_loop_leaves_the_recording_complete_up_to_it(tmp_path):
    def fail(k):
        if k == 437:
            raise RuntimeError("the loop's crash")

    cfg, robot, traj, link, tel = _run(tmp_path, fail)
    with pytest.raises(RuntimeError) as exc:
        run_law(cfg, robot, "adaptive", link, traj, periods=1)
    tel.close()
    partial = exc.value.hilbridge_partial  # type: ignore[attr-defined]
    rec = readback.read(tmp_path / "adaptive.rrd")
    c, v = rec.scalars[ent.joint("adaptive", "joint2", "position")]
    assert np.array_equal(c, np.arange(437)) and partial.cycles == 437
    np.testing.assert_array_equal(v[:, 0], partial.q[:, 0])
    assert tel.failed is None and tel.sent == 437


def test_the_sender_killed_mid_run_the_run_goes_on_and_says_so_once(tmp_path, capfd):
    cfg, robot, traj = _setup()
    reference = run_law(cfg, robot, "adaptive", _Link(cfg, robot, traj), traj, periods=1)

    def kill(k):
        if k == 200:
            os.kill(tel.sender.pid, signal.SIGKILL)
        if k == 201:
            time.sleep(0.3)  # the next round (the loop's tick) sees it

    cfg, robot, traj, link, tel = _run(tmp_path, kill)
    got = run_law(cfg, robot, "adaptive", link, traj, periods=1)
    tel.close()
    err = capfd.readouterr().err
    assert err.count("telemetry off") == 1 and "ended (exit status -9)" in err, err
    np.testing.assert_array_equal(got.q, reference.q)
    np.testing.assert_array_equal(got.p_hat, reference.p_hat)


def test_a_sender_that_stops_does_not_hold_up_the_end_of_the_run(tmp_path, capfd, monkeypatch):
    """A viewer that stopped reading, or a sender stopped (SIGSTOP): the loop never waits for it,
    and the end of the run waits at most STOP_TIMEOUT_S, then says so once."""
    monkeypatch.setattr(RunTelemetry, "STOP_TIMEOUT_S", 0.5)

    def stop(k):
        if k == 100:
            os.kill(tel.sender.pid, signal.SIGSTOP)

    cfg, robot, traj, link, tel = _run(tmp_path, stop)
    try:
        got = run_law(cfg, robot, "adaptive", link, traj, periods=1)
        t0 = time.perf_counter()
        tel.close()
        assert time.perf_counter() - t0 < 3.0
    finally:
        if tel.sender.alive():
            os.kill(tel.sender.pid, signal.SIGKILL)
    assert got.cycles == 500
    err = capfd.readouterr().err
    assert err.count("did not take the last rows in time") == 1 and err.count("telemetry off") == 1, err
    assert not tel.sender.alive()


_KILLED_CHILD = """
import dataclasses, sys
from hilbridge.config import load_config
from hilbridge.model import build_robot
from hilbridge.trajectory import make_trajectory
from hilbridge.experiment.runner import run_law
from hilbridge.telemetry.options import TelemetrySpec, open_run
sys.path.insert(0, sys.argv[2])
from test_stream import _Link
cfg = load_config()
cfg = dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=0.2))
robot = build_robot(cfg)
traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
link = _Link(cfg, robot, traj)
tel = open_run(TelemetrySpec("save", sys.argv[1], recording_id="killed"), "adaptive", cfg, link)
link.telemetry = tel
print("sender", tel.sender.pid, flush=True)
run_law(cfg, robot, "adaptive", link, traj, periods=50,
        progress=lambda law, done, total: print("period", done, flush=True))
"""


def test_the_control_process_killed_the_sender_sends_what_the_loop_wrote(tmp_path):
    """SIGKILL of the control process mid-run: the sender sees its parent gone, sends every row
    the loop had written and ends; the .rrd holds each cycle from 0 on, none missing."""
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_CHILD, str(tmp_path), str(Path(__file__).parent)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    sender = int(proc.stdout.readline().split()[1])
    periods = 0
    for line in proc.stdout:
        periods = int(line.split()[1])
        if periods >= 3:
            break
    proc.kill()
    proc.wait(30)
    end = time.monotonic() + 60
    while time.monotonic() < end:
        try:
            os.kill(sender, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.kill(sender, signal.SIGKILL)
        pytest.fail("the sender did not end after its parent was killed")
    rec = readback.read(tmp_path / "adaptive.rrd")
    c, v = rec.scalars[ent.joint("adaptive", "joint2", "position")]
    assert len(c) >= 3 * 200 and np.array_equal(c, np.arange(len(c)))
    assert np.all(np.isfinite(v[:, 0]))


def test_the_merge_leaves_out_a_law_stopped_before_its_first_row(tmp_path, capfd):
    """A law interrupted between its stream being made and its first row leaves a part with no
    recording store: the merge writes the others and says which."""
    from hilbridge.telemetry import readback
    from hilbridge.telemetry.options import TelemetrySession

    session = TelemetrySession("save", str(tmp_path / "telemetry.rrd"), laws=("adaptive", "baseline"),
                               joint_names=("joint2", "joint4"))
    with session:
        assert session.parts is not None
        for law, rows in (("adaptive", 5), ("baseline", 0)):
            rec = rr.RecordingStream("hilbridge", recording_id=session.recording_id, send_properties=False)
            rec.save(session.parts / f"{law}.rrd")
            if rows:
                block = columns.Block(np.arange(rows), 0.001)
                block.scalars(f"{law}/joint/joint2/torque_rate", np.arange(rows, dtype=float))
                block.send(rec)
            rec.flush()
            rec.disconnect()
    assert "wrote" in capfd.readouterr().err
    rec = readback.read(tmp_path / "telemetry.rrd")
    assert rec.laws() == ["adaptive"] and not (tmp_path / ".telemetry.rrd.parts").exists()


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2, reason="needs Linux, 2 CPUs")
def test_the_sender_lowers_itself_off_the_control_cpu():
    """A control process pinned to one CPU (``--cpu``): the sender it starts runs on the others, at
    SCHED_OTHER, niced (it inherited the pinning, and would inherit SCHED_FIFO)."""
    from hilbridge.telemetry.sender import NICE

    before = os.sched_getaffinity(0)
    control = min(before)
    os.sched_setaffinity(0, {control})
    try:
        child = subprocess.run([sys.executable, "-c", "import json, os; from hilbridge.telemetry.sender import "
                                "lower_priority; lower_priority(); print(json.dumps([sorted(os.sched_getaffinity(0)), "
                                "os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0)]))"],
                               capture_output=True, text=True, timeout=60)
    finally:
        os.sched_setaffinity(0, before)
    cpus, policy, nice = json.loads(child.stdout)
    assert cpus and control not in cpus, child.stdout + child.stderr
    assert policy == os.SCHED_OTHER and nice >= NICE


def test_the_loops_tick_runs_a_round_every_flush_and_never_close_before_a_tick():
    # the round runs on the loop's own thread (a thread of its own held the interpreter lock at any
    # instant of the cycle, right before a tick too); in real time only with ROUND_MIN_S left
    tel = RunTelemetry.__new__(RunTelemetry)
    rounds: list[float] = []
    tel._round = lambda: rounds.append(time.perf_counter())  # type: ignore[method-assign]
    tel.flush_s, tel.failed = 0.05, None
    next_tick = [None]

    class Cycle:
        def next_tick_s(self):
            return next_tick[0]

    class Master:
        cycle = Cycle()

    tel.master = Master()
    tel._next_round_s = time.perf_counter() + 10.0
    tel.tick()
    assert rounds == []  # not due
    tel._next_round_s = 0.0
    tel.tick()
    assert len(rounds) == 1 and tel._next_round_s - rounds[0] > 0.04  # due: one round, the next a flush on
    tel.tick()
    assert len(rounds) == 1
    tel._next_round_s = 0.0
    next_tick[0] = time.perf_counter() + 0.5 * RunTelemetry.ROUND_MIN_S
    tel.tick()
    assert len(rounds) == 1  # too close to the next tick: a later cycle
    next_tick[0] = time.perf_counter() + 10 * RunTelemetry.ROUND_MIN_S
    tel.tick()
    assert len(rounds) == 2
