"""Either process killed with SIGKILL on vcan0 outside the cyclic phase (that one:
test_vcan_kill.py), through hilbridge.conformance.killrun: the master in its shutdown (the drives
safe within the heartbeat time), the drives in bring-up (the master's error, summary.json, candump
log). Every phase for either victim runs in the netns tier (tests/netns/test_netns_faults.py,
native and fast); under User-Mode Linux, slow, these two hold it for SocketCAN."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilbridge.conformance.killrun import HEARTBEAT_TIMEOUT_S, Where, kill_run

pytestmark = pytest.mark.vcan

#: the drives' timer tick and the SDO round trips of the check, under User-Mode Linux
MARGIN_S = 1.0


@pytest.mark.timing  # the drives safe within the heartbeat time plus MARGIN_S
@pytest.mark.parametrize("phase", ["shutdown"])
def test_master_killed_the_drives_go_safe(vcan0: str, tmp_path: Path, phase: str) -> None:
    r = kill_run(Where("socketcan", vcan0), "master", phase, tmp_path)
    print(f"\n[vcan] {r.line()}")
    assert r.drives_safe_after_s is not None and r.drives_safe_after_s <= HEARTBEAT_TIMEOUT_S + MARGIN_S, r.line()
    assert not r.problems, r.line()
    if r.landed != "bringup":
        assert r.log_cycles > 0 and r.rrd_readable, r.line()


@pytest.mark.parametrize("phase", ["bringup"])
def test_drives_killed_the_master_says_so(vcan0: str, tmp_path: Path, phase: str) -> None:
    r = kill_run(Where("socketcan", vcan0), "drives", phase, tmp_path)
    print(f"\n[vcan] {r.line()}")
    assert not r.problems and r.summary_failed is not None, r.line()
    if phase == "shutdown":
        assert r.master_exit == 143 and "interrupted (SIGTERM)" in r.summary_failed["error"], r.line()
        assert r.rrd_readable and r.log_cycles >= r.summary_failed["cycles_completed"], r.line()
    else:
        assert r.master_exit == 2 and r.master_last_line.startswith("hilbridge: error: "), r.line()
