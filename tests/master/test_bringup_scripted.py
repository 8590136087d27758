"""Scripted bring-up, 402 enable, cycle and shutdown conversations (no bus, byte for byte)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from hilbridge.errors import BringUpError, SdoAbortError
from hilbridge.master import Master, MasterConfig
from hilbridge.master.bringup import BringUpConfig, BringUpReport, configure_pdo, enable_drive
from hilbridge.master.network import Network
from hilbridge.master.sdo_client import SdoClient
from hilbridge.protocol.pdo import default_layout
from hilbridge.signals import DriveCommands

from .scripted import Rx, ScriptedBus, Tx, rx, tx


# --- an independent statement of the SDO bytes (CiA 301 §7.2.4.3), not the codec's ------------
def write(node: int, index: int, sub: int, value: int, size: int) -> list:
    cmd = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    req = struct.pack("<BHB", cmd, index, sub) + value.to_bytes(size, "little") + bytes(4 - size)
    return [Tx(0x600 + node, req), Rx(0x580 + node, struct.pack("<BHB", 0x60, index, sub) + bytes(4))]


def read(node: int, index: int, sub: int, value: int, size: int) -> list:
    cmd = {1: 0x4F, 2: 0x4B, 4: 0x43}[size]
    return [Tx(0x600 + node, struct.pack("<BHB", 0x40, index, sub) + bytes(4)),
            Rx(0x580 + node, struct.pack("<BHB", cmd, index, sub) + value.to_bytes(size, "little") + bytes(4 - size))]


def read_abort(node: int, index: int, sub: int, code: int) -> list:
    return [Tx(0x600 + node, struct.pack("<BHB", 0x40, index, sub) + bytes(4)),
            Rx(0x580 + node, struct.pack("<BHBI", 0x80, index, sub, code))]


def pdo_procedure(node, comm, mapi, cob, entries, *, read_first=True):
    # bring-up reads the mapping in force first (configure_pdos, issue 13): here an empty one
    s = (read(node, mapi, 0, 0, 1) if read_first else []) + write(node, comm, 1, 0xC0000000 | cob, 4) + write(node, comm, 2, 1, 1) + write(node, mapi, 0, 0, 1)
    for k, raw in enumerate(entries, start=1):
        s += write(node, mapi, k, raw, 4)
    return s + write(node, mapi, 0, len(entries), 1) + write(node, comm, 1, 0x40000000 | cob, 4)


SW_DISABLED, SW_READY, SW_SWITCHED_ON, SW_ENABLED, SW_FAULT = 0x0040, 0x0021, 0x0023, 0x0027, 0x0008


def enable_script(node, first_sw=SW_DISABLED):
    s = read(node, 0x6041, 0, first_sw, 2)
    if first_sw == SW_FAULT:
        s += write(node, 0x6040, 0, 0x00, 2) + write(node, 0x6040, 0, 0x80, 2) + read(node, 0x6041, 0, SW_DISABLED, 2)
    s += write(node, 0x6040, 0, 0x06, 2) + read(node, 0x6041, 0, SW_READY, 2)
    s += write(node, 0x6040, 0, 0x07, 2) + read(node, 0x6041, 0, SW_SWITCHED_ON, 2)
    s += write(node, 0x6040, 0, 0x0F, 2) + read(node, 0x6041, 0, SW_ENABLED, 2)
    return s


def with_sdo(script, fn, node=1):
    with ScriptedBus(script) as bus, Network(bus) as net:
        sdo = SdoClient(net, node, timeout_s=0.3)
        try:
            return fn(sdo)
        finally:
            sdo.close()
            bus.assert_done()


def test_tpdo1_mapping_procedure_bytes():
    cfg = default_layout([1, 2])[1].tpdos[0]
    script = [
        tx(0x601, "2300180181 0100C0".replace(" ", "")), rx(0x581, "6000180100000000"),
        tx(0x601, "2F00180201000000"), rx(0x581, "6000180200000000"),
        tx(0x601, "2F001A0000000000"), rx(0x581, "60001A0000000000"),
        tx(0x601, "23001A0118002020"), rx(0x581, "60001A0100000000"),
        tx(0x601, "23001A0218002120"), rx(0x581, "60001A0200000000"),
        tx(0x601, "23001A0310002220"), rx(0x581, "60001A0300000000"),
        tx(0x601, "2F001A0003000000"), rx(0x581, "60001A0000000000"),
        tx(0x601, "2300180181010040"), rx(0x581, "6000180100000000"),
    ]
    with_sdo(script, lambda s: configure_pdo(s, 0x1800, 0x1A00, cfg))


def test_shared_rpdo_of_second_node_uses_dummies_and_first_nodes_cob():
    cfg = default_layout([1, 2])[2].rpdos[0]
    script = pdo_procedure(2, 0x1400, 0x1600, 0x201, [0x00030010, 0x00060010, 0x20000010, 0x60400010],
                           read_first=False)
    with_sdo(script, lambda s: configure_pdo(s, 0x1400, 0x1600, cfg), node=2)


def test_mapping_rejected_names_node_object_and_code():
    cfg = default_layout([1])[1].tpdos[0]
    script = write(1, 0x1800, 1, 0xC0000181, 4) + write(1, 0x1800, 2, 1, 1) + write(1, 0x1A00, 0, 0, 1) + [
        tx(0x601, "23001A0118002020"), rx(0x581, "80001A0141000406"),  # 0x06040041 not mappable
    ]
    with pytest.raises(BringUpError) as info:
        with_sdo(script, lambda s: configure_pdo(s, 0x1800, 0x1A00, cfg))
    text = str(info.value)
    assert "node 1" in text and "0x1A00:01" in text and "0x06040041" in text
    assert isinstance(info.value.__cause__, SdoAbortError) and info.value.__cause__.code == 0x06040041


def test_enable_sequence_from_switch_on_disabled():
    with_sdo(enable_script(1), lambda s: enable_drive(s, 0.5))


def test_enable_sequence_resets_fault_first():
    report = BringUpReport()
    with_sdo(enable_script(1, SW_FAULT), lambda s: enable_drive(s, 0.5, report))
    assert report.fault_resets == {1}


def test_enable_times_out_with_state_named():
    script = read(1, 0x6041, 0, SW_DISABLED, 2) + write(1, 0x6040, 0, 0x06, 2)
    script += read(1, 0x6041, 0, SW_DISABLED, 2) * 1
    # the drive never leaves Switch On Disabled: the master polls until the timeout
    with ScriptedBus(script) as bus, Network(bus) as net:
        sdo = SdoClient(net, 1, timeout_s=0.05)
        with pytest.raises(BringUpError, match="SWITCH_ON_DISABLED, expected READY_TO_SWITCH_ON"):
            enable_drive(sdo, 0.0)
        sdo.close()
        bus.assert_done()


# --- a whole session of one drive: bring-up, cycles, shutdown --------------------------------
VENDOR, PRODUCT = 0x00000A1B, 0x00020001


def session_script(node=1, cycles=3):
    s = [tx(0x000, "8200"), rx(0x700 + node, "00")]
    s += read(node, 0x1000, 0, 0x00020192, 4)
    s += read(node, 0x1018, 1, VENDOR, 4) + read(node, 0x1018, 2, PRODUCT, 4)
    s += pdo_procedure(node, 0x1800, 0x1A00, 0x180 + node, [0x20200018, 0x20210018, 0x20220010])
    s += pdo_procedure(node, 0x1801, 0x1A01, 0x280 + node, [0x20230010, 0x60410010])
    s += read(node, 0x1802, 1, 0xC0000380 + node, 4) + read_abort(node, 0x1803, 1, 0x06020000)
    s += pdo_procedure(node, 0x1400, 0x1600, 0x200 + node, [0x20000010, 0x60400010])
    s += read(node, 0x1401, 1, 0x00000300 + node, 4) + write(node, 0x1401, 1, 0x80000300 + node, 4)
    s += read(node, 0x1402, 1, 0x80000400 + node, 4) + read(node, 0x1403, 1, 0x80000500 + node, 4)
    s += write(node, 0x6060, 0, 10, 1) + read(node, 0x6076, 0, 50_000, 4)  # rated 50 N m
    s += write(node, 0x6072, 0, 200, 2)  # 10 N m = 200 per mille
    s += write(node, 0x6007, 0, 3, 2) + write(node, 0x1016, 1, 0x007F00C8, 4) + write(node, 0x1017, 0, 100, 2)
    s += [tx(0x000, "01%02X" % node)]
    s += enable_script(node)
    for k in range(cycles):
        # link 1024 counts, motor 2048 counts, torque 1.00 N m; rate 0.5 N m/s, statusword enabled
        tp1 = (1024).to_bytes(3, "little") + (2048 + k).to_bytes(3, "little") + (100).to_bytes(2, "little", signed=True)
        tp2 = (5).to_bytes(2, "little") + SW_ENABLED.to_bytes(2, "little")
        s += [tx(0x080), Rx(0x180 + node, tp1), Rx(0x280 + node, tp2)]
        s += [Tx(0x200 + node, (150 * (k + 1)).to_bytes(2, "little") + (0x0F).to_bytes(2, "little"))]
    # shutdown: zero torque + quick stop by RPDO and SYNC, then SDO quick stop, disable voltage,
    # heartbeat consumer off, NMT pre-operational
    s += [tx(0x200 + node, "00000200"), tx(0x080)]
    s += write(node, 0x6040, 0, 0x02, 2) + write(node, 0x6040, 0, 0x00, 2) + write(node, 0x1016, 1, 0, 4)
    s += [tx(0x000, "80%02X" % node)]
    return s


def test_whole_session_scripted(tmp_path):
    bus = ScriptedBus(session_script(), ignore_tx=frozenset({0x77F}))
    cfg = MasterConfig(BringUpConfig((1,), VENDOR, PRODUCT, torque_limit_nm=10.0, consumer_time_s=0.2,
                                     master_heartbeat_s=0.05, bootup_timeout_s=0.5), period_s=0.001)
    with bus:
        with Master(bus, cfg, log_path=tmp_path / "run.log") as m:
            report = m.bring_up()
            assert report.booted == {1} and report.enabled == {1}
            meas = m.exchange(None)
            for k in range(3):
                assert meas.joint_torque_nm[0] == pytest.approx(1.0)
                assert meas.statusword[0] == SW_ENABLED
                m.send_commands(np.array([1.5 * (k + 1)]))
                if k < 2:
                    meas = m.sync_and_collect().measurements
        assert "normal end" in m.shutdown("again")  # idempotent: first reason stands
        bus.assert_done()
    assert 0x77F in {f.cob_id for f in bus.sent}  # the master heartbeat ran


def test_missing_node_fails_bringup_naming_it():
    script = [tx(0x000, "8200"), tx(0x602, "4000100000000000"), tx(0x602, "8000100000000405")]
    bus = ScriptedBus(script, ignore_tx=frozenset({0x77F}))
    cfg = MasterConfig(BringUpConfig((2,), VENDOR, PRODUCT, bootup_timeout_s=0.05), sdo_timeout_s=0.05)
    with bus:
        with pytest.raises(BringUpError, match=r"nodes \[2\] not found") as info:
            with Master(bus, cfg) as m:
                m.bring_up()
        assert ": node 2: SDO abort 0x05040000 on 0x1000:00" in str(info.value)
        assert "node 2: node 2" not in str(info.value)
        assert "BringUpError" in m.shutdown_report.reason
        bus.assert_done()


def test_wrong_identity_is_named():
    script = [tx(0x000, "8200"), rx(0x701, "00")] + read(1, 0x1000, 0, 0x00020192, 4)
    script += read(1, 0x1018, 1, 0xDEAD, 4) + read(1, 0x1018, 2, PRODUCT, 4)
    # shutdown of a node that was found but not configured: SDO safe sequence, NMT pre-op
    script += write(1, 0x6040, 0, 0x02, 2) + write(1, 0x6040, 0, 0x00, 2) + write(1, 0x1016, 1, 0, 4)
    script += [tx(0x000, "8001")]
    bus = ScriptedBus(script)
    cfg = MasterConfig(BringUpConfig((1,), VENDOR, PRODUCT, bootup_timeout_s=0.2))
    with bus:
        with pytest.raises(BringUpError, match="vendor 0x0000DEAD.*expected vendor 0x00000A1B"):
            with Master(bus, cfg) as m:
                m.bring_up()
        bus.assert_done()


def test_drive_commands_api():
    assert DriveCommands(np.zeros(2)).motor_torque_nm.shape == (2,)


def test_a_failed_step_names_the_node_once():
    """A bring-up step whose SDO aborts says 'node N: <step> failed: SDO abort ...', not
    'node N: ... failed: node N: SDO abort ...' (the abort names its node itself)."""
    from hilbridge.errors import SdoAbortError
    from hilbridge.master.bringup import _step

    class Sdo:
        node_id = 3

    def abort():
        raise SdoAbortError(3, 0x6040, 0, 0x06010002, "attempt to write a read only object")

    with pytest.raises(BringUpError) as info:
        _step(Sdo(), "controlword", abort)
    assert str(info.value).startswith("node 3: controlword failed: SDO abort 0x06010002 on 0x6040:00")
    assert str(info.value).count("node 3") == 1
