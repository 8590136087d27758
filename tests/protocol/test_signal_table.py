"""The signal table against the EDS, the docs, the containers and the codec it drives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol import pdo, signal_table
from hilbridge.protocol.od import load_dictionary
from hilbridge.protocol.signal_table import SIGNALS, Direction
from hilbridge.signals import COMMAND_FIELDS, MEASUREMENT_FIELDS, DriveMeasurements

DOCS = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


@pytest.mark.parametrize("signal", SIGNALS, ids=lambda s: s.name)
def test_eds_agrees_with_the_table(signal):
    d = load_dictionary(1)
    o = d.get(signal.index, signal.sub)
    assert o is not None, f"{signal.name}: 0x{signal.index:04X}:{signal.sub:02X} missing from the EDS"
    assert o.data_type == signal.data_type, f"{signal.name}: EDS type 0x{o.data_type:04X}"
    assert o.pdo_mappable and o.bit_length == signal.bits
    assert o.signed == signal.data_type.signed
    if signal.direction is Direction.DRIVE_TO_MASTER:
        assert o.readable
    else:
        assert o.writable
    if signal.rated_by is not None:
        rated = d.get(*signal.rated_by)
        assert rated is not None and isinstance(rated.default, int) and rated.default > 0


def test_docs_object_table_is_the_table():
    assert signal_table.markdown_table() in DOCS.read_text(), \
        "docs/protocol.md: paste hilbridge.protocol.signal_table.markdown_table() into the object table"


def test_containers_have_one_field_per_signal():
    assert MEASUREMENT_FIELDS == tuple(s.name for s in SIGNALS if s.direction is Direction.DRIVE_TO_MASTER)
    assert COMMAND_FIELDS == tuple(s.name for s in SIGNALS if s.direction is Direction.MASTER_TO_DRIVE)
    z = np.zeros(2)
    m = DriveMeasurements(link_position_rad=z, motor_position_rad=z, joint_torque_nm=z, joint_torque_rate_nm_per_s=z)
    assert m.statusword is None and m.motor_current_a is None
    with pytest.raises(TypeError):
        DriveMeasurements(link_position_rad=z)  # the needed signals are required


def test_default_layout_comes_from_the_table():
    tp = signal_table.default_pdo_signals(Direction.DRIVE_TO_MASTER)
    assert [[s.name for s in p] for p in tp] == [
        ["link_position_rad", "motor_position_rad", "joint_torque_nm"], ["joint_torque_rate_nm_per_s", "statusword"]]
    lay = pdo.default_layout([1, 2])
    assert [t.mapping for t in lay[1].tpdos] == [pdo.PdoMapping.of(p) for p in tp]
    assert lay[1].rpdos[0].cob_id == lay[2].rpdos[0].cob_id == 0x201
    # the EDS powers up with the same TPDO1
    d = load_dictionary(1)
    assert [d.get(0x1A00, k).default for k in (1, 2, 3)] == [e.to_raw() for e in lay[1].tpdos[0].mapping.entries]


def test_layout_errors_name_node_pdo_and_signal():
    with pytest.raises(ProtocolError, match="unknown cyclic signal 'current'"):
        pdo.layout([1], {1: [["current"]]})
    with pytest.raises(ProtocolError, match=r"node 1: TPDO1 .*80 bits"):
        pdo.layout([1], {1: [["link_position_rad", "motor_position_rad", "joint_torque_nm", "statusword"]]})
    with pytest.raises(ProtocolError, match="do not carry .*motor_position_rad"):
        pdo.layout([1], {1: [["link_position_rad", "joint_torque_nm"], ["joint_torque_rate_nm_per_s", "statusword"]]})
    with pytest.raises(ProtocolError, match="more than once"):
        pdo.layout([1], {1: [*pdo.DEFAULT_TPDO_SIGNALS, ["joint_torque_nm"]]})
    with pytest.raises(ProtocolError, match="master -> drive"):
        pdo.layout([1], {1: [*pdo.DEFAULT_TPDO_SIGNALS, ["motor_torque_nm"]]})


def _reference_unpack(mapping: pdo.PdoMapping, data: bytes) -> list[int]:
    """CiA 301 bit order, field by field (the specification, not the generated code)."""
    bits = "".join(f"{b:08b}"[::-1] for b in data)  # LSB first
    out, at = [], 0
    for e in mapping.entries:
        field = bits[at:at + e.bit_length][::-1]
        at += e.bit_length
        if e.is_dummy:
            continue
        v = int(field, 2)
        if e.signed and field[0] == "1":
            v -= 1 << e.bit_length
        out.append(v)
    return out


_ENTRY = st.sampled_from([pdo.MapEntry.of(s) for s in SIGNALS] + [pdo.dummy(i) for i in (2, 3, 5, 6, 7)])


@given(st.lists(_ENTRY, min_size=1, max_size=8).filter(lambda es: sum(e.bit_length for e in es) <= 64), st.data())
def test_generated_codec_follows_cia301_bit_order(entries, data):
    m = pdo.PdoMapping(tuple(entries))
    values = [data.draw(st.integers(-(1 << (e.bit_length - 1)), (1 << (e.bit_length - 1)) - 1) if e.signed
                        else st.integers(0, (1 << e.bit_length) - 1)) for e in m.objects]
    payload = pdo.compile_codec(m).pack(values)
    assert len(payload) == m.byte_length
    assert _reference_unpack(m, payload) == values
    assert list(pdo.compile_codec(m).unpack(payload + b"\xff")) == values  # longer is tolerated


def test_si_codec_rounds_saturates_and_names_non_finite():
    m = pdo.PdoMapping.of([signal_table.get("motor_torque_nm"), signal_table.get("controlword")])
    c = pdo.compile_si_codec(m, ("motor_torque_nm", "controlword"), (0.01, None))
    data, sat = c.encode([1.234, 0x0F])
    assert (data, sat) == ((123).to_bytes(2, "little", signed=True) + b"\x0f\x00", 0)
    assert c.decode(data) == (1.23, 15)
    assert c.encode([1e6, 0x0F])[1] == 0b01 and c.encode([-1e6, 0])[0][:2] == b"\x00\x80"
    with pytest.raises(NonFiniteSignalError, match="motor_torque_nm"):
        c.encode([float("nan"), 0])
    with pytest.raises(ProtocolError, match="does not fit"):
        c.encode([0.0, 1 << 16])
    with pytest.raises(ProtocolError, match="needs 4"):
        c.decode(b"\x00")


def test_merge_shared_rpdo_and_refuse_overlap():
    merged, where = pdo.merge([pdo.RPDO_PAIR_FIRST, pdo.RPDO_PAIR_SECOND])
    assert [e.key for e in merged.entries] == [(0x2000, 0), (0x6040, 0), (0x2000, 0), (0x6040, 0)]
    assert where == ((0, 0), (0, 1), (1, 0), (1, 1))
    with pytest.raises(ProtocolError, match="overlaps"):
        pdo.merge([pdo.RPDO_SINGLE, pdo.RPDO_SINGLE])


def test_rated_resolution():
    cur = signal_table.get("motor_current_a")
    assert cur.resolution_for(10000) == pytest.approx(0.01)  # per mille of 10 A: 10 mA per count
    with pytest.raises(ProtocolError, match="0x6075"):
        cur.resolution_for(0)
