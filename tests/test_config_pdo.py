"""bus.pdo in the YAML: the layout by signal name, validated on load (names, sizes, needed signals,
the bus budget of the configured interface), and what `hilbridge busload --config` reports."""

from __future__ import annotations

import pytest
import yaml

from hilbridge.cli import main
from hilbridge.config import DEFAULT_CONFIG, load_config
from hilbridge.errors import ConfigError

DEFAULT_TPDOS = [["link_position_rad", "motor_position_rad", "joint_torque_nm"], ["joint_torque_rate_nm_per_s", "statusword"]]


def _write(tmp_path, pdo, **bus):
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["bus"] = {**data["bus"], **bus, "pdo": pdo}
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_default_and_current_in_tpdo2(tmp_path):
    assert [len(t.mapping.objects) for t in load_config().pdo_layout()[1].tpdos] == [3, 2]
    cfg = load_config(_write(tmp_path, {"tpdos": [DEFAULT_TPDOS[0], [*DEFAULT_TPDOS[1], "motor_current_a"]]}))
    assert [t.mapping.byte_length for t in cfg.pdo_layout()[2].tpdos] == [8, 6]


@pytest.mark.parametrize("pdo,match", [
    ({"tpdos": [DEFAULT_TPDOS[0], ["joint_torque_rate_nm_per_s", "statusword", "current"]]},
     "bus.pdo: node 1: TPDO2 .*unknown cyclic signal 'current'"),
    ({"tpdos": [DEFAULT_TPDOS[0] + ["statusword"], ["joint_torque_rate_nm_per_s"]]}, "TPDO1 .* 80 bits"),
    ({"tpdos": [DEFAULT_TPDOS[0]]}, "do not carry .*joint_torque_rate_nm_per_s"),
    ({"nodes": [{"node_id": 9, "tpdos": DEFAULT_TPDOS}]}, r"bus.pdo.nodes\[0\].node_id: node 9"),
    ({"tpdo": DEFAULT_TPDOS}, "bus.pdo.tpdo: unknown key"),
    ({"load_limit_percent": 170}, "load_limit_percent must be <= 100"),
])
def test_bad_layouts_name_file_and_key(tmp_path, pdo, match):
    with pytest.raises(ConfigError, match=match) as e:
        load_config(_write(tmp_path, pdo))
    assert str(tmp_path / "cfg.yaml") in str(e.value)


def test_budget_checked_on_a_bus_with_a_bit_rate_only(tmp_path):
    three = {"tpdos": [*DEFAULT_TPDOS, ["motor_current_a"]]}  # a third TPDO per joint: 80 %
    assert load_config(_write(tmp_path, three)).pdo_layout()  # virtual bus: no bit rate, loads
    p = _write(tmp_path, three, interface="socketcan", channel="vcan0")
    with pytest.raises(ConfigError, match=r"bus.pdo: the PDO layout needs 80.0 % .* limit of 70 %"):
        load_config(p)
    assert load_config(p, check_bus_load=False).bus.interface == "socketcan"


def test_busload_reports_the_configured_layout(tmp_path, capsys):
    p = _write(tmp_path, {"tpdos": [*DEFAULT_TPDOS, ["motor_current_a"]]}, interface="socketcan", channel="vcan0")
    assert main(["busload", "--config", str(p)]) == 2  # does not fit: the budget and what would
    out = capsys.readouterr().out
    assert "TPDO3 node 2" in out and "80.00%" in out and "only those the controller needs" in out
