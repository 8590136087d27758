"""The conformance suite (hilbridge.conformance) against the emulated generic CiA 402 drive.

This drive has TPDO1 and RPDO1 fixed (sub-index 0 read-only, as CiA 301 allows): the checks that
remap a PDO take the first one whose mapping it lets change (TPDO2.., RPDO2..), so every check
passes or is n/a (those that need the emulator's vendor objects).
"""

from __future__ import annotations

import uuid

import pytest
from can.interfaces.virtual import VirtualBus

from firmware_sim.drive import DriveHost
from hilbridge.conformance.runner import run
from hilbridge.protocol import profile
from tests.conformance.conftest import NODE, RestPlant

# the suite times the drive's heartbeats and SDO answers on its own timer thread
pytestmark = pytest.mark.timing


@pytest.fixture(scope="module")
def report():
    channel = f"conf-generic-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    try:
        with DriveHost(drive_bus, RestPlant(), [NODE], 0.001, tick_s=0.002,
                       profiles={NODE: profile.binding("generic_cia402", NODE)}):
            yield run(bus, NODE, timing_slack_s=0.04)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def test_suite_on_the_generic_drive(report):
    assert not report.emulator  # another product code: the emulator's vendor checks are n/a
    failed = {r.id: r.detail for r in report.results if r.result == "fail"}
    assert not failed, "\n\n".join(f"{k}: {d}" for k, d in failed.items())
    passed = [r.id for r in report.results if r.result == "pass"]
    assert len(passed) >= 155
    remapped = {r.id for r in report.results if r.id in ("pdo.remap", "pdo.type_1", "sync.counter")}
    assert remapped <= set(passed), "remapped on a PDO the drive lets change"
    # the state machine, SDO, NMT and heartbeat groups pass whole on it
    for group in ("nmt", "sdo", "cia402", "heartbeat"):
        assert not [k for k in failed if k.startswith(group + ".")], group
    na = {r.id for r in report.results if r.result == "n/a"}
    assert "cia402.fault" in na  # needs the emulator's vendor object 0x2011


def test_remapping_checks_are_na_where_every_mapping_is_fixed():
    """A drive whose every PDO mapping is fixed (each count refused with 0x06010002): the checks
    that would remap say n/a and why, none fails."""
    from hilbridge.errors import SdoAbortError
    from hilbridge.protocol.constants import SdoAbort

    channel = f"conf-fixed-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    ids = ["pdo.remap", "pdo.type_1", "pdo.map_not_mappable", "pdo.map_rpdo_read_only", "sync.without_counter"]
    try:
        with DriveHost(drive_bus, RestPlant(), [NODE], 0.001, tick_s=0.002,
                       profiles={NODE: profile.binding("generic_cia402", NODE)}) as host:
            store = host.nodes[NODE].store
            for index in (*range(0x1600, 0x1604), *range(0x1A00, 0x1A04)):
                before = store.validators.get(index)

                def fixed(i, s, v, before=before):
                    if s == 0:
                        raise SdoAbortError(NODE, i, s, SdoAbort.READ_ONLY, "fixed mapping")
                    if before is not None:
                        before(i, s, v)
                store.validators[index] = fixed
            rep = run(bus, NODE, ids=ids, timing_slack_s=0.04)
    finally:
        bus.shutdown()
        drive_bus.shutdown()
    got = {r.id: (r.result, r.detail) for r in rep.results}
    assert set(got) == set(ids)
    for cid, (result, detail) in got.items():
        assert result == "n/a" and "mapping of the node is fixed" in detail, (cid, result, detail)


def test_conformance_command_emulates_the_configs_drives(tmp_path, capsys):
    """``hilbridge conformance --emulator --config configs/lwr2_generic.yaml``: the emulated drive is
    the config's (generic, fixed TPDO1): identity not ours, the remap check on TPDO2."""
    import json

    from hilbridge.cli import main

    out = tmp_path / "c.json"
    rc = main(["conformance", "--emulator", "--config", "configs/lwr2_generic.yaml", "--node", "1",
               "--check", "pdo.remap", "--check", "pdo.tpdo1_cob_id", "--json", str(out)])
    capsys.readouterr()
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["emulator"] is False  # the generic drive's identity, not the hilbridge joint's
    assert {c["id"]: c["result"] for c in d["checks"]} == {"pdo.remap": "pass", "pdo.tpdo1_cob_id": "pass"}
