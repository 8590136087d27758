"""The conformance suite (hilbridge.conformance) against the emulated generic CiA 402 drive.

Every check passes except those that remap TPDO1 (0x1A00) or RPDO1 (0x1600), which this drive has
fixed (sub-index 0 read-only, as CiA 301 allows): the suite writes their mapping and the drive
answers abort 0x06010002. Those are held to exactly that cause, so any other failure fails here.
(The suite choosing a PDO the drive lets change is the conformance suite's to do: issue 10.)
"""

from __future__ import annotations

import uuid

import pytest
from can.interfaces.virtual import VirtualBus

from firmware_sim.drive import DriveHost
from hilbridge.conformance.runner import run
from hilbridge.protocol import profile
from tests.conformance.conftest import NODE, RestPlant

FIXED_MAPPING = ("write of 0 to 0x1A00:00 answered abort 0x06010002", "write of 0 to 0x1600:00 answered abort 0x06010002")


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
    other = {k: d for k, d in failed.items() if not d.startswith(FIXED_MAPPING)}
    assert not other, "\n\n".join(f"{k}: {d}" for k, d in other.items())
    assert {r.id.split(".")[0] for r in report.results if r.id in failed} <= {"pdo", "sync"}
    passed = [r.id for r in report.results if r.result == "pass"]
    assert len(passed) >= 140
    # the state machine, SDO, NMT and heartbeat groups pass whole on it
    for group in ("nmt", "sdo", "cia402", "heartbeat"):
        assert not [k for k in failed if k.startswith(group + ".")], group
    na = {r.id for r in report.results if r.result == "n/a"}
    assert "cia402.fault" in na  # needs the emulator's vendor object 0x2011
