"""Bus-load arithmetic, the busload command, and the EDS."""

from __future__ import annotations

import pytest

from hilbridge.protocol import busload, pdo
from hilbridge.protocol.od import DEFAULT_EDS_PATH, import_od, load_dictionary


@pytest.mark.parametrize("n,bits", [(0, 55), (1, 65), (2, 75), (4, 95), (8, 135)])
def test_classic_bits(n, bits):
    assert busload.classic_frame_bits(n) == bits


def test_default_two_joints_is_65_percent():
    b = busload.budget(busload.default_frames(2), 1000, 1_000_000)
    assert b.bits_per_cycle == 650
    assert b.load == pytest.approx(0.65)
    assert b.fits(0.70) and not b.fits(0.60)
    assert busload.budget_for_layout(pdo.default_layout([1, 2]), 1000, 1_000_000).load == pytest.approx(0.65)


def test_odd_joint_and_subsampled_tpdo():
    b = busload.budget(busload.default_frames(3), 1000, 1_000_000)
    assert b.bits_per_cycle == 55 + 3 * 230 + 135 + 95
    lay = dict(pdo.default_layout([1]))
    n = lay[1]
    lay[1] = pdo.NodePdos(1, (n.tpdos[0], pdo.PdoConfig(0x281, pdo.TPDO2_MAPPING, transmission_type=2)), n.rpdos)
    assert busload.budget_for_layout(lay, 1000, 1e6).bits_per_cycle == pytest.approx(55 + 135 + 95 / 2 + 95)


def test_fd_model():
    # 8 bytes: nominal 34 bits at 1 Mbit/s, data 1+4+64+17+4+17+6 = 113 bits at 5 Mbit/s
    assert busload.fd_frame_time_s(8, 1e6, 5e6) == pytest.approx(34e-6 + 113 / 5e6)
    assert busload.fd_length(9) == 12 and busload.fd_length(33) == 48
    with pytest.raises(ValueError):
        busload.fd_length(65)


def test_suggestions_for_four_joints():
    frames = busload.default_frames(4)
    s = busload.suggest(frames, 1000, 1e6, n_joints=4)
    assert busload.budget(frames, s.max_rate_hz, 1e6).load == pytest.approx(0.70)
    assert s.buses_needed == 2
    assert s.fd_load < 0.70
    assert s.lean_load is None  # no layout given


def test_lean_suggestion_drops_optional_signals():
    # the current in a TPDO3 of its own (2 bytes) costs one more frame per node; the lean layout drops it
    names = (*pdo.DEFAULT_TPDO_SIGNALS, ("motor_current_a",))
    nodes = pdo.layout([1, 2, 3, 4], {n: names for n in (1, 2, 3, 4)})
    frames = busload.layout_frames(nodes)
    full = busload.budget(frames, 1000, 1e6)
    s = busload.suggest(frames, 1000, 1e6, n_joints=4, node_pdos=nodes)
    assert full.bits_per_cycle - 4 * busload.classic_frame_bits(2) == pytest.approx(s.lean_load * 1000)
    assert busload.budget(busload.default_frames(4), 1000, 1e6).load == pytest.approx(s.lean_load)


def test_main_fits(capsys):
    assert busload.main(["--joints", "2"]) == 0
    out = capsys.readouterr().out
    assert "65.00%" in out and "fits" in out and "TPDO1 node 2" in out


def test_main_does_not_fit(capsys):
    assert busload.main(["--joints", "4", "--rate-hz", "1000"]) == 2
    out = capsys.readouterr().out
    assert "does not fit" in out and "buses" in out and "CAN FD" in out and "Hz" in out


def test_main_config_hook(capsys):
    assert busload.main(["--config", "x.yaml"]) == 2
    assert "--config" in capsys.readouterr().out
    assert busload.main(["--config", "x.yaml"], load_layout=lambda p: pdo.default_layout([1])) == 0


def test_main_help_and_bad_args(capsys):
    with pytest.raises(SystemExit) as e:
        busload.main(["--help"])
    assert e.value.code == 0
    assert busload.main(["--joints", "0"]) == 2


def test_eds_loads_with_canopen():
    od = import_od(7, DEFAULT_EDS_PATH)
    assert od[0x1018][1].default == 0x00000A11
    assert od[0x1018][4].default == 7  # serial = node id
    assert od[0x1200][1].default == 0x607
    assert od[0x1800][1].default == 0x40000187


def test_dictionary_matches_default_layout():
    d = load_dictionary(1)
    for m in (pdo.TPDO1_MAPPING, pdo.TPDO2_MAPPING, pdo.RPDO_PAIR_FIRST, pdo.RPDO_PAIR_SECOND):
        pdo.validate(m, mappable=d.mappable_bits)
    assert [d.get(0x1A00, k).default for k in (1, 2, 3)] == [e.to_raw() for e in pdo.TPDO1_MAPPING.entries]
    assert d.get(0x6041, 0).access == "ro" and d.get(0x6040, 0).writable
    for idx in (0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077, 0x60E4, 0x6007, 0x605A):
        assert idx in d.indices
