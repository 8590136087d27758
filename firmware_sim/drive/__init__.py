"""Emulated CANopen joint drives (CiA 301 + CiA 402, cyclic synchronous torque) on python-can.

``DriveNode`` is one drive's behaviour as a plain state machine (frames in, frames out), a
facade over its parts: ``sdo_server``, ``nmt_slave``, ``pdo_engine``, ``cia402_axis`` and
``emcy`` (see ``node``); ``DriveHost`` hosts the drives of all joints on one bus around one plant.
"""

from .host import DriveHost, HostCounters, PlantPort
from .node import DriveNode, JointSample, NodeCounters, layout_overrides

__all__ = ["DriveHost", "DriveNode", "HostCounters", "JointSample", "NodeCounters", "PlantPort", "layout_overrides"]
