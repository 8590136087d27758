"""The vcan tier: tests that need a SocketCAN ``vcan0``.

Run them through ``tools/vcan-run`` (native vcan0 where the kernel has it, else User-Mode Linux)::

    tools/vcan-run .venv/bin/python -m pytest -q -m vcan tests/vcan

Without vcan0 (or without candump/cansend from can-utils) these tests are skipped with the
reason, except when ``HILBRIDGE_CI=1``: then they fail, so CI never passes by skipping them.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

CHANNEL = "vcan0"
_HERE = Path(__file__).resolve().parent


def _in_ci() -> bool:
    return os.environ.get("HILBRIDGE_CI") == "1"


def _unavailable(reason: str) -> None:
    reason = f"{reason} (run this tier through tools/vcan-run)"
    if _in_ci():
        pytest.fail(f"HILBRIDGE_CI=1 and the vcan tier cannot run: {reason}", pytrace=False)
    pytest.skip(reason)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Everything in this folder belongs to the vcan tier, marked or not.
    for item in items:
        if _HERE in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.vcan)


_vcan_problem: str | None | bool = False  # False: not checked yet


def _check_vcan() -> str | None:
    try:
        import can
    except ImportError as exc:  # pragma: no cover - python-can is a dependency
        return f"python-can not importable: {exc}"
    try:
        bus = can.Bus(interface="socketcan", channel=CHANNEL)
    except Exception as exc:  # OSError (errno 97 without AF_CAN, 19 without vcan0), CanError
        return f"no SocketCAN {CHANNEL}: {type(exc).__name__}: {exc}"
    bus.shutdown()
    return None


@pytest.fixture(autouse=True)
def vcan0() -> str:
    """The SocketCAN channel name; skips (fails under HILBRIDGE_CI=1) when it cannot be opened."""
    global _vcan_problem
    if _vcan_problem is False:
        _vcan_problem = _check_vcan()
    if _vcan_problem:
        _unavailable(str(_vcan_problem))
    return CHANNEL


@pytest.fixture
def can_utils() -> dict[str, str]:
    """Paths of candump and cansend (can-utils); tools/vcan-run puts them on PATH."""
    found = {name: shutil.which(name) for name in ("candump", "cansend")}
    missing = [name for name, path in found.items() if path is None]
    if missing:
        _unavailable(f"can-utils not on PATH: {', '.join(missing)}")
    return {name: str(path) for name, path in found.items()}
