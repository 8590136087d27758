"""The device's object dictionary, from the EDS, as plain immutable records.

The EDS is parsed with ``canopen.objectdictionary.import_od`` (node id substituted for
``$NODEID``); this module flattens it into ``ObjectInfo`` records keyed by (index, sub) so that
the emulated drive and the master share one description and neither depends on canopen's
mutable classes. Data-type widths and signedness come from canopen's data type tables.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes

from hilbridge.errors import ProtocolError
from hilbridge.resources import package_path

#: The EDS of the hilbridge joint drive, package data of ``hilbridge.protocol`` (the master and the
#: emulated drive read the same file).
DEFAULT_EDS_PATH: Path = package_path("hilbridge.protocol", "eds", "hilbridge_joint.eds")


@dataclass(frozen=True, slots=True)
class ObjectInfo:
    """One sub-object of the dictionary.

    Attributes:
        index, sub: the address.
        name: qualified name from the EDS.
        data_type: CiA 301 data type index (0x0007 = UNSIGNED32, ...).
        access: "ro", "wo", "rw", "rwr", "rww" or "const".
        default: default value (node id substituted), int or str or bytes.
        low, high: value limits from the EDS (None = the type's range).
        pdo_mappable: may be mapped into a PDO.
        bit_length: width for fixed-size types, None for strings/domains.
        signed: two's complement integer type.
    """

    index: int
    sub: int
    name: str
    data_type: int
    access: str
    default: int | str | bytes | None
    low: int | None
    high: int | None
    pdo_mappable: bool
    bit_length: int | None
    signed: bool

    @property
    def readable(self) -> bool:
        return self.access != "wo"

    @property
    def writable(self) -> bool:
        return "w" in self.access and self.access != "const"

    @property
    def type_min(self) -> int | None:
        if self.bit_length is None or self.data_type not in datatypes.INTEGER_TYPES:
            return None
        return -(1 << (self.bit_length - 1)) if self.signed else 0

    @property
    def type_max(self) -> int | None:
        if self.bit_length is None or self.data_type not in datatypes.INTEGER_TYPES:
            return None
        return (1 << (self.bit_length - 1)) - 1 if self.signed else (1 << self.bit_length) - 1

    def encode(self, value: int | str | bytes) -> bytes:
        """Little-endian bytes of a value of this object."""
        if isinstance(value, bytes):
            return value
        if isinstance(value, str):
            return value.encode("ascii")
        if self.bit_length is None:
            raise ProtocolError(f"object 0x{self.index:04X}:{self.sub:02X} ({self.name}) has no fixed size: "
                                f"give its value as bytes, not the integer {value}")
        return value.to_bytes(self.bit_length // 8, "little", signed=self.signed)

    def decode(self, data: bytes) -> int | str | bytes:
        """Value of the little-endian bytes (length must already be checked)."""
        if self.data_type == datatypes.VISIBLE_STRING:
            return data.decode("ascii", errors="replace")
        if self.bit_length is None:
            return bytes(data)
        return int.from_bytes(data, "little", signed=self.signed)


def _info(var: ODVariable) -> ObjectInfo:
    if var.data_type is None:  # canopen's EDS reader always sets it; a hand-built dictionary may not
        raise ProtocolError(f"object 0x{var.index:04X}:{var.subindex:02X} ({var.qualname}) has no data type")
    bits = len(var) if var.fixed_size else None
    default = var.default
    if default is None and var.data_type in datatypes.INTEGER_TYPES:
        default = 0
    return ObjectInfo(
        var.index, var.subindex, var.qualname, var.data_type, var.access_type, default,
        var.min, var.max, bool(var.pdo_mappable), bits, var.data_type in datatypes.SIGNED_TYPES,
    )


@dataclass(frozen=True, slots=True)
class DeviceDictionary:
    """The flattened dictionary of one node: ``objects[(index, sub)]`` and the index set."""

    node_id: int
    objects: Mapping[tuple[int, int], ObjectInfo]
    indices: frozenset[int]

    def get(self, index: int, sub: int) -> ObjectInfo | None:
        return self.objects.get((index, sub))

    def mappable_bits(self, index: int, sub: int) -> int | None:
        """Bit length if (index, sub) exists and is PDO-mappable (for ``pdo.validate``)."""
        o = self.objects.get((index, sub))
        return o.bit_length if o is not None and o.pdo_mappable else None

    def defaults(self) -> dict[tuple[int, int], int | str | bytes | None]:
        return {k: o.default for k, o in self.objects.items()}


def import_od(node_id: int, path: str | Path | None = None) -> canopen.ObjectDictionary:
    """canopen's object dictionary of the EDS (default: the hilbridge joint drive) for a node."""
    if not 1 <= node_id <= 127:
        raise ProtocolError(f"node id {node_id} outside 1..127")
    try:
        return canopen.objectdictionary.import_od(str(path or DEFAULT_EDS_PATH), node_id)
    except (OSError, ValueError, KeyError) as err:
        raise ProtocolError(f"cannot load EDS {path or DEFAULT_EDS_PATH}: {err}") from err


def load_dictionary(node_id: int, path: str | Path | None = None) -> DeviceDictionary:
    """The flattened dictionary of the EDS for ``node_id``."""
    od = import_od(node_id, path)
    objects: dict[tuple[int, int], ObjectInfo] = {}
    for obj in od.values():
        if isinstance(obj, (ODRecord, ODArray)):
            for var in obj.values():
                objects[(var.index, var.subindex)] = _info(var)
        else:
            objects[(obj.index, 0)] = _info(obj)
    return DeviceDictionary(node_id, objects, frozenset(i for i, _ in objects))
