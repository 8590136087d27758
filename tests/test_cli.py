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


# --- bus options (python-can's, defaults from the config) and bus errors: one line, exit 2 --------
def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


def test_run_unknown_interface_option(capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", "--interface", "bogus"])
    assert info.value.code == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("hilbridge run: error: argument -i/--interface: invalid choice: 'bogus'")
    assert "'socketcan'" in line and "--help" in line


def test_run_interface_typo_in_config_names_key_and_file(tmp_path, capsys):
    cfg = tmp_path / "typo.yaml"
    cfg.write_text(Path("configs/lwr2.yaml").read_text().replace("interface: virtual", "interface: virtul"))
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("hilbridge: error: unknown python-can interface 'virtul' (bus.interface of ")
    assert "typo.yaml" in line and "socketcan" in line


def test_run_on_a_missing_socketcan_device_is_one_line(tmp_path, capsys):
    # no vcan9 here: either the kernel has no CAN at all (errno 97) or no such device (errno 19)
    assert main(["run", "--interface", "socketcan", "--channel", "vcan9", "--out", str(tmp_path)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("hilbridge: error: cannot open the socketcan bus on channel 'vcan9': OSError: ")


def _firmware_sim(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "firmware-sim"), *argv], capture_output=True, text=True, timeout=120)


def test_firmware_sim_unknown_interface():
    res = _firmware_sim("--interface", "bogus")
    assert res.returncode == 2
    assert _one_line(res.stderr).startswith("firmware-sim: error: argument -i/--interface: invalid choice: 'bogus'")


def test_firmware_sim_missing_socketcan_device():
    res = _firmware_sim("--interface", "socketcan", "--channel", "vcan9")
    assert res.returncode == 2
    assert _one_line(res.stderr).startswith("firmware-sim: error: cannot open the socketcan bus on channel 'vcan9'")


def test_firmware_sim_takes_python_can_options_and_the_configs_bus():
    res = _firmware_sim("--help")
    assert all(opt in res.stdout for opt in ("--interface", "--channel", "--bitrate", "--fd", "--data-bitrate",
                                             "--timing", "--bus-kwargs", "bus.interface of the config"))
    # nothing given: the config's bus (virtual, in-process) is used; it says that nobody else can reach it
    res = _firmware_sim("--duration-s", "0.2", "--status-s", "0")
    assert res.returncode == 0, res.stderr
    assert "on virtual:hilbridge" in res.stderr and "reaches only this process" in res.stderr


@pytest.mark.parametrize("prog", ["hilbridge", "firmware-sim"])
def test_version(prog):
    import hilbridge

    res = subprocess.run([str(BIN / prog), "--version"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"{prog} {hilbridge.__version__} (python-can ")
