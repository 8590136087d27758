"""SocketCAN vcan0 end to end: python-can between processes, candump logs, cansend."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.vcan

PING_ID, PONG_ID, QUIT_ID = 0x100, 0x101, 0x1FF

# The echo peer: a separate Python process with its own socket on vcan0.
ECHO_PEER = textwrap.dedent(
    f"""
    import can, sys
    bus = can.Bus(interface="socketcan", channel=sys.argv[1],
                  can_filters=[{{"can_id": {PING_ID}, "can_mask": 0x7FF}},
                               {{"can_id": {QUIT_ID}, "can_mask": 0x7FF}}])
    print("ready", flush=True)
    try:
        while True:
            msg = bus.recv(timeout=30)
            if msg is None or msg.arbitration_id == {QUIT_ID}:
                break
            bus.send(can.Message(arbitration_id={PONG_ID}, data=msg.data, is_extended_id=False))
    finally:
        bus.shutdown()
    """
)


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def test_round_trip_between_two_processes(vcan0: str, capsys: pytest.CaptureFixture[str]) -> None:
    n = 500
    peer = subprocess.Popen(
        [sys.executable, "-c", ECHO_PEER, vcan0], stdout=subprocess.PIPE, text=True
    )
    bus = can.Bus(
        interface="socketcan", channel=vcan0, can_filters=[{"can_id": PONG_ID, "can_mask": 0x7FF}]
    )
    try:
        assert peer.stdout is not None
        assert peer.stdout.readline().strip() == "ready", "echo peer did not start"
        rtts: list[float] = []
        for i in range(n):
            data = i.to_bytes(2, "big") + bytes([0xA5, i % 256])
            t0 = time.perf_counter()
            bus.send(can.Message(arbitration_id=PING_ID, data=data, is_extended_id=False))
            reply = bus.recv(timeout=2.0)
            rtts.append(time.perf_counter() - t0)
            assert reply is not None, f"no echo for frame {i}"
            assert reply.arbitration_id == PONG_ID
            assert bytes(reply.data) == data
        bus.send(can.Message(arbitration_id=QUIT_ID, data=b"", is_extended_id=False))
        assert peer.wait(timeout=10) == 0
    finally:
        bus.shutdown()
        if peer.poll() is None:
            peer.kill()
            peer.wait()
    ms = [r * 1e3 for r in rtts]
    med, p99, worst = statistics.median(ms), _percentile(ms, 0.99), max(ms)
    with capsys.disabled():
        print(
            f"\n[vcan] python-can round trip over {vcan0} between two processes, {n} frames "
            f"({os.environ.get('VCAN_RUN', 'unknown')}): median {med:.3f} ms, "
            f"p99 {p99:.3f} ms, max {worst:.3f} ms"
        )
    assert med < 50.0, f"median round trip {med:.1f} ms: vcan0 is not usable for HIL timing"


def _frames_to_send() -> list[can.Message]:
    frames = [
        can.Message(arbitration_id=0x000, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02\x03", is_extended_id=True),
        can.Message(arbitration_id=0x601, data=b"\x40\x41\x60\x00\x00\x00\x00\x00", is_extended_id=False),
        can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False),
    ]
    frames += [
        can.Message(arbitration_id=0x180 + k, data=k.to_bytes(4, "little"), is_extended_id=False)
        for k in range(1, 40)
    ]
    return frames


def _key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data))


def _wait_for_in_log(log: Path, needle: str, timeout: float, poke=None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poke is not None:
            poke()
        if log.exists() and needle in log.read_text(errors="replace"):
            return
        time.sleep(0.05)
    raise AssertionError(f"{needle!r} not in {log} after {timeout} s:\n{log.read_text()[-2000:]}")


def test_candump_log_has_every_frame_sent(
    vcan0: str, can_utils: dict[str, str], tmp_path: Path
) -> None:
    log = tmp_path / "candump.log"
    sent = _frames_to_send()
    # stdbuf: candump's stdout is a file, so line buffering lets us watch the log fill.
    cmd = [can_utils["candump"], "-L", vcan0]
    stdbuf = "/usr/bin/stdbuf"
    if os.path.exists(stdbuf):
        cmd = [stdbuf, "-oL", *cmd]
    with log.open("w") as out:
        dump = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, text=True)
    bus = can.Bus(interface="socketcan", channel=vcan0)
    try:
        # candump gives no ready signal: poke with a marker frame until it shows up in the log.
        marker = can.Message(arbitration_id=0x7EE, data=b"\x55", is_extended_id=False)
        _wait_for_in_log(log, "7EE#55", 10.0, poke=lambda: bus.send(marker))
        for m in sent:
            bus.send(m)
        end = can.Message(arbitration_id=0x7EF, data=b"\xee", is_extended_id=False)
        bus.send(end)
        _wait_for_in_log(log, "7EF#EE", 10.0)
    finally:
        bus.shutdown()
        dump.terminate()
        try:
            dump.wait(timeout=5)
        except subprocess.TimeoutExpired:
            dump.kill()
            dump.wait()
    text = log.read_text()
    assert f" {vcan0} " in text, f"not candump -L format:\n{text[:500]}"
    logged = list(can.CanutilsLogReader(log))
    assert logged, "CanutilsLogReader read no frame"
    assert all(m.channel == vcan0 for m in logged)
    stamps = [m.timestamp for m in logged]
    assert stamps == sorted(stamps) and stamps[0] > 1e9, "candump -L timestamps are epoch seconds"
    logged_keys = [_key(m) for m in logged]
    missing = [m for m in sent if _key(m) not in logged_keys]
    assert not missing, f"{len(missing)} of {len(sent)} frames not in candump log: {missing[:5]}"
    # Same order as sent (one sender, one socket).
    positions = [logged_keys.index(_key(m)) for m in sent]
    assert positions == sorted(positions)


def test_cansend_frame_reaches_python_can(vcan0: str, can_utils: dict[str, str]) -> None:
    bus = can.Bus(
        interface="socketcan", channel=vcan0, can_filters=[{"can_id": 0x123, "can_mask": 0x7FF}]
    )
    try:
        subprocess.run([can_utils["cansend"], vcan0, "123#DEADBEEF"], check=True, timeout=10)
        msg = bus.recv(timeout=5.0)
    finally:
        bus.shutdown()
    assert msg is not None, "frame from cansend not received"
    assert msg.arbitration_id == 0x123
    assert not msg.is_extended_id and not msg.is_remote_frame
    assert bytes(msg.data) == bytes.fromhex("DEADBEEF")
    assert msg.dlc == 4
    assert msg.channel == vcan0
