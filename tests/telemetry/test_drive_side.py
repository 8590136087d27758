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
        assert torque.shape[1] == 4 and np.all(torque[:, 1:3] == 0.0)  # not enabled: no command, no torque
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


def test_the_commanded_torque_is_recorded_before_the_drives_limit():
    """5 N m commanded against a 0x6072 limit of 1.76 N m: the row holds the command (5 N m), the
    torque applied (1.76 N m) and the limit flag."""
    from types import SimpleNamespace

    from firmware_sim.drive import DriveNode
    from hilbridge.protocol import pdo
    from hilbridge.protocol.constants import NmtCommand
    from hilbridge.protocol.frames import Frame

    node = DriveNode(5)
    node.boot(0.0)
    node.handle(codec.encode_nmt(NmtCommand.START, 5), 0.0)

    def sdo(index, value):
        node.handle(codec.sdo_download_expedited(5, index, 0, value.to_bytes(2, "little", signed=value < 0)), 0.0)

    sdo(0x6072, 10)  # 1 % of 176 N m rated
    for cw in (0x06, 0x07, 0x0F):
        sdo(0x6040, cw)
    node.handle(Frame(0x205, pdo.pack(pdo.RPDO_SINGLE, [500, 0x0F])), 0.0)  # 5 N m (0.01 N m a count)
    sample = {"link_position_rad": 0.0, "motor_position_rad": 0.0, "joint_torque_nm": 0.0,
              "joint_torque_rate_nm_per_s": 0.0}
    node.on_sync(sample, 0.0)
    assert node.axis.commanded_torque_nm == pytest.approx(5.0)
    state = SimpleNamespace(q=np.zeros(1), v=np.zeros(1), theta=np.zeros(1), w=np.zeros(1))
    host = SimpleNamespace(plant=SimpleNamespace(state=state, joint_torque=lambda: np.zeros(1)), nodes={5: node})
    r = DriveRecorder((5,), rows=4)
    r.record(host, 0.0)
    assert r.commanded[0, 0] == pytest.approx(5.0) and r.applied[0, 0] == pytest.approx(1.76) and r.limited[0, 0] == 1
