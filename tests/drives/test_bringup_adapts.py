"""Bring-up that adapts to the drive: scripted conversations, byte for byte, against fixed PDO
mappings and each refusal abort (0x06010002, 0x06040041, 0x06040042), and a drive with too few PDOs."""

from __future__ import annotations

import pytest
import yaml

from hilbridge.errors import BringUpError, ProtocolError
from hilbridge.master.bringup import BringUpReport, configure_pdos
from hilbridge.protocol import pdo, profile
from hilbridge.master.network import Network
from hilbridge.master.sdo_client import SdoClient
from tests.master.scripted import ScriptedBus
from tests.master.test_bringup_scripted import read, write

NODE = 1
VARIANT = "generic_torque_first"


def variant_profile() -> profile.DriveProfile:
    """The generic drive's profile asking RPDO1 in the other order than the drive's fixed one."""
    d = yaml.safe_load((profile.PROFILE_DIR / "generic_cia402.yaml").read_text())
    d["name"], d["rpdo"] = VARIANT, ["motor_torque_nm", "controlword"]
    return profile.parse_profile(d, source="variant.yaml", base=profile.PROFILE_DIR)


B = profile.bind(variant_profile(), NODE)


def with_sdo(script, fn, dictionary=B.dictionary):
    """``fn(sdo)`` against the scripted drive, the SDO client typed by the drive's own EDS."""
    with ScriptedBus(script) as bus, Network(bus) as net:
        sdo = SdoClient(net, NODE, timeout_s=0.3, dictionary=dictionary)
        try:
            return fn(sdo)
        finally:
            sdo.close()
            bus.assert_done()
ASKED = pdo.layout((NODE,), bindings={NODE: B})[NODE]
TP1, TP2 = [0x60640020, 0x60410010], [0x60E40120]  # the profile's TPDOs
RP1_ASKED, RP1_DRIVE = [0x60710010, 0x60400010], [0x60400010, 0x60710010]


def read_map(mapi, entries):
    s = read(NODE, mapi, 0, len(entries), 1)
    for k, raw in enumerate(entries, start=1):
        s += read(NODE, mapi, k, raw, 4)
    return s


def abort(index, sub, code):
    import struct
    from tests.master.scripted import Rx, Tx
    return lambda value, size: [Tx(0x600 + NODE, struct.pack("<BHB", {1: 0x2F, 2: 0x2B, 4: 0x23}[size], index, sub)
                                   + value.to_bytes(size, "little") + bytes(4 - size)),
                                Rx(0x580 + NODE, struct.pack("<BHBI", 0x80, index, sub, code))]


def comm_only(comm, cob):
    return write(NODE, comm, 1, 0xC0000000 | cob, 4) + write(NODE, comm, 2, 1, 1) + write(NODE, comm, 1, 0x40000000 | cob, 4)


def full(comm, mapi, cob, entries):
    s = write(NODE, comm, 1, 0xC0000000 | cob, 4) + write(NODE, comm, 2, 1, 1) + write(NODE, mapi, 0, 0, 1)
    for k, raw in enumerate(entries, start=1):
        s += write(NODE, mapi, k, raw, 4)
    return s + write(NODE, mapi, 0, len(entries), 1) + write(NODE, comm, 1, 0x40000000 | cob, 4)


def disable_rest(base, first):
    s = []
    for k in range(first, 4):
        cob = (0x180 if base == 0x1800 else 0x200) + 0x100 * k + NODE
        s += read(NODE, base + k, 1, 0xC0000000 | cob, 4)  # already disabled: nothing written
    return s


def refused_rpdo(code, at_sub):
    """RPDO1: disable, transmission type, then the drive refuses the mapping write at ``at_sub``."""
    s = write(NODE, 0x1400, 1, 0xC0000201, 4) + write(NODE, 0x1400, 2, 1, 1)
    if at_sub == 0:
        return s + abort(0x1600, 0, code)(0, 1)
    s += write(NODE, 0x1600, 0, 0, 1)
    for k in range(1, at_sub):
        s += write(NODE, 0x1600, k, RP1_ASKED[k - 1], 4)
    return s + abort(0x1600, at_sub, code)(RP1_ASKED[at_sub - 1], 4)


def tpdos_ok():
    s = read_map(0x1A00, TP1) + comm_only(0x1800, 0x181)  # fixed and already right: only COB-ID and type
    s += read_map(0x1A01, [0x60770010, 0x606C0020]) + full(0x1801, 0x1A01, 0x281, TP2)
    return s + disable_rest(0x1800, 2)


@pytest.mark.parametrize("code, at_sub", [(0x06010002, 0), (0x06040041, 1), (0x06040042, 2)])
def test_refused_rpdo_mapping_uses_the_drives_own(code, at_sub):
    script = tpdos_ok() + read_map(0x1600, RP1_DRIVE) + refused_rpdo(code, at_sub) + comm_only(0x1400, 0x201)
    script += disable_rest(0x1400, 1)
    report = BringUpReport()
    used = with_sdo(script, lambda s: configure_pdos(s, ASKED, B, report))
    assert [e.to_raw() for e in used.rpdos[0].mapping.entries] == RP1_DRIVE
    assert used.tpdos == ASKED.tpdos
    assert f"abort 0x{code:08X}" in report.kept_mappings[NODE][0] and "[0x6040:00, 0x6071:00] is used" in report.kept_mappings[NODE][0]


def tpdo2_refused():
    """TPDO1 right already; TPDO2 refuses the remap and keeps torque actual + velocity."""
    s = read_map(0x1A00, TP1) + comm_only(0x1800, 0x181)
    s += read_map(0x1A01, [0x60770010, 0x606C0020])
    # it maps nothing the profile has: disabled (it would only load the bus); it is disabled already
    return s + write(NODE, 0x1801, 1, 0xC0000281, 4) + write(NODE, 0x1801, 2, 1, 1) + abort(0x1A01, 0, 0x06010002)(0, 1) \
        + read(NODE, 0x1801, 1, 0xC0000281, 4)


def test_displaced_signal_moves_to_a_spare_tpdo():
    script = tpdo2_refused()
    script += read_map(0x1A02, []) + full(0x1802, 0x1A02, 0x381, TP2)  # link position in TPDO3 instead
    script += disable_rest(0x1800, 3)
    script += read_map(0x1600, RP1_ASKED) + comm_only(0x1400, 0x201) + disable_rest(0x1400, 1)
    report = BringUpReport()
    used = with_sdo(script, lambda s: configure_pdos(s, ASKED, B, report))
    assert [(p.cob_id, [e.to_raw() for e in p.mapping.entries]) for p in used.tpdos] == [(0x181, TP1), (0x381, TP2)]
    line = report.kept_mappings[NODE][0]
    assert "TPDO2 0x1A01: the drive refused [0x60E4:01] (abort 0x06010002)" in line
    assert "its own [0x6077:00, 0x606C:00] it maps no signal of the profile and is disabled" in line
    assert "[0x60E4:01] go in a later TPDO" in line
    from hilbridge.master.layout import make_layout
    layout = make_layout((NODE,), {NODE: used}, bindings={NODE: B})
    assert set(layout.tpdo_cobs) == {0x181, 0x381}


def test_refused_mapping_without_the_signals_stops_naming_drive_object_and_fit(tmp_path):
    b = small_drive(tmp_path)  # two TPDOs only: no spare one for the link position
    script = tpdo2_refused() + read_map(0x1600, RP1_ASKED) + comm_only(0x1400, 0x201) + disable_rest(0x1400, 1)
    with pytest.raises(BringUpError) as info:
        with_sdo(script, lambda s: configure_pdos(s, ASKED, b, BringUpReport()), dictionary=b.dictionary)
    text = str(info.value)
    assert f"node 1 ({VARIANT}, EDS small.eds)" in text
    assert "do not carry ['link_position_rad']" in text
    assert "TPDO2 0x1A01 refused [0x60E4:01] (abort 0x06010002) and maps [0x6077:00, 0x606C:00]" in text
    assert "would fit maps link_position_rad (0x60E4:01, 32 bits)" in text


def small_drive(tmp_path):
    """The generic drive with two TPDOs only (0x1802/0x1803, 0x1A02/0x1A03 taken out of its EDS)."""
    import re
    eds = (profile.PROFILE_DIR.parent / "eds" / "generic_cia402.eds").read_text()
    for idx in ("1802", "1803", "1A02", "1A03"):
        eds = re.sub(rf"(?ms)^\[{idx}(sub\d)?\]\n.*?(?=^\[)", "", eds)
    small = tmp_path / "small.eds"
    small.write_text(eds)
    return profile.bind(variant_profile(), NODE, small)


def test_other_aborts_still_fail_the_bring_up():
    script = read_map(0x1A00, [0x60770010])
    script += write(NODE, 0x1800, 1, 0xC0000181, 4) + write(NODE, 0x1800, 2, 1, 1) + abort(0x1A00, 0, 0x08000022)(0, 1)
    with pytest.raises(BringUpError, match=r"node 1: PDO 0x1800/0x1A00 failed: .*0x08000022"):
        with_sdo(script, lambda s: configure_pdos(s, ASKED, B, BringUpReport()))


def test_more_pdos_than_the_drive_has_is_named_with_the_budget(tmp_path):
    b = small_drive(tmp_path)
    asked = {NODE: [["motor_position_rad"], ["statusword"], ["link_position_rad"]]}
    # the config check on load already says so (the layout against the node's EDS) ...
    with pytest.raises(ProtocolError, match=r"node 1: 3 TPDOs \(80 bits of signals\), its drive has 2 \(EDS small.eds\)"):
        pdo.layout((NODE,), asked, bindings={NODE: b})
    # ... and bring-up, for a layout made for another EDS of the drive, with the node's bus budget
    three = pdo.layout((NODE,), asked, bindings={NODE: B})[NODE]
    with ScriptedBus([]) as bus, Network(bus) as net:
        sdo = SdoClient(net, NODE, timeout_s=0.1, dictionary=b.dictionary)
        with pytest.raises(BringUpError, match=r"asks for 3 TPDOs \(80 bits of signals\), the drive has 2 "
                                               r"\(0x1800..0x1801 in its EDS\); as asked the node's PDOs take 4 frames, "
                                               r"360 bits a cycle, 36.0 % of the 1000000 bit/s bus at 1000 Hz.*hilbridge busload"):
            # 95 + 75 + 95 bits of TPDOs (4, 2, 4 bytes) and 95 of the RPDO, worst case (busload)
            configure_pdos(sdo, three, b, budget=(1000.0, 1e6))
        sdo.close()


def test_refused_rpdo_with_an_object_of_no_signal_stops():
    drive = [0x60400010, 0x60600008, 0x60710010]  # controlword, modes of operation, target torque
    script = tpdos_ok() + read_map(0x1600, drive) + refused_rpdo(0x06010002, 0)
    with pytest.raises(BringUpError) as info:
        with_sdo(script, lambda s: configure_pdos(s, ASKED, B, BringUpReport()))
    text = str(info.value)
    assert f"node 1 ({VARIANT}, EDS generic_cia402.eds): RPDO1 0x1600 refused [0x6071:00, 0x6040:00]" in text
    assert "[0x6060:00] carry no signal of the profile, the master cannot command them" in text
