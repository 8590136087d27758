"""A regular (non-editable) install carries its data: the bundled configs, the URDF and the EDS.

The wheel is built from a copy of the tree (a build writes build/ and *.egg-info next to the
sources; the checkout is shared) without build isolation and installed without dependencies from
the wheel file alone, so nothing here needs the network. The installed package is then used from
another folder, where a path relative to the checkout would not resolve.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "hilbridge", "firmware_sim", "configs")


def _run(*args: str | Path, cwd: Path, env: dict[str, str] | None = None) -> str:
    done = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{args} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def wheel_and_target(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("packaging")
    src = tmp / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    wheels = tmp / "wheels"
    _run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", wheels, src,
         cwd=tmp, env=env)
    (wheel,) = wheels.glob("hilbridge-*.whl")
    target = tmp / "target"
    _run(sys.executable, "-m", "pip", "install", "--no-deps", "--target", target, wheel, cwd=tmp, env=env)
    return wheel, target


def test_wheel_contains_every_package_and_the_data(wheel_and_target: tuple[Path, Path]) -> None:
    wheel, _ = wheel_and_target
    names = set(zipfile.ZipFile(wheel).namelist())
    for data in ("hilbridge/configs/lwr2.yaml", "hilbridge/configs/lwr7.yaml", "hilbridge/configs/lwr7.urdf",
                 "hilbridge/protocol/eds/hilbridge_joint.eds"):
        assert data in names
    in_tree = {p.parent.relative_to(ROOT).as_posix() for top in ("hilbridge", "firmware_sim")
               for p in (ROOT / top).rglob("__init__.py") if "__pycache__" not in p.parts}
    in_wheel = {n.rsplit("/", 1)[0] for n in names if n.endswith("/__init__.py")}
    missing = in_tree - in_wheel
    assert not missing, f"packages missing from the wheel: add them to [tool.setuptools] packages: {sorted(missing)}"


_USE_FROM_ELSEWHERE = """
import json
import hilbridge
from firmware_sim.physics import build_plant
from hilbridge.config import CONFIG_DIR, load_config
from hilbridge.model import build_robot
from hilbridge.protocol.od import DEFAULT_EDS_PATH, load_dictionary

default = load_config()
build_plant(default, robot=build_robot(default))
seven = load_config(CONFIG_DIR / "lwr7.yaml")  # its URDF is found next to it, inside the package
by_name = load_config("lwr7.yaml")
print(json.dumps({
    "package": hilbridge.__file__,
    "default": default.source_path,
    "seven_joints": build_robot(seven).n,
    "by_name": by_name.source_path,
    "eds": str(DEFAULT_EDS_PATH),
    "eds_objects": len(load_dictionary(1).objects),
}))
"""


def test_installed_package_works_from_another_folder(wheel_and_target: tuple[Path, Path], tmp_path: Path) -> None:
    _, target = wheel_and_target
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = json.loads(_run(sys.executable, "-c", _USE_FROM_ELSEWHERE, cwd=tmp_path, env=env))
    package_dir = target / "hilbridge"
    assert Path(out["package"]).parent == package_dir
    assert Path(out["default"]) == package_dir / "configs" / "lwr2.yaml"
    assert Path(out["by_name"]) == package_dir / "configs" / "lwr7.yaml"
    assert out["seven_joints"] == 7
    assert Path(out["eds"]) == package_dir / "protocol" / "eds" / "hilbridge_joint.eds"
    assert out["eds_objects"] > 100
