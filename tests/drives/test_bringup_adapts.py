"""Bring-up that adapts to the drive: scripted conversations, byte for byte, against fixed PDO
mappings and each refusal abort (0x06010002, 0x06040041, 0x06040042), and a drive with too few PDOs."""

from __future__ import annotations

import pytest

from hilbridge.errors import BringUpError
from hilbridge.master.bringup import BringUpReport, configure_pdos
from hilbridge.protocol import pdo, profile
from tests.master.test_bringup_scripted import read, read_abort, with_sdo, write

NODE = 1
B = profile.binding("generic_cia402", NODE)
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


def test_refused_mapping_without_the_signals_stops_naming_drive_object_and_fit():
    # TPDO2 refuses the remap and keeps torque actual + velocity: no link position anywhere
    script = read_map(0x1A00, TP1) + comm_only(0x1800, 0x181)
    script += read_map(0x1A01, [0x60770010, 0x606C0020])
    script += write(NODE, 0x1801, 1, 0xC0000281, 4) + write(NODE, 0x1801, 2, 1, 1) + abort(0x1A01, 0, 0x06010002)(0, 1)
    script += comm_only(0x1801, 0x281) + disable_rest(0x1800, 2)
    script += read_map(0x1600, RP1_ASKED) + comm_only(0x1400, 0x201) + disable_rest(0x1400, 1)
    with pytest.raises(BringUpError) as info:
        with_sdo(script, lambda s: configure_pdos(s, ASKED, B, BringUpReport()))
    text = str(info.value)
    assert "node 1 (generic_cia402, EDS generic_cia402.eds)" in text
    assert "TPDO2 maps [0x6077:00, 0x606C:00]" in text and "do not carry ['link_position_rad']" in text
    assert "would fit maps link_position_rad (0x60e4:01, 32 bits)" in text


def test_other_aborts_still_fail_the_bring_up():
    script = read_map(0x1A00, [0x60770010])
    script += write(NODE, 0x1800, 1, 0xC0000181, 4) + write(NODE, 0x1800, 2, 1, 1) + abort(0x1A00, 0, 0x08000022)(0, 1)
    with pytest.raises(BringUpError, match=r"node 1: PDO 0x1800/0x1A00 failed: .*0x08000022"):
        with_sdo(script, lambda s: configure_pdos(s, ASKED, B, BringUpReport()))


def test_more_pdos_than_the_drive_has_is_named_with_the_budget(tmp_path):
    eds = (profile.PROFILE_DIR.parent / "eds" / "generic_cia402.eds").read_text()
    # the same drive with two TPDOs only
    import re
    for idx in ("1802", "1803", "1A02", "1A03"):
        eds = re.sub(rf"(?ms)^\[{idx}(sub\d)?\]\n.*?(?=^\[)", "", eds)
    small = tmp_path / "small.eds"
    small.write_text(eds)
    b = profile.bind(profile.load_profile("generic_cia402"), NODE, small)
    three = pdo.layout((NODE,), {NODE: [["motor_position_rad"], ["statusword"], ["link_position_rad"]]}, bindings={NODE: b})[NODE]
    from hilbridge.master.network import Network
    from hilbridge.master.sdo_client import SdoClient
    from tests.master.scripted import ScriptedBus
    with ScriptedBus([]) as bus, Network(bus) as net:
        sdo = SdoClient(net, NODE, timeout_s=0.1, dictionary=b.dictionary)
        with pytest.raises(BringUpError, match=r"asks for 3 TPDOs \(80 bits of signals\), the drive has 2 "
                                               r"\(0x1800..0x1801 in its EDS\).*hilbridge busload"):
            configure_pdos(sdo, three, b)
        sdo.close()
