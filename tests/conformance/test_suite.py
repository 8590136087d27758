"""The conformance suite against the emulated drive on python-can's virtual bus: every check
passes, the JSON has the documented fields, docs/conformance.md is current; and the suite does
fail, with the frames, on a drive with a defect, and has the vendor checks n/a on another node."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from firmware_sim.drive.cia402_axis import Cia402Axis
from hilbridge.conformance import cli, doc
from hilbridge.conformance.framework import GROUPS, REGISTRY
from hilbridge.conformance.runner import run, summary, to_json

DOC = Path(__file__).resolve().parents[2] / "docs" / "conformance.md"
SLACK_S = 0.04
# the suite times the drive's heartbeats and SDO answers on its own timer thread
pytestmark = pytest.mark.timing


@pytest.fixture(scope="module")
def report():
    """One whole run of the suite (about 15 s), shared by the tests of this module."""
    import uuid

    from can.interfaces.virtual import VirtualBus

    from firmware_sim.drive import DriveHost

    from .conftest import NODE, RestPlant

    channel = f"conf-suite-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    try:
        with DriveHost(drive_bus, RestPlant(), [NODE], 0.001, tick_s=0.002):
            # this machine's cores are shared: the emulator's 2 ms timer thread may run tens of ms late
            yield run(bus, NODE, timing_slack_s=SLACK_S)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def test_every_check_passes_on_the_emulator(report):
    assert report.emulator
    assert len(report.results) >= 80 and len(report.results) == len(REGISTRY)
    assert {r.group for r in report.results} == set(GROUPS)
    assert min(Counter(r.group for r in report.results).values()) >= 5
    failed = [f"{r.id}: {r.detail}" for r in report.results if r.result != "pass"]
    assert not failed, "\n\n".join(failed)


def test_json_has_the_documented_fields(report, tmp_path):
    d = to_json(report, bus="virtual")
    assert d["summary"] == summary(report.results) == {"pass": len(report.results), "fail": 0, "n/a": 0}
    for c in d["checks"]:
        assert {"id", "group", "clause", "result", "detail"} <= set(c)
        assert c["result"] in ("pass", "fail", "n/a") and c["clause"].startswith("CiA")
    assert len({c["id"] for c in d["checks"]}) == len(d["checks"])


def test_the_document_is_current(report):
    want = doc.table(to_json(report, bus="virtual"))
    have = doc.section(DOC.read_text())
    assert have == want, ("docs/conformance.md is not current: run `hilbridge conformance --emulator --node 1 "
                          "--json out/conformance.json && python -m hilbridge.conformance.doc out/conformance.json "
                          "docs/conformance.md`")


def test_a_defect_fails_with_the_frames_and_exit_1(rig, monkeypatch, tmp_path, capsys):
    # the drive forgets the 0x6007 reaction to NMT stop and reset communication
    monkeypatch.setattr(Cia402Axis, "nmt_left", lambda self: None)
    out = tmp_path / "r.json"
    rc = cli.main(["--interface", "virtual", "--channel", rig.channel, "--node", str(rig.node), "--json", str(out),
                   "--check", "cia402.stop_torque", "--check", "cia402.t2"])
    assert rc == 1
    d = json.loads(out.read_text())
    by_id = {c["id"]: c for c in d["checks"]}
    assert by_id["cia402.t2"]["result"] == "pass"
    bad = by_id["cia402.stop_torque"]
    assert bad["result"] == "fail" and "SWITCH_ON_DISABLED" in bad["detail"]
    assert "-> 000#0203" in bad["detail"] and "<- 583#4B416000" in bad["detail"]  # NMT stop sent, statusword read
    assert "FAIL  cia402.stop_torque" in capsys.readouterr().out


def test_vendor_checks_are_na_on_another_node(rig):
    rig.host.nodes[rig.node].store.set(0x1018, 1, 0x0000_1234)  # another vendor
    rig.host.nodes[rig.node].store._defaults[(0x1018, 1)] = 0x0000_1234  # and after each reset node
    r = run(rig.bus, rig.node, ids=["sdo.abort_write_only", "cia402.fault", "pdo.rpdo_timeout", "sdo.identity"])
    assert not r.emulator
    assert {x.id: x.result for x in r.results} == {"sdo.abort_write_only": "n/a", "cia402.fault": "n/a",
                                                    "pdo.rpdo_timeout": "n/a", "sdo.identity": "pass"}


def test_usage_errors_are_one_line(capsys):
    assert cli.main(["--interface", "virtual", "--channel", "x", "--node", "0"]) == 2
    assert "--node must be 1..127" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        cli.main(["--node", "3", "--group", "nope"])
    assert err.value.code == 2


def test_no_node_on_the_bus_is_a_bus_error(capsys):
    import uuid

    rc = cli.main(["--interface", "virtual", "--channel", f"empty-{uuid.uuid4().hex[:6]}", "--node", "9",
                   "--check", "sdo.identity", "--boot-timeout-s", "0.3"])
    assert rc == 2 and "sent no boot-up" in capsys.readouterr().err
