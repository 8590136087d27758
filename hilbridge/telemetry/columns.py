"""Blocks of rows -> rerun: the same entity layout for a live run and for a log replayed.

A :class:`Block` holds the scalars of one block of consecutive cycles of one law, every entity,
and sends them as one Arrow record batch (buffered sending is what makes telemetry cheap: one
``rr.log`` per signal per cycle costs hundreds of µs a cycle, see docs/telemetry.md). Rows of
NaN (a stale cycle) are sent as NaN: the plot shows a gap. The drive states are sent where they
change, as :class:`rerun.StateChange`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from hilbridge.protocol.cia402 import state_from_statusword
from hilbridge.protocol.constants import Cia402State, NmtState
from hilbridge.errors import ProtocolError

from . import entities as ent


def index_columns(cycles: np.ndarray, period_s: float) -> list[rr.TimeColumn]:
    """The ``cycle`` and ``time`` (cycle x period, s) timelines of a block, for ``send_columns``."""
    cycles = np.asarray(cycles, dtype=np.int64)
    return [rr.TimeColumn(ent.CYCLE, sequence=cycles), rr.TimeColumn(ent.TIME, duration=_nanos(cycles, period_s))]


def _nanos(cycles: np.ndarray, period_s: float) -> np.ndarray:
    return np.round(cycles * (period_s * 1e9)).astype("timedelta64[ns]")


_INDEX_FIELDS = [pa.field(ent.CYCLE, pa.int64(), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"cycle"}),
                 pa.field(ent.TIME, pa.duration("ns"), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"time"})]


@functools.lru_cache(maxsize=4096)
def _scalar_field(path: str) -> pa.Field:
    # the metadata rr.Scalars.columns gives its column (read back from an .rrd of send_columns)
    return pa.field(f"/{path}:Scalars:scalars", pa.list_(pa.float64()), metadata={
        b"rerun:entity_path": f"/{path}".encode(), b"rerun:kind": b"data", b"rerun:archetype": b"rerun.archetypes.Scalars",
        b"rerun:component": b"Scalars:scalars", b"rerun:component_type": b"rerun.components.Scalar"})


# rerun's types for them: fixed-size lists of non-null float32
_VEC3 = pa.list_(pa.field("item", pa.float32(), nullable=False), 3)
_QUAT = pa.list_(pa.field("item", pa.float32(), nullable=False), 4)


@functools.lru_cache(maxsize=4096)
def _transform_field(path: str, name: str, kind: str, value_type: pa.DataType) -> pa.Field:
    return pa.field(f"/{path}:Transform3D:{name}", pa.list_(value_type), metadata={
        b"rerun:entity_path": f"/{path}".encode(), b"rerun:kind": b"data", b"rerun:archetype": b"rerun.archetypes.Transform3D",
        b"rerun:component": f"Transform3D:{name}".encode(), b"rerun:component_type": f"rerun.components.{kind}".encode()})


@functools.lru_cache(maxsize=256)
def _transform_constants(path: str, rows: int, translation: tuple[float, ...], parent: str,
                         child: str) -> tuple[list[pa.Field], pa.Array, tuple[pa.Array, pa.Array, pa.Array]]:
    """The fields of a Transform3D block, its list offsets (one value a row) and its columns that are
    the same every row (translation, parent and child frame), for ``rows`` rows: made once, not each
    flush (a dozen Arrow arrays a transform cost more than the quaternions that change; the 3D view's
    blocks have the same few row counts)."""
    one = pa.array(np.arange(rows + 1, dtype=np.int32))
    t = pa.FixedSizeListArray.from_arrays(pa.array(np.tile(np.asarray(translation, dtype=np.float32), rows)),
                                          type=_VEC3)
    columns = tuple(pa.ListArray.from_arrays(one, v) for v in (t, pa.array([parent] * rows), pa.array([child] * rows)))
    fields = [_transform_field(path, name, kind, value_type) for name, kind, value_type in (
        ("translation", "Translation3D", _VEC3), ("quaternion", "RotationQuat", _QUAT),
        ("parent_frame", "TransformFrameId", pa.string()), ("child_frame", "TransformFrameId", pa.string()))]
    return fields, one, columns


class Block:
    """The scalars of many entities over the same cycles, sent as one Arrow record batch.

    One ``send_record_batch`` for the whole block (rerun splits it into one chunk per entity)
    instead of one ``send_columns`` per entity: the fixed cost of a call into rerun, about
    0.3 ms, is paid once per flush instead of once per entity (docs/telemetry.md).
    """

    def __init__(self, cycles: np.ndarray, period_s: float):
        self.cycles = np.asarray(cycles, dtype=np.int64)
        self.period_s = period_s
        self._fields: list[pa.Field] = []
        self._arrays: list[pa.Array] = []
        self._offsets: dict[int, pa.Array] = {}  # per width: the list offsets of this block's rows

    def __len__(self) -> int:
        return len(self.cycles)

    def scalars(self, path: str, values: np.ndarray) -> None:
        """``values`` (rows,) or (rows, width): the series of ``path``, one row per cycle."""
        v = np.ascontiguousarray(values, dtype=np.float64)
        rows = len(self.cycles)
        width = 1 if v.ndim == 1 else v.shape[1]
        if v.shape[0] != rows:
            raise ValueError(f"{path}: {v.shape[0]} rows for {rows} cycles")
        offsets = self._offsets.get(width)
        if offsets is None:
            offsets = self._offsets[width] = pa.array(np.arange(0, rows * width + 1, width, dtype=np.int32))
        self._fields.append(_scalar_field(path))
        self._arrays.append(pa.ListArray.from_arrays(offsets, pa.array(v.reshape(-1))))

    def transforms(self, path: str, translation: np.ndarray, quaternion: np.ndarray, parent: str, child: str) -> None:
        """A ``Transform3D`` per cycle: translation (3,) (m, the same every row), quaternions
        (rows, 4) (x, y, z, w), from frame ``parent`` to ``child`` (the columns rr.Transform3D.columns makes)."""
        rows = len(self.cycles)
        if quaternion.shape != (rows, 4):
            raise ValueError(f"{path}: quaternions {quaternion.shape} for {rows} cycles")
        fields, one, constants = _transform_constants(path, rows, tuple(float(x) for x in translation), parent, child)
        q = pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(quaternion, dtype=np.float32).reshape(-1)),
                                              type=_QUAT)
        self._fields.extend(fields)
        self._arrays.extend((constants[0], pa.ListArray.from_arrays(one, q), constants[1], constants[2]))

    def send(self, rec: rr.RecordingStream) -> None:
        if not self._arrays or not len(self.cycles):
            return
        index = [pa.array(self.cycles), pa.array(_nanos(self.cycles, self.period_s))]
        batch = pa.RecordBatch.from_arrays(index + self._arrays, schema=pa.schema(_INDEX_FIELDS + self._fields))
        rec.send_record_batch(batch)
        self._fields, self._arrays = [], []


def log_series_names(rec: rr.RecordingStream, law: str, joint_names: Sequence[str],
                     params: Sequence[str], *, bus: bool) -> None:
    """The names of each plot's series, once, static."""
    for j in joint_names:
        for leaf, names in ent.JOINT_SERIES.items():
            rec.log(ent.joint(law, j, leaf), rr.SeriesLines(names=list(names)), static=True)
    for p in params:
        rec.log(ent.adaptation(law, p), rr.SeriesLines(names=[f"{p} estimated", f"{p} true"]), static=True)
    if params:
        rec.log(ent.adaptation(law, "adapting"), rr.SeriesLines(names=["adapting (outside the dead zone)"]),
                static=True)
    if bus:
        for leaf, names in ent.BUS_SERIES.items():
            rec.log(ent.bus(law, leaf), rr.SeriesLines(names=list(names)), static=True)


def add_joints(block: Block, law: str, joint_names: Sequence[str], signals: Mapping[str, np.ndarray]) -> None:
    """Per joint the plots of :data:`entities.JOINT_SERIES` from ``signals`` (each (rows, n)); a
    signal missing from ``signals`` is sent as NaN (e.g. tau_d of a log replayed without a law)."""
    some = next(iter(signals.values()))
    nan = np.full(some.shape, np.nan)
    for j, name in enumerate(joint_names):
        for leaf, series in ent.JOINT_SERIES.items():
            values = np.stack([signals.get(s, nan)[:, j] for s in series], axis=1)
            block.scalars(ent.joint(law, name, leaf), values if values.shape[1] > 1 else values[:, 0])


def add_adaptation(block: Block, law: str, params: Sequence[str], p_hat: np.ndarray, p_true: np.ndarray | None,
                   adapting: np.ndarray | None) -> None:
    rows = len(p_hat)
    for i, p in enumerate(params):
        true = np.full(rows, np.nan if p_true is None else float(p_true[i]))
        block.scalars(ent.adaptation(law, p), np.stack([p_hat[:, i], true], axis=1))
    if adapting is not None:
        block.scalars(ent.adaptation(law, "adapting"), adapting.astype(np.float64))


_STATE_NAMES = {s: s.name.replace("_", " ").lower() for s in Cia402State}
_NMT_NAMES = {s: s.name.replace("_", "-").lower() for s in NmtState}


def cia402_name(word: int) -> str | None:
    """The CiA 402 state a statusword reports (None: stale, -1, or a word of no state)."""
    if word < 0:
        return None
    try:
        return _STATE_NAMES[state_from_statusword(int(word))]
    except ProtocolError:
        return f"statusword 0x{int(word):04X}"


def nmt_name(state: int) -> str:
    try:
        return _NMT_NAMES[NmtState(state)]
    except ValueError:
        return f"NMT 0x{state:02X}"


def send_drive_states(rec: rr.RecordingStream, law: str, node_ids: Sequence[int], cycles: np.ndarray,
                      period_s: float, statuswords: np.ndarray, last: dict[int, str | None]) -> None:
    """A :class:`rerun.StateChange` per drive where its CiA 402 state changed (``last``: the state
    each node was in before this block, updated)."""
    for j, node in enumerate(node_ids):
        words = statuswords[:, j]
        rows: list[int] = []
        names: list[str] = []
        prev = last.get(node)
        # row 0 and every row whose word differs from the row before; the state decides
        candidates = [0, *(np.flatnonzero(np.diff(words) != 0) + 1).tolist()]
        for r in candidates:
            name = cia402_name(int(words[r]))
            if name is None or name == prev:
                continue
            rows.append(r)
            names.append(name)
            prev = name
        last[node] = prev
        if rows:
            rec.send_columns(ent.drive(law, node, "cia402"), indexes=index_columns(cycles[rows], period_s),
                             columns=rr.StateChange.columns(state=names))


__all__ = ["Block", "index_columns", "log_series_names", "add_joints", "add_adaptation",
           "send_drive_states", "cia402_name", "nmt_name"]
