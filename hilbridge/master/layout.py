"""The master's view of a PDO layout: which frames a cycle expects and how to (de)code them.

Pure functions only (no I/O): the live cycle and the replay both decode through this module,
which is what makes a replayed run equal to the live one.

The layout per node comes from :func:`hilbridge.protocol.pdo.layout` (the config's ``bus.pdo``,
default the drive profile's PDOs). Each mapped object is found by (index, sub) among the signals
of the node's drive profile (:class:`hilbridge.protocol.profile.DriveBinding`; without one, the
signal table), so a remapped layout, or the fixed mapping a drive insists on, decodes without
code changes; a TPDO object that carries no signal of the profile is an error here (the master
would not know its unit). Scales come from the profile, with the drive's own values of its
scaling objects (0x6076, 0x608F, 0x6091, ...) once read at bring-up (the EDS defaults before). Every frame is (de)coded by the one
compiled PDO codec (:func:`hilbridge.protocol.pdo.compile_si_codec`). RPDOs that share a COB-ID
(pairs of joints with dummy mapping) are one merged mapping (:func:`hilbridge.protocol.pdo.merge`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hilbridge.errors import ProtocolError
from hilbridge.fastinit import fast_init
from hilbridge.protocol import pdo, signal_table
from hilbridge.protocol.od import load_dictionary
from hilbridge.protocol.pdo import NodePdos
from hilbridge.protocol.profile import DriveBinding
from hilbridge.protocol.signal_table import COMMANDED, MEASURED, CyclicSignal
from hilbridge.signals import DriveMeasurements

#: statusword value used for a joint whose TPDO carrying it did not arrive
STATUSWORD_MISSING = -1

_MEASURED_ROW = {s.name: k for k, s in enumerate(MEASURED)}
_COMMANDED_ROW = {s.name: k for k, s in enumerate(COMMANDED)}
#: rows always decoded (NaN where no joint carries them): the containers' required fields; a
#: drive without a torque sensor leaves its joint's torque to the controller's estimate
_ALWAYS_ROWS = frozenset(k for k, s in enumerate(MEASURED) if s.needed and not s.integer)
#: value of an integer field (statusword) that did not arrive, of a physical one: NaN
_MISSING = tuple(STATUSWORD_MISSING if s.integer else math.nan for s in MEASURED)


@dataclass(frozen=True, slots=True, eq=False)
class TpdoPlan:
    """One expected TPDO: its joint, its SI codec and the measured-signal row of each field."""

    cob_id: int
    joint: int
    codec: pdo.SiCodec
    rows: tuple[int, ...]


@dataclass(frozen=True, slots=True, eq=False)
class RpdoPlan:
    """One RPDO the master sends: the merged SI codec and (joint, command row) of each field."""

    cob_id: int
    codec: pdo.SiCodec
    fields: tuple[tuple[int, int], ...]


@dataclass(frozen=True, slots=True, eq=False)
class CycleLayout:
    """The cyclic frames of a set of joints.

    Attributes:
        node_ids: the joints' nodes, in joint order (index j of every array is node_ids[j]).
        nodes: the PDO configuration of each node.
        tpdo_cobs: every TPDO COB-ID expected after each SYNC -> (joint index, mapping).
        rpdo_cobs: every RPDO COB-ID the master sends -> ((joint index, mapping), ...).
        tpdos, rpdos: the compiled plans.
        measured: names of the drive -> master signals the TPDOs carry (the others are None).
        resolutions: per joint, the SI resolution of every mapped signal (rated ones resolved).
    """

    node_ids: tuple[int, ...]
    nodes: Mapping[int, NodePdos]
    tpdo_cobs: Mapping[int, tuple[int, pdo.PdoMapping]]
    rpdo_cobs: Mapping[int, tuple[tuple[int, pdo.PdoMapping], ...]]
    tpdos: tuple[TpdoPlan, ...]
    rpdos: tuple[RpdoPlan, ...]
    measured: tuple[str, ...]
    resolutions: tuple[Mapping[str, float | None], ...]
    bindings: Mapping[int, DriveBinding] | None = None
    """Per node, its drive profile on its EDS (None: every node is the signal table's drive)."""
    float_rows: tuple[int, ...] = ()  # rows of MEASURED carried, physical (one float array each)
    int_rows: tuple[int, ...] = ()  # rows of MEASURED carried, integer words
    decode_slots: Callable[[Sequence[bytes | bytearray | None]], "DecodedCycle"] | None = None
    """The compiled decoder of one SYNC: TPDO payloads in ``tpdos`` order, None where missing
    (see :func:`compile_cycle_codec`; :func:`decode_tpdos` is it with the payloads by COB-ID)."""
    encode_values: Callable[[Sequence[float], Sequence[int]], tuple[tuple[bytes, ...], int]] | None = None
    """The compiled encoder of one cycle: (motor torques, controlwords) per joint -> (payloads
    in ``rpdos`` order, bit mask of the joints whose torque saturated)."""

    @property
    def n_joints(self) -> int:
        return len(self.node_ids)

    def rated_objects(self) -> dict[int, tuple[tuple[int, int], ...]]:
        """Per node, the scaling objects (e.g. 0x6075, 0x608F) its mapped signals are scaled by."""
        out: dict[int, tuple[tuple[int, int], ...]] = {}
        for n, cfg in self.nodes.items():
            if self.bindings is not None and n in self.bindings:
                b = self.bindings[n]
                names = {b.by_key[e.key].name for p in cfg.tpdos + cfg.rpdos for e in p.mapping.objects if e.key in b.by_key}
                out[n] = tuple(sorted({k for x in names if x in b.scales for k in b.scales[x].objects}))
                continue
            keys = {signal_table.BY_KEY[e.key].rated_by for p in cfg.tpdos + cfg.rpdos for e in p.mapping.objects
                    if e.key in signal_table.BY_KEY}
            out[n] = tuple(sorted(k for k in keys if k is not None))
        return out


def _signal(key: tuple[int, int], cob: int, binding: DriveBinding | None = None) -> CyclicSignal:
    s = (binding.by_key if binding is not None else signal_table.BY_KEY).get(key)
    if s is None:
        where = (f"a signal of drive profile {binding.profile.name} of node {binding.node_id}" if binding is not None
                 else "a signal of the signal table (hilbridge.protocol.signal_table)")
        raise ProtocolError(f"PDO 0x{cob:03X} maps 0x{key[0]:04X}:{key[1]:02X}, which is not {where}: "
                            f"the master cannot scale it")
    return s


def _skip_unknown(m: pdo.PdoMapping, b: DriveBinding, cob: int) -> pdo.PdoMapping:
    """The TPDO mapping as the master decodes it: an object no signal of the profile is in (a fixed
    mapping's extras, e.g. 0x6077 beside the needed ones) becomes dummies of its width, skipped."""
    if all(e.key in b.by_key for e in m.objects):
        return m
    entries: list[pdo.MapEntry] = []
    for e in m.entries:
        if e.is_dummy or e.key in b.by_key:
            entries.append(e)
            continue
        if e.bit_length % 8:
            raise ProtocolError(f"PDO 0x{cob:03X} maps 0x{e.index:04X}:{e.sub:02X} of {e.bit_length} bits, no signal "
                                f"of drive profile {b.profile.name}: the master cannot skip a field not of whole bytes")
        left = e.bit_length
        for width, index in ((32, 0x0007), (16, 0x0006), (8, 0x0005)):
            while left >= width:
                entries.append(pdo.dummy(index))
                left -= width
    return pdo.PdoMapping(tuple(entries))


def _resolution(s: CyclicSignal, node: int, rated: Mapping[tuple[int, tuple[int, int]], float] | None,
                binding: DriveBinding | None = None) -> float | None:
    if s.integer:
        return None
    if binding is not None:
        values = binding.eds_values()
        values.update({key: v for (n, key), v in (rated or {}).items() if n == node})
        return binding.resolution(s.name, values)
    if s.rated_by is None:
        return s.resolution
    value = rated.get((node, s.rated_by)) if rated is not None else None
    if value is None:  # not read from the drive: the EDS default of the drive type
        o = load_dictionary(node).get(*s.rated_by)
        value = float(o.default) if o is not None and isinstance(o.default, int) else None
    return s.resolution_for(value)


def make_layout(node_ids: Sequence[int], nodes: Mapping[int, NodePdos] | None = None, *,
                rated: Mapping[tuple[int, tuple[int, int]], float] | None = None,
                bindings: Mapping[int, DriveBinding] | None = None) -> CycleLayout:
    """The cycle layout of ``node_ids`` (default: the PDO layout of the bindings' profiles).

    ``rated`` gives, per (node, scaling object), the value read from the drive (e.g. 0x6075 motor
    rated current in mA, 0x608F encoder resolution) for the signals its profile scales by it;
    missing ones come from the EDS. ``bindings``: per node, its drive profile on its EDS (None:
    every node is the signal table's drive, the hilbridge joint).
    """
    ids = tuple(node_ids)
    nodes = dict(nodes) if nodes is not None else pdo.layout(ids, bindings=bindings)
    bind = dict(bindings or {})
    tpdo: dict[int, tuple[int, pdo.PdoMapping]] = {}
    rpdo: dict[int, list[tuple[int, pdo.PdoMapping]]] = {}
    res: list[dict[str, float | None]] = [{} for _ in ids]
    for j, n in enumerate(ids):
        if n not in nodes:
            raise ProtocolError(f"layout has no PDOs for node {n}")
        for t in nodes[n].tpdos:
            if t.enabled:
                if t.cob_id in tpdo:
                    raise ProtocolError(f"TPDO COB-ID 0x{t.cob_id:03X} used twice")
                tpdo[t.cob_id] = (j, t.mapping)
        for r in nodes[n].rpdos:
            if r.enabled:
                rpdo.setdefault(r.cob_id, []).append((j, r.mapping))
    tplans = []
    carried: set[str] = set()
    carried_by: list[set[str]] = [set() for _ in ids]
    for cob, (j, m) in tpdo.items():
        b = bind.get(ids[j])
        if b is not None:
            m = _skip_unknown(m, b, cob)
            if not m.objects:
                continue  # nothing for the master in it (bring-up disables such a TPDO)
        sigs = [_signal(e.key, cob, b) for e in m.objects]
        wrong = [s.name for s in sigs if s.direction is not signal_table.Direction.DRIVE_TO_MASTER]
        if wrong:
            raise ProtocolError(f"TPDO 0x{cob:03X} maps {wrong}, which go master -> drive")
        for s in sigs:
            res[j][s.name] = _resolution(s, ids[j], rated, b)
        codec = pdo.compile_si_codec(m, tuple(s.name for s in sigs), tuple(res[j][s.name] for s in sigs))
        tplans.append(TpdoPlan(cob, j, codec, tuple(_MEASURED_ROW[s.name] for s in sigs)))
        carried |= {s.name for s in sigs}
        carried_by[j] |= {s.name for s in sigs}
    for j, n in enumerate(ids):
        b = bind.get(n)
        needed = [s.name for s in MEASURED if s.needed and (b is None or s.name in b.by_name)]
        missing = [x for x in needed if x not in carried_by[j]]
        if missing:
            drive = f"node {n}" + (f" ({b.profile.name})" if b is not None else "")
            raise ProtocolError(f"{drive}: the TPDOs do not carry {missing}")
    rplans = []
    for cob, parts in rpdo.items():
        merged, where = pdo.merge([m for _, m in parts])
        fields, names, resolutions = [], [], []
        for p, pos in where:
            j, m = parts[p]
            b = bind.get(ids[j])
            s = _signal(m.objects[pos].key, cob, b)
            if s.direction is not signal_table.Direction.MASTER_TO_DRIVE:
                raise ProtocolError(f"RPDO 0x{cob:03X} maps {s.name}, which goes drive -> master")
            fields.append((j, _COMMANDED_ROW[s.name]))
            names.append(s.name)
            resolutions.append(_resolution(s, ids[j], rated, b))
        codec = pdo.compile_si_codec(merged, tuple(names), tuple(resolutions))
        rplans.append(RpdoPlan(cob, codec, tuple(fields)))
    measured = tuple(s.name for s in MEASURED if s.name in carried)
    rows = [k for k, s in enumerate(MEASURED) if s.name in carried or k in _ALWAYS_ROWS]
    out = CycleLayout(ids, nodes, tpdo, {c: tuple(v) for c, v in rpdo.items()}, tuple(tplans), tuple(rplans),
                      measured, tuple(res), bind or None, tuple(k for k in rows if not MEASURED[k].integer),
                      tuple(k for k in rows if MEASURED[k].integer))
    decode, encode = compile_cycle_codec(out)
    return dataclasses.replace(out, decode_slots=decode, encode_values=encode)


@fast_init
@dataclass(frozen=True, slots=True)
class DecodedCycle:
    """The measurements of one SYNC and which joints they are complete for."""

    measurements: DriveMeasurements
    fresh: np.ndarray  # bool per joint: every TPDO of the joint arrived
    complete: bool = True  # every joint is fresh
    statuswords: tuple[int, ...] = ()  # per joint, STATUSWORD_MISSING where it did not arrive or is not mapped


def decode_tpdos(layout: CycleLayout, frames: Mapping[int, bytes]) -> DecodedCycle:
    """Measurements (SI, link side) from the TPDO payloads of one SYNC, keyed by COB-ID.

    A joint with a missing TPDO gets NaN in the signals of that TPDO (never an old value) and
    ``fresh[j] = False``; a missing statusword is :data:`STATUSWORD_MISSING`.
    """
    decode = layout.decode_slots or compile_cycle_codec(layout)[0]
    return decode([frames.get(plan.cob_id) for plan in layout.tpdos])


@dataclass(frozen=True, slots=True)
class EncodedCommands:
    """The RPDO payloads of one cycle (COB-ID -> bytes) and which joints' torque saturated."""

    frames: dict[int, bytes]
    saturated: np.ndarray  # bool per joint


def encode_rpdos(layout: CycleLayout, tau_m_nm: Sequence[float], controlwords: Sequence[int]) -> EncodedCommands:
    """RPDO payloads for motor torques (N m, link side) and controlwords, one per joint."""
    n = layout.n_joints
    if len(tau_m_nm) != n or len(controlwords) != n:
        raise ProtocolError(f"{n} joints, got {len(tau_m_nm)} torques and {len(controlwords)} controlwords")
    encode = layout.encode_values or compile_cycle_codec(layout)[1]
    datas, saturated = encode(tau_m_nm, controlwords)
    return EncodedCommands({plan.cob_id: d for plan, d in zip(layout.rpdos, datas)},
                           np.array([bool(saturated >> j & 1) for j in range(n)], dtype=bool))


@dataclass(frozen=True, slots=True)
class DecodedCommands:
    """Motor torque (N m) and controlword per joint, decoded from the RPDOs of one cycle."""

    motor_torque_nm: np.ndarray  # NaN where the RPDO was not seen
    controlword: np.ndarray  # -1 where the RPDO was not seen


def decode_rpdos(layout: CycleLayout, frames: Mapping[int, bytes]) -> DecodedCommands:
    """Inverse of :func:`encode_rpdos` (used by the replay)."""
    n = layout.n_joints
    rows: list[list] = [[-1 if s.integer else math.nan] * n for s in COMMANDED]
    for plan in layout.rpdos:
        data = frames.get(plan.cob_id)
        if data is None:
            continue
        for (j, row), v in zip(plan.fields, plan.codec.decode(data)):
            rows[row][j] = v
    k_tau, k_cw = _COMMAND_ROW_BY_NAME["motor_torque_nm"], _COMMAND_ROW_BY_NAME["controlword"]
    return DecodedCommands(np.array(rows[k_tau], dtype=float), np.array(rows[k_cw], dtype=np.int64))


_COMMAND_ROW_BY_NAME = {s.name: k for k, s in enumerate(COMMANDED)}


# --------------------------------------------------------------------------- the compiled cycle
# One SYNC's decode and one cycle's encode are generated per layout, like the PDO codec itself:
# the per-plan loops, the per-field list indexing and the dict of rows cost about 20 us a cycle
# in Python (2 joints, measured with 'tools/bench'); the generated code is straight-line calls of
# the plans' codecs into local variables and one array per signal kind.
_COMMAND_ARGS = {"motor_torque_nm": "tau", "controlword": "cw"}


def compile_cycle_codec(layout: CycleLayout) -> tuple[Callable, Callable]:
    """(decode, encode) of one cycle of ``layout``, generated Python.

    ``decode(slots)``: the TPDO payloads in ``layout.tpdos`` order (None where missing) ->
    :class:`DecodedCycle`, exactly what the per-plan loop gives (same codecs, same order).
    ``encode(tau, cw)``: per joint the motor torque (N m) and controlword -> (the RPDO payloads
    in ``layout.rpdos`` order, bit mask of the joints whose torque saturated).
    """
    unknown = [s.name for s in COMMANDED if s.name not in _COMMAND_ARGS]
    if unknown:  # a new command signal of the table must be given a value here, by name
        raise ProtocolError(f"the master does not know how to command {unknown}")
    n = layout.n_joints
    frow = {k: i for i, k in enumerate(layout.float_rows)}
    irow = {k: i for i, k in enumerate(layout.int_rows)}
    fvar = [f"f{i}" for i in range(len(frow) * n)]
    ivar = [f"i{i}" for i in range(len(irow) * n)]
    ns: dict = {"nan": math.nan, "array": np.array, "float64": np.float64, "int64": np.int64,
                "bool_": np.bool_, "DecodedCycle": DecodedCycle, "DriveMeasurements": DriveMeasurements}
    lines = ["def decode(slots):"]
    if fvar:
        lines.append(f"    {' = '.join(fvar)} = nan")
    if ivar:
        lines.append(f"    {' = '.join(ivar)} = {STATUSWORD_MISSING}")
    lines.append(f"    {' = '.join(f'ok{j}' for j in range(n))} = True")
    for p, tplan in enumerate(layout.tpdos):
        ns[f"dec{p}"] = tplan.codec.decode
        targets = [f"f{frow[r] * n + tplan.joint}" if r in frow else f"i{irow[r] * n + tplan.joint}" for r in tplan.rows]
        lines += [f"    d = slots[{p}]",
                  "    if d is None:",
                  f"        ok{tplan.joint} = False",
                  "    else:",
                  f"        {''.join(t + ', ' for t in targets)}= dec{p}(d)"]
    kwargs = []
    if fvar:
        lines.append(f"    fl = array(({''.join(v + ', ' for v in fvar)}), dtype=float64).reshape({len(frow)}, {n})")
        kwargs += [f"{MEASURED[k].name}=fl[{i}]" for k, i in frow.items()]
    if ivar:
        lines.append(f"    it = array(({''.join(v + ', ' for v in ivar)}), dtype=int64).reshape({len(irow)}, {n})")
        kwargs += [f"{MEASURED[k].name}=it[{i}]" for k, i in irow.items()]
    oks = "".join(f"ok{j}, " for j in range(n))
    sw = _MEASURED_ROW.get("statusword")
    words = "".join(f"i{irow[sw] * n + j}, " for j in range(n)) if sw in irow else f"{(STATUSWORD_MISSING,) * n!r}"
    # a complete cycle shares one read-only all-fresh array (most cycles: no allocation for it)
    all_fresh = np.ones(n, dtype=bool)
    all_fresh.flags.writeable = False
    ns["ALL_FRESH"] = all_fresh
    lines += [f"    if {' and '.join(f'ok{j}' for j in range(n))}:",
              f"        return DecodedCycle(DriveMeasurements({', '.join(kwargs)}), ALL_FRESH, True, ({words}))",
              f"    return DecodedCycle(DriveMeasurements({', '.join(kwargs)}), array(({oks}), dtype=bool_), False,",
              f"                        ({words}))",
              "",
              "def encode(tau, cw):",
              "    sat = 0"]
    rows = {_COMMANDED_ROW[s.name]: _COMMAND_ARGS[s.name] for s in COMMANDED}
    for p, plan in enumerate(layout.rpdos):
        ns[f"enc{p}"] = plan.codec.encode
        values = "".join(f"{rows[row]}[{j}], " for j, row in plan.fields)
        lines += [f"    d{p}, s = enc{p}(({values}))", "    if s:"]
        lines += [f"        if s & {1 << k}:\n            sat |= {1 << j}" for k, (j, _) in enumerate(plan.fields)]
    lines.append(f"    return ({''.join(f'd{p}, ' for p in range(len(layout.rpdos)))}), sat")
    source = "\n".join(lines) + "\n"
    exec(compile(source, "<cycle codec>", "exec"), ns)  # noqa: S102 - our own generated code
    return ns["decode"], ns["encode"]
