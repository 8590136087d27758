"""The CiA 402 axis of one drive: the power drive state machine, cyclic synchronous torque,
quick stop, the fault reaction and the reaction to a lost connection (CiA 402-2).

* State machine: ``hilbridge.protocol.cia402.step`` (the transitions are listed there), driven by
  the controlword 0x6040 (SDO or RPDO); the statusword 0x6041 is rewritten after every change.
  Transitions 1 (self-test) and 14 (fault reaction done) follow at once, and so does 4 after 3
  when the controlword is 'switch on + enable operation' (0x0F in Ready to switch on).
* Quick stop (transition 11): the axis stays in Quick stop active with zero torque for one SYNC
  period of its own, then with 0x605A quick stop option code 0..4 goes to Switch on disabled at
  the next SYNC (transition 12); with 5..8 it stays until the master enables again (16).
* Torque (mode 0x6060 = 10, cyclic synchronous torque, the only mode): the source is the last of
  0x2000 motor torque command (raw, ``scaling.MOTOR_TORQUE``) or 0x6071 target torque (per mille
  of 0x6076 rated torque, mN m) written. The command is taken at SYNC (a cyclic synchronous mode:
  written by RPDO or SDO, it acts from the next SYNC on); it is clamped to +-0x6072 max torque
  (per mille of rated) with statusword bit 11 'internal limit active', and 0 N m unless Operation
  enabled. A change of 0x6072, 0x6076 or of the state acts at once (a lower limit, a disable never
  wait for a SYNC), so that 0x6077 torque actual value (per mille of rated) is the torque applied
  at every instant. Statusword bit 12 'drive follows the command value' is set in Operation
  enabled. Units: N m on the node's side.
* Faults: a fault (``fault``) records 0x603F error code and signals EMCY with the generic and
  device-profile register bits; the fault reset (transition 15) clears 0x603F and the EMCY
  producer's register. A fault's register bits follow its code (0x81xx communication, 0x2xxx
  current, 0x3xxx voltage, 0x4xxx temperature, else device profile). A lost connection
  (heartbeat, RPDO timeout, SYNC loss; and NMT stop or reset communication while the drive is
  enabled) reacts as 0x6007 abort connection option code says: 0 nothing, 1 fault, 2 disable
  voltage, 3 quick stop.
"""

from __future__ import annotations

import logging

from hilbridge.protocol import cia402, scaling
from hilbridge.protocol.constants import (
    OD_ABORT_CONNECTION, OD_CONTROLWORD, OD_MAX_TORQUE, OD_MODES_DISPLAY, OD_MODES_OF_OPERATION, OD_MOTOR_TORQUE_CMD,
    OD_QUICK_STOP_OPTION, OD_RATED_TORQUE, OD_STATUSWORD, OD_TARGET_TORQUE, OD_TORQUE_ACTUAL, AbortConnectionOption,
    Cia402State, EmcyCode, ErrorRegister, OperationMode, SdoAbort,
)

from .counters import NodeCounters
from .emcy import EmcySignal
from .objects import ObjectStore, Value

OD_ERROR_CODE = 0x603F
S = Cia402State
_CW, _QSO, _RATED, _TARGET = (OD_CONTROLWORD, 0), (OD_QUICK_STOP_OPTION, 0), (OD_RATED_TORQUE, 0), (OD_TARGET_TORQUE, 0)
_MOTOR_CMD, _MAX_TQ, _TQ_ACT = (OD_MOTOR_TORQUE_CMD, 0), (OD_MAX_TORQUE, 0), (OD_TORQUE_ACTUAL, 0)
_SW, _MODE = (OD_STATUSWORD, 0), (OD_MODES_DISPLAY, 0)
_motor_torque_nm = scaling.MOTOR_TORQUE.decode  # 0x2000 raw -> N m (bound once: every SYNC)
_STATUSWORDS: dict[tuple[Cia402State, bool, bool], int] = {}  # cia402.statusword is pure: memoised


def register_bits_of(code: int) -> int:
    """The error register bits (0x1001) of an error code (CiA 301 table of EMCY codes)."""
    bits = ErrorRegister.GENERIC
    group = code >> 12
    if code & 0xFF00 == 0x8100 or code & 0xFF00 == 0x8200:
        return bits | ErrorRegister.COMMUNICATION
    if group == 0x2:
        return bits | ErrorRegister.CURRENT
    if group == 0x3:
        return bits | ErrorRegister.VOLTAGE
    if group == 0x4:
        return bits | ErrorRegister.TEMPERATURE
    return bits | ErrorRegister.DEVICE_PROFILE


class Cia402Axis:
    """State machine, applied torque and fault reaction of node ``node_id`` (see the module docstring).

    Args:
        node_id: the CANopen node id (for the log).
        store: the node's object dictionary; the axis registers the write hooks of 0x6040,
            0x6060, 0x2000 and 0x6071 on it.
        emcy: the node's EMCY producer (faults, lost connection, fault reset).
        counters: the node's counters (``torque_clamped``: SYNC periods whose torque 0x6072 limited).
        log: where transitions (debug) and lost connections (warning) are logged.

    ``state``, ``applied_torque_nm`` (N m, over the present period) and ``internal_limit`` are
    read by the node's owner; the rest of the state is the axis's own.
    """

    def __init__(self, node_id: int, store: ObjectStore, emcy: EmcySignal, counters: NodeCounters,
                 log: logging.Logger):
        self.node_id = node_id
        self._store = store
        self._emcy = emcy
        self._counters = counters
        self._log = log
        store.validators[OD_MODES_OF_OPERATION] = self._check_mode
        store.after_write[OD_MODES_OF_OPERATION] = lambda i, s, v: store.set(OD_MODES_DISPLAY, 0, v)
        store.after_write[OD_CONTROLWORD] = lambda i, s, v: self.controlword_written()
        store.after_write[OD_MOTOR_TORQUE_CMD] = lambda i, s, v: self.torque_command_written(OD_MOTOR_TORQUE_CMD)
        store.after_write[OD_TARGET_TORQUE] = lambda i, s, v: self.torque_command_written(OD_TARGET_TORQUE)
        store.after_write[OD_MAX_TORQUE] = lambda i, s, v: self._update_torque()
        store.after_write[OD_RATED_TORQUE] = lambda i, s, v: self._update_torque()
        self.state = S.NOT_READY_TO_SWITCH_ON
        self.applied_torque_nm = 0.0
        self.internal_limit = False
        self._prev_cw = 0  # the controlword at the previous evaluation (edges: fault reset)
        self._fault_code: int | None = None  # a fault not yet reset
        # a drive without the manufacturer's 0x2000 (the generic CiA 402 EDS) takes 0x6071 only
        self._default_source = OD_MOTOR_TORQUE_CMD if _MOTOR_CMD in store.values else OD_TARGET_TORQUE
        self._torque_source = self._default_source
        self._command_nm = 0.0  # the torque command taken at the last SYNC (N m, before the clamp)
        self._qs_fresh = False  # quick stop began in this SYNC period
        self.power_on()

    def power_on(self) -> None:
        """Power on (and NMT reset node): Not ready to switch on, then at once Switch on disabled."""
        self.state = S.NOT_READY_TO_SWITCH_ON
        self._prev_cw = 0
        self._fault_code = None
        self._torque_source = self._default_source
        self._command_nm = 0.0
        self.applied_torque_nm = 0.0
        self.internal_limit = False
        self._qs_fresh = False
        self._step()  # transition 1: self-test is instantaneous

    # ------------------------------------------------------------------ inputs
    def controlword_written(self) -> None:
        """0x6040 was written (SDO or RPDO): evaluate the state machine, update the torque."""
        if self._steady():
            return  # the same 'enable operation' again: no transition, the same torque
        self._step()
        self._update_torque()

    def torque_command_written(self, index: int) -> None:
        """0x2000 or 0x6071 was written (RPDO or SDO): the source, taken at the next SYNC."""
        self._torque_source = index

    def on_sync(self) -> None:
        """SYNC, after the RPDO data: a quick stop one period old ends; the torque for the next
        period is set. Ends the SYNC period (see the quick stop in the module docstring)."""
        if not self._steady():
            self._step(sync=True)
        self._update_torque(take_command=True)
        self._counters.torque_clamped += self.internal_limit
        self._qs_fresh = False

    def drop_commands(self) -> None:
        """The PDOs stopped (NMT left operational): zero the torque commands they carried."""
        st = self._store
        if self._torque_source == OD_MOTOR_TORQUE_CMD:
            st.set(OD_MOTOR_TORQUE_CMD, 0, 0)
        st.set(OD_TARGET_TORQUE, 0, 0)
        self._command_nm = 0.0
        self._update_torque()

    # ------------------------------------------------------------------ faults
    def fault(self, code: int) -> None:
        """A drive fault with EMCY ``code``: 0x603F, EMCY, fault reaction (transitions 13, 14)."""
        self._fault_code = code
        self._store.set(OD_ERROR_CODE, 0, code)
        self._emcy.signal(code, register_bits_of(code))
        self._step()
        self._update_torque()

    def comm_error(self, code: int, why: str) -> None:
        """Loss of the master or of its RPDOs (EMCY ``code``): EMCY, then the 0x6007 reaction."""
        self._log.warning("node %d: %s", self.node_id, why)
        option = int(self._store.get(OD_ABORT_CONNECTION))
        if option == AbortConnectionOption.FAULT:
            self.fault(code)
            return
        self._emcy.signal(code, ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION)
        self.connection_lost(option)

    def nmt_left(self) -> None:
        """NMT stop or reset communication: the drive is no longer commanded. Enabled, it reacts as
        0x6007 says (fault code 0x8100 communication); disabled, nothing is to be stopped."""
        if self.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
            self.connection_lost(code=EmcyCode.COMMUNICATION)

    def connection_lost(self, option: int | None = None, *, code: int = EmcyCode.HEARTBEAT_LOST) -> None:
        """The 0x6007 reaction (``option``, default the value in the dictionary), without EMCY
        unless it is a fault (with ``code``)."""
        option = int(self._store.get(OD_ABORT_CONNECTION)) if option is None else option
        if option == AbortConnectionOption.FAULT:
            self.fault(code)
            return
        if option == AbortConnectionOption.DISABLE_VOLTAGE:
            cw = cia402.Command.DISABLE_VOLTAGE
        elif option == AbortConnectionOption.QUICK_STOP:
            cw = cia402.Command.QUICK_STOP
        else:
            return
        self._store.set(OD_CONTROLWORD, 0, int(cw))
        self.controlword_written()

    # ------------------------------------------------------------------ internals
    def _check_mode(self, index: int, sub: int, value: Value) -> None:
        if value != OperationMode.CYCLIC_SYNC_TORQUE:
            raise self._store.abort(index, sub, SdoAbort.INVALID_VALUE)

    def _steady(self) -> bool:
        """Operation enabled, no fault pending, and the controlword the one evaluated last: an
        evaluation would change nothing (no transition of ``cia402.step`` starts from Operation
        enabled without a new command or a fault; the edge of bit 7 needs a changed word). The
        drive's cyclic case, every RPDO and every SYNC: it skips the evaluation."""
        return (self.state is S.OPERATION_ENABLED and self._fault_code is None
                and self._store.values[_CW] == self._prev_cw)

    def _step(self, *, sync: bool = False) -> None:
        """Evaluate the state machine; automatic transitions 1 and 14 follow at once, and the
        quick stop (0x605A 1..4) ends at the next SYNC, after one period of zero torque."""
        values = self._store.values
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
            self._log.debug("node %d: CiA 402 transition %d %s -> %s", self.node_id, num, old.name, new.name)
            if num == 15:
                self._fault_code = None
                self._store.set(OD_ERROR_CODE, 0, 0)
                self._emcy.clear()
            if num == 11:
                self._qs_fresh = True  # the stop takes a period of its own
            if num == 3 and cia402.decode_command(cw) is cia402.Command.ENABLE_OPERATION:
                continue  # 'switch on + enable operation': transition 4 follows at once
            if num not in (1, 13, 14) and not (num == 12 and sync):
                break
        values[_SW] = self.statusword()

    def statusword(self) -> int:
        """0x6041 for the present state, internal-limit bit and (Operation enabled in cyclic
        synchronous torque) bit 12."""
        follows = self.state is S.OPERATION_ENABLED and self._store.values[_MODE] == OperationMode.CYCLIC_SYNC_TORQUE
        key = (self.state, self.internal_limit, follows)
        sw = _STATUSWORDS.get(key)
        if sw is None:
            sw = _STATUSWORDS[key] = cia402.statusword(self.state, internal_limit=self.internal_limit,
                                                       follows_command=follows)
        return sw

    @property
    def commanded_torque_nm(self) -> float:
        """The torque command taken at the last SYNC (N m, motor torque at the link side, from
        0x2000 or 0x6071), before the state gate (zero torque outside Operation enabled) and the
        0x6072 limit: what ``applied_torque_nm`` is made from. Read-only (the drive side's telemetry)."""
        return self._command_nm

    def _update_torque(self, *, take_command: bool = False) -> None:
        """The applied torque and 0x6077 from the command taken at the last SYNC (``take_command``:
        this is the SYNC, take the command objects now), the limit and the state as they are."""
        values = self._store.values
        rated_mnm = int(values[_RATED])
        if take_command:
            if self._torque_source == OD_TARGET_TORQUE:
                self._command_nm = scaling.permille_to_nm(int(values[_TARGET]), rated_mnm)
            else:
                self._command_nm = _motor_torque_nm(int(values[_MOTOR_CMD]))
        target = self._command_nm if self.state is S.OPERATION_ENABLED else 0.0  # cia402.torque_allowed
        limit = scaling.permille_to_nm(int(values[_MAX_TQ]), rated_mnm)
        clamped = -limit if target < -limit else limit if target > limit else target
        self.internal_limit = clamped != target
        self.applied_torque_nm = clamped
        values[_TQ_ACT] = scaling.nm_to_permille(clamped, rated_mnm).raw
        values[_SW] = self.statusword()
