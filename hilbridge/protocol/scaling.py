"""SI <-> raw conversions of the cyclic signals (pure, saturating with a flag).

The resolutions are those of the signal table (:mod:`hilbridge.protocol.signal_table`); this
module adds the conversion of one value at a time (the cycle converts whole PDOs through the
compiled codec of :mod:`hilbridge.protocol.pdo`, with the same rounding) and the CiA 402
per-mille conversions.

Rounding is to nearest; a value beyond the range saturates to the end of the range and sets
``saturated`` so the caller can count it (the bridge must not wrap a position silently).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol import signal_table


@dataclass(frozen=True, slots=True)
class Scaled:
    """A raw value and whether the SI value had to be clipped to fit."""

    raw: int
    saturated: bool


@dataclass(frozen=True, slots=True)
class Signal:
    """A fixed-point signal: ``si = raw * resolution``.

    Attributes:
        name: signal name (for messages).
        index: the object carrying it.
        resolution: SI units per count.
        bits: raw width.
        signed: two's complement raw.
        unit: SI unit, for documentation.
    """

    name: str
    index: int
    resolution: float
    bits: int
    signed: bool = True
    unit: str = ""
    raw_min: int = field(init=False, repr=False, compare=False)  # derived from bits and signed
    raw_max: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # precomputed: to_raw/from_raw run for every signal of every cycle
        object.__setattr__(self, "raw_min", -(1 << (self.bits - 1)) if self.signed else 0)
        object.__setattr__(self, "raw_max", (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1)

    def encode(self, value: float) -> Scaled:
        """Raw count for an SI value, saturated to the raw range; NaN/inf raise NonFiniteSignalError."""
        return to_raw(self, value)

    def decode(self, raw: int) -> float:
        """SI value of a raw count."""
        return from_raw(self, raw)


def to_raw(signal: Signal, value: float) -> Scaled:
    """Raw count for an SI value (round to nearest, saturate with a flag)."""
    if not math.isfinite(value):
        raise NonFiniteSignalError(signal.name, value)
    r = round(value / signal.resolution)
    if r > signal.raw_max:
        return Scaled(signal.raw_max, True)
    if r < signal.raw_min:
        return Scaled(signal.raw_min, True)
    return Scaled(int(r), False)


def from_raw(signal: Signal, raw: int) -> float:
    """SI value of a raw count; ``ProtocolError`` if the count is outside the raw range."""
    if not signal.raw_min <= raw <= signal.raw_max:
        raise ProtocolError(f"{signal.name}: raw {raw} outside {signal.raw_min}..{signal.raw_max}")
    return raw * signal.resolution


def of(name: str) -> Signal:
    """The scaling of the table's signal ``name`` (fixed resolution only)."""
    t = signal_table.get(name)
    if t.rated_by is not None:
        raise ProtocolError(f"{name}: its resolution depends on 0x{t.rated_by[0]:04X}; use resolution_for()")
    return Signal(t.name, t.index, t.resolution, t.bits, t.data_type.signed, t.unit)


POSITION_RAD_PER_COUNT = signal_table.POSITION_RAD_PER_COUNT
LINK_POSITION = of("link_position_rad")
MOTOR_POSITION = of("motor_position_rad")
JOINT_TORQUE = of("joint_torque_nm")
JOINT_TORQUE_RATE = of("joint_torque_rate_nm_per_s")
MOTOR_TORQUE = of("motor_torque_nm")

ALL_SIGNALS = (LINK_POSITION, MOTOR_POSITION, JOINT_TORQUE, JOINT_TORQUE_RATE, MOTOR_TORQUE)


def permille_to_nm(permille: int, rated_torque_mnm: int) -> float:
    """Torque in N m of a CiA 402 per-mille value (0x6071/0x6072/0x6077); rated torque 0x6076 in mN m."""
    return permille * rated_torque_mnm / 1e6


def nm_to_permille(torque_nm: float, rated_torque_mnm: int) -> Scaled:
    """Per mille of rated torque (INTEGER16), saturated; for 0x6077 'torque actual value'."""
    if not math.isfinite(torque_nm):
        raise NonFiniteSignalError("torque_permille", torque_nm)
    if rated_torque_mnm <= 0:
        raise ProtocolError(f"rated torque {rated_torque_mnm} mN m must be positive")
    r = round(torque_nm * 1e6 / rated_torque_mnm)
    if r > 32767:
        return Scaled(32767, True)
    if r < -32768:
        return Scaled(-32768, True)
    return Scaled(int(r), False)
