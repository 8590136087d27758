"""Drive profiles: parsing and the check against the EDS (bad input named), the shipped ones, and
the scaling of each signal round trip byte for byte (issue 13)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from hilbridge.config import load_config
from hilbridge.errors import ConfigError, ProtocolError
from hilbridge.master.layout import decode_tpdos, encode_rpdos, make_layout
from hilbridge.protocol import pdo, profile, signal_table
from hilbridge.protocol.profile import PROFILE_DIR, bind, load_profile, parse_profile

GENERIC = PROFILE_DIR / "generic_cia402.yaml"
OUR_EDS = PROFILE_DIR.parent / "eds" / "hilbridge_joint.eds"


def generic_data() -> dict:
    return yaml.safe_load(GENERIC.read_text())


def test_shipped_profiles():
    assert profile.shipped_profiles() == ("generic_cia402", "ours")
    assert load_profile("ours").torque_sensor and not load_profile("generic_cia402").torque_sensor


def test_ours_is_the_signal_table():
    """Today's behaviour, unchanged: the ours profile on its EDS is the table's objects, types and factors."""
    b = profile.binding("ours", 1)
    for s in b.signals:
        row = signal_table.BY_NAME[s.name]
        assert (s.index, s.sub, s.data_type) == (row.index, row.sub, row.data_type), s.name
        assert b.scales.get(s.name) is None if row.integer else b.resolution(s.name) == pytest.approx(
            row.resolution_for(10000.0) if row.rated_by else row.resolution, rel=1e-15)
    assert pdo.layout((1, 2, 3), bindings=profile.default_bindings((1, 2, 3))) == pdo.default_layout((1, 2, 3))


def test_generic_scales_from_its_eds():
    b = profile.binding("generic_cia402", 4)
    assert b.resolution("motor_position_rad") == 2 * math.pi / (65536 * 160)  # 0x608F, 0x6091
    assert b.resolution("motor_torque_nm") == pytest.approx(0.176)  # per mille of 0x6076 = 176000 mN m
    assert b.resolution("link_position_rad") == 2 * math.pi / 2**20  # the profile's constant
    assert b.needed == ("link_position_rad", "motor_position_rad", "statusword", "motor_torque_nm", "controlword")
    # a drive that reports another encoder resolution: the master's scale follows its values
    values = {**b.eds_values(), (0x608F, 1): 4096.0}
    assert b.resolution("motor_position_rad", values) == 2 * math.pi / (4096 * 160)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["signals"].pop("link_position_rad"), r"\['link_position_rad'\] are needed by the controller"),
    (lambda d: d["signals"].update(speed_rad_per_s={"object": "0x606C", "factor": 1.0}), "not a signal of the table"),
    (lambda d: d["signals"]["motor_position_rad"].update(object="6064"), "not an object address"),
    (lambda d: d["signals"]["motor_position_rad"].update(factor=0), "factor: must be a positive number"),
    (lambda d: d["signals"]["statusword"].update(factor=1.0), "bit field"),
    (lambda d: d["signals"]["link_position_rad"].update(object="0x6064"), "carry more than one signal"),
    (lambda d: d.update(tpdos=[["motor_position_rad", "statusword"]]), r"\['link_position_rad'\] are needed .* in no PDO"),
    (lambda d: d.update(rpdo=["motor_torque_nm", "statusword"]), "goes the other way"),
    (lambda d: d.update(colour="red"), "unknown keys"),
])
def test_bad_profiles_are_named(edit, message):
    d = generic_data()
    edit(d)
    with pytest.raises(ProtocolError, match=message) as info:
        parse_profile(d, source="my.yaml")
    assert "my.yaml" in str(info.value)


def test_unknown_profile_name():
    with pytest.raises(ProtocolError, match=r"unknown drive profile 'acme'.*shipped are \['generic_cia402', 'ours'\]"):
        load_profile("acme")


@pytest.mark.parametrize("signal, obj, message", [
    ("link_position_rad", "0x2020", r"0x2020:00 \(link_position_rad\) is not in the EDS"),
    ("motor_torque_nm", "0x6077", r"0x6077:00 \(motor_torque_nm\) is not writable \(access ro\)"),
    ("motor_position_rad", "0x6076", r"0x6076:00 \(motor_position_rad\) is not PDO-mappable"),
    ("statusword", "0x6077", "0x6077:00 \\(statusword\\) is INTEGER16, must be UNSIGNED16"),
])
def test_profile_against_eds_names_profile_node_object_and_what(signal, obj, message):
    d = generic_data()
    d["signals"][signal]["object"] = obj
    p = parse_profile(d, source="x.yaml", base=GENERIC.parent)
    with pytest.raises(ProtocolError, match=message) as info:
        bind(p, 5)
    assert "drive profile generic_cia402, node 5, EDS generic_cia402.eds" in str(info.value)


def test_missing_scaling_object_is_named():
    d = generic_data()
    d["signals"]["motor_position_rad"]["per"] = ["0x608F:01", "0x6092:01"]
    p = parse_profile(d, source="x.yaml", base=GENERIC.parent)
    with pytest.raises(ProtocolError, match=r"node 2.*scaling object 0x6092:01 of motor_position_rad is not in the EDS"):
        bind(p, 2)


def test_generic_profile_on_our_eds_is_refused():
    with pytest.raises(ProtocolError, match=r"0x608F:02|0x60E4:01 \(link_position_rad\) is INTEGER32|is not in the EDS"):
        bind(load_profile("generic_cia402"), 1, OUR_EDS)
    # 0x60E4:01 is there (INTEGER32) but 0x608F is not: named
    with pytest.raises(ProtocolError, match="scaling object 0x608F:02 of motor_position_rad is not in the EDS"):
        bind(load_profile("generic_cia402"), 1, OUR_EDS)


def config_with(tmp_path: Path, **bus) -> Path:
    data = yaml.safe_load(Path("configs/lwr2.yaml").read_text())
    data["robot"]["urdf"] = str(Path("configs", data["robot"]["urdf"]).resolve()) if "urdf" in data["robot"] else None
    if data["robot"]["urdf"] is None:
        del data["robot"]["urdf"]
    data["bus"].update(bus)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_config_names_the_drive_entry(tmp_path):
    bad = config_with(tmp_path, drives=[{"node_id": 2, "profile": "generic_cia402", "eds": "none.eds"}])
    with pytest.raises(ConfigError, match=r"c.yaml: bus.drives\[0\]: .*cannot load EDS"):
        load_config(bad)
    bad = config_with(tmp_path, drives=[{"node_id": 9, "profile": "generic_cia402"}])
    with pytest.raises(ConfigError, match=r"bus.drives\[0\].node_id: node 9 is not one of"):
        load_config(bad)
    bad = config_with(tmp_path, drive_profile="acme")
    with pytest.raises(ConfigError, match=r"bus.drive_profile: unknown drive profile 'acme'"):
        load_config(bad)


def test_user_profile_file_relative_to_config(tmp_path):
    d = generic_data()
    d["name"] = "acme"
    d["eds"] = str(GENERIC.parent.parent / "eds" / "generic_cia402.eds")
    (tmp_path / "acme.yaml").write_text(yaml.safe_dump(d))
    cfg = load_config(config_with(tmp_path, drives=[{"node_id": 2, "profile": "acme.yaml"}],
                                  pdo={"shared_rpdo": False}))
    b = cfg.drive_bindings()
    assert b[1].profile.name == "ours" and b[2].profile.name == "acme"
    assert cfg.torque_sensors() == (True, False)
    nodes = cfg.pdo_layout()
    assert [e.key for e in nodes[2].tpdos[0].mapping.entries] == [(0x6064, 0), (0x6041, 0)]
    assert nodes[1].rpdos[0].cob_id == 0x201 and nodes[2].rpdos[0].cob_id == 0x202


def test_no_shared_rpdo_without_dummy_mapping():
    b = {n: profile.binding("generic_cia402", n) for n in (1, 2)}
    nodes = pdo.layout((1, 2), bindings=b, shared_rpdo=True)
    assert [nodes[n].rpdos[0].cob_id for n in (1, 2)] == [0x201, 0x202]  # the EDS has no [DummyUsage]
    assert all(not e.is_dummy for n in (1, 2) for e in nodes[n].rpdos[0].mapping.entries)


def test_generic_scaling_round_trips_byte_exact():
    """Counts -> SI -> counts through the master's codec, byte for byte, on the generic drive's objects."""
    b = {n: profile.binding("generic_cia402", n) for n in (1, 2)}
    layout = make_layout((1, 2), bindings=b)
    tp1 = (123456789).to_bytes(4, "little", signed=True) + (0x1237).to_bytes(2, "little")
    tp2 = (-654321).to_bytes(4, "little", signed=True)
    frames = {0x181: tp1, 0x281: tp2, 0x182: tp1, 0x282: tp2}
    meas = decode_tpdos(layout, frames).measurements
    assert meas.motor_position_rad[0] == 123456789 * 2 * math.pi / (65536 * 160)
    assert meas.link_position_rad[1] == -654321 * 2 * math.pi / 2**20
    assert meas.statusword.tolist() == [0x1237, 0x1237]
    assert math.isnan(meas.joint_torque_nm[0])  # no sensor: left to the controller's estimate
    # and back: the SI values re-encode to the same bytes
    (codec,) = [p.codec for p in layout.tpdos if p.cob_id == 0x181]
    raw = codec.codec.unpack(tp1)
    assert codec.codec.pack(raw) == tp1
    # the fixed RPDO1's order: 0x6040, then 0x6071
    enc = encode_rpdos(layout, [-22.528, 5.632], [0x000F, 0x0006])  # -128 and 32 per mille of 176 N m
    assert enc.frames[0x201] == (0x000F).to_bytes(2, "little") + (-128).to_bytes(2, "little", signed=True)
    assert enc.frames[0x202] == (0x0006).to_bytes(2, "little") + (32).to_bytes(2, "little", signed=True)
    # another order (a mapping kept from another drive) encodes as that drive wants it
    other = dataclasses.replace(layout.nodes[1], rpdos=(pdo.PdoConfig(0x201, pdo.PdoMapping((
        pdo.MapEntry(0x6071, 0, 16, True), pdo.MapEntry(0x6040, 0, 16)))),))
    layout2 = make_layout((1, 2), {**layout.nodes, 1: other}, bindings=b)
    enc2 = encode_rpdos(layout2, [-22.528, 5.632], [0x000F, 0x0006])
    assert enc2.frames[0x201] == (-128).to_bytes(2, "little", signed=True) + (0x000F).to_bytes(2, "little")


def test_scale_read_from_the_drive_changes_the_codec():
    b = {1: profile.binding("generic_cia402", 1)}
    rated = {(1, (0x6076, 0)): 100000.0}  # the drive says 100 N m rated
    layout = make_layout((1,), bindings=b, rated=rated)
    assert layout.rated_objects()[1] == b[1].scale_objects()  # every scaled signal of it is mapped
    ours = make_layout((1,), bindings={1: profile.binding("ours", 1)})
    assert ours.rated_objects() == {1: ()}  # 0x6075 scales the current, which is not mapped: not read
    enc = encode_rpdos(layout, [1.0], [0x0F])
    assert enc.frames[0x201][2:] == (10).to_bytes(2, "little", signed=True)  # 1 N m = 10 per mille of 100 N m


def test_fixed_tpdo_extras_are_skipped_by_the_master():
    """A TPDO the drive keeps with an object of no profile signal (0x6077 beside 0x60E4:01): decoded, skipped."""
    b = {1: profile.binding("generic_cia402", 1)}
    nodes = pdo.layout((1,), bindings=b)
    kept = pdo.PdoConfig(0x281, pdo.PdoMapping((pdo.MapEntry(0x6077, 0, 16, True), pdo.MapEntry(0x60E4, 1, 32, True))))
    layout = make_layout((1,), {1: dataclasses.replace(nodes[1], tpdos=(nodes[1].tpdos[0], kept))}, bindings=b)
    frames = {0x181: (1000).to_bytes(4, "little") + (0x27).to_bytes(2, "little"),
              0x281: (-5).to_bytes(2, "little", signed=True) + (2**18).to_bytes(4, "little")}
    meas = decode_tpdos(layout, frames).measurements
    assert meas.link_position_rad[0] == 2**18 * 2 * math.pi / 2**20  # a quarter turn, after the skipped 16 bits
    assert meas.statusword[0] == 0x27
    # an RPDO with such an object is refused: the master would have to invent its value
    bad = pdo.PdoConfig(0x201, pdo.PdoMapping((pdo.MapEntry(0x6060, 0, 8, True),) + nodes[1].rpdos[0].mapping.entries))
    with pytest.raises(ProtocolError, match=r"0x201 maps 0x6060:00, which is not a signal of drive profile generic_cia402"):
        make_layout((1,), {1: dataclasses.replace(nodes[1], rpdos=(bad,))}, bindings=b)


def test_mixed_drives_share_no_rpdo(tmp_path):
    """Node 1 ours, node 2 generic: the pair cannot share an RPDO (the generic EDS has no dummy
    mapping), each gets its own; only joint 2's torque is estimated."""
    cfg = load_config(config_with(tmp_path, drives=[{"node_id": 2, "profile": "generic_cia402"}],
                                  pdo={"shared_rpdo": True}))
    nodes = cfg.pdo_layout()
    assert [(nodes[n].rpdos[0].cob_id, [e.index for e in nodes[n].rpdos[0].mapping.entries]) for n in (1, 2)] == [
        (0x201, [0x2000, 0x6040]), (0x202, [0x6040, 0x6071])]
    assert cfg.torque_sensors() == (True, False)
    from hilbridge.control.laws import make_params
    from hilbridge.model.robot import build_robot
    assert make_params(cfg, build_robot(cfg), "nonadaptive").torque_sensor.tolist() == [True, False]


def test_unquoted_hex_index_is_sub_0():
    d = yaml.safe_load(GENERIC.read_text().replace('{object: "0x6041"}', "{object: 0x6041}"))
    assert d["signals"]["statusword"]["object"] == 0x6041  # YAML made it an integer
    assert parse_profile(d, source="x.yaml").source("statusword").key == (0x6041, 0)
    assert profile.parse_key("0x608F:01", "w") == (0x608F, 1)
    with pytest.raises(ProtocolError, match="w: 70000 is not an object address"):
        profile.parse_key(70000, "w")


def test_per_node_budget_splits_a_shared_rpdo():
    from hilbridge.protocol import busload
    nodes = pdo.default_layout((1, 2))  # TPDO1 8 bytes, TPDO2 4 bytes each; one 8-byte RPDO shared
    shares = busload.per_node(nodes, 1000.0, 1e6)
    bits = busload.classic_frame_bits
    assert shares[1].bits_per_cycle == shares[2].bits_per_cycle == bits(8) + bits(4) + bits(8) / 2
    assert shares[1].frames == 3 and shares[1].load == pytest.approx((bits(8) + bits(4) + bits(8) / 2) * 1e-3)
    total = busload.budget_for_layout(nodes, 1000.0, 1e6)
    assert sum(s.bits_per_cycle for s in shares.values()) + bits(0) == total.bits_per_cycle  # + SYNC
