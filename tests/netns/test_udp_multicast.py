"""The master and the emulated drives on python-can's udp_multicast, where every sender also
receives its own frames: hilbridge.busport sends from a socket of its own that the bus's socket
filters out, so the copies never arrive; on python-can's own path (``HILBRIDGE_BUSPORT=generic``)
they arrive and are dropped unseen (not counted, not recorded, not answered).

- one process, two bus objects (two sockets of one group): bring-up and lockstep cycles;
- the canopen package's SDO client against the emulated drives: every request answered once;
- two processes: ``firmware-sim`` and the master.
"""

from __future__ import annotations

import time
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from firmware_sim.drive import DriveHost
from firmware_sim.physics import build_plant
from hilbridge.benchmarks.processes import firmware_sim
from hilbridge.busport import GENERIC_ENV
from hilbridge.busrun import master_config
from hilbridge.config import load_config
from hilbridge.master import Master
from hilbridge.protocol.od import DEFAULT_EDS_PATH

CYCLES = 200


def _bus(group_port: tuple[str, int]) -> can.BusABC:
    group, port = group_port
    return can.Bus(interface="udp_multicast", channel=group, port=port)


def _log_lines(path: Path) -> list[tuple[int, str]]:
    """(COB-ID, 'R' or 'T') of every line of a candump log."""
    out = []
    for line in path.read_text().splitlines():
        _, _, frame, direction = line.split()
        out.append((int(frame.split("#")[0], 16), direction))
    return out


def _settle(host: DriveHost, timeout_s: float = 2.0) -> None:
    """Wait until the copies of everything the host sent have come back (loopback is fast);
    with the port's filter nothing comes back: a short wait for anything that would."""
    if host.own_echo is None:
        time.sleep(0.2)
        return
    t0 = time.monotonic()
    while len(host.own_echo) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.01)


@pytest.fixture(params=["port", "generic"])
def path(request, monkeypatch) -> str:
    """'port': hilbridge.busport's socket of its own (the copies never come back); 'generic':
    python-can's send (every copy comes back and is dropped by the own-echo filter)."""
    if request.param == "generic":
        monkeypatch.setenv(GENERIC_ENV, "generic")
    return request.param


def test_master_and_drives_in_one_process_drop_their_own_frames(group_port, tmp_path, path):
    cfg = load_config()
    plant = build_plant(cfg)
    drive_bus, master_bus = _bus(group_port), _bus(group_port)
    log = tmp_path / "master.log"
    try:
        host = DriveHost(drive_bus, plant, cfg.node_ids, cfg.control.period_s, clock="lockstep")
        with host:
            with Master(master_bus, master_config(cfg), log_path=log) as master:
                assert master.network.own_echo is not None, "udp_multicast loops back: the filter is on"
                master.bring_up()
                tau = np.zeros(len(cfg.node_ids))
                for _ in range(CYCLES):
                    s = master.sync_and_collect()
                    assert s.complete
                    master.send_commands(tau)
                net = master.network
            _settle(host)
        assert host.counters.syncs >= CYCLES
        assert host.counters.foreign == 0, list(host.counters.errors)
        if path == "port":
            assert host.own_echo is None and not host.port.echoes_sent
            assert not net.port.echoes_sent
        else:
            assert host.own_echo is not None and host.own_echo.dropped == host.counters.frames_out
            assert host.own_echo.lost == 0
        assert net.counters.foreign == 0
        # the log: the master's own frames appear once, as sent (T), never as received (R)
        lines = _log_lines(log)
        assert sum(1 for _, d in lines if d == "R") == net.counters.received
        sent_ids = {cob for cob, d in lines if d == "T"}
        assert not [(hex(c), d) for c, d in lines if d == "R" and c in sent_ids]
        assert sum(1 for c, d in lines if c == 0x80 and d == "T") >= CYCLES
    finally:
        drive_bus.shutdown()
        master_bus.shutdown()


def test_canopen_package_sdo_client_gets_one_answer_per_request(group_port):
    cfg = load_config()
    drive_bus = _bus(group_port)
    spy = _bus(group_port)  # a third socket of the group: sees every frame once
    network = canopen.Network()
    try:
        host = DriveHost(drive_bus, build_plant(cfg), cfg.node_ids, cfg.control.period_s)
        with host:
            group, port = group_port
            network.connect(interface="udp_multicast", channel=group, port=port)
            node = network.add_node(cfg.node_ids[0], str(DEFAULT_EDS_PATH))
            while spy.recv(0.05) is not None:  # boot-ups and heartbeats so far
                pass
            requests = 10
            for _ in range(requests):
                assert node.sdo[0x1000].raw == 0x00020192  # device type: CiA 402 servo drive
            answers = 0
            while (m := spy.recv(0.2)) is not None:
                answers += m.arbitration_id == 0x580 + cfg.node_ids[0]
            assert answers == requests
            network.disconnect()
            _settle(host)
        assert host.counters.foreign == 0
    finally:
        drive_bus.shutdown()
        spy.shutdown()


def test_firmware_sim_in_its_own_process_counts_no_frame_of_its_own(group_port, tmp_path):
    group, port = group_port
    err = tmp_path / "sim.stderr"
    with firmware_sim(["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}",
                       "--status-s", "0"], err):
        cfg = load_config()
        bus = _bus(group_port)
        try:
            with Master(bus, master_config(cfg)) as master:
                master.bring_up()
                tau = np.zeros(len(cfg.node_ids))
                for _ in range(CYCLES):
                    assert master.sync_and_collect().complete
                    master.send_commands(tau)
                net = master.network
            assert net.own_echo is not None and net.counters.foreign == 0
            # the port's frames never come back; python-can's periodic heartbeat (bring-up) does
            assert net.own_echo.dropped < net.counters.sent - CYCLES
        finally:
            bus.shutdown()
    final = [line for line in err.read_text().splitlines() if "final" in line]
    assert final and ", foreign 0," in final[-1], err.read_text()
    syncs = int(final[-1].split("syncs ")[1].split(",")[0])
    assert syncs >= CYCLES


def test_canopen_package_as_the_master_runs_the_law_against_the_drives(group_port):
    """The peer master of hilbridge.benchmarks.canopen_peer (RemoteNode from our EDS, PDOs read,
    configured and saved by SDO, SYNC, callbacks, RPDOs) closes the loop: no stale cycle."""
    from hilbridge.benchmarks.canopen_peer import run_theirs

    cfg = load_config()
    drive_bus = _bus(group_port)
    try:
        host = DriveHost(drive_bus, build_plant(cfg), cfg.node_ids, cfg.control.period_s)
        with host:
            out = run_theirs(*group_port, cycles=50, warmup=10)
            _settle(host)
        assert out["stale"] == 0 and out["cycles"] == 50
        assert host.counters.foreign == 0 and host.counters.malformed == 0
        assert all(n.counters.rpdos_received >= 60 for n in host.nodes.values())
    finally:
        drive_bus.shutdown()
