"""Every command answers --help; bad input is a clear error naming what was wrong (exit 2)."""

import subprocess
import sys
from pathlib import Path

import pytest

from hilbridge.cli import main

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"], ["run", "--help"], ["ka-scan", "--help"],
                                  ["bench", "--help"], ["busload", "--help"]])
def test_help(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_firmware_sim_help():
    res = subprocess.run([str(BIN / "firmware-sim"), "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--interface" in res.stdout


def test_unknown_law_is_an_error(capsys):
    assert main(["demo", "--laws", "adaptiv", "--transport", "direct"]) == 2
    assert "unknown law(s) ['adaptiv']" in capsys.readouterr().err


def test_missing_config_names_the_file(tmp_path, capsys):
    assert main(["demo", "--config", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml" in err and "cannot read config" in err


def test_firmware_sim_bad_config(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: {}\n")
    res = subprocess.run([str(BIN / "firmware-sim"), "--config", str(bad), "--interface", "virtual",
                          "--channel", "x"], capture_output=True, text=True)
    assert res.returncode == 2 and "bad.yaml" in res.stderr and "missing required key" in res.stderr


def test_busload_refuses_what_does_not_fit(capsys):
    assert main(["busload", "--config", "configs/lwr7.yaml"]) == 2
    out = capsys.readouterr().out
    assert "does not fit" in out and "lower the rate" in out
    assert main(["busload", "--config", "configs/lwr2.yaml"]) == 0
    assert "65.0%" in capsys.readouterr().out
