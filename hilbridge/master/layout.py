"""The master's view of a PDO layout: which frames a cycle expects and how to (de)code them.

Pure functions only (no I/O): the live cycle and the replay both decode through this module,
which is what makes a replayed run equal to the live one.

The layout per node comes from :func:`hilbridge.protocol.pdo.default_layout` (or any mapping
``node_id -> NodePdos`` of the same shape). Measured objects are found by index in the TPDO
mappings, so a remapped layout decodes without code changes as long as it carries the objects
of :data:`MEASURED`. RPDOs that share a COB-ID (the contract's pair with dummy mapping) are
built by OR-ing each node's packed half: the dummies of one node are the zero bits of the other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hilbridge.errors import ProtocolError
from hilbridge.protocol import pdo, scaling
from hilbridge.protocol.constants import OD_CONTROLWORD, OD_MOTOR_TORQUE_CMD, OD_STATUSWORD
from hilbridge.protocol.pdo import NodePdos
from hilbridge.signals import DriveMeasurements

#: The measured signals of a joint, by object index, in the order of DriveMeasurements' fields.
MEASURED: tuple[scaling.Signal, ...] = (
    scaling.LINK_POSITION, scaling.MOTOR_POSITION, scaling.JOINT_TORQUE, scaling.JOINT_TORQUE_RATE,
)

#: statusword value used for a joint whose TPDO carrying it did not arrive
STATUSWORD_MISSING = -1


@dataclass(frozen=True, slots=True)
class CycleLayout:
    """The cyclic frames of a set of joints.

    Attributes:
        node_ids: the joints' nodes, in joint order (index j of every array is node_ids[j]).
        nodes: the PDO configuration of each node.
        tpdo_cobs: every TPDO COB-ID expected after each SYNC -> (joint index, mapping).
        rpdo_cobs: every RPDO COB-ID the master sends -> ((joint index, mapping), ...).
    """

    node_ids: tuple[int, ...]
    nodes: Mapping[int, NodePdos]
    tpdo_cobs: Mapping[int, tuple[int, pdo.PdoMapping]]
    rpdo_cobs: Mapping[int, tuple[tuple[int, pdo.PdoMapping], ...]]
    _plan: dict = field(init=False, repr=False, compare=False)  # per-layout codec plans, built once

    def __post_init__(self) -> None:
        object.__setattr__(self, "_plan", {})

    @property
    def n_joints(self) -> int:
        return len(self.node_ids)


def _fields(mapping: pdo.PdoMapping) -> list[tuple[pdo.MapEntry, int, int, int, int]]:
    """(entry, shift, mask, low, high) of each non-dummy entry: the bit positions of pdo.pack/unpack."""
    out, shift = [], 0
    for e in mapping.entries:
        if not e.is_dummy:
            mask = (1 << e.bit_length) - 1
            lo, hi = (-(1 << (e.bit_length - 1)), (1 << (e.bit_length - 1)) - 1) if e.signed else (0, mask)
            out.append((e, shift, mask, lo, hi))
        shift += e.bit_length
    return out


def _tpdo_plan(layout: CycleLayout) -> tuple:
    """Per TPDO COB-ID: (cob, joint, byte length, ((row or -1 for statusword, shift, mask, sign, signal), ...))."""
    plan = layout._plan.get("tpdo")
    if plan is None:
        items = []
        for cob, (j, mapping) in layout.tpdo_cobs.items():
            fields = []
            for e, shift, mask, lo, _ in _fields(mapping):
                k = _BY_INDEX.get(e.index)
                sign = (mask + 1) >> 1 if lo < 0 else 0
                if k is not None:
                    fields.append((k, shift, mask, sign, MEASURED[k]))
                elif e.index == OD_STATUSWORD:
                    fields.append((-1, shift, mask, sign, None))
            items.append((cob, j, mapping.byte_length, tuple(fields)))
        plan = layout._plan["tpdo"] = tuple(items)
    return plan


def _rpdo_plan(layout: CycleLayout) -> tuple:
    """Per RPDO COB-ID: (cob, byte length, ((joint, is torque, shift, mask, low, high), ...), error or None)."""
    plan = layout._plan.get("rpdo")
    if plan is None:
        items = []
        for cob, parts in layout.rpdo_cobs.items():
            fields, length, error = [], 0, None
            for j, mapping in parts:
                for e, shift, mask, lo, hi in _fields(mapping):
                    if e.index not in (OD_MOTOR_TORQUE_CMD, OD_CONTROLWORD):
                        error = error or f"RPDO 0x{cob:03X} maps 0x{e.index:04X}, the master fills only torque and controlword"
                    fields.append((j, e.index == OD_MOTOR_TORQUE_CMD, shift, mask, lo, hi, e))
                length = max(length, mapping.byte_length)
            items.append((cob, length, tuple(fields), error))
        plan = layout._plan["rpdo"] = tuple(items)
    return plan


def make_layout(node_ids: Sequence[int], nodes: Mapping[int, NodePdos] | None = None) -> CycleLayout:
    """The cycle layout of ``node_ids`` (default: the contract's default PDO layout)."""
    ids = tuple(node_ids)
    nodes = dict(nodes) if nodes is not None else dict(pdo.default_layout(ids))
    tpdo: dict[int, tuple[int, pdo.PdoMapping]] = {}
    rpdo: dict[int, list[tuple[int, pdo.PdoMapping]]] = {}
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
    found = {e.index for _, m in tpdo.values() for e in m.objects}
    missing = [s.name for s in MEASURED if s.index not in found] + (
        [] if OD_STATUSWORD in found else ["statusword"])
    if missing:
        raise ProtocolError(f"TPDOs do not carry {missing}")
    return CycleLayout(ids, nodes, tpdo, {c: tuple(v) for c, v in rpdo.items()})


@dataclass(frozen=True, slots=True)
class DecodedCycle:
    """The measurements of one SYNC and which joints they are complete for."""

    measurements: DriveMeasurements
    fresh: np.ndarray  # bool per joint: every TPDO of the joint arrived


_BY_INDEX = {s.index: k for k, s in enumerate(MEASURED)}


def decode_tpdos(layout: CycleLayout, frames: Mapping[int, bytes]) -> DecodedCycle:
    """Measurements (SI, link side) from the TPDO payloads of one SYNC, keyed by COB-ID.

    A joint with a missing TPDO gets NaN in the signals of that TPDO (never an old value) and
    ``fresh[j] = False``; a missing statusword is :data:`STATUSWORD_MISSING`.
    """
    n = layout.n_joints
    nan = math.nan
    values = [[nan] * n for _ in MEASURED]
    status = [STATUSWORD_MISSING] * n
    fresh = [True] * n
    for cob, j, length, fields in _tpdo_plan(layout):
        data = frames.get(cob)
        if data is None:
            fresh[j] = False
            continue
        if len(data) < length:
            raise ProtocolError(f"PDO has {len(data)} bytes, mapping needs {length}")
        acc = int.from_bytes(data, "little")
        for k, shift, mask, sign, signal in fields:  # pdo.unpack + Signal.decode, precomputed
            r = (acc >> shift) & mask
            if sign and r & sign:
                r -= sign << 1
            if k < 0:
                status[j] = r
            else:
                if not signal.raw_min <= r <= signal.raw_max:
                    signal.decode(r)  # raises the ProtocolError
                values[k][j] = r * signal.resolution
    vals = np.array(values, dtype=float)
    meas = DriveMeasurements(vals[0], vals[1], vals[2], vals[3], np.array(status, dtype=np.int64))
    return DecodedCycle(meas, np.array(fresh, dtype=bool))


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
    scaled = [scaling.MOTOR_TORQUE.encode(float(t)) for t in tau_m_nm]
    out: dict[int, bytes] = {}
    for cob, length, fields, error in _rpdo_plan(layout):
        if error is not None:
            raise ProtocolError(error)
        acc = 0
        for j, is_torque, shift, mask, lo, hi, e in fields:  # pdo.pack, precomputed
            v = scaled[j].raw if is_torque else int(controlwords[j])
            if not lo <= v <= hi:
                raise ProtocolError(f"value {v} does not fit 0x{e.index:04X}:{e.sub:02X} ({e.bit_length} bits)")
            acc |= (v & mask) << shift
        out[cob] = acc.to_bytes(length, "little")
    return EncodedCommands(out, np.array([s.saturated for s in scaled], dtype=bool))


@dataclass(frozen=True, slots=True)
class DecodedCommands:
    """Motor torque (N m) and controlword per joint, decoded from the RPDOs of one cycle."""

    motor_torque_nm: np.ndarray  # NaN where the RPDO was not seen
    controlword: np.ndarray  # -1 where the RPDO was not seen


def decode_rpdos(layout: CycleLayout, frames: Mapping[int, bytes]) -> DecodedCommands:
    """Inverse of :func:`encode_rpdos` (used by the replay)."""
    n = layout.n_joints
    tau = np.full(n, np.nan)
    cw = np.full(n, -1, dtype=np.int64)
    for cob, parts in layout.rpdo_cobs.items():
        data = frames.get(cob)
        if data is None:
            continue
        for j, mapping in parts:
            for e, r in zip(mapping.objects, pdo.unpack(mapping, data)):
                if e.index == OD_MOTOR_TORQUE_CMD:
                    tau[j] = scaling.MOTOR_TORQUE.decode(r)
                elif e.index == OD_CONTROLWORD:
                    cw[j] = r
    return DecodedCommands(tau, cw)
