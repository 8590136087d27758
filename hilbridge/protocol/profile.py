"""Drive profiles: which object of a drive's EDS carries each signal of the signal table, and its scale.

The signal table (:mod:`hilbridge.protocol.signal_table`) says what the controller exchanges with
a joint every cycle (link position, motor position, joint torque, torque rate, statusword; motor
torque, controlword) in SI units. A *profile* says, for one type of drive, where each of them is
in that drive's object dictionary and how one count converts to SI:

* ``object``: the (index, sub) of the object (its data type, size and access come from the EDS);
* ``factor``, ``times``, ``per``: SI units per count = ``factor`` x the product of the values of
  the ``times`` objects / the product of the values of the ``per`` objects. The objects are the
  drive's own scaling parameters (CiA 402: 0x6076 rated torque in mN m, 0x608F position encoder
  resolution, 0x6091 gear ratio), read from the drive at bring-up (the EDS default before);
  where the drive has no such object the factor alone says it (a profile constant).

A signal the drive does not have (a joint torque sensor on a plain CiA 402 drive) is left out of
the profile; the controller then estimates it (:mod:`hilbridge.control.laws`, torque from the
deflection of the two encoders) and says so. A profile is checked against the EDS it is used
with (:func:`bind`): every object exists, has an integer type of the signal's kind, is
PDO-mappable, readable (drive -> master) or writable (master -> drive), and every scaling object
exists and is readable. The result is a :class:`DriveBinding`, the profile made concrete for one
node: its signals as rows of the table's kind (:class:`~hilbridge.protocol.signal_table.CyclicSignal`
with the drive's object, type and factor), which the PDO layout, the master's codec, the bus
budget and the emulated drive's sampling are built from.

Profiles are YAML files (``hilbridge/protocol/profiles/NAME.yaml`` for the shipped ones: ``ours``,
the hilbridge joint, and ``generic_cia402``, standard objects only); a config names one per node
(``bus.drives``), by name or by path. Pure: no I/O beyond reading the profile and EDS files.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

from hilbridge.errors import ProtocolError
from hilbridge.protocol import signal_table
from hilbridge.protocol.od import DeviceDictionary, load_dictionary
from hilbridge.protocol.signal_table import CyclicSignal, DataType, Direction
from hilbridge.resources import package_path

#: The folder of the shipped profiles (package data of ``hilbridge.protocol``).
PROFILE_DIR: Path = package_path("hilbridge.protocol", "profiles")
#: The profile of a node that names none: the hilbridge joint drive.
DEFAULT_PROFILE = "ours"

Key = tuple[int, int]
_KEY = re.compile(r"^0x([0-9A-Fa-f]{4})(?::(?:0x)?([0-9A-Fa-f]{1,2}))?$")
_TOP_KEYS = {"name", "description", "eds", "signals", "tpdos", "rpdo", "notes"}
_SIGNAL_KEYS = {"object", "factor", "times", "per"}


def parse_key(text: object, where: str) -> Key:
    """``"0x6064"`` or ``"0x608F:01"`` (sub in hex) -> (index, sub); an integer (YAML reads an
    unquoted 0x6064 as one) is the index, sub 0; ``ProtocolError`` naming ``where`` otherwise."""
    if isinstance(text, int) and not isinstance(text, bool) and 0 <= text <= 0xFFFF:
        return text, 0
    m = _KEY.match(str(text).strip()) if isinstance(text, str) else None
    if m is None:
        raise ProtocolError(f"{where}: {text!r} is not an object address like '0x6064' or '0x608F:01'")
    return int(m.group(1), 16), int(m.group(2) or "0", 16)


def key_text(key: Key) -> str:
    return f"0x{key[0]:04X}:{key[1]:02X}"


@dataclass(frozen=True, slots=True)
class Scale:
    """SI units per count: ``factor`` x prod(values of ``times``) / prod(values of ``per``)."""

    factor: float
    times: tuple[Key, ...] = ()
    per: tuple[Key, ...] = ()

    @property
    def objects(self) -> tuple[Key, ...]:
        return self.times + self.per

    def resolve(self, values: Mapping[Key, float], *, signal: str = "") -> float:
        """The resolution for the drive's values of the scaling objects (``ProtocolError`` if one
        is missing, zero or not finite: a scale of 0 or inf would make every count meaningless)."""
        r = self.factor
        for k in self.times + self.per:
            v = values.get(k)
            if v is None or not math.isfinite(v) or v == 0:
                raise ProtocolError(f"{signal}: scaling object {key_text(k)} is {v!r}, must be a finite nonzero number")
        for k in self.times:
            r *= values[k]
        for k in self.per:
            r /= values[k]
        if not (math.isfinite(r) and r > 0):
            raise ProtocolError(f"{signal}: resolution {r!r} from {self} is not a positive number")
        return r


@dataclass(frozen=True, slots=True)
class SignalSource:
    """Where one signal of the table is in the profile's drive: its object and scale (None: an
    integer word passed through, statusword and controlword)."""

    signal: str
    key: Key
    scale: Scale | None


@dataclass(frozen=True, slots=True)
class DriveProfile:
    """One type of drive (see the module docstring).

    Attributes:
        name: the profile's name (``ours``, ``generic_cia402``, or the file's).
        description: one line.
        eds: the profile's own EDS file (absolute path), used when a node names no EDS.
        sources: per signal the drive has, its object and scale (table order).
        tpdos: the signals of each TPDO the master asks for (TPDO1 first).
        rpdo: the signals of the node's RPDO, in order.
        source_path: the profile file.
    """

    name: str
    description: str
    eds: Path
    sources: tuple[SignalSource, ...]
    tpdos: tuple[tuple[str, ...], ...]
    rpdo: tuple[str, ...]
    source_path: str = ""

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(s.signal for s in self.sources)

    @property
    def torque_sensor(self) -> bool:
        """Whether the drive measures the joint torque (else the controller estimates it)."""
        return "joint_torque_nm" in self.signals

    def source(self, name: str) -> SignalSource | None:
        return next((s for s in self.sources if s.signal == name), None)


def _fail(profile: str, what: str) -> ProtocolError:
    return ProtocolError(f"drive profile {profile}: {what}")


def parse_profile(data: object, *, source: str, base: Path | None = None) -> DriveProfile:
    """A profile from the mapping of its YAML file; ``ProtocolError`` naming the file and the key."""
    if not isinstance(data, Mapping):
        raise _fail(source, "must be a mapping with keys name, eds, signals, tpdos, rpdo")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise _fail(source, f"unknown keys {unknown}; known: {sorted(_TOP_KEYS)}")
    for k in ("name", "eds", "signals", "tpdos", "rpdo"):
        if k not in data:
            raise _fail(source, f"missing key {k!r}")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise _fail(source, f"name: must be a non-empty string, got {name!r}")
    eds = Path(str(data["eds"]))
    if not eds.is_absolute():
        eds = (base or PROFILE_DIR) / eds
    signals = data["signals"]
    if not isinstance(signals, Mapping) or not signals:
        raise _fail(source, "signals: must be a mapping of signal name -> {object, factor, times, per}")
    sources: dict[str, SignalSource] = {}
    for sig, spec in signals.items():
        where = f"{source}: signals.{sig}"
        s = signal_table.BY_NAME.get(sig)
        if s is None:
            raise ProtocolError(f"{where}: not a signal of the table; known: {sorted(signal_table.BY_NAME)}")
        if not isinstance(spec, Mapping):
            raise ProtocolError(f"{where}: must be a mapping with 'object' (and 'factor', 'times', 'per')")
        bad = sorted(set(spec) - _SIGNAL_KEYS)
        if bad:
            raise ProtocolError(f"{where}: unknown keys {bad}; known: {sorted(_SIGNAL_KEYS)}")
        if "object" not in spec:
            raise ProtocolError(f"{where}: missing key 'object'")
        key = parse_key(spec["object"], f"{where}.object")
        if s.integer:
            extra = sorted(k for k in ("factor", "times", "per") if k in spec)
            if extra:
                raise ProtocolError(f"{where}: {extra} given for a bit field, which is passed through unscaled")
            sources[sig] = SignalSource(sig, key, None)
            continue
        factor = spec.get("factor")
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not (math.isfinite(factor) and factor > 0):
            raise ProtocolError(f"{where}.factor: must be a positive number ({s.unit} per count), got {factor!r}")
        lists = {}
        for k in ("times", "per"):
            v = spec.get(k, [])
            if not isinstance(v, list):
                raise ProtocolError(f"{where}.{k}: must be a list of object addresses, got {v!r}")
            lists[k] = tuple(parse_key(x, f"{where}.{k}") for x in v)
        sources[sig] = SignalSource(sig, key, Scale(float(factor), lists["times"], lists["per"]))
    keys = [s.key for s in sources.values()]
    twice = sorted({key_text(k) for k in keys if keys.count(k) > 1})
    if twice:
        raise _fail(source, f"signals: objects {twice} carry more than one signal")
    missing = [s.name for s in signal_table.SIGNALS if s.needed and s.name not in sources and s.name not in ESTIMATED]
    if missing:
        raise _fail(source, f"signals: {missing} are needed by the controller and cannot be estimated")
    tpdos = _pdo_lists(data["tpdos"], f"{source}: tpdos", sources, Direction.DRIVE_TO_MASTER, nested=True)
    rpdo = _pdo_lists([data["rpdo"]], f"{source}: rpdo", sources, Direction.MASTER_TO_DRIVE, nested=True)[0]
    ordered = tuple(sources[s.name] for s in signal_table.SIGNALS if s.name in sources)
    out = DriveProfile(name, str(data.get("description", "")), eds, ordered, tpdos, rpdo, source)
    carried = {x for p in tpdos for x in p} | set(rpdo)
    not_carried = [s.signal for s in ordered if (sig := signal_table.BY_NAME[s.signal]).needed and s.signal not in carried]
    if not_carried:
        raise _fail(source, f"tpdos/rpdo: {not_carried} are needed and in the profile but in no PDO")
    return out


def _pdo_lists(value: object, where: str, sources: Mapping[str, SignalSource], direction: Direction,
               *, nested: bool) -> tuple[tuple[str, ...], ...]:
    if not isinstance(value, list) or not all(isinstance(p, list) and p for p in value) or not value:
        raise ProtocolError(f"{where}: must be a non-empty list of non-empty lists of signal names, got {value!r}")
    flat = [x for p in value for x in p]
    for x in flat:
        if x not in sources:
            raise ProtocolError(f"{where}: {x!r} is not one of the profile's signals {sorted(sources)}")
        if signal_table.BY_NAME[x].direction is not direction:
            raise ProtocolError(f"{where}: {x!r} goes the other way ({signal_table.BY_NAME[x].direction.value})")
    twice = sorted({x for x in flat if flat.count(x) > 1})
    if twice:
        raise ProtocolError(f"{where}: {twice} mapped more than once")
    return tuple(tuple(str(x) for x in p) for p in value)


#: Needed signals the controller can do without, estimating them (hilbridge.control.laws).
ESTIMATED = frozenset({"joint_torque_nm", "joint_torque_rate_nm_per_s"})


def shipped_profiles() -> tuple[str, ...]:
    """The names of the profiles shipped with hilbridge."""
    return tuple(sorted(p.stem for p in PROFILE_DIR.glob("*.yaml")))


@functools.lru_cache(maxsize=64)
def load_profile(name_or_path: str, base: str = "") -> DriveProfile:
    """A shipped profile by name (``ours``, ``generic_cia402``) or a profile file by path
    (relative to ``base``, a folder, if given); ``ProtocolError`` naming what is wrong."""
    p = Path(name_or_path).expanduser()
    if p.suffix not in (".yaml", ".yml"):
        shipped = PROFILE_DIR / f"{name_or_path}.yaml"
        if not shipped.is_file():
            raise ProtocolError(f"unknown drive profile {name_or_path!r}: shipped are {list(shipped_profiles())}, "
                                f"or give the path of a profile file (NAME.yaml)")
        p = shipped
    elif not p.is_absolute() and base:
        p = Path(base) / p
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ProtocolError(f"drive profile {p}: cannot read it: {err.strerror or err}") from err
    except yaml.YAMLError as err:
        raise ProtocolError(f"drive profile {p}: not valid YAML: {err}") from err
    return parse_profile(data, source=str(p), base=p.parent)


# ------------------------------------------------------------------------------- the binding
@dataclass(frozen=True, slots=True, eq=False)
class DriveBinding:
    """A profile checked against one node's EDS: the node's signals, with the drive's objects.

    Attributes:
        profile: the profile.
        node_id: the node.
        eds: the EDS it was checked against.
        dictionary: that EDS's dictionary for the node.
        signals: per signal of the profile, a row of the table's kind with the drive's object and
            data type; ``resolution`` holds the scale's factor (see ``scales``).
        scales: per physical signal, its scale.
    """

    profile: DriveProfile
    node_id: int
    eds: Path
    dictionary: DeviceDictionary
    signals: tuple[CyclicSignal, ...]
    scales: Mapping[str, Scale]

    @property
    def by_name(self) -> dict[str, CyclicSignal]:
        return {s.name: s for s in self.signals}

    @property
    def by_key(self) -> dict[Key, CyclicSignal]:
        return {s.key: s for s in self.signals}

    @property
    def measured(self) -> tuple[CyclicSignal, ...]:
        return tuple(s for s in self.signals if s.direction is Direction.DRIVE_TO_MASTER)

    @property
    def commanded(self) -> tuple[CyclicSignal, ...]:
        return tuple(s for s in self.signals if s.direction is Direction.MASTER_TO_DRIVE)

    @property
    def needed(self) -> tuple[str, ...]:
        """The table's needed signals this drive must carry (the estimated ones it may lack)."""
        return tuple(s.name for s in signal_table.SIGNALS if s.needed and s.name in self.by_name)

    def get(self, name: str) -> CyclicSignal:
        s = self.by_name.get(name)
        if s is None:
            signal_table.get(name)  # an unknown name is named as such
            raise ProtocolError(f"node {self.node_id}: drive profile {self.profile.name} has no {name!r} "
                                f"(it has {list(self.profile.signals)})")
        return s

    def scale_objects(self) -> tuple[Key, ...]:
        """Every object a scale of this drive reads (to read from the drive at bring-up)."""
        return tuple(sorted({k for sc in self.scales.values() for k in sc.objects}))

    def eds_values(self) -> dict[Key, float]:
        """The scaling objects' values in the EDS (used until the drive's own are read)."""
        out = {}
        for k in self.scale_objects():
            o = self.dictionary.get(*k)
            if o is not None and isinstance(o.default, int):
                out[k] = float(o.default)
        return out

    def resolution(self, name: str, values: Mapping[Key, float] | None = None) -> float | None:
        """SI units per count of ``name`` with the drive's scaling values (default: the EDS's);
        None for an integer word."""
        sc = self.scales.get(name)
        if sc is None:
            return None
        return sc.resolve(self.eds_values() if values is None else values, signal=f"node {self.node_id}: {name}")


_KIND_BITS = {False: (8, 16, 24, 32), True: (16,)}


def bind(profile: DriveProfile, node_id: int, eds: str | Path | None = None) -> DriveBinding:
    """Check ``profile`` against the EDS (default: the profile's own) for ``node_id``.

    Raises ``ProtocolError`` naming the profile, the node, the object and what is missing or
    does not fit: the object is not in the EDS, is not an integer of 8..32 bits (16 for the
    status and control words), is not PDO-mappable, is not readable (drive -> master) or
    writable (master -> drive); a scaling object is missing or not readable.
    """
    path = Path(eds) if eds else profile.eds
    d = _dictionary(node_id, str(path))
    head = f"drive profile {profile.name}, node {node_id}, EDS {path.name}"
    signals = []
    scales = {}
    for src in profile.sources:
        row = signal_table.BY_NAME[src.signal]
        o = d.get(*src.key)
        what = f"{head}: {key_text(src.key)} ({src.signal})"
        if o is None:
            raise ProtocolError(f"{what} is not in the EDS")
        try:
            dt = DataType(o.data_type)
        except ValueError:
            raise ProtocolError(f"{what} has data type 0x{o.data_type:04X}, not an integer type of 8..32 bits") from None
        if dt.bits not in _KIND_BITS[row.integer] or (row.integer and dt.signed):
            want = "UNSIGNED16" if row.integer else "an integer of 8, 16, 24 or 32 bits"
            raise ProtocolError(f"{what} is {dt.name}, must be {want}")
        if not o.pdo_mappable:
            raise ProtocolError(f"{what} is not PDO-mappable in the EDS")
        if row.direction is Direction.DRIVE_TO_MASTER and not o.readable:
            raise ProtocolError(f"{what} is not readable (access {o.access}); a drive -> master signal must be")
        if row.direction is Direction.MASTER_TO_DRIVE and not o.writable:
            raise ProtocolError(f"{what} is not writable (access {o.access}); a master -> drive signal must be")
        if src.scale is not None:
            for k in src.scale.objects:
                so = d.get(*k)
                if so is None:
                    raise ProtocolError(f"{head}: scaling object {key_text(k)} of {src.signal} is not in the EDS")
                if not so.readable or not isinstance(so.default, int):
                    raise ProtocolError(f"{head}: scaling object {key_text(k)} of {src.signal} is not a readable integer")
            scales[src.signal] = src.scale
        signals.append(dataclasses.replace(
            row, index=src.key[0], sub=src.key[1], data_type=dt,
            resolution=src.scale.factor if src.scale is not None else row.resolution, rated_by=None))
    out = DriveBinding(profile, node_id, path, d, tuple(signals), scales)
    for name in out.scales:
        out.resolution(name)  # the EDS's own values must give a usable scale too
    return out


@functools.lru_cache(maxsize=256)
def _dictionary(node_id: int, path: str) -> DeviceDictionary:
    return load_dictionary(node_id, path)


@functools.lru_cache(maxsize=256)
def binding(profile: str = DEFAULT_PROFILE, node_id: int = 1, eds: str = "", base: str = "") -> DriveBinding:
    """:func:`bind` of a profile by name or path (cached: a profile and EDS are checked once)."""
    return bind(load_profile(profile, base), node_id, eds or None)


def default_bindings(node_ids: Sequence[int]) -> dict[int, DriveBinding]:
    """The ``ours`` profile on its own EDS for each node."""
    return {n: binding(DEFAULT_PROFILE, n) for n in node_ids}


__all__ = [
    "DEFAULT_PROFILE", "DriveBinding", "DriveProfile", "ESTIMATED", "PROFILE_DIR", "Scale", "SignalSource",
    "bind", "binding", "default_bindings", "key_text", "load_profile", "parse_key", "parse_profile",
    "shipped_profiles",
]
