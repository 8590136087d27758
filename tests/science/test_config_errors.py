"""Bad configs fail with a message naming the file and the key."""

from pathlib import Path

import pytest
import yaml

from hilbridge.config import load_config
from hilbridge.errors import ConfigError, HilbridgeError

BASE = Path("configs/lwr2.yaml")


def _write(tmp_path, mutate):
    data = yaml.safe_load(BASE.read_text())
    mutate(data)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _expect(tmp_path, mutate, key, words):
    p = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert str(p) in msg and key in msg, msg
    assert words in msg, msg
    assert isinstance(info.value, ValueError) and isinstance(info.value, HilbridgeError)


def test_default_configs_load():
    assert load_config().n_joints == 2
    assert load_config("configs/lwr7.yaml").n_joints == 7


def test_missing_key(tmp_path):
    _expect(tmp_path, lambda d: d["control"].pop("period_s"), "control.period_s", "missing")


def test_unknown_key(tmp_path):
    _expect(tmp_path, lambda d: d["control"].update(gain_typo=1.0), "control.gain_typo", "unknown key")


def test_wrong_unit(tmp_path):
    def m(d):
        d["control"]["period_ms"] = 1.0
        d["control"].pop("period_s")

    _expect(tmp_path, m, "control.period_ms", "wrong unit")


def test_wrong_unit_on_joint(tmp_path):
    def m(d):
        j = d["robot"]["joints"][1]
        j["stiffness_nm_per_deg"] = j.pop("stiffness_nm_per_rad")

    _expect(tmp_path, m, "robot.joints[1].stiffness_nm_per_deg", "stiffness_nm_per_rad")


def test_negative_stiffness(tmp_path):
    _expect(tmp_path, lambda d: d["robot"]["joints"][0].update(stiffness_nm_per_rad=-5.0),
            "robot.joints[0].stiffness_nm_per_rad", "must be > 0")


def test_wrong_type(tmp_path):
    _expect(tmp_path, lambda d: d["control"].update(kp="two"), "control.kp", "must be a list")


def test_per_joint_length(tmp_path):
    _expect(tmp_path, lambda d: d["control"].update(kp=[2.0]), "control.kp", "one value per joint")


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_not_yaml(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("robot: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_sdo_timeouts_from_the_config_reach_the_master(tmp_path):
    from hilbridge.busrun import master_config

    _expect(tmp_path, lambda d: d.setdefault("bus", {}).update(sdo_timeout_s=0), "bus.sdo_timeout_s", "must be > 0")
    p = _write(tmp_path, lambda d: d.setdefault("bus", {}).update(sdo_timeout_s=0.25, shutdown_sdo_timeout_s=0.3))
    mc = master_config(load_config(p))
    assert (mc.sdo_timeout_s, mc.shutdown_sdo_timeout_s) == (0.25, 0.3)
    assert master_config(load_config()).sdo_timeout_s == 0.5  # the default, as before
