"""The one table of the cyclic signals: every fact about a signal that crosses the bus each cycle.

A row says what the signal is called on the controller side (SI unit in the name), which object
of the drive's dictionary carries it (index, sub-index, CiA 301 data type), how one count of the
raw integer converts to SI (a fixed resolution, or a per-mille of a rated value the drive holds in
another object, as CiA 402 does for currents and torques), its direction (drive -> master in a
TPDO, master -> drive in an RPDO), where its value comes from (a sensor of the plant, the drive's
own state, or the controller's command), and in which PDO of the default layout it sits.

Everything else is derived from this table, nowhere written twice:

* the default PDO layout (:func:`hilbridge.protocol.pdo.default_layout`),
* the bus-load budget of any layout (:mod:`hilbridge.protocol.busload` counts the mapped bits),
* the fields of :class:`hilbridge.signals.DriveMeasurements` and ``DriveCommands``,
* the master's decoder and encoder, the emulated drive's sampling, and the replay
  (:mod:`hilbridge.master.layout`, :mod:`firmware_sim.drive.sample`),
* the check that the EDS agrees (``tests/protocol/test_signal_table.py``) and the object table of
  ``docs/protocol.md`` (:func:`markdown_table`, checked by the same test).

Adding a measured signal is one row here, its object in the EDS, and its value in the plant's
sensor model; a config may then map it (``bus.pdo.tpdos``) and it reaches the recorded signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum

from hilbridge.errors import ProtocolError


class DataType(IntEnum):
    """CiA 301 data type indices of the integer types a cyclic signal may have."""

    INTEGER8 = 0x0002
    INTEGER16 = 0x0003
    INTEGER32 = 0x0004
    UNSIGNED8 = 0x0005
    UNSIGNED16 = 0x0006
    UNSIGNED32 = 0x0007
    INTEGER24 = 0x0010
    UNSIGNED24 = 0x0016

    @property
    def bits(self) -> int:
        return _BITS[self]

    @property
    def signed(self) -> bool:
        return self in (DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER24, DataType.INTEGER32)

    @property
    def raw_min(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1


_BITS = {
    DataType.INTEGER8: 8, DataType.UNSIGNED8: 8, DataType.INTEGER16: 16, DataType.UNSIGNED16: 16,
    DataType.INTEGER24: 24, DataType.UNSIGNED24: 24, DataType.INTEGER32: 32, DataType.UNSIGNED32: 32,
}


class Direction(Enum):
    """Which way a signal travels: in a TPDO of the drive, or in an RPDO the master sends."""

    DRIVE_TO_MASTER = "tpdo"
    MASTER_TO_DRIVE = "rpdo"


class Origin(Enum):
    """Where a signal's value comes from."""

    SENSOR = "sensor"  # sampled from the plant's sensor model (or a real drive's sensor) at SYNC
    DRIVE = "drive"  # the drive's own state (statusword)
    COMMAND = "command"  # computed by the controller


@dataclass(frozen=True, slots=True)
class CyclicSignal:
    """One cyclic signal (see the module docstring).

    Attributes:
        name: the controller-side name, SI unit in it (``link_position_rad``); a field of the
            measurement or command container.
        index, sub: the object that carries it.
        data_type: its CiA 301 integer type (the PDO maps ``data_type.bits``).
        direction: TPDO (drive -> master) or RPDO (master -> drive).
        origin: sensor, drive state or command.
        resolution: SI units per count; with ``rated_by`` the SI units per count per unit of the
            rated object (a per-mille of a rated current in mA: 1e-3 * 1e-3 A per count per mA).
        unit: the SI unit (documentation, EDS check).
        description: one line, with the frame (link side) where it matters.
        default_pdo: 1-based TPDO/RPDO number in the default layout; None: optional (a config may
            map it).
        needed: the controller cannot run without it (a layout that does not carry it is refused).
        rated_by: (index, sub) of the object whose value scales ``resolution`` (CiA 402 per mille).
        integer: a bit field or state word passed through unscaled (statusword, controlword).
    """

    name: str
    index: int
    sub: int
    data_type: DataType
    direction: Direction
    origin: Origin
    resolution: float
    unit: str
    description: str
    default_pdo: int | None = None
    needed: bool = False
    rated_by: tuple[int, int] | None = None
    integer: bool = False

    @property
    def key(self) -> tuple[int, int]:
        return (self.index, self.sub)

    @property
    def bits(self) -> int:
        return self.data_type.bits

    def resolution_for(self, rated_value: float | None = None) -> float:
        """SI units per count on a drive whose rated object holds ``rated_value`` (if ``rated_by``)."""
        if self.rated_by is None:
            return self.resolution
        if rated_value is None or not rated_value > 0 or not math.isfinite(rated_value):
            raise ProtocolError(f"{self.name}: rated value 0x{self.rated_by[0]:04X}:{self.rated_by[1]:02X} "
                                f"must be a positive number, got {rated_value!r}")
        return self.resolution * rated_value


POSITION_RAD_PER_COUNT = 2.0 * math.pi / (1 << 20)
"""Positions: 2^20 counts per turn, link side (24 bits: +-8 turns)."""

_TX, _RX = Direction.DRIVE_TO_MASTER, Direction.MASTER_TO_DRIVE

#: The cyclic signals, in the order of the default PDOs and of the containers' fields.
SIGNALS: tuple[CyclicSignal, ...] = (
    CyclicSignal("link_position_rad", 0x2020, 0, DataType.INTEGER24, _TX, Origin.SENSOR,
                 POSITION_RAD_PER_COUNT, "rad", "link encoder q, link side", default_pdo=1, needed=True),
    CyclicSignal("motor_position_rad", 0x2021, 0, DataType.INTEGER24, _TX, Origin.SENSOR,
                 POSITION_RAD_PER_COUNT, "rad", "motor encoder theta, reflected to the link side (after the gear)",
                 default_pdo=1, needed=True),
    CyclicSignal("joint_torque_nm", 0x2022, 0, DataType.INTEGER16, _TX, Origin.SENSOR,
                 0.01, "N m", "joint torque sensor tau = K (theta - q)", default_pdo=1, needed=True),
    CyclicSignal("joint_torque_rate_nm_per_s", 0x2023, 0, DataType.INTEGER16, _TX, Origin.SENSOR,
                 0.1, "N m/s", "the drive's estimate of d tau / dt", default_pdo=2, needed=True),
    CyclicSignal("statusword", 0x6041, 0, DataType.UNSIGNED16, _TX, Origin.DRIVE,
                 1.0, "", "CiA 402 statusword", default_pdo=2, needed=True, integer=True),
    CyclicSignal("motor_current_a", 0x6078, 0, DataType.INTEGER16, _TX, Origin.SENSOR,
                 1e-6, "A", "CiA 402 current actual value, per mille of the motor rated current 0x6075 (mA)",
                 rated_by=(0x6075, 0)),
    CyclicSignal("motor_torque_nm", 0x2000, 0, DataType.INTEGER16, _RX, Origin.COMMAND,
                 0.01, "N m", "motor torque command, link side", default_pdo=1, needed=True),
    CyclicSignal("controlword", 0x6040, 0, DataType.UNSIGNED16, _RX, Origin.COMMAND,
                 1.0, "", "CiA 402 controlword", default_pdo=1, needed=True, integer=True),
)

BY_NAME: dict[str, CyclicSignal] = {s.name: s for s in SIGNALS}
BY_KEY: dict[tuple[int, int], CyclicSignal] = {s.key: s for s in SIGNALS}
MEASURED: tuple[CyclicSignal, ...] = tuple(s for s in SIGNALS if s.direction is _TX)
COMMANDED: tuple[CyclicSignal, ...] = tuple(s for s in SIGNALS if s.direction is _RX)


def get(name: str) -> CyclicSignal:
    """The signal called ``name``; ``ProtocolError`` naming the known ones otherwise."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ProtocolError(f"unknown cyclic signal {name!r}; known: {sorted(BY_NAME)}") from None


def default_pdo_signals(direction: Direction) -> tuple[tuple[CyclicSignal, ...], ...]:
    """The signals of each PDO of the default layout in ``direction`` (PDO 1 first), table order."""
    numbers = sorted({s.default_pdo for s in SIGNALS if s.direction is direction and s.default_pdo is not None})
    return tuple(tuple(s for s in SIGNALS if s.direction is direction and s.default_pdo == k) for k in numbers)


def markdown_table() -> str:
    """The object table of ``docs/protocol.md`` (a test checks the doc contains exactly this)."""
    rows = ["| signal | object | type | one count | direction | default PDO | needed |",
            "|---|---|---|---|---|---|---|"]
    for s in SIGNALS:
        if s.integer:
            count = "bit field"
        elif s.rated_by is not None:
            count = f"{s.resolution:g} {s.unit} per unit of 0x{s.rated_by[0]:04X} (per mille)"
        else:
            count = f"{s.resolution:.6g} {s.unit}"
        pdo = "-" if s.default_pdo is None else f"{'TPDO' if s.direction is _TX else 'RPDO'}{s.default_pdo}"
        rows.append(f"| `{s.name}` | 0x{s.index:04X}:{s.sub:02X} | {s.data_type.name} | {count} | "
                    f"{s.direction.value} | {pdo} | {'yes' if s.needed else 'no'} |")
    return "\n".join(rows)


__all__ = [
    "BY_KEY", "BY_NAME", "COMMANDED", "CyclicSignal", "DataType", "Direction", "MEASURED", "Origin",
    "POSITION_RAD_PER_COUNT", "SIGNALS", "default_pdo_signals", "get", "markdown_table",
]
