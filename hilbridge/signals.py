"""Signals that cross the boundary between the drives and the controller.

All arrays have one entry per joint, SI units, link side (motor quantities after the gear).
The same types are used for the direct coupling and through the CAN bus, so the controller
cannot tell the two apart.

The fields are those of the signal table (:mod:`hilbridge.protocol.signal_table`), in its order:
``DriveMeasurements`` has one field per drive -> master signal, ``DriveCommands`` one per master
-> drive signal. A signal the controller needs (``needed`` in the table) is a required keyword;
the others default to None (not mapped, or not measured on this transport: the direct coupling
has no statusword). The classes are built from the table at import time, so a new row of the
table is a new field here without an edit; for static checkers they are declared below with a
``__getattr__`` (any field is an array), which is the price of not writing the names twice.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from hilbridge.fastinit import fast_init
from hilbridge.protocol.signal_table import COMMANDED, MEASURED, CyclicSignal

MEASUREMENT_FIELDS: tuple[str, ...] = tuple(s.name for s in MEASURED)
COMMAND_FIELDS: tuple[str, ...] = tuple(s.name for s in COMMANDED)


def _container(name: str, signals: tuple[CyclicSignal, ...], doc: str) -> type:
    # required: the needed physical signals; optional: the rest and the state words (the direct
    # coupling has no statusword; a command without controlwords means 'enable operation')
    required = [s for s in signals if s.needed and not s.integer]
    fields: list[Any] = [(s.name, np.ndarray) for s in required]
    fields += [(s.name, "np.ndarray | None", dataclasses.field(default=None)) for s in signals if s not in required]
    lines = [doc, "", "Attributes (one entry per joint):"]
    lines += [f"    {s.name}: {s.description}" + (f" ({s.unit})" if s.unit else "") for s in signals]
    cls = fast_init(dataclasses.make_dataclass(name, fields, frozen=True, slots=True))
    cls.__module__ = __name__  # so that pickling (worker processes) finds it here
    cls.__doc__ = "\n".join(lines)
    return cls


if TYPE_CHECKING:
    class DriveMeasurements:
        """What the drives report for one control cycle (sampled at the same SYNC instant)."""

        def __init__(self, *signals: np.ndarray | None, **named: np.ndarray | None) -> None: ...
        def __getattr__(self, name: str) -> np.ndarray: ...

    class DriveCommands:
        """What the controller sends for one control cycle."""

        def __init__(self, *signals: np.ndarray | None, **named: np.ndarray | None) -> None: ...
        def __getattr__(self, name: str) -> np.ndarray: ...
else:
    DriveMeasurements = _container(
        "DriveMeasurements", MEASURED,
        "What the drives report for one control cycle (sampled at the same SYNC instant).")
    DriveCommands = _container(
        "DriveCommands", COMMANDED,
        "What the controller sends for one control cycle: motor torque at the link side (N m).")


def measurement_values(meas: DriveMeasurements) -> dict[str, np.ndarray]:
    """The signals present in ``meas`` by name (None fields left out)."""
    out = {}
    for name in MEASUREMENT_FIELDS:
        v = getattr(meas, name)
        if v is not None:
            out[name] = v
    return out


__all__ = ["COMMAND_FIELDS", "DriveCommands", "DriveMeasurements", "MEASUREMENT_FIELDS", "measurement_values"]
