"""Blocks of rows as Arrow for rerun, shared by both sides of the bus (the core: the drive side may use it).

:class:`Block`: the scalars (and 3D transforms) of many entities over the same cycles as one
Arrow record batch, on the ``cycle`` and ``time`` timelines; :func:`index_columns` the same
timelines for ``rr.send_columns``. Imports rerun and pyarrow: import it before the cyclic phase
(the first ``import rerun`` holds the interpreter for a second or more on a loaded machine).
"""

from __future__ import annotations

import functools

import numpy as np
import pyarrow as pa
import rerun as rr

#: the timelines: the SYNC number (one row per control cycle) and the run's time (cycle x period, s)
CYCLE = "cycle"
TIME = "time"


def index_columns(cycles: np.ndarray, period_s: float) -> list[rr.TimeColumn]:
    """The ``cycle`` and ``time`` (cycle x period, s) timelines of a block, for ``send_columns``."""
    cycles = np.asarray(cycles, dtype=np.int64)
    return [rr.TimeColumn(CYCLE, sequence=cycles), rr.TimeColumn(TIME, duration=_nanos(cycles, period_s))]


def _nanos(cycles: np.ndarray, period_s: float) -> np.ndarray:
    return np.round(cycles * (period_s * 1e9)).astype("timedelta64[ns]")


_INDEX_FIELDS = [pa.field(CYCLE, pa.int64(), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"cycle"}),
                 pa.field(TIME, pa.duration("ns"), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"time"})]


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


__all__ = ["CYCLE", "TIME", "index_columns", "Block"]
