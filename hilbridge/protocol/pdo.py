"""PDO mappings: bit packing of mapped objects, validation, and the default hilbridge layout.

CiA 301 packs mapped objects LSB first, in mapping order, into the PDO payload; the payload is
``ceil(total_bits / 8)`` bytes. A mapping entry's raw 32-bit value is ``index << 16 | sub << 8 |
bit_length``. Dummy entries (index 0x0002..0x0007, the data type index) reserve space that the
receiver skips; this is how two drives share one RPDO.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from hilbridge.errors import ProtocolError
from hilbridge.protocol.constants import (
    DUMMY_BITS,
    DUMMY_SIGNED,
    OD_CONTROLWORD,
    OD_JOINT_TORQUE,
    OD_JOINT_TORQUE_RATE,
    OD_LINK_POSITION,
    OD_MOTOR_POSITION,
    OD_MOTOR_TORQUE_CMD,
    OD_STATUSWORD,
    PDO_COB_NO_RTR,
    FunctionCode,
)

MAX_PDO_BITS = 64


@dataclass(frozen=True, slots=True)
class MapEntry:
    """One mapped object: index, sub-index, length in bits and signedness (for unpack)."""

    index: int
    sub: int
    bit_length: int
    signed: bool = False

    @property
    def is_dummy(self) -> bool:
        return self.index in DUMMY_BITS

    def to_raw(self) -> int:
        """The 32-bit value of the mapping parameter sub-entry (0x16xx/0x1Axx sub 1..8)."""
        return (self.index << 16) | (self.sub << 8) | self.bit_length

    @classmethod
    def from_raw(cls, raw: int, *, signed: bool | None = None) -> MapEntry:
        """Entry from a mapping parameter value; dummies get their signedness from the index."""
        index, sub, bits = (raw >> 16) & 0xFFFF, (raw >> 8) & 0xFF, raw & 0xFF
        if signed is None:
            signed = DUMMY_SIGNED.get(index, False)
        return cls(index, sub, bits, signed)


def dummy(index: int) -> MapEntry:
    """A dummy entry for data type index 0x0002..0x0007 (INTEGER8 .. UNSIGNED32)."""
    if index not in DUMMY_BITS:
        raise ProtocolError(f"0x{index:04X} is not a dummy-mapping data type (0x0002..0x0007)")
    return MapEntry(index, 0, DUMMY_BITS[index], DUMMY_SIGNED[index])


@dataclass(frozen=True, slots=True)
class PdoMapping:
    """An ordered PDO mapping. ``values`` of pack/unpack cover the non-dummy entries only."""

    entries: tuple[MapEntry, ...]

    @property
    def bit_length(self) -> int:
        return sum(e.bit_length for e in self.entries)

    @property
    def byte_length(self) -> int:
        return (self.bit_length + 7) // 8

    @property
    def objects(self) -> tuple[MapEntry, ...]:
        """The non-dummy entries, in order."""
        return tuple(e for e in self.entries if not e.is_dummy)


def validate(
    mapping: PdoMapping,
    *,
    max_bits: int = MAX_PDO_BITS,
    mappable: Callable[[int, int], int | None] | None = None,
) -> None:
    """Raise ``ProtocolError`` unless the mapping fits ``max_bits`` and maps only mappable objects.

    ``mappable(index, sub)`` returns the object's bit length if it is PDO-mappable, else None;
    a mapped length that differs from the object's is an error too.
    """
    for e in mapping.entries:
        if e.bit_length <= 0 or e.bit_length > 64:
            raise ProtocolError(f"mapping entry 0x{e.to_raw():08X}: bit length {e.bit_length} not in 1..64")
        if e.is_dummy:
            if e.bit_length != DUMMY_BITS[e.index]:
                raise ProtocolError(f"dummy 0x{e.index:04X} must be {DUMMY_BITS[e.index]} bits, got {e.bit_length}")
            continue
        if mappable is not None:
            bits = mappable(e.index, e.sub)
            if bits is None:
                raise ProtocolError(f"0x{e.index:04X}:{e.sub:02X} is not PDO-mappable")
            if bits != e.bit_length:
                raise ProtocolError(f"0x{e.index:04X}:{e.sub:02X} is {bits} bits, mapped with {e.bit_length}")
    if mapping.bit_length > max_bits:
        raise ProtocolError(f"mapping is {mapping.bit_length} bits, a PDO holds at most {max_bits}")


def _range(e: MapEntry) -> tuple[int, int]:
    if e.signed:
        return -(1 << (e.bit_length - 1)), (1 << (e.bit_length - 1)) - 1
    return 0, (1 << e.bit_length) - 1


def pack(mapping: PdoMapping, values: Sequence[int]) -> bytes:
    """Payload for ``values`` (one per non-dummy entry, raw integers); dummies are zero-filled."""
    objs = mapping.objects
    if len(values) != len(objs):
        raise ProtocolError(f"mapping has {len(objs)} objects, got {len(values)} values")
    acc, shift, it = 0, 0, iter(values)
    for e in mapping.entries:
        if not e.is_dummy:
            v = int(next(it))
            lo, hi = _range(e)
            if not lo <= v <= hi:
                raise ProtocolError(f"value {v} does not fit 0x{e.index:04X}:{e.sub:02X} ({e.bit_length} bits)")
            acc |= (v & ((1 << e.bit_length) - 1)) << shift
        shift += e.bit_length
    return acc.to_bytes(mapping.byte_length, "little")


def unpack(mapping: PdoMapping, data: bytes) -> tuple[int, ...]:
    """Raw values of the non-dummy entries; ``ProtocolError`` if ``data`` is shorter than mapped.

    CiA 301 requires a received PDO to be at least as long as its mapping; longer is tolerated
    (the extra bytes are ignored), as the standard allows.
    """
    if len(data) < mapping.byte_length:
        raise ProtocolError(f"PDO has {len(data)} bytes, mapping needs {mapping.byte_length}")
    acc, shift, out = int.from_bytes(data, "little"), 0, []
    for e in mapping.entries:
        if not e.is_dummy:
            v = (acc >> shift) & ((1 << e.bit_length) - 1)
            if e.signed and v >> (e.bit_length - 1):
                v -= 1 << e.bit_length
            out.append(v)
        shift += e.bit_length
    return tuple(out)


# ---------------------------------------------------------------- the default layout
TPDO1_MAPPING = PdoMapping((
    MapEntry(OD_LINK_POSITION, 0, 24, True),
    MapEntry(OD_MOTOR_POSITION, 0, 24, True),
    MapEntry(OD_JOINT_TORQUE, 0, 16, True),
))
TPDO2_MAPPING = PdoMapping((
    MapEntry(OD_JOINT_TORQUE_RATE, 0, 16, True),
    MapEntry(OD_STATUSWORD, 0, 16, False),
))
_TAU = MapEntry(OD_MOTOR_TORQUE_CMD, 0, 16, True)
_CW = MapEntry(OD_CONTROLWORD, 0, 16, False)
#: First node of a pair: its own torque and controlword, then the partner's as dummies.
RPDO_PAIR_FIRST = PdoMapping((_TAU, _CW, dummy(0x0003), dummy(0x0006)))
#: Second node of a pair: skips the first node's half.
RPDO_PAIR_SECOND = PdoMapping((dummy(0x0003), dummy(0x0006), _TAU, _CW))
#: An odd last joint: a 4-byte RPDO of its own.
RPDO_SINGLE = PdoMapping((_TAU, _CW))


@dataclass(frozen=True, slots=True)
class PdoConfig:
    """Communication and mapping parameters of one PDO (node's view).

    Attributes:
        cob_id: the 11-bit COB-ID (bit 31 'disabled' and bit 30 'no RTR' are in ``cob_entry``).
        mapping: the mapping.
        transmission_type: 1..240 synchronous every n-th SYNC, 254/255 event driven.
        enabled: bit 31 of the COB-ID entry cleared.
    """

    cob_id: int
    mapping: PdoMapping
    transmission_type: int = 1
    enabled: bool = True

    @property
    def cob_entry(self) -> int:
        """The value of sub 1 of the communication parameter (0x14xx / 0x18xx)."""
        return self.cob_id | PDO_COB_NO_RTR | (0 if self.enabled else 0x8000_0000)


@dataclass(frozen=True, slots=True)
class NodePdos:
    """The PDOs of one drive: TPDOs and RPDOs in the order of 0x18xx / 0x14xx."""

    node_id: int
    tpdos: tuple[PdoConfig, ...]
    rpdos: tuple[PdoConfig, ...]


def default_layout(node_ids: Sequence[int]) -> Mapping[int, NodePdos]:
    """The contract's default layout for the given drives, keyed by node id.

    Nodes are paired in the order given: (ids[0], ids[1]), (ids[2], ids[3]), ...; each pair
    shares RPDO COB-ID 0x200 + (first node of the pair); an odd last node gets RPDO_SINGLE.
    """
    ids = list(node_ids)
    if len(set(ids)) != len(ids):
        raise ProtocolError(f"duplicate node ids in {ids}")
    out: dict[int, NodePdos] = {}
    for k, n in enumerate(ids):
        tpdos = (
            PdoConfig(FunctionCode.TPDO1 + n, TPDO1_MAPPING),
            PdoConfig(FunctionCode.TPDO2 + n, TPDO2_MAPPING),
        )
        if k % 2 == 0 and k + 1 < len(ids):
            rpdo = PdoConfig(FunctionCode.RPDO1 + n, RPDO_PAIR_FIRST)
        elif k % 2 == 1:
            rpdo = PdoConfig(FunctionCode.RPDO1 + ids[k - 1], RPDO_PAIR_SECOND)
        else:
            rpdo = PdoConfig(FunctionCode.RPDO1 + n, RPDO_SINGLE)
        out[n] = NodePdos(n, tpdos, (rpdo,))
    return out
