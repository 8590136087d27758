"""The conformance suite (``hilbridge.conformance``) against canopen's ``LocalNode`` drive.

Every check has the outcome listed here, with the reason: a failure is a fact about canopen's
``LocalNode`` (2.4.1) or about what this test's application around it leaves out, never a
weakened check. The list is exact, so a change of canopen, of the application or of the suite
shows up as a difference to read. The checks the master relies on (NMT, heartbeat producer,
expedited and segmented SDO, synchronous PDOs and their mapping, the CiA 402 state machine and
the torque mode) all pass.
"""

from __future__ import annotations

import uuid

import can
import pytest

from hilbridge.conformance.runner import line, run, summary

from .conftest import RestPlant
from .localnode_drive import LocalNodeRig

NODE = 3
#: how late (s, on top of 10 %) a timer may run: more than for the emulator (0.04 s): this drive
#: runs beside the suite in the test's process, its heartbeat on python-can's periodic thread
SLACK_S = 0.1

_SDO = "canopen's SdoServer: "
_PDO = "canopen's LocalNode stores any value written to 0x14xx-0x1Bxx; no CiA 301 mapping rules: "
_TX = "canopen leaves TPDO scheduling to the application; this one sends types 1-240 on SYNC only: "
_EMCY = ("canopen's EmcyProducer sends on the COB-ID it was made with (0x80 + n) when the application calls it; "
         "0x1003/0x1014/0x1015 are plain values: ")
_HB = "canopen's LocalNode has no heartbeat consumer (0x1016 is stored, never acted on): "

#: check id -> why it fails against the LocalNode drive. Not here although this drive has no EMCY
#: inhibit time: emcy.inhibit_time passes, because its two short RPDOs are one lasting error
#: to this drive (one EMCY), and the check passes on a single EMCY (a weakness of that check).
FAILS = {
    "nmt.sdo_stopped": _SDO + "subscribed for good, it answers in NMT stopped too",
    "sdo.abort_segmented_length": _SDO + "a segmented download's indicated size is not checked at the initiate",
    "sdo.abort_command": _SDO + "the abort of an unknown command specifier names the previous transfer's object",
    "sdo.abort_segment_alone": _SDO + "an upload segment without a transfer is answered from the last buffer",
    "sdo.client_abort": _SDO + "a client abort does not end the transfer: the next segment is taken",
    "sdo.short_frame": _SDO + "a request shorter than 8 bytes is served",
    "sdo.block_upload": _SDO + "a block upload initiate is answered as a normal upload, pst 0 notwithstanding",
    "sdo.block_upload_small_blocks": _SDO + "no block upload (a normal upload instead)",
    "sdo.block_upload_repeat": _SDO + "no block upload (a normal upload instead)",
    "sdo.block_upload_blksize": _SDO + "no block upload: block size 0 is not refused",
    "pdo.map_enabled": _PDO + "mapping of an enabled PDO taken",
    "pdo.map_count_nonzero": _PDO + "an entry written while sub 0 is not 0 taken",
    "pdo.map_not_mappable": _PDO + "0x1000 mapped",
    "pdo.map_missing": _PDO + "a missing object mapped",
    "pdo.map_wrong_length": _PDO + "a wrong length mapped",
    "pdo.map_rpdo_read_only": _PDO + "a read-only object mapped into an RPDO",
    "pdo.map_too_long": _PDO + "more than 64 bits mapped",
    "pdo.cob_id_enabled": _PDO + "a new COB-ID for an enabled PDO taken",
    "pdo.type_reserved": _PDO + "transmission type 241 taken",
    "pdo.type_0": _TX + "no type 0",
    "pdo.type_255_change": _TX + "no event-driven type",
    "pdo.event_timer": _TX + "no event timer",
    "pdo.inhibit_time": _TX + "no inhibit time",
    "sync.start_value": _TX + "no SYNC start value (0x18xx sub 6)",
    "sync.window": _TX + "no synchronous window (0x1007)",
    "sync.counter_refused": "0x1019 is a plain value: not refused while 0x1006 is not 0",
    "sync.loss": "no SYNC-loss monitoring (0x1006) in canopen's LocalNode or this application",
    "emcy.history_clear_other": _EMCY + "0x1003:00 = 1 taken",
    "emcy.cob_id_disable": _EMCY + "0x1014 bit 31 set, the EMCY still goes out",
    "emcy.cob_id_change": _EMCY + "a new COB-ID in 0x1014 is not used",
    "emcy.cob_id_enabled_change": _EMCY + "0x1014 changed while valid",
    "heartbeat.consumer_timeout": _HB + "no EMCY 0x8130",
    "heartbeat.stopped_reports": _HB + "no 0x1001 / 0x1003 entry",
    "heartbeat.reaction_1": _HB + "no 0x6007 reaction to a lost heartbeat",
    "heartbeat.reaction_2": _HB + "no 0x6007 reaction to a lost heartbeat",
    "heartbeat.reaction_3": _HB + "no 0x6007 reaction to a lost heartbeat",
}

#: n/a: the suite's own reason (the emulator's vendor objects, a fault to inject, block download)
NOT_APPLICABLE = {
    "sdo.abort_write_only", "sdo.abort_value_high", "sdo.abort_value_low", "sdo.abort_timeout",
    "sdo.abort_out_of_memory", "sdo.block_upload_no_data", "sdo.block_download", "sdo.block_download_long",
    "sdo.block_download_crc", "sdo.block_download_seqno", "sdo.block_download_read_only", "sdo.block_after_abort",
    "pdo.rpdo_timeout", "emcy.register_fault", "emcy.register_reset_comm", "emcy.history", "cia402.fault",
    "cia402.fault_reset", "cia402.fault_reset_edge", "cia402.fault_torque",
}


@pytest.fixture(scope="module")
def report():
    """One whole run of the suite against one LocalNode drive (about 15 s)."""
    channel = f"foreign-conf-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        with LocalNodeRig(drive_bus, RestPlant, [NODE], 0.001) as rig:
            rep = run(bus, NODE, timing_slack_s=SLACK_S)
        assert not rig.errors, rig.errors
        yield rep
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def test_outcomes_are_the_known_ones(report):
    assert not report.emulator  # its own product code: the emulator's vendor checks are n/a
    got_fail = {r.id for r in report.results if r.result == "fail"}
    got_na = {r.id for r in report.results if r.result == "n/a"}
    unexpected = [line(r) for r in report.results if r.result == "fail" and r.id not in FAILS]
    assert not unexpected, "\n".join(unexpected)
    assert got_fail == set(FAILS), f"now passing: {sorted(set(FAILS) - got_fail)}"
    assert got_na == NOT_APPLICABLE, (sorted(got_na - NOT_APPLICABLE), sorted(NOT_APPLICABLE - got_na))
    s = summary(report.results)
    assert s["pass"] == len(report.results) - len(FAILS) - len(NOT_APPLICABLE) and s["pass"] >= 100


def test_what_the_master_needs_passes(report):
    by_id = {r.id: r for r in report.results}
    needed = [i for i in by_id if i.split(".")[0] in ("nmt", "cia402")] + [
        "sdo.identity", "sdo.download_expedited", "sdo.download_segmented", "sdo.upload_segmented",
        "sdo.abort_object_missing", "sdo.abort_read_only", "pdo.remap", "pdo.type_n", "pdo.rpdo_at_sync",
        "heartbeat.producer_period", "heartbeat.format"]
    assert set(needed) <= set(by_id)
    not_passed = {i: by_id[i].result for i in needed if by_id[i].result != "pass"}
    # NMT: SDO in stopped is canopen's; CiA 402: a fault cannot be injected into this drive
    assert set(not_passed) == {"nmt.sdo_stopped", "cia402.fault", "cia402.fault_reset", "cia402.fault_reset_edge",
                               "cia402.fault_torque"}, not_passed
    assert {r.result for r in report.results if r.group == "cia402"} <= {"pass", "n/a"}
