"""The master against drives that are not ours, in their own process: canopen's ``LocalNode``
drives of ``tests/foreign/localnode_drive.py`` on python-can's ``udp_multicast`` (where every
sender also receives its own frames), bring-up, lockstep cycles with a torque, shutdown."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np

from hilbridge.busrun import master_config
from hilbridge.config import load_config
from hilbridge.master import Master

DRIVE = Path(__file__).resolve().parents[1] / "foreign" / "localnode_drive.py"
PRODUCT_CODE = 0x0000C402  # localnode_drive.FOREIGN_PRODUCT_CODE
CYCLES = 200


def test_master_against_localnode_drives_in_their_own_process(group_port, tmp_path):
    group, port = group_port
    ready, err_path = tmp_path / "drives.ready", tmp_path / "drives.stderr"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, str(DRIVE), "--channel", group, "--port", str(port),
                                 "--ready-file", str(ready)], stdout=subprocess.DEVNULL, stderr=err)
    try:
        t0 = time.monotonic()
        while not ready.exists():
            assert proc.poll() is None and time.monotonic() - t0 < 60, err_path.read_text()
            time.sleep(0.05)
        cfg = load_config()
        cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, product_code=PRODUCT_CODE))
        bus = can.Bus(interface="udp_multicast", channel=group, port=port)
        try:
            with Master(bus, master_config(cfg)) as master:
                report = master.bring_up()
                assert report.enabled == set(cfg.node_ids)
                tau = np.full(len(cfg.node_ids), 1.0)
                for _ in range(CYCLES):
                    assert master.sync_and_collect().complete
                    master.send_commands(tau)
                net = master.network
            assert net.counters.foreign == 0
            assert not master.shutdown_report.problems, master.shutdown_report
        finally:
            bus.shutdown()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
    text = err_path.read_text()
    final = [line for line in text.splitlines() if "final" in line]
    assert rc == 0 and final and ", errors 0" in final[-1], text
    assert int(final[-1].split("syncs ")[1].split(",")[0]) >= CYCLES + 1  # plus the shutdown's SYNC
