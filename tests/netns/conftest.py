"""The netns tier: python-can's ``udp_multicast`` between bus objects and processes, natively.

Run through ``tools/netns-run`` (a private network namespace whose only interface is ``lo``)::

    tools/netns-run .venv/bin/python -m pytest -q -m netns tests/netns

A test here opens a multicast socket only where ``lo`` is the sole interface, so that no group is
ever joined on a real network; elsewhere it is skipped with the reason, except under
``HILBRIDGE_CI=1``, where it fails (CI never passes by skipping the tier).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

#: an IPv4 group (tools/netns-run routes 224.0.0.0/4 on lo; IPv6 groups are not routed there)
GROUP = "239.74.163.2"
_HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Everything in this folder belongs to the netns tier, marked or not.
    for item in items:
        if _HERE in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.netns)


def only_loopback() -> str | None:
    """None when this process's network namespace has ``lo`` alone, else why not."""
    names = [name for _, name in socket.if_nameindex()]
    if names != ["lo"]:
        return f"interfaces {names}: not a private namespace with lo alone"
    return None


@pytest.fixture(autouse=True)
def private_netns() -> None:
    problem = only_loopback()
    if problem is not None:
        reason = f"{problem} (run this tier through tools/netns-run)"
        if os.environ.get("HILBRIDGE_CI") == "1":
            pytest.fail(f"HILBRIDGE_CI=1 and the netns tier cannot run: {reason}", pytrace=False)
        pytest.skip(reason)


_ports = iter(range(43200, 44000))


@pytest.fixture
def group_port() -> tuple[str, int]:
    """(group, port) of a bus of this test alone: each test its own port, no frame of another."""
    return GROUP, next(_ports)
