"""hilbridge: hardware-in-the-loop bridge over CAN (CANopen CiA 301/402) for flexible-joint robots.

Package map (controller side):
- ``hilbridge.model``: robot description (YAML/URDF) -> pinocchio, dynamics, Slotine-Li regressor.
- ``hilbridge.control``: the paper's control laws as pure step functions.
- ``hilbridge.experiment``: desired trajectories, the closed-loop runner, metrics, report and figures.
- ``hilbridge.protocol``: CANopen wire format (pure encode/decode), object dictionary, bus load.
- ``hilbridge.master``: the CANopen master (bring-up, cyclic exchange) on top of python-can.
"""

import sys
from importlib import metadata

__version__ = "0.1.0"
"""The version of both packages (hilbridge and firmware_sim); pyproject.toml reads it from here."""


def version_line(prog: str) -> str:
    """What ``--version`` prints: the program, this version, and the python-can and python it runs on."""
    return f"{prog} {__version__} (python-can {metadata.version('python-can')}, python {sys.version.split()[0]})"
