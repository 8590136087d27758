"""The conformance suite on SocketCAN vcan0 against firmware-sim in its own process: every check
passes, as on the virtual bus in one process (tests/conformance/test_suite.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


@pytest.mark.timing  # inhibit times, event timers and heartbeats measured over the bus
def test_conformance_suite_against_firmware_sim(vcan0: str, tmp_path: Path) -> None:
    ready, log = tmp_path / "sim.ready", tmp_path / "sim.stderr"
    sim = subprocess.Popen([str(BIN / "firmware-sim"), "--interface", "socketcan", "--channel", vcan0,
                            "--ready-file", str(ready), "--status-s", "0"],
                           stdout=subprocess.DEVNULL, stderr=open(log, "w"), cwd=ROOT)
    try:
        t0 = time.monotonic()
        while not ready.exists():
            if sim.poll() is not None or time.monotonic() - t0 > 60:
                pytest.fail(f"firmware-sim did not start: {log.read_text()}")
            time.sleep(0.05)
        out = tmp_path / "conformance.json"
        # under User-Mode Linux every frame is a ptrace round trip and firmware-sim ticks every 10 ms:
        # the timing checks get 50 ms of slack on top of 10 %
        res = subprocess.run([str(BIN / "hilbridge"), "conformance", "--interface", "socketcan", "--channel", vcan0,
                              "--node", "1", "--json", str(out), "--quiet", "--timing-slack-ms", "50"],
                             capture_output=True, text=True, cwd=ROOT, timeout=900)
        assert res.returncode == 0, res.stdout[-6000:] + res.stderr[-2000:]
        doc = json.loads(out.read_text())
        assert doc["emulator"] is True and len(doc["checks"]) >= 80
        assert doc["summary"] == {"pass": len(doc["checks"]), "fail": 0, "n/a": 0}, res.stdout[-6000:]
        print(f"\n[vcan] {res.stdout.strip().splitlines()[-2]}")
    finally:
        sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
