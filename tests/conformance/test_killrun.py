"""hilbridge.conformance.killrun's judgement of a candump log left by a killed run: where the
kill landed (by the lines' time stamps), a torn last line, an unreadable line; on a log of a real
run of the master and emulated drives (virtual bus, lockstep), cut as a SIGKILL would cut it."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from firmware_sim.drive import DriveHost
from hilbridge.conformance.killrun import KillResult, _judge_log
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig
from hilbridge.protocol.od import load_dictionary
from hilbridge.signals import DriveCommands

from .conftest import RestPlant

NODES = (1, 2)


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """The candump log of bring-up, 30 cycles and the shutdown."""
    log = tmp_path_factory.mktemp("killrun") / "adaptive.log"
    d = load_dictionary(1).defaults()
    cfg = MasterConfig(BringUpConfig(NODES, int(d[(0x1018, 1)]), int(d[(0x1018, 2)]), torque_limit_nm=20.0),
                       period_s=0.001, mode=ClockMode.LOCKSTEP, deadline_s=0.1)
    channel = f"kr-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    try:
        with DriveHost(drive_bus, RestPlant(len(NODES)), NODES, 0.001, clock="lockstep"):
            with Master(bus, cfg, log_path=log) as m:
                m.bring_up()
                for _ in range(30):
                    m.exchange(DriveCommands(np.zeros(len(NODES))))
    finally:
        bus.shutdown()
        drive_bus.shutdown()
    return log


def _stamps(log: Path) -> list[tuple[float, str]]:
    return [(float(line.split()[0].strip("()")), line) for line in log.read_text().splitlines()]


def _judge(log: Path, t_kill: float) -> KillResult:
    r = KillResult("drives", "?", "")
    _judge_log(log, r, t_kill)
    return r


def test_where_the_kill_landed_follows_the_time_stamps(run_log):
    lines = _stamps(run_log)
    first_sync = next(t for t, line in lines if " 080#" in line)
    first_qs = next(t for t, line in lines if t > first_sync and "#2B40600002" in line.replace(" ", ""))
    assert _judge(run_log, first_sync - 1e-6).landed == "bringup"
    assert _judge(run_log, first_qs - 1e-6).landed == "cyclic"
    whole = _judge(run_log, float("inf"))
    assert whole.landed == "shutdown" and not whole.problems
    assert whole.log_lines == len(lines) and whole.log_cycles >= 30


def test_a_torn_last_line_is_the_kill_s_and_an_unreadable_one_is_a_problem(run_log, tmp_path):
    text = run_log.read_text()
    torn = tmp_path / "torn.log"
    torn.write_text(text[: len(text) - 7])  # the kill cut the last line
    r = _judge(torn, float("inf"))
    assert r.log_torn_last_line and not r.problems and r.log_lines == len(text.splitlines()) - 1
    assert r.log_cycles >= 30  # the replay reads the whole lines
    bad = tmp_path / "bad.log"
    lines = text.splitlines()
    bad.write_text("\n".join(lines[:5] + ["(12.5) vcan0 zz#00 R"] + lines[5:]) + "\n")
    r = _judge(bad, float("inf"))
    assert r.problems[0] == "bad.log: line 6 unreadable: '(12.5) vcan0 zz#00 R'"
    assert len(r.problems) == 2 and r.problems[1].startswith("bad.log: the replay fails")


def test_no_log_at_all(tmp_path):
    assert _judge(tmp_path / "missing.log", 0.0).landed == "before the log was opened"
