"""The node's compiled PDO layout is a cache: any write to 0x1400..0x1BFF takes effect at once.

Every test runs cycles first (so the cache is built and in use), then changes the PDO
parameters over SDO (or by NMT reset) and checks the very next frame or SYNC.
"""

from __future__ import annotations

import pytest

from firmware_sim.drive import DriveNode, layout_overrides
from hilbridge.errors import ProtocolError
from hilbridge.protocol import codec, pdo
from hilbridge.protocol.constants import NmtCommand
from hilbridge.protocol.frames import Frame

from .conftest import Script

N = 5

def sample(q: float, theta: float, tau: float, tau_dot: float) -> dict[str, float]:
    """One joint's sensed values, as the host passes them to a node."""
    return {"link_position_rad": q, "motor_position_rad": theta, "joint_torque_nm": tau,
            "joint_torque_rate_nm_per_s": tau_dot}


SAMPLE = sample(0.5, 0.5125, 1.25, -3.0)


def w(s: Script, index: int, sub: int, value: int, size: int) -> None:
    r = codec.decode_sdo(s.one(codec.sdo_download_expedited(N, index, sub, value.to_bytes(size, "little"))))
    assert r.abort_code in (0, None), f"0x{index:04X}:{sub} aborted 0x{r.abort_code:08X}"


def started(layout_of=(5, 6)) -> Script:
    node = DriveNode(N, overrides=layout_overrides(pdo.default_layout(list(layout_of))[N]))
    node.boot(0.0)
    s = Script(node)
    s.rx(codec.encode_nmt(NmtCommand.START, N))
    return s


def run_cycles(s: Script, k: int = 5) -> None:
    for _ in range(k):
        assert {f.cob_id for f in s.sync(SAMPLE)} == {0x185, 0x285}


def test_tpdo_remap_after_cycles_takes_effect_at_next_sync():
    s = started()
    run_cycles(s)
    w(s, 0x1801, 1, 0xC0000285, 4)  # disable TPDO2
    assert [f.cob_id for f in s.sync(SAMPLE)] == [0x185]  # disabled at once
    w(s, 0x1A01, 0, 0, 1)
    w(s, 0x1A01, 1, 0x60410010, 4)  # statusword only
    w(s, 0x1A01, 0, 1, 1)
    w(s, 0x1801, 1, 0x40000385, 4)  # re-enable on a new COB-ID
    out = {f.cob_id: f.data for f in s.sync(SAMPLE)}
    assert set(out) == {0x185, 0x385}
    assert len(out[0x385]) == 2 and int.from_bytes(out[0x385], "little") == s.node.store.get(0x6041)


def test_tpdo_transmission_type_change_after_cycles():
    s = started()
    run_cycles(s)
    w(s, 0x1800, 2, 2, 1)  # every 2nd SYNC
    seen = [[f.cob_id for f in s.sync(SAMPLE)].count(0x185) for _ in range(4)]
    assert seen == [0, 1, 0, 1]


def test_rpdo_remap_after_cycles_takes_effect_for_next_frame():
    s = started()
    node = s.node
    w(s, 0x6040, 0, 0x06, 2)
    w(s, 0x6040, 0, 0x07, 2)
    w(s, 0x6040, 0, 0x0F, 2)
    for _ in range(3):
        s.rx(Frame(0x205, pdo.pack(pdo.RPDO_PAIR_FIRST, [100, 0x0F])))
        s.sync(SAMPLE)
    assert node.applied_torque_nm == pytest.approx(1.0)
    # move the RPDO to 0x305 with a 4-byte mapping: torque only, then the controlword
    w(s, 0x1400, 1, 0x80000205, 4)
    assert not node.listens_to(0x205)
    w(s, 0x1600, 0, 0, 1)
    w(s, 0x1600, 1, 0x20000010, 4)
    w(s, 0x1600, 2, 0x60400010, 4)
    w(s, 0x1600, 0, 2, 1)
    w(s, 0x1400, 1, 0x00000305, 4)
    assert node.listens_to(0x305) and not node.listens_to(0x205)
    s.rx(Frame(0x205, pdo.pack(pdo.RPDO_PAIR_FIRST, [300, 0x0F])))  # the old COB-ID: ignored
    s.sync(SAMPLE)
    assert node.counters.rpdos_received == 3
    s.rx(Frame(0x305, pdo.pack(pdo.RPDO_SINGLE, [-200, 0x0F])))
    s.sync(SAMPLE)
    assert node.applied_torque_nm == pytest.approx(-2.0) and node.counters.rpdos_received == 4
    # the new length rule applies at once: 3 bytes are too short for 4
    s.rx(Frame(0x305, b"\x00\x00\x0F"))
    assert node.counters.rpdo_length_errors == 1


def test_rpdo_pending_when_disabled_is_applied_with_the_mapping_in_force():
    s = started()
    node = s.node
    w(s, 0x6040, 0, 0x06, 2)
    s.rx(Frame(0x205, pdo.pack(pdo.RPDO_PAIR_FIRST, [50, 0x07])))
    w(s, 0x1400, 1, 0x80000205, 4)  # disabled between the frame and its SYNC
    s.sync(SAMPLE)
    assert node.state.name == "SWITCHED_ON" and node.store.get(0x2000) == 50


def test_nmt_reset_communication_restores_the_layout_in_the_cache():
    s = started()
    run_cycles(s)
    w(s, 0x1800, 1, 0xC0000185, 4)
    assert [f.cob_id for f in s.sync(SAMPLE)] == [0x285]
    s.rx(codec.encode_nmt(NmtCommand.RESET_COMMUNICATION, N))
    s.rx(codec.encode_nmt(NmtCommand.START, N))
    run_cycles(s)


def test_internal_set_of_pdo_parameters_invalidates():
    s = started()
    run_cycles(s)
    s.node.store.set(0x1801, 1, 0xC0000285)  # the drive's own access, not SDO
    assert [f.cob_id for f in s.sync(SAMPLE)] == [0x185]


def test_compiled_pack_and_unpack_equal_pdo_module():
    from firmware_sim.drive import pdo_rules

    s = started((4, 5))  # node 5 is the second of its pair: dummies first
    c = pdo_rules.compile_pdos(s.node.store)
    r = c.rx[0]
    data = bytes.fromhex("64000F00C8FF0700")
    assert [v for _, v in r.unpack(data)] == list(pdo.unpack(r.mapping, data))
    values = dict(s.node.store.values)
    for t in c.tx:
        raw = [values[(e.index, e.sub)] for e in t.mapping.objects]
        assert t.pack(values) == pdo.pack(t.mapping, raw)
    values[(0x2022, 0)] = 1 << 15  # does not fit INTEGER16
    with pytest.raises(ProtocolError):
        c.tx[0].pack(values)
