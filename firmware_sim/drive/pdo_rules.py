"""Write rules of the PDO communication and mapping parameters (CiA 301 §7.5.2.35..38).

Mapping may be changed only while the PDO is disabled (COB-ID bit 31 set) and its entry count
(sub 0) is 0 (and, on a drive that says so, ``ObjectStore.mapping_allowed``, only in pre-operational); the count is checked against the 64-bit payload when written. A COB-ID with bit
31 set may carry a new identifier (the PDO is being disabled and moved at once, which masters
do in one write); a COB-ID that keeps the PDO enabled must not change its identifier.
"""

from __future__ import annotations

from dataclasses import dataclass

from hilbridge.protocol.constants import (
    DUMMY_BITS,
    OD_RPDO_COMM,
    OD_RPDO_MAP,
    OD_TPDO_COMM,
    OD_TPDO_MAP,
    PDO_COB_DISABLED,
    SdoAbort,
)
from hilbridge.protocol.pdo import MAX_PDO_BITS, MapEntry, PdoCodec, PdoMapping, compile_codec

from .objects import ObjectStore, Value

N_PDOS = 4


def is_rpdo_comm(index: int) -> bool:
    return OD_RPDO_COMM <= index < OD_RPDO_COMM + N_PDOS


def is_tpdo_comm(index: int) -> bool:
    return OD_TPDO_COMM <= index < OD_TPDO_COMM + N_PDOS


def comm_of_map(index: int) -> int:
    return index - 0x200  # 0x1600 -> 0x1400, 0x1A00 -> 0x1800


def mapping_of(store: ObjectStore, map_index: int) -> PdoMapping:
    """The mapping in force (entries 1..count) with signedness from the dictionary."""
    count = int(store.get(map_index, 0))
    entries = []
    for k in range(1, count + 1):
        raw = int(store.get(map_index, k))
        e = MapEntry.from_raw(raw)
        if not e.is_dummy:
            o = store.dictionary.get(e.index, e.sub)
            e = MapEntry(e.index, e.sub, e.bit_length, bool(o and o.signed))
        entries.append(e)
    return PdoMapping(tuple(entries))


@dataclass(frozen=True, slots=True)
class RxPdo:
    """An enabled RPDO, compiled with the shared PDO codec (:func:`hilbridge.protocol.pdo.compile_codec`)."""

    k: int
    cob_id: int
    transmission_type: int
    mapping: PdoMapping
    codec: PdoCodec

    @property
    def byte_length(self) -> int:
        return self.codec.byte_length

    def unpack(self, data: bytes) -> list[tuple[tuple[int, int], int]]:
        """(key, raw value) per mapped object (``ProtocolError`` if ``data`` is too short)."""
        return list(zip(self.codec.keys, self.codec.unpack(data)))


@dataclass(frozen=True, slots=True)
class TxPdo:
    """An enabled TPDO, compiled with the shared PDO codec.

    ``transmission_type`` 1..240: sent every ``every``-th SYNC (``start``: the SYNC counter value
    of the first one, 0 = the first SYNC); 0: at a SYNC when the data changed; 254/255:
    event-driven, when the data changed and every ``event_s`` (0: never), never sooner than
    ``inhibit_s`` after the previous one (s).
    """

    k: int
    cob_id: int
    every: int
    mapping: PdoMapping
    codec: PdoCodec
    transmission_type: int = 1
    inhibit_s: float = 0.0
    event_s: float = 0.0
    start: int = 0

    @property
    def cyclic(self) -> bool:
        return 1 <= self.transmission_type <= 240

    @property
    def event_driven(self) -> bool:
        return self.transmission_type >= 254

    @property
    def byte_length(self) -> int:
        return self.codec.byte_length

    def pack(self, values: dict) -> bytes:
        """The payload from the current object values (range-checked: ``ProtocolError``)."""
        return self.codec.pack([values[key] for key in self.codec.keys])


@dataclass(frozen=True, slots=True)
class CompiledPdos:
    """The PDOs in force on a node, valid while ``store.pdo_version == version``.

    ``rx_by_cob`` maps a COB-ID to the first enabled RPDO (lowest k) listening to it, ``rx`` is
    every RPDO by number (None if disabled), ``tx`` the enabled TPDOs in order.
    """

    version: int
    rx: tuple[RxPdo | None, ...]
    rx_by_cob: dict[int, RxPdo]
    tx: tuple[TxPdo, ...]
    #: the event-driven TPDOs (254/255), looked at after every frame and tick
    tx_events: tuple[TxPdo, ...] = ()


def compile_pdos(store: ObjectStore) -> CompiledPdos:
    """Compile the PDO parameters of ``store`` as they are now (see :class:`CompiledPdos`)."""
    version = store.pdo_version
    rx: list[RxPdo | None] = []
    by_cob: dict[int, RxPdo] = {}
    for k in range(N_PDOS):
        entry = int(store.get(OD_RPDO_COMM + k, 1))
        if entry & PDO_COB_DISABLED:
            rx.append(None)
            continue
        m = mapping_of(store, OD_RPDO_MAP + k)
        r = RxPdo(k, entry & 0x7FF, int(store.get(OD_RPDO_COMM + k, 2)), m, compile_codec(m))
        rx.append(r)
        by_cob.setdefault(r.cob_id, r)
    tx = []
    for k in range(N_PDOS):
        entry = int(store.get(OD_TPDO_COMM + k, 1))
        if entry & PDO_COB_DISABLED:
            continue
        m = mapping_of(store, OD_TPDO_MAP + k)
        comm, ttype = OD_TPDO_COMM + k, int(store.get(OD_TPDO_COMM + k, 2))
        tx.append(TxPdo(k, entry & 0x7FF, max(1, ttype), m, compile_codec(m), ttype,
                        int(store.get(comm, 3)) * 1e-4, int(store.get(comm, 5)) * 1e-3, int(store.get(comm, 6))))
    return CompiledPdos(version, tuple(rx), by_cob, tuple(tx), tuple(t for t in tx if t.event_driven))


def install(store: ObjectStore) -> None:
    """Register the validators of every PDO parameter on the store."""
    for k in range(N_PDOS):
        store.validators[OD_RPDO_COMM + k] = lambda i, s, v: _comm(store, i, s, v, rx=True)
        store.validators[OD_TPDO_COMM + k] = lambda i, s, v: _comm(store, i, s, v, rx=False)
        store.validators[OD_RPDO_MAP + k] = lambda i, s, v: _map(store, i, s, v, rx=True)
        store.validators[OD_TPDO_MAP + k] = lambda i, s, v: _map(store, i, s, v, rx=False)


def _comm(store: ObjectStore, index: int, sub: int, value: Value, *, rx: bool) -> None:
    v = int(value)
    if sub == 1:
        if v & 0x2000_0000 or v & 0x1FFF_F800:  # 29-bit ids are not supported
            raise store.abort(index, sub, SdoAbort.INVALID_VALUE)
        old = int(store.get(index, 1))
        if not v & PDO_COB_DISABLED and not old & PDO_COB_DISABLED and (v & 0x7FF) != (old & 0x7FF):
            raise store.abort(index, sub, SdoAbort.INVALID_VALUE)
    elif sub == 2:
        if not (0 <= v <= 240 or v in (254, 255)):  # 241..251 reserved, 252/253 RTR only (no RTR here)
            raise store.abort(index, sub, SdoAbort.INVALID_VALUE)


def _map(store: ObjectStore, index: int, sub: int, value: Value, *, rx: bool) -> None:
    if not store.mapping_allowed():  # a drive that maps only in pre-operational
        raise store.abort(index, sub, SdoAbort.CANNOT_STORE_STATE)
    comm = comm_of_map(index)
    if not int(store.get(comm, 1)) & PDO_COB_DISABLED:
        raise store.abort(index, sub, SdoAbort.CANNOT_STORE_STATE)
    v = int(value)
    if sub == 0:
        if v > 8:
            raise store.abort(index, sub, SdoAbort.VALUE_TOO_HIGH)
        bits = 0
        for k in range(1, v + 1):
            e = MapEntry.from_raw(int(store.get(index, k)))
            if e.bit_length == 0:
                raise store.abort(index, sub, SdoAbort.NOT_MAPPABLE)
            bits += e.bit_length
        if bits > MAX_PDO_BITS:
            raise store.abort(index, sub, SdoAbort.PDO_LENGTH)
        return
    if int(store.get(index, 0)) != 0:
        raise store.abort(index, sub, SdoAbort.CANNOT_STORE_STATE)
    e = MapEntry.from_raw(v)
    if v == 0:
        return  # clearing an entry is always allowed
    if e.is_dummy:
        if e.bit_length != DUMMY_BITS[e.index]:
            raise store.abort(index, sub, SdoAbort.NOT_MAPPABLE)
        return
    o = store.dictionary.get(e.index, e.sub)
    if o is None or not o.pdo_mappable or o.bit_length != e.bit_length:
        raise store.abort(index, sub, SdoAbort.NOT_MAPPABLE)
    if (rx and not o.writable) or (not rx and not o.readable):
        raise store.abort(index, sub, SdoAbort.NOT_MAPPABLE)
