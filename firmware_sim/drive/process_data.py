"""The process-data side of a ``DriveNode``: RPDOs in, TPDOs out, the plant's sample per SYNC.

Split out of ``node.py`` to keep modules small; ``PdoMixin`` works on the node's own state
(``DriveNode`` inherits it), so the hot SYNC path stays plain attribute access with no
delegation hop. ``JointSample`` and ``layout_overrides`` live here because they are the PDO
contract with the host; ``node.py`` re-exports them.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import isfinite
from typing import TYPE_CHECKING

from hilbridge.errors import NonFiniteSignalError
from hilbridge.protocol import pdo, scaling
from hilbridge.protocol.constants import (
    OD_CONTROLWORD, OD_MOTOR_TORQUE_CMD, OD_RPDO_COMM, OD_RPDO_MAP, OD_STATUSWORD, OD_TARGET_TORQUE,
    OD_TPDO_COMM, OD_TPDO_MAP, PDO_COB_DISABLED, EmcyCode, ErrorRegister, FunctionCode,
)
from hilbridge.protocol.frames import Frame

from . import pdo_rules
from .objects import Value

if TYPE_CHECKING:  # the attributes PdoMixin expects of its node, for readers and checkers only
    from .node import NodeCounters
    from .objects import ObjectStore

_SAMPLED = tuple(((sig.index, 0), sig.name, sig.resolution, sig.raw_min, sig.raw_max) for sig in (
    scaling.LINK_POSITION, scaling.MOTOR_POSITION, scaling.JOINT_TORQUE, scaling.JOINT_TORQUE_RATE))
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1


def _counts(x: float) -> int:
    return max(_I32_MIN, min(_I32_MAX, round(x / scaling.POSITION_RAD_PER_COUNT)))


OD_POSITION_ACTUAL, OD_VELOCITY_ACTUAL, OD_ADDITIONAL_POSITION = 0x6064, 0x606C, 0x60E4
_SW, _POS_ACT, _ADD_POS, _VEL_ACT = (OD_STATUSWORD, 0), (OD_POSITION_ACTUAL, 0), (OD_ADDITIONAL_POSITION, 1), (OD_VELOCITY_ACTUAL, 0)


@dataclass(frozen=True, slots=True)
class JointSample:
    """One joint's sensed quantities at a SYNC instant (SI, link side)."""

    link_position_rad: float
    motor_position_rad: float
    joint_torque_nm: float
    joint_torque_rate_nm_per_s: float


def layout_overrides(cfg: pdo.NodePdos, n_pdos: int = pdo_rules.N_PDOS) -> dict[tuple[int, int], Value]:
    """Dictionary defaults that make a node power up with ``cfg`` (as if it had been stored)."""
    out: dict[tuple[int, int], Value] = {}
    for comm, mapi, cfgs in ((OD_TPDO_COMM, OD_TPDO_MAP, cfg.tpdos), (OD_RPDO_COMM, OD_RPDO_MAP, cfg.rpdos)):
        for k in range(n_pdos):
            if k < len(cfgs):
                p = cfgs[k]
                out[(comm + k, 1)] = p.cob_entry
                out[(comm + k, 2)] = p.transmission_type
                out[(mapi + k, 0)] = len(p.mapping.entries)
                for j in range(1, 9):
                    es = p.mapping.entries
                    out[(mapi + k, j)] = es[j - 1].to_raw() if j <= len(es) else 0
            else:
                base = (FunctionCode.RPDO1 if comm == OD_RPDO_COMM else FunctionCode.TPDO1) + 0x100 * k
                out[(comm + k, 1)] = PDO_COB_DISABLED | pdo.PDO_COB_NO_RTR | (base + cfg.node_id)
    return out


class PdoMixin:
    """RPDO reception and application, TPDO transmission, sample storage. Part of ``DriveNode``.

    Relies on the node for ``store``, ``counters``, ``period_s``, the PDO bookkeeping that
    ``_reset_comm_state`` and ``_power_on`` initialise, and the CiA 402 hooks
    (``_controlword_written``, ``_statusword``, ``_emcy``).
    """

    if TYPE_CHECKING:
        store: ObjectStore
        counters: NodeCounters
        period_s: float
        _out: list[Frame]
        _pdos: pdo_rules.CompiledPdos | None
        _pending_rpdo: dict[int, bytes]
        _rpdo_armed: bool
        _rpdo_missed: int
        _tpdo_sync_count: list[int]
        _torque_source: int
        _last_link_counts: int | None

    def _pdo_plan(self) -> pdo_rules.CompiledPdos:
        """The compiled PDO parameters, rebuilt after any write to 0x1400..0x1BFF."""
        c = self._pdos
        if c is None or c.version != self.store.pdo_version:
            c = self._pdos = pdo_rules.compile_pdos(self.store)
        return c

    def _rpdo_in(self, r: pdo_rules.RxPdo, frame: Frame) -> None:
        if len(frame.data) < r.byte_length:
            self.counters.rpdo_length_errors += 1
            self._emcy(EmcyCode.PDO_LENGTH, ErrorRegister.COMMUNICATION)
            return
        self.counters.rpdos_received += 1
        if r.transmission_type <= 240:
            self._pending_rpdo[r.k] = frame.data  # latest before the SYNC wins
        else:
            self._apply_rpdo(r.k, frame.data)
            self._rpdo_armed, self._rpdo_missed = True, 0

    def _apply_rpdo(self, k: int, data: bytes) -> None:
        r = self._pdo_plan().rx[k]
        if r is not None and len(data) >= r.byte_length:
            pairs = r.unpack(data)
        else:  # disabled or remapped since it came in: the mapping in force now, as it is
            mapping = pdo_rules.mapping_of(self.store, OD_RPDO_MAP + k)
            pairs = [((e.index, e.sub), v) for e, v in zip(mapping.objects, pdo.unpack(mapping, data))]
        cw_written = False
        st = self.store
        for (index, sub), v in pairs:
            st.set(index, sub, v)
            if index == OD_CONTROLWORD:
                cw_written = True
            elif index == OD_MOTOR_TORQUE_CMD or index == OD_TARGET_TORQUE:
                self._torque_source = index
        if cw_written:
            self._controlword_written()

    def _send_tpdos(self) -> None:
        values = self.store.values
        values[_SW] = self._statusword()
        counts = self._tpdo_sync_count
        for t in self._pdo_plan().tx:
            k = t.k
            counts[k] += 1
            if counts[k] < t.every:
                continue
            counts[k] = 0
            self._out.append(Frame(t.cob_id, t.pack(values)))
            self.counters.tpdos_sent += 1

    def _store_sample(self, s: JointSample) -> None:
        values = self.store.values
        for (key, name, resolution, lo, hi), value in zip(_SAMPLED, (
                s.link_position_rad, s.motor_position_rad, s.joint_torque_nm, s.joint_torque_rate_nm_per_s)):
            # scaling.to_raw, inlined: round to nearest, saturate with a count, NaN/inf raise
            if not isfinite(value):
                raise NonFiniteSignalError(name, value)
            r = round(value / resolution)
            if r > hi:
                r = hi
                self.counters.saturated += 1
            elif r < lo:
                r = lo
                self.counters.saturated += 1
            values[key] = r
        link = _counts(s.link_position_rad)
        values[_POS_ACT] = link
        values[_ADD_POS] = _counts(s.motor_position_rad)
        if self._last_link_counts is not None and self.period_s > 0:
            v = round((link - self._last_link_counts) / self.period_s)
            values[_VEL_ACT] = max(_I32_MIN, min(_I32_MAX, v))
        self._last_link_counts = link
