"""firmware-sim --rerun: the drive side's recording, read back (firmware_sim/telemetry.py)."""

from __future__ import annotations

import threading
import time
import uuid

import can
import numpy as np
import pytest

from firmware_sim import cli as firmware_cli
from firmware_sim.telemetry import DriveRecorder
from hilbridge.config import load_config
from hilbridge.model import build_robot
from hilbridge.protocol import codec
from hilbridge.protocol.constants import EmcyCode
from hilbridge.telemetry import readback
from hilbridge.trajectory import make_trajectory

SYNCS = 150


def _run_with_syncs(tmp_path, rerun: list[str], syncs: int = SYNCS) -> int:
    """firmware-sim on a virtual bus (this process: it must run in the main thread, it installs
    signal handlers) while a thread sends ``syncs`` SYNCs once the drives are up; its exit code."""
    channel = f"drive-side-{uuid.uuid4().hex[:8]}"
    ready = tmp_path / "ready"
    sent = threading.Event()

    def master() -> None:
        with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as bus:
            end = time.monotonic() + 30
            while not ready.exists() and time.monotonic() < end:
                time.sleep(0.01)
            for _ in range(syncs):
                bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
                time.sleep(0.002)
        sent.set()

    t = threading.Thread(target=master, daemon=True)
    t.start()
    rc = firmware_cli.main(["--interface", "virtual", "--channel", channel, "--clock", "lockstep", "--status-s", "0",
                            "--ready-file", str(ready), "--duration-s", "4", *rerun])
    t.join(10)
    assert sent.is_set(), "the SYNCs were not all sent while firmware-sim ran"
    return rc


def test_the_drive_side_records_every_sync_with_the_plant_and_the_node_states(tmp_path, capfd):
    path = tmp_path / "drives.rrd"
    assert _run_with_syncs(tmp_path, ["--rerun", "save", str(path)]) == 0
    err = capfd.readouterr().err
    assert f"telemetry: wrote {path} ({SYNCS} SYNCs)" in err, err
    rec = readback.read(path)
    assert rec.blueprints == 1  # the drive side's default layout
    cfg = load_config()
    robot = build_robot(cfg)
    q0 = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)(0.0)[0]
    for j, joint in enumerate(cfg.robot.joints):
        cycles, values = rec.scalars[f"drives/plant/{joint.name}/position"]
        assert np.array_equal(cycles, np.arange(SYNCS))  # every SYNC, none dropped
        assert values.shape == (SYNCS, 2) and np.all(np.isfinite(values))
        assert abs(values[0, 0] - q0[j]) < 1e-3  # the plant starts at rest at the start pose
        _, torque = rec.scalars[f"drives/plant/{joint.name}/torque"]
        assert np.all(torque[:, 1] == 0.0)  # not enabled: the drives apply no torque
    _, interval = rec.scalars["drives/sync/interval_us"]
    assert np.isnan(interval[0, 0]) and np.all(interval[1:, 0] > 0)
    for node in cfg.node_ids:
        assert [s for _, s in rec.states[f"drives/node/{node}/nmt"]] == ["pre-operational"]
        assert [s for _, s in rec.states[f"drives/node/{node}/cia402"]] == ["switch on disabled"]


def test_a_dead_viewer_leaves_the_drives_running_and_says_so_once(tmp_path, capfd):
    from hilbridge.rerunio import free_port

    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    assert _run_with_syncs(tmp_path, ["--rerun", "connect", url], syncs=20) == 0
    err = capfd.readouterr().err
    assert err.count("telemetry off: nobody listens at") == 1, err


def test_a_bad_rerun_choice_is_a_one_line_error(capsys):
    with pytest.raises(SystemExit) as exc:
        firmware_cli.main(["--rerun", "record"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--rerun: unknown mode 'record'" in err[-1], err


def test_an_emcy_sent_is_an_event_with_its_meaning():
    r = DriveRecorder((1, 2), rows=8)
    r.emcy([codec.encode_emcy(2, EmcyCode.HEARTBEAT_LOST, 0x11), codec.encode_sync()])
    assert r.events == [(0, "ERROR", "node 2 sent EMCY 0x8130 (HEARTBEAT_LOST), error register 0x11")]
