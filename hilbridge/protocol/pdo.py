"""PDO mappings, the one PDO codec, and PDO layouts built from the signal table.

CiA 301 packs mapped objects LSB first, in mapping order, into the PDO payload; the payload is
``ceil(total_bits / 8)`` bytes. A mapping entry's raw 32-bit value is ``index << 16 | sub << 8 |
bit_length``. Dummy entries (index 0x0002..0x0007, the data type index) reserve space that the
receiver skips; this is how two drives share one RPDO.

The codec (:func:`compile_codec`) is compiled once per mapping and used by both sides: the master
packs and unpacks SI values through it (:func:`compile_si_codec`), the emulated drive raw object
values. It is generated Python code (one expression of shifts and masks per mapping, in the way
``collections.namedtuple`` generated its classes), because a per-field loop in Python costs
several times more per frame; the generated source is kept on the codec (``source``) for
reading and for error reports.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol import signal_table
from hilbridge.protocol.constants import DUMMY_BITS, DUMMY_SIGNED, PDO_COB_NO_RTR, FunctionCode
from hilbridge.protocol.profile import DriveBinding
from hilbridge.protocol.signal_table import CyclicSignal, Direction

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

    @property
    def key(self) -> tuple[int, int]:
        return (self.index, self.sub)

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

    @classmethod
    def of(cls, signal: CyclicSignal) -> MapEntry:
        """The entry that maps a signal of the table."""
        return cls(signal.index, signal.sub, signal.bits, signal.data_type.signed)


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

    @classmethod
    def of(cls, signals: Sequence[CyclicSignal]) -> PdoMapping:
        return cls(tuple(MapEntry.of(s) for s in signals))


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


# ---------------------------------------------------------------- the codec
@dataclass(frozen=True, slots=True, eq=False)
class PdoCodec:
    """The compiled (de)coder of one mapping: raw integers of the non-dummy entries <-> payload.

    Attributes:
        mapping: what it was compiled from.
        keys: (index, sub) of each non-dummy entry, in order (the order of ``pack``/``unpack``).
        byte_length: payload length; ``unpack`` refuses shorter data, ignores extra bytes (CiA 301).
        pack: ``pack(values) -> bytes``; each value range-checked (``ProtocolError``).
        unpack: ``unpack(data) -> tuple[int, ...]``.
        source: the generated code.
    """

    mapping: PdoMapping
    keys: tuple[tuple[int, int], ...]
    byte_length: int
    pack: Callable[[Sequence[int]], bytes]
    unpack: Callable[[bytes], tuple[int, ...]]
    source: str = field(repr=False)


def _layout(mapping: PdoMapping) -> list[tuple[MapEntry, int]]:
    """(entry, bit offset) of each non-dummy entry."""
    out, shift = [], 0
    for e in mapping.entries:
        if not e.is_dummy:
            out.append((e, shift))
        shift += e.bit_length
    return out


def _extract(e: MapEntry, shift: int) -> str:
    mask = (1 << e.bit_length) - 1
    x = f"(a >> {shift}) & {mask:#x}" if shift else f"a & {mask:#x}"
    if e.signed:  # two's complement sign extension without a branch
        half = 1 << (e.bit_length - 1)
        return f"((({x}) ^ {half:#x}) - {half:#x})"
    return f"({x})"


def _range_error(mapping: PdoMapping, position: int, value: object) -> ProtocolError:
    e = mapping.objects[position]
    return ProtocolError(f"value {value} does not fit 0x{e.index:04X}:{e.sub:02X} ({e.bit_length} bits)")


def _source(mapping: PdoMapping, names: Sequence[str], resolutions: Sequence[float | None], *,
            decode: str, encode: str, saturate: bool) -> str:
    """The generated decoder ``decode(data)`` and encoder ``encode(values)`` of ``mapping``.

    A field with resolution None is an integer (checked against its range, never clipped); with
    a resolution it is an SI value (``round(value / resolution)`` as ``scaling.to_raw``, NaN/inf
    named, clipped to the range with bit k of ``sat``, which the encoder returns if ``saturate``).
    """
    fields = _layout(mapping)
    n, length = len(fields), mapping.byte_length
    dec = [_extract(e, s) if r is None else f"{_extract(e, s)} * {r!r}" for (e, s), r in zip(fields, resolutions)]
    lines = [f"def {decode}(data):",
             f"    if len(data) < {length}:",
             f"        raise ProtocolError(f'PDO has {{len(data)}} bytes, mapping needs {length}')",
             "    a = int.from_bytes(data, 'little')",
             f"    return ({''.join(d + ', ' for d in dec)})",
             "",
             f"def {encode}(values):",
             f"    if len(values) != {n}:",
             f"        raise ProtocolError(f'mapping has {n} objects, got {{len(values)}} values')"]
    if saturate:
        lines.append("    sat = 0")
    terms = []
    for k, ((e, shift), r) in enumerate(zip(fields, resolutions)):
        lo, hi = (-(1 << (e.bit_length - 1)), (1 << (e.bit_length - 1)) - 1) if e.signed else (0, (1 << e.bit_length) - 1)
        if r is None:  # an integer (raw value, bit field): exact, never clipped
            lines += [f"    v{k} = int(values[{k}])",
                      f"    if not {lo} <= v{k} <= {hi}:",
                      f"        raise range_error(mapping, {k}, v{k})"]
        else:
            lines += [f"    x = values[{k}]",
                      "    try:",
                      f"        v{k} = round(x / {r!r})",
                      "    except (ValueError, OverflowError):",
                      f"        raise NonFiniteSignalError({names[k]!r}, x) from None",
                      f"    if v{k} > {hi}:",
                      f"        v{k} = {hi}; sat |= {1 << k}",
                      f"    elif v{k} < {lo}:",
                      f"        v{k} = {lo}; sat |= {1 << k}"]
        masked = f"(v{k} & {(1 << e.bit_length) - 1:#x})"
        terms.append(f"({masked} << {shift})" if shift else masked)
    lines.append(f"    return ({' | '.join(terms) or '0'}).to_bytes({length}, 'little'){', sat' if saturate else ''}")
    return "\n".join(lines) + "\n"


def _compile(source: str, mapping: PdoMapping) -> dict[str, Any]:
    """Run the generated ``source`` and return its namespace (its functions are in it)."""
    namespace: dict[str, Any] = {"ProtocolError": ProtocolError, "NonFiniteSignalError": NonFiniteSignalError,
                                 "range_error": _range_error, "mapping": mapping}
    exec(compile(source, "<pdo codec>", "exec"), namespace)  # noqa: S102 - our own generated code
    return namespace


@functools.lru_cache(maxsize=4096)
def compile_codec(mapping: PdoMapping) -> PdoCodec:
    """The codec of ``mapping`` (cached: a mapping is compiled once per process)."""
    fields = _layout(mapping)
    source = _source(mapping, [""] * len(fields), [None] * len(fields), decode="unpack", encode="pack", saturate=False)
    ns = _compile(source, mapping)
    return PdoCodec(mapping, tuple(e.key for e, _ in fields), mapping.byte_length, ns["pack"], ns["unpack"], source)


def pack(mapping: PdoMapping, values: Sequence[int]) -> bytes:
    """Payload for ``values`` (one per non-dummy entry, raw integers); dummies are zero-filled."""
    return compile_codec(mapping).pack(values)


def unpack(mapping: PdoMapping, data: bytes) -> tuple[int, ...]:
    """Raw values of the non-dummy entries; ``ProtocolError`` if ``data`` is shorter than mapped.

    CiA 301 requires a received PDO to be at least as long as its mapping; longer is tolerated
    (the extra bytes are ignored), as the standard allows.
    """
    return compile_codec(mapping).unpack(data)


@dataclass(frozen=True, slots=True, eq=False)
class SiCodec:
    """A codec of SI values: one resolution per non-dummy entry (None: an integer passed through).

    ``decode(data) -> tuple`` (floats, ints for integer fields); ``encode(values) -> (bytes,
    saturated)`` rounds to nearest, saturates to the raw range and sets bit k of ``saturated``
    for field k that had to be clipped; NaN or inf raise ``NonFiniteSignalError`` with the name.
    """

    codec: PdoCodec
    names: tuple[str, ...]
    resolutions: tuple[float | None, ...]
    decode: Callable[[bytes], tuple[float | int, ...]]
    encode: Callable[[Sequence[float]], tuple[bytes, int]]
    source: str = field(repr=False)


@functools.lru_cache(maxsize=4096)
def compile_si_codec(mapping: PdoMapping, names: tuple[str, ...], resolutions: tuple[float | None, ...]) -> SiCodec:
    """The SI codec of ``mapping``; ``names`` and ``resolutions`` per non-dummy entry."""
    n = len(_layout(mapping))
    if not len(names) == len(resolutions) == n:
        raise ProtocolError(f"mapping has {n} objects, got {len(names)} names and {len(resolutions)} resolutions")
    source = _source(mapping, names, resolutions, decode="decode", encode="encode", saturate=True)
    ns = _compile(source, mapping)
    return SiCodec(compile_codec(mapping), names, resolutions, ns["decode"], ns["encode"], source)


def merge(mappings: Sequence[PdoMapping]) -> tuple[PdoMapping, tuple[tuple[int, int], ...]]:
    """One mapping for a PDO that several nodes share, each mapping its part and dummies elsewhere.

    Returns the merged mapping (every node's objects at their bit offsets, dummy-free gaps as
    dummies) and, per non-dummy entry of it, (part, position of the object in that part's
    ``objects``). Overlapping objects are a ``ProtocolError``: two nodes would write one field.
    """
    placed: list[tuple[int, MapEntry, int, int]] = []  # (offset, entry, part, position)
    for p, m in enumerate(mappings):
        for pos, (e, shift) in enumerate(_layout(m)):
            placed.append((shift, e, p, pos))
    placed.sort(key=lambda t: t[0])
    entries: list[MapEntry] = []
    where: list[tuple[int, int]] = []
    at = 0
    for shift, e, p, pos in placed:
        if shift < at:
            raise ProtocolError(f"shared PDO: 0x{e.index:04X}:{e.sub:02X} of part {p} overlaps another node's object")
        while at < shift:  # fill the gap with the widest dummies that fit (unsigned)
            gap = shift - at
            d = dummy(0x0007 if gap >= 32 and at % 32 == 0 else 0x0006 if gap >= 16 else 0x0005)
            entries.append(d)
            at += d.bit_length
        entries.append(e)
        where.append((p, pos))
        at = shift + e.bit_length
    return PdoMapping(tuple(entries)), tuple(where)


# ---------------------------------------------------------------- layouts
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


_TPDO_COBS = (FunctionCode.TPDO1, FunctionCode.TPDO2, FunctionCode.TPDO3, FunctionCode.TPDO4)

#: The RPDO part of one node in the default layout: the table's default RPDO signals.
RPDO_SINGLE = PdoMapping.of(signal_table.default_pdo_signals(Direction.MASTER_TO_DRIVE)[0])
#: First node of a pair: its own part, then the partner's as dummies of the same widths.
RPDO_PAIR_FIRST = PdoMapping(RPDO_SINGLE.entries + tuple(
    dummy(0x0003 if e.signed else 0x0006) if e.bit_length == 16 else dummy(0x0002 if e.signed else 0x0005)
    for e in RPDO_SINGLE.entries))
#: Second node of a pair: skips the first node's part.
RPDO_PAIR_SECOND = PdoMapping(RPDO_PAIR_FIRST.entries[len(RPDO_SINGLE.entries):] + RPDO_SINGLE.entries)
#: The default TPDO mappings, from the table.
DEFAULT_TPDO_SIGNALS: tuple[tuple[str, ...], ...] = tuple(
    tuple(s.name for s in pdo) for pdo in signal_table.default_pdo_signals(Direction.DRIVE_TO_MASTER))


def tpdo_mapping(names: Sequence[str], binding: DriveBinding | None = None) -> PdoMapping:
    """The TPDO mapping of the named drive -> master signals, validated (<= 64 bits, distinct);
    ``binding``: the signals as that drive's profile places them (None: the signal table's)."""
    signals = [(binding.get if binding is not None else signal_table.get)(n) for n in names]
    wrong = [s.name for s in signals if s.direction is not Direction.DRIVE_TO_MASTER]
    if wrong:
        raise ProtocolError(f"{wrong} are master -> drive signals, a TPDO carries drive -> master ones")
    if not signals:
        raise ProtocolError("a TPDO must map at least one signal")
    m = PdoMapping.of(signals)
    validate(m)
    return m


def _named_tpdo(node: int, i: int, names: Sequence[str], binding: DriveBinding | None = None) -> PdoMapping:
    try:
        return tpdo_mapping(names, binding)
    except ProtocolError as err:
        raise ProtocolError(f"node {node}: TPDO{i + 1} {list(names)}: {err}") from err


def _pair_dummy(e: MapEntry) -> MapEntry:
    widths = {8: (0x0002, 0x0005), 16: (0x0003, 0x0006), 32: (0x0004, 0x0007)}
    if e.bit_length not in widths:  # a 24-bit object: no dummy of its width (0x0010 is no dummy type)
        raise ProtocolError(f"0x{e.index:04X}:{e.sub:02X} is {e.bit_length} bits, no dummy of that width to share an RPDO")
    return dummy(widths[e.bit_length][0 if e.signed else 1])


def rpdo_single(binding: DriveBinding | None) -> PdoMapping:
    """The RPDO part of one node: the profile's RPDO signals (default: the table's)."""
    if binding is None:
        return RPDO_SINGLE
    return PdoMapping(tuple(MapEntry.of(binding.get(x)) for x in binding.profile.rpdo))


def _dummies_ok(binding: DriveBinding | None, mapping: PdoMapping) -> bool:
    """Whether the node's EDS supports the dummy entries of ``mapping`` ([DummyUsage])."""
    if binding is None:
        return True
    return all((e.index, 0) in binding.dictionary.objects for e in mapping.entries if e.is_dummy)


def layout(node_ids: Sequence[int], tpdos: Mapping[int, Sequence[Sequence[str]]] | None = None, *,
           shared_rpdo: bool = True, bindings: Mapping[int, DriveBinding] | None = None) -> dict[int, NodePdos]:
    """The PDO layout of ``node_ids`` (joint order), keyed by node id.

    Args:
        tpdos: per node, the signal names of each TPDO (at most 4, TPDO1 first); a node not in it
            (or None) gets its profile's TPDOs (no binding: the table's default TPDOs). Every
            signal the controller needs from that drive must be carried, each once.
        shared_rpdo: pairs of joints in the order given, (ids[0], ids[1]), ..., share one 8-byte
            RPDO on COB-ID 0x200 + (first node of the pair) by dummy mapping (an odd last joint
            gets a 4-byte RPDO of its own); False: one RPDO per joint on 0x200 + node id. A pair
            whose drives do not both support the dummy entries (EDS ``[DummyUsage]``), or whose
            parts do not fit 64 bits, gets one RPDO per joint.
        bindings: per node, its drive profile checked against its EDS
            (:func:`hilbridge.protocol.profile.bind`): which objects carry the signals. A node
            not in it is the hilbridge joint of the signal table.
    """
    ids = list(node_ids)
    if len(set(ids)) != len(ids):
        raise ProtocolError(f"duplicate node ids in {ids}")
    tpdos = tpdos or {}
    bindings = bindings or {}
    unknown = sorted(set(tpdos) - set(ids))
    if unknown:
        raise ProtocolError(f"TPDOs given for nodes {unknown}, which are not among the joints' nodes {ids}")
    table_needed = [s.name for s in signal_table.MEASURED if s.needed]
    singles = {n: rpdo_single(bindings.get(n)) for n in ids}
    out: dict[int, NodePdos] = {}
    for k, n in enumerate(ids):
        b = bindings.get(n)
        names = tpdos.get(n, DEFAULT_TPDO_SIGNALS if b is None else b.profile.tpdos)
        if len(names) > len(_TPDO_COBS):
            raise ProtocolError(f"node {n}: {len(names)} TPDOs, a drive has at most {len(_TPDO_COBS)}")
        offered = len(_TPDO_COBS) if b is None else sum(1 for i in range(len(_TPDO_COBS)) if 0x1800 + i in b.dictionary.indices)
        if len(names) > offered:
            bits = sum(b.get(x).bits for p in names for x in p) if b is not None else 0
            raise ProtocolError(f"node {n}: {len(names)} TPDOs ({bits} bits of signals), its drive has {offered} "
                                f"(EDS {b.eds.name if b is not None else ''}): map fewer signals or pack them "
                                f"(at most 64 bits a PDO); 'hilbridge busload --config FILE' gives the budget")
        tp = tuple(PdoConfig(_TPDO_COBS[i] + n, _named_tpdo(n, i, p, b)) for i, p in enumerate(names))
        flat = [x for pdo in names for x in pdo]
        twice = sorted({x for x in flat if flat.count(x) > 1})
        if twice:
            raise ProtocolError(f"node {n}: {twice} mapped more than once")
        needed = table_needed if b is None else [x for x in b.needed if signal_table.BY_NAME[x].direction is Direction.DRIVE_TO_MASTER]
        missing = [x for x in needed if x not in flat]
        if missing:
            raise ProtocolError(f"node {n}: the TPDOs do not carry {missing}, which the controller needs")
        rpdo = PdoConfig(FunctionCode.RPDO1 + n, singles[n])
        if shared_rpdo:
            partner = ids[k + 1] if k % 2 == 0 and k + 1 < len(ids) else ids[k - 1] if k % 2 == 1 else None
            if partner is not None:
                first, second = (n, partner) if k % 2 == 0 else (partner, n)
                a, c = singles[first], singles[second]
                pair_first: PdoMapping | None
                pair_second: PdoMapping | None
                try:
                    pair_first = PdoMapping(a.entries + tuple(_pair_dummy(e) for e in c.entries))
                    pair_second = PdoMapping(tuple(_pair_dummy(e) for e in a.entries) + c.entries)
                except ProtocolError:
                    pair_first = pair_second = None
                if (pair_first is not None and pair_second is not None and pair_first.bit_length <= MAX_PDO_BITS
                        and _dummies_ok(bindings.get(first), pair_first)
                        and _dummies_ok(bindings.get(second), pair_second)):
                    rpdo = PdoConfig(FunctionCode.RPDO1 + first, pair_first if n == first else pair_second)
        out[n] = NodePdos(n, tp, (rpdo,))
    return out


def default_layout(node_ids: Sequence[int]) -> dict[int, NodePdos]:
    """The default layout (the signal table's default PDOs, shared RPDOs), keyed by node id."""
    return layout(node_ids)


#: The default TPDO mappings (kept as names for readers of the layout and for tests).
TPDO1_MAPPING = tpdo_mapping(DEFAULT_TPDO_SIGNALS[0])
TPDO2_MAPPING = tpdo_mapping(DEFAULT_TPDO_SIGNALS[1])
