"""Blocks of rows -> rerun: the same entity layout for a live run and for a log replayed.

A :class:`Block` holds the scalars of one block of consecutive cycles of one law, every entity,
and sends them as one Arrow record batch (buffered sending is what makes telemetry cheap: one
``rr.log`` per signal per cycle costs hundreds of µs a cycle, see docs/telemetry.md). Rows of
NaN (a stale cycle) are sent as NaN: the plot shows a gap. The drive states are sent where they
change, as :class:`rerun.StateChange`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import rerun as rr

from hilbridge.protocol.cia402 import state_from_statusword
from hilbridge.errors import ProtocolError
from hilbridge.rerunarrow import Block, index_columns
from hilbridge.rerunio import nmt_name, state_name

from . import entities as ent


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


def add_joints(block: Block, law: str, joint_names: Sequence[str], signals: Mapping[str, np.ndarray], *,
               between: Callable[[], None] | None = None) -> None:
    """Per joint the plots of :data:`entities.JOINT_SERIES` from ``signals`` (each (rows, n)); a
    signal missing from ``signals`` is sent as NaN (e.g. tau_d of a log replayed without a law).
    ``between``: called after each joint (the live telemetry lets go of the interpreter lock there)."""
    some = next(iter(signals.values()))
    nan = np.full(some.shape, np.nan)
    for j, name in enumerate(joint_names):
        for leaf, series in ent.JOINT_SERIES.items():
            values = np.stack([signals.get(s, nan)[:, j] for s in series], axis=1)
            block.scalars(ent.joint(law, name, leaf), values if values.shape[1] > 1 else values[:, 0])
        if between is not None:
            between()


def add_adaptation(block: Block, law: str, params: Sequence[str], p_hat: np.ndarray, p_true: np.ndarray | None,
                   adapting: np.ndarray | None) -> None:
    rows = len(p_hat)
    for i, p in enumerate(params):
        true = np.full(rows, np.nan if p_true is None else float(p_true[i]))
        block.scalars(ent.adaptation(law, p), np.stack([p_hat[:, i], true], axis=1))
    if adapting is not None:
        block.scalars(ent.adaptation(law, "adapting"), adapting.astype(np.float64))


def cia402_name(word: int) -> str | None:
    """The CiA 402 state a statusword reports (None: stale, -1, or a word of no state)."""
    if word < 0:
        return None
    try:
        return state_name(state_from_statusword(int(word)))
    except ProtocolError:
        return f"statusword 0x{int(word):04X}"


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
