"""Replay of a recorded run: the candump log back to per-cycle measurements and commands.

The log is read with ``can.LogReader``; each SYNC the master sent (``T``) opens a cycle, the
TPDOs received after it are that cycle's measurements and the RPDOs the master sent after it
are that cycle's commands (computed from those measurements). Decoding goes through the same
:mod:`hilbridge.master.layout` functions as the live cycle, so a lockstep run replays exactly.

In realtime mode a TPDO that came after its deadline but before the next SYNC is in the log
after its SYNC, so the replay counts it for that cycle while the live sample had it as stale:
the replay shows what was on the bus, the live ``CycleSample.fresh`` what the controller got.
Frames before the first SYNC (bring-up) are skipped; a last cycle cut off by a failure is kept.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import can
import numpy as np

from hilbridge.protocol.constants import COB_SYNC
from hilbridge.signals import MEASUREMENT_FIELDS, DriveCommands, DriveMeasurements

from .layout import CycleLayout, decode_rpdos, decode_tpdos


@dataclass(frozen=True, slots=True)
class ReplayedCycle:
    """One SYNC of a recorded run.

    Attributes:
        cycle: SYNC number (0 = first SYNC in the log).
        timestamp_s: log timestamp of the SYNC (s, wall clock of the recording).
        measurements: decoded TPDOs (NaN where missing).
        fresh: bool per joint: all its TPDOs are in the log for this SYNC.
        commands: decoded RPDO torques (NaN where no RPDO followed this SYNC).
        controlword: per joint, -1 where no RPDO followed.
    """

    cycle: int
    timestamp_s: float
    measurements: DriveMeasurements
    fresh: np.ndarray
    commands: DriveCommands
    controlword: np.ndarray


@dataclass(frozen=True, slots=True)
class ReplayedRun:
    """The cycles of a log plus the frames that were not part of any cycle."""

    cycles: tuple[ReplayedCycle, ...]
    frames_total: int
    frames_before_first_sync: int

    def stacked(self) -> dict[str, np.ndarray]:
        """Arrays of shape (cycles, joints) per signal-table name, for plots and comparisons."""
        out: dict[str, np.ndarray] = {}
        if not self.cycles:
            return out
        for name in MEASUREMENT_FIELDS:  # the signals the layout carried (the others are None)
            if getattr(self.cycles[0].measurements, name) is not None:
                out[name] = np.array([getattr(c.measurements, name) for c in self.cycles])
        out["motor_torque_nm"] = np.array([c.commands.motor_torque_nm for c in self.cycles])
        out["controlword"] = np.array([c.controlword for c in self.cycles])
        return out


def has_directions(log_path: str | os.PathLike[str]) -> bool:
    """True when the log marks frames as sent (T) or received (R), as the master's recorder does;
    ``candump -L`` of a bus (a third party's view) has no direction, every frame reads as Rx."""
    for msg in can.LogReader(os.fspath(log_path)):
        if not msg.is_rx:
            return True
    return False


def replay(log_path: str | os.PathLike[str], layout: CycleLayout, *, directions: bool | None = None) -> ReplayedRun:
    """Rebuild the per-SYNC signals of a candump log written by the master, or of a plain
    ``candump -L`` capture of the bus.

    Args:
        directions: whether to trust the log's T/R markers (None: detect). Without them, a SYNC is
            any 0x080 frame of 0 or 1 bytes (longer ones are malformed and skipped), TPDOs and
            RPDOs are told apart by their COB-IDs.
    """
    if directions is None:
        directions = has_directions(log_path)
    cycles: list[ReplayedCycle] = []
    total = before = 0
    current: tuple[float, dict[int, bytes], dict[int, bytes]] | None = None

    def close_cycle() -> None:
        if current is None:
            return
        stamp, tpdos, rpdos = current
        dec = decode_tpdos(layout, tpdos)
        cmd = decode_rpdos(layout, rpdos)
        cycles.append(ReplayedCycle(len(cycles), stamp, dec.measurements, dec.fresh,
                                    DriveCommands(cmd.motor_torque_nm), cmd.controlword))

    for msg in can.LogReader(os.fspath(log_path)):
        total += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            continue
        cob, data = msg.arbitration_id, bytes(msg.data)
        sent = not msg.is_rx if directions else True
        received = msg.is_rx if directions else True
        if cob == COB_SYNC and sent and len(data) <= 1:
            close_cycle()
            current = (msg.timestamp, {}, {})
            continue
        if current is None:
            before += 1
            continue
        if received and cob in layout.tpdo_cobs:
            current[1].setdefault(cob, data)  # the first after the SYNC, as live
        elif sent and cob in layout.rpdo_cobs:
            current[2].setdefault(cob, data)  # later ones (shutdown quick stop) do not replace it
    close_cycle()
    return ReplayedRun(tuple(cycles), total, before)
