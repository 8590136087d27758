"""The CiA 402 side of a ``DriveNode``: state machine, torque, faults, EMCY and error history.

Split out of ``node.py`` to keep modules small; ``Cia402Mixin`` works on the node's own state
(``DriveNode`` inherits it) because the controlword, the torque and the fault reaction are
reached from SDO, RPDO, NMT and timeout paths alike and must see one state.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hilbridge.protocol import cia402, codec, scaling
from hilbridge.protocol.constants import (
    OD_ABORT_CONNECTION, OD_CONTROLWORD, OD_ERROR_HISTORY, OD_ERROR_REGISTER, OD_MAX_TORQUE,
    OD_MOTOR_TORQUE_CMD, OD_QUICK_STOP_OPTION, OD_RATED_TORQUE, OD_STATUSWORD, OD_TARGET_TORQUE,
    OD_TORQUE_ACTUAL, AbortConnectionOption, Cia402State, EmcyCode, ErrorRegister, NmtState,
    OperationMode, SdoAbort,
)

from .objects import Value

if TYPE_CHECKING:  # the attributes Cia402Mixin expects of its node, for readers and checkers only
    import logging

    from .node import NodeCounters
    from .objects import ObjectStore

OD_ERROR_CODE = 0x603F
S = Cia402State
_CW, _QSO, _RATED, _TARGET = (OD_CONTROLWORD, 0), (OD_QUICK_STOP_OPTION, 0), (OD_RATED_TORQUE, 0), (OD_TARGET_TORQUE, 0)
_MOTOR_CMD, _MAX_TQ, _TQ_ACT = (OD_MOTOR_TORQUE_CMD, 0), (OD_MAX_TORQUE, 0), (OD_TORQUE_ACTUAL, 0)
_STATUSWORDS: dict[tuple[Cia402State, bool], int] = {}  # cia402.statusword is pure: memoised
_SW = (OD_STATUSWORD, 0)


class Cia402Mixin:
    """CiA 402 state machine, applied torque, faults and EMCY. Part of ``DriveNode``.

    Relies on the node for ``node_id``, ``store``, ``counters``, ``log``, ``nmt_state``,
    ``_emit`` and the CiA 402 state that ``_power_on`` initialises.
    """

    if TYPE_CHECKING:
        node_id: int
        store: ObjectStore
        counters: NodeCounters
        log: logging.Logger
        nmt_state: NmtState
        state: Cia402State
        applied_torque_nm: float
        internal_limit: bool
        _prev_cw: int
        _fault_code: int | None
        _torque_source: int
        _qs_fresh: bool

    # ------------------------------------------------------------------ CiA 402
    def _check_mode(self, index: int, sub: int, value: Value) -> None:
        if value != OperationMode.CYCLIC_SYNC_TORQUE:
            raise self.store.abort(index, sub, SdoAbort.INVALID_VALUE)

    def _set_source(self, index: int) -> None:
        self._torque_source = index
        self._update_torque()

    def _controlword_written(self) -> None:
        self._step402()
        self._update_torque()

    def _step402(self, *, sync: bool = False) -> None:
        """Evaluate the state machine; automatic transitions 1 and 14 follow at once, and the
        quick stop (0x605A 1..4) ends at the next SYNC, after one period of zero torque."""
        values = self.store.values
        cw = int(values[_CW])
        qso = int(values[_QSO])
        for _ in range(4):
            old = self.state
            new, num = cia402.step(old, cw, fault=self._fault_code is not None and old not in (S.FAULT, S.FAULT_REACTION_ACTIVE),
                                   previous_controlword=self._prev_cw, quick_stop_option=qso,
                                   stopped=(sync and not self._qs_fresh) or old is not S.QUICK_STOP_ACTIVE)
            self._prev_cw = cw
            if num is None:
                break
            self.state = new
            self.log.debug("node %d: CiA 402 transition %d %s -> %s", self.node_id, num, old.name, new.name)
            if num == 15:
                self._fault_code = None
                self.store.set(OD_ERROR_REGISTER, 0, 0)
                self.store.set(OD_ERROR_CODE, 0, 0)
                self._emcy(EmcyCode.NO_ERROR, 0, record=False)
            if num == 11:
                self._qs_fresh = True  # the stop takes a period of its own
            if num not in (1, 13, 14) and not (num == 12 and sync):
                break
        values[_SW] = self._statusword()

    def _statusword(self) -> int:
        key = (self.state, self.internal_limit)
        sw = _STATUSWORDS.get(key)
        if sw is None:
            sw = _STATUSWORDS[key] = cia402.statusword(self.state, internal_limit=self.internal_limit)
        return sw

    def _update_torque(self) -> None:
        values = self.store.values
        rated_mnm = int(values[_RATED])
        if self._torque_source == OD_TARGET_TORQUE:
            target = scaling.permille_to_nm(int(values[_TARGET]), rated_mnm)
        else:
            target = scaling.MOTOR_TORQUE.decode(int(values[_MOTOR_CMD]))
        limit = scaling.permille_to_nm(int(values[_MAX_TQ]), rated_mnm)
        if self.state is not S.OPERATION_ENABLED:  # cia402.torque_allowed
            target = 0.0
        clamped = max(-limit, min(limit, target))
        self.internal_limit = clamped != target
        self.counters.torque_clamped += self.internal_limit
        self.applied_torque_nm = clamped
        values[_TQ_ACT] = scaling.nm_to_permille(clamped, rated_mnm).raw
        values[_SW] = self._statusword()

    # ------------------------------------------------------------------ faults and EMCY
    def _pending_fault(self, code: int) -> None:
        self._fault_code = code
        self.store.set(OD_ERROR_CODE, 0, code)
        self._emcy(code, ErrorRegister.GENERIC | ErrorRegister.DEVICE_PROFILE)
        self._step402()
        self._update_torque()

    def _comm_error(self, code: int, why: str) -> None:
        """Loss of the master or of its RPDOs: EMCY, then the 0x6007 reaction."""
        self.log.warning("node %d: %s", self.node_id, why)
        option = int(self.store.get(OD_ABORT_CONNECTION))
        if option == AbortConnectionOption.FAULT:
            self._pending_fault(code)
            return
        self._emcy(code, ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION)
        self._connection_lost(option)

    def _connection_lost(self, option: int | None = None) -> None:
        option = int(self.store.get(OD_ABORT_CONNECTION)) if option is None else option
        cw = None
        if option == AbortConnectionOption.DISABLE_VOLTAGE:
            cw = cia402.Command.DISABLE_VOLTAGE
        elif option == AbortConnectionOption.QUICK_STOP:
            cw = cia402.Command.QUICK_STOP
        elif option == AbortConnectionOption.FAULT:
            self._pending_fault(EmcyCode.HEARTBEAT_LOST)
            return
        if cw is not None:
            self.store.set(OD_CONTROLWORD, 0, int(cw))
            self._controlword_written()

    def _emcy(self, code: int, register_bits: int, *, record: bool = True) -> None:
        reg = 0 if not record else int(self.store.get(OD_ERROR_REGISTER)) | register_bits | ErrorRegister.GENERIC
        self.store.set(OD_ERROR_REGISTER, 0, reg)
        if record:
            self._push_history(code)
        if self.nmt_state in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            self._emit(codec.encode_emcy(self.node_id, code, reg))
            self.counters.emcy_sent += 1

    def _push_history(self, code: int) -> None:
        st = self.store
        depth = max(k for i, k in st.dictionary.objects if i == OD_ERROR_HISTORY)
        for k in range(depth, 1, -1):
            st.set(OD_ERROR_HISTORY, k, st.get(OD_ERROR_HISTORY, k - 1))
        st.set(OD_ERROR_HISTORY, 1, code)
        st.set(OD_ERROR_HISTORY, 0, min(depth, int(st.get(OD_ERROR_HISTORY, 0)) + 1))

    def _check_history(self, index: int, sub: int, value: Value) -> None:
        if sub == 0 and value != 0:
            raise self.store.abort(index, sub, SdoAbort.INVALID_VALUE)

    def _clear_history(self) -> None:
        for i, k in self.store.dictionary.objects:
            if i == OD_ERROR_HISTORY and k:
                self.store.set(i, k, 0)
