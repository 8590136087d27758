"""The precomputed codec plans of a CycleLayout give exactly what pdo.pack/unpack give."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.master.layout import decode_rpdos, decode_tpdos, encode_rpdos, make_layout
from hilbridge.protocol import pdo, scaling


def _reference_rpdos(layout, tau, cws):
    out = {}
    for cob, parts in layout.rpdo_cobs.items():
        acc, length = 0, 0
        for j, m in parts:
            vals = [scaling.MOTOR_TORQUE.encode(tau[j]).raw if e.index == 0x2000 else cws[j] for e in m.objects]
            acc |= int.from_bytes(pdo.pack(m, vals), "little")
            length = max(length, m.byte_length)
        out[cob] = acc.to_bytes(length, "little")
    return out


@pytest.mark.parametrize("ids", [(1, 2), (1, 2, 3), (7,)])
def test_encode_and_decode_rpdos_match_reference(ids):
    layout = make_layout(ids)
    rng = np.random.default_rng(1)
    for _ in range(50):
        tau = rng.uniform(-400, 400, len(ids)).tolist()  # some saturate
        cws = rng.integers(0, 0x10000, len(ids)).tolist()
        enc = encode_rpdos(layout, tau, cws)
        assert enc.frames == _reference_rpdos(layout, tau, cws)
        assert enc.saturated.tolist() == [abs(t) > 327.675 for t in tau]
        dec = decode_rpdos(layout, enc.frames)
        assert dec.controlword.tolist() == cws


def test_encode_errors():
    layout = make_layout((1, 2))
    with pytest.raises(NonFiniteSignalError):
        encode_rpdos(layout, [math.nan, 0.0], [15, 15])
    with pytest.raises(ProtocolError):
        encode_rpdos(layout, [0.0, 0.0], [15, 1 << 16])


def test_decode_tpdos_matches_reference_and_marks_missing():
    layout = make_layout((1, 2))
    rng = np.random.default_rng(2)
    for _ in range(50):
        frames, want = {}, {}
        for cob, (j, m) in layout.tpdo_cobs.items():
            raw = [int(rng.integers(-(1 << (e.bit_length - 1)), 1 << (e.bit_length - 1))) if e.signed
                   else int(rng.integers(0, 1 << e.bit_length)) for e in m.objects]
            frames[cob] = pdo.pack(m, raw)
            want[cob] = (j, m, raw)
        d = decode_tpdos(layout, frames)
        for cob, (j, m, raw) in want.items():
            for e, r in zip(m.objects, raw):
                got = {0x2020: d.measurements.link_position_rad, 0x2021: d.measurements.motor_position_rad,
                       0x2022: d.measurements.joint_torque_nm, 0x2023: d.measurements.joint_torque_rate_nm_per_s,
                       0x6041: d.measurements.statusword}[e.index][j]
                sig = {s.index: s for s in scaling.ALL_SIGNALS}.get(e.index)
                assert got == (sig.decode(r) if sig else r)
        assert d.fresh.all()
    frames.pop(0x281)
    d = decode_tpdos(layout, frames)
    assert d.fresh.tolist() == [False, True]
    assert math.isnan(d.measurements.joint_torque_rate_nm_per_s[0]) and d.measurements.statusword[0] == -1
    assert not math.isnan(d.measurements.link_position_rad[0])
    with pytest.raises(ProtocolError):
        decode_tpdos(layout, {**frames, 0x182: b"\x00"})
