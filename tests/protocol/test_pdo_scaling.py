"""PDO packing, the default layout, and the SI <-> raw scaling."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol import pdo, scaling
from hilbridge.protocol.pdo import MapEntry, PdoMapping


def test_tpdo1_bytes():
    # link -1 (0xFFFFFF), motor 0x123456, torque -2 (0xFFFE): LSB first
    data = pdo.pack(pdo.TPDO1_MAPPING, [-1, 0x123456, -2])
    assert data == bytes.fromhex("FFFFFF563412FEFF")
    assert pdo.unpack(pdo.TPDO1_MAPPING, data) == (-1, 0x123456, -2)


def test_shared_rpdo_dummies():
    a = pdo.pack(pdo.RPDO_PAIR_FIRST, [100, 0x000F])
    assert a == bytes.fromhex("64000F0000000000")
    frame = bytes.fromhex("64000F00F6FF0700")  # node a: 1.00 N m, 0x0F; node b: -0.10 N m, 0x07
    assert pdo.unpack(pdo.RPDO_PAIR_FIRST, frame) == (100, 0x0F)
    assert pdo.unpack(pdo.RPDO_PAIR_SECOND, frame) == (-10, 0x07)
    assert pdo.RPDO_SINGLE.byte_length == 4 and pdo.RPDO_PAIR_FIRST.byte_length == 8


def test_map_entry_raw():
    e = MapEntry(0x2020, 0, 24, True)
    assert e.to_raw() == 0x20200018
    assert MapEntry.from_raw(0x00030010).is_dummy and MapEntry.from_raw(0x00030010).signed
    assert MapEntry.from_raw(0x60410010) == MapEntry(0x6041, 0, 16, False)


def test_validate():
    pdo.validate(pdo.TPDO1_MAPPING)
    too_long = PdoMapping(pdo.TPDO1_MAPPING.entries + (MapEntry(0x6041, 0, 16),))
    with pytest.raises(ProtocolError, match="at most 64"):
        pdo.validate(too_long)
    with pytest.raises(ProtocolError, match="not PDO-mappable"):
        pdo.validate(pdo.TPDO2_MAPPING, mappable=lambda i, s: None)
    with pytest.raises(ProtocolError, match="is 32 bits"):
        pdo.validate(pdo.TPDO2_MAPPING, mappable=lambda i, s: 32)
    with pytest.raises(ProtocolError, match="dummy"):
        pdo.validate(PdoMapping((MapEntry(0x0003, 0, 8),)))
    with pytest.raises(ProtocolError):
        pdo.dummy(0x0008)


def test_pack_errors():
    with pytest.raises(ProtocolError, match="does not fit"):
        pdo.pack(pdo.TPDO2_MAPPING, [40000, 0])
    with pytest.raises(ProtocolError, match="2 objects"):
        pdo.pack(pdo.TPDO2_MAPPING, [1])
    with pytest.raises(ProtocolError, match="needs 8"):
        pdo.unpack(pdo.TPDO1_MAPPING, b"\x00" * 7)


def test_default_layout_pairs_and_odd():
    lay = pdo.default_layout([1, 2, 3])
    assert lay[1].rpdos[0].cob_id == 0x201 and lay[1].rpdos[0].mapping == pdo.RPDO_PAIR_FIRST
    assert lay[2].rpdos[0].cob_id == 0x201 and lay[2].rpdos[0].mapping == pdo.RPDO_PAIR_SECOND
    assert lay[3].rpdos[0].cob_id == 0x203 and lay[3].rpdos[0].mapping == pdo.RPDO_SINGLE
    assert [p.cob_id for p in lay[3].tpdos] == [0x183, 0x283]
    assert lay[1].tpdos[0].cob_entry == 0x40000181
    with pytest.raises(ProtocolError):
        pdo.default_layout([1, 1])


entry = st.builds(
    lambda idx, bits, signed: MapEntry(idx, 0, bits, signed),
    st.sampled_from([0x2020, 0x2021, 0x6041, 0x0003, 0x0006, 0x0005]),
    st.sampled_from([8, 16, 24, 32]),
    st.booleans(),
).map(lambda e: pdo.dummy(e.index) if e.is_dummy else e)


@st.composite
def mapping_and_values(draw):
    entries = draw(st.lists(entry, min_size=1, max_size=8).filter(lambda es: sum(e.bit_length for e in es) <= 64))
    m = PdoMapping(tuple(entries))
    vals = [draw(st.integers(-(1 << (e.bit_length - 1)), (1 << (e.bit_length - 1)) - 1) if e.signed
                 else st.integers(0, (1 << e.bit_length) - 1)) for e in m.objects]
    return m, vals


@given(mapping_and_values())
def test_pdo_roundtrip(mv):
    m, vals = mv
    data = pdo.pack(m, vals)
    assert len(data) == m.byte_length
    assert pdo.unpack(m, data) == tuple(vals)
    assert pdo.unpack(m, data + b"\xAA" * (8 - len(data))) == tuple(vals)  # longer is tolerated


# ---------------------------------------------------------------- scaling
def test_scaling_resolutions():
    assert scaling.LINK_POSITION.encode(math.pi) == scaling.Scaled(1 << 19, False)
    assert scaling.JOINT_TORQUE.encode(1.234) == scaling.Scaled(123, False)
    assert scaling.JOINT_TORQUE_RATE.encode(-12.34) == scaling.Scaled(-123, False)
    assert scaling.MOTOR_TORQUE.decode(-150) == pytest.approx(-1.5)


def test_scaling_saturates_with_flag():
    assert scaling.JOINT_TORQUE.encode(400.0) == scaling.Scaled(32767, True)
    assert scaling.JOINT_TORQUE.encode(-400.0) == scaling.Scaled(-32768, True)
    assert scaling.LINK_POSITION.encode(60.0) == scaling.Scaled((1 << 23) - 1, True)
    with pytest.raises(NonFiniteSignalError):
        scaling.JOINT_TORQUE.encode(float("nan"))
    with pytest.raises(ProtocolError):
        scaling.JOINT_TORQUE.decode(40000)


def test_permille():
    assert scaling.permille_to_nm(1000, 176000) == pytest.approx(176.0)
    assert scaling.permille_to_nm(1, 176000) == pytest.approx(0.176)
    assert scaling.nm_to_permille(17.6, 176000) == scaling.Scaled(100, False)
    assert scaling.nm_to_permille(1e9, 176000).saturated


@pytest.mark.parametrize("sig", scaling.ALL_SIGNALS, ids=lambda s: s.name)
@given(x=st.floats(-1e4, 1e4, allow_nan=False))
def test_scaling_roundtrip(sig, x):
    s = sig.encode(x)
    back = sig.decode(s.raw)
    if not s.saturated:
        assert abs(back - x) <= sig.resolution / 2 + 1e-9
    else:
        assert s.raw in (sig.raw_min, sig.raw_max)
        assert abs(back) <= abs(x)
    assert sig.encode(back) == scaling.Scaled(s.raw, False)
