"""The value store of one drive's object dictionary, with the CiA 301 access checks.

Generic rules (existence, access type, length, EDS limits) live here; object-specific rules
(PDO parameters, modes, the controlword's side effects) are hooks the node registers, so this
module knows nothing about drive behaviour. Every refusal is an ``SdoAbortError`` carrying the
CiA 301 abort code, which the SDO server turns into an abort frame.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import lru_cache
from pathlib import Path

from hilbridge.errors import SdoAbortError, UnknownObjectError
from hilbridge.protocol.constants import SdoAbort, describe
from hilbridge.protocol.od import DeviceDictionary, ObjectInfo, load_dictionary

VISIBLE_STRING = 0x0009  # CiA 301 data type index

Value = int | str | bytes
#: A write hook: (index, sub, new value) -> None; raises SdoAbortError to refuse.
Hook = Callable[[int, int, Value], None]


@lru_cache(maxsize=256)
def cached_dictionary(node_id: int, path: str | None) -> DeviceDictionary:
    """Parsing the EDS takes milliseconds; tests build hundreds of nodes."""
    return load_dictionary(node_id, Path(path) if path else None)


class ObjectStore:
    """Current values of every sub-object, initialised from defaults (EDS plus overrides).

    ``read``/``write`` are the SDO-facing accessors (checked, bytes); ``get``/``set`` are the
    drive's own (unchecked, values). ``values`` is the dictionary behind ``get``/``set`` (the
    node's hot path reads and writes cyclic objects through it, never PDO parameters).

    ``pdo_version`` changes on every write (SDO, ``set`` or ``restore``) that may touch the PDO
    parameters 0x1400..0x1BFF: whoever caches a compiled PDO layout rebuilds it when it differs.
    """

    def __init__(self, node_id: int, dictionary: DeviceDictionary, overrides: Mapping[tuple[int, int], Value] | None = None):
        self.node_id = node_id
        self.dictionary = dictionary
        self._defaults: dict[tuple[int, int], Value] = {
            k: (v if v is not None else b"") for k, v in dictionary.defaults().items()
        }
        for key, value in (overrides or {}).items():
            if key not in self._defaults:
                raise UnknownObjectError(node_id, key[0], key[1], "the EDS of this drive: an override names it")
            self._defaults[key] = value
        self._values: dict[tuple[int, int], Value] = dict(self._defaults)
        self.values = self._values
        self.pdo_version = 0
        self.validators: dict[int, Hook] = {}  # by index, run before the value is stored
        #: whether PDO mappings may be written now; a drive that maps only in pre-operational (the
        #: generic CiA 402 drive) answers 0x08000022 otherwise (``pdo_rules``)
        self.mapping_allowed: Callable[[], bool] = lambda: True
        self.after_write: dict[int, Hook] = {}  # by index, run after the value is stored

    # --- the drive's own access
    def get(self, index: int, sub: int = 0) -> Value:
        return self._values[(index, sub)]

    def set(self, index: int, sub: int, value: Value) -> None:
        if (index, sub) not in self._values:
            raise UnknownObjectError(self.node_id, index, sub, "the EDS of this drive")
        self._values[(index, sub)] = value
        if 0x1400 <= index < 0x1C00:
            self.pdo_version += 1

    def restore(self, predicate: Callable[[int], bool] = lambda index: True) -> None:
        """Reset the values of the indices selected by ``predicate`` to their defaults."""
        for key, value in self._defaults.items():
            if predicate(key[0]):
                self._values[key] = value
        self.pdo_version += 1

    # --- SDO access
    def info(self, index: int, sub: int) -> ObjectInfo:
        o = self.dictionary.get(index, sub)
        if o is not None:
            return o
        code = SdoAbort.SUBINDEX_MISSING if index in self.dictionary.indices else SdoAbort.OBJECT_MISSING
        raise self.abort(index, sub, code)

    def abort(self, index: int, sub: int, code: int) -> SdoAbortError:
        return SdoAbortError(self.node_id, index, sub, code, describe(code))

    def read(self, index: int, sub: int) -> bytes:
        o = self.info(index, sub)
        if not o.readable:
            raise self.abort(index, sub, SdoAbort.WRITE_ONLY)
        return o.encode(self._values[(index, sub)])

    def check_write(self, index: int, sub: int, size: int | None) -> ObjectInfo:
        """Checks that need no data: exists, writable, and (if known) the length fits the type."""
        o = self.info(index, sub)
        if not o.writable:
            raise self.abort(index, sub, SdoAbort.READ_ONLY)
        if size is not None and o.bit_length is not None:
            want = o.bit_length // 8
            if size > want:
                raise self.abort(index, sub, SdoAbort.LENGTH_TOO_HIGH)
            if size < want:
                raise self.abort(index, sub, SdoAbort.LENGTH_TOO_LOW)
        return o

    def write(self, index: int, sub: int, data: bytes) -> None:
        o = self.check_write(index, sub, len(data))
        if o.data_type == VISIBLE_STRING and any(b >= 0x80 for b in data):
            # VISIBLE_STRING is 7-bit (ISO 646); stored, such bytes could not be read back (found by fuzzing)
            raise self.abort(index, sub, SdoAbort.INVALID_VALUE)
        value = o.decode(data)
        if isinstance(value, int):
            if o.high is not None and value > o.high:
                raise self.abort(index, sub, SdoAbort.VALUE_TOO_HIGH)
            if o.low is not None and value < o.low:
                raise self.abort(index, sub, SdoAbort.VALUE_TOO_LOW)
        hook = self.validators.get(index)
        if hook is not None:
            hook(index, sub, value)
        self._values[(index, sub)] = value
        if 0x1400 <= index < 0x1C00:
            self.pdo_version += 1
        after = self.after_write.get(index)
        if after is not None:
            after(index, sub, value)
