"""One emulated joint drive: CiA 301 (NMT, heartbeat, SDO, PDO, EMCY) and CiA 402 (state
machine, cyclic synchronous torque). A plain state machine: frames and time in, frames out.

The node never touches a bus or a clock; ``DriveHost`` feeds it. Times are seconds of any
monotonic clock. The plant's quantities come in per SYNC as a ``JointSample`` and the motor
torque to apply over the next period goes out as ``applied_torque_nm``.

Order at SYNC (the contract's lockstep order): the host samples the plant; ``on_sync``
stores the sample, applies the RPDO data received since the previous SYNC (controlword first,
so the statusword sent is the one after it), checks the RPDO timeout, sends the TPDOs due, and
leaves the torque for the period in ``applied_torque_nm``.

The node's behaviour is split over three modules so that each stays small: this one holds the
entry points, NMT, SDO and heartbeat handling (the communication state); ``process_data`` the
PDOs and the sample (``PdoMixin``); ``cia402_axis`` the state machine, torque, faults and EMCY
(``Cia402Mixin``). ``DriveNode`` inherits both mixins, so all three share one object's state.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from hilbridge.errors import ProtocolError
from hilbridge.protocol import codec
from hilbridge.protocol.constants import (
    OD_CONSUMER_HEARTBEAT, OD_CONTROLWORD, OD_ERROR_HISTORY, OD_MODES_DISPLAY, OD_MODES_OF_OPERATION,
    OD_MOTOR_TORQUE_CMD, OD_PRODUCER_HEARTBEAT, OD_RPDO_MAX_MISSED, OD_TARGET_TORQUE, EmcyCode,
    FunctionCode, NmtCommand, NmtState,
)
from hilbridge.protocol.frames import Frame

from . import pdo_rules
from .cia402_axis import S, Cia402Mixin
from .objects import ObjectStore, Value, cached_dictionary
from .process_data import JointSample, PdoMixin
from .sdo_server import SdoServer

# Re-exported: these lived in node.py before the split, and importers still find them here.
from .cia402_axis import OD_ERROR_CODE as OD_ERROR_CODE
from .process_data import OD_ADDITIONAL_POSITION as OD_ADDITIONAL_POSITION
from .process_data import OD_POSITION_ACTUAL as OD_POSITION_ACTUAL
from .process_data import OD_VELOCITY_ACTUAL as OD_VELOCITY_ACTUAL
from .process_data import layout_overrides as layout_overrides

OD_FAULT_INJECTION = 0x2011


@dataclass(slots=True)
class NodeCounters:
    """What happened on this node (for the host's report and for tests)."""

    syncs: int = 0
    tpdos_sent: int = 0
    rpdos_received: int = 0
    rpdo_length_errors: int = 0
    rpdo_timeouts: int = 0
    heartbeat_timeouts: int = 0
    sdo_requests: int = 0
    sdo_aborts: int = 0
    emcy_sent: int = 0
    malformed: int = 0
    saturated: int = 0
    torque_clamped: int = 0


class DriveNode(PdoMixin, Cia402Mixin):
    """The behaviour of one drive. Feed it with ``boot``, ``handle``, ``on_sync`` and ``tick``."""

    def __init__(self, node_id: int, *, od_path: str | Path | None = None,
                 overrides: Mapping[tuple[int, int], Value] | None = None,
                 period_s: float = 1e-3, log: logging.Logger | None = None):
        self.node_id = node_id
        self.period_s = period_s
        self.log = log or logging.getLogger(f"firmware_sim.drive.node{node_id}")
        self.store = ObjectStore(node_id, cached_dictionary(node_id, str(od_path) if od_path else None), overrides)
        self.sdo = SdoServer(node_id, self.store)
        self.counters = NodeCounters()
        pdo_rules.install(self.store)
        st = self.store
        st.validators[OD_MODES_OF_OPERATION] = self._check_mode
        st.validators[OD_ERROR_HISTORY] = self._check_history
        st.after_write[OD_ERROR_HISTORY] = lambda i, s, v: self._clear_history()
        st.after_write[OD_CONTROLWORD] = lambda i, s, v: self._controlword_written()
        st.after_write[OD_MODES_OF_OPERATION] = lambda i, s, v: st.set(OD_MODES_DISPLAY, 0, v)
        st.after_write[OD_MOTOR_TORQUE_CMD] = lambda i, s, v: self._set_source(OD_MOTOR_TORQUE_CMD)
        st.after_write[OD_TARGET_TORQUE] = lambda i, s, v: self._set_source(OD_TARGET_TORQUE)
        st.after_write[OD_CONSUMER_HEARTBEAT] = lambda i, s, v: self._reset_consumer()
        st.after_write[OD_PRODUCER_HEARTBEAT] = lambda i, s, v: setattr(self, "_hb_next_s", None)
        st.after_write[OD_FAULT_INJECTION] = lambda i, s, v: self._pending_fault(int(v))
        self.nmt_state = NmtState.BOOTUP
        self._out: list[Frame] = []
        self._pdos: pdo_rules.CompiledPdos | None = None  # rebuilt when store.pdo_version moves
        self._power_on()

    # ------------------------------------------------------------------ state
    def _power_on(self) -> None:
        self.state = S.NOT_READY_TO_SWITCH_ON
        self._prev_cw = 0
        self._fault_code: int | None = None
        self._torque_source = OD_MOTOR_TORQUE_CMD
        self.applied_torque_nm = 0.0
        self.internal_limit = False
        self._last_link_counts: int | None = None
        self._qs_fresh = False
        self._reset_comm_state()
        self._step402()  # transition 1: self-test is instantaneous

    def _reset_comm_state(self) -> None:
        self.nmt_state = NmtState.BOOTUP
        self.sdo.reset()
        self._pending_rpdo: dict[int, bytes] = {}
        self._rpdo_missed = 0
        self._rpdo_armed = False
        self._tpdo_sync_count = [0] * pdo_rules.N_PDOS
        self._hb_next_s: float | None = None
        self._reset_consumer()

    def _reset_consumer(self) -> None:
        self._consumer_last_s: float | None = None  # armed by the first heartbeat heard

    def _emit(self, frame: Frame) -> None:
        self._out.append(frame)

    def _take(self) -> list[Frame]:
        out, self._out = self._out, []
        return out

    # ------------------------------------------------------------------ entry points
    def boot(self, now_s: float) -> list[Frame]:
        """Initialisation done: send the boot-up message and enter pre-operational."""
        self._boot()
        return self._take()

    def _boot(self) -> None:
        self._emit(codec.encode_heartbeat(self.node_id, NmtState.BOOTUP))
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self._hb_next_s = None

    def handle(self, frame: Frame, now_s: float) -> list[Frame]:
        """React to one received frame (anything but SYNC, which goes to ``on_sync``)."""
        try:
            self._handle(frame, now_s)
        except ProtocolError as err:
            self.counters.malformed += 1
            self.log.warning("node %d: malformed frame %s: %s", self.node_id, frame, err)
        return self._take()

    def tick(self, now_s: float) -> list[Frame]:
        """Time-driven work: heartbeat producer, heartbeat consumer, SDO timeout."""
        if self.nmt_state is not NmtState.BOOTUP:
            period_ms = int(self.store.get(OD_PRODUCER_HEARTBEAT))
            if period_ms:
                if self._hb_next_s is None or now_s >= self._hb_next_s:
                    self._emit(codec.encode_heartbeat(self.node_id, self.nmt_state))
                    self._hb_next_s = now_s + period_ms / 1000 if self._hb_next_s is None \
                        else max(self._hb_next_s + period_ms / 1000, now_s)
            entry = int(self.store.get(OD_CONSUMER_HEARTBEAT, 1))
            if entry & 0xFFFF and self._consumer_last_s is not None and now_s - self._consumer_last_s > (entry & 0xFFFF) / 1000:
                self._consumer_last_s = None
                self.counters.heartbeat_timeouts += 1
                self._comm_error(EmcyCode.HEARTBEAT_LOST, f"master heartbeat lost (node {(entry >> 16) & 0x7F})")
        frame = self.sdo.tick(now_s)
        if frame is not None:
            self._emit(frame)
        return self._take()

    def on_sync(self, sample: JointSample | None, now_s: float) -> list[Frame]:
        """A SYNC: store the sample, apply RPDOs, check the RPDO timeout, send due TPDOs."""
        self.counters.syncs += 1
        if sample is not None:
            self._store_sample(sample)
        if self.nmt_state is NmtState.OPERATIONAL:
            applied = False
            for k, data in sorted(self._pending_rpdo.items()):
                self._apply_rpdo(k, data)
                applied = True
            self._pending_rpdo.clear()
            if applied:
                self._rpdo_armed, self._rpdo_missed = True, 0
            elif self._rpdo_armed:
                self._rpdo_missed += 1
                allowed = int(self.store.get(OD_RPDO_MAX_MISSED))
                if allowed and self._rpdo_missed > allowed:
                    self._rpdo_armed = False
                    self.counters.rpdo_timeouts += 1
                    self._comm_error(EmcyCode.RPDO_TIMEOUT, f"no RPDO for {self._rpdo_missed} SYNC cycles")
        self._step402(sync=True)
        self._update_torque()
        if self.nmt_state is NmtState.OPERATIONAL:
            self._send_tpdos()
        self._qs_fresh = False
        return self._take()

    def inject_fault(self, code: int = EmcyCode.GENERIC) -> list[Frame]:
        """Fault injection (also reachable by SDO write of 0x2011): a drive fault with ``code``."""
        self._pending_fault(code)
        return self._take()

    def listens_to(self, cob_id: int) -> bool:
        """Whether a frame with this COB-ID concerns this node (NMT, its SDO, heartbeats, its RPDOs)."""
        if cob_id == 0x000 or cob_id == 0x600 + self.node_id or (cob_id & 0x780 == 0x700 and cob_id != 0x700):
            return True
        return cob_id in self._pdo_plan().rx_by_cob

    # ------------------------------------------------------------------ frame dispatch
    def _handle(self, frame: Frame, now_s: float) -> None:
        cob, n = frame.cob_id, self.node_id
        if cob == 0x000:
            command, target = codec.decode_nmt(frame)
            if target in (0, n):
                self._nmt(command, now_s)
            return
        if self.nmt_state is NmtState.STOPPED:
            if cob & 0x780 == FunctionCode.HEARTBEAT:
                self._heartbeat_in(frame, now_s)
            return
        if cob == FunctionCode.SDO_RX + n:
            self.counters.sdo_requests += 1
            before = self.sdo.aborts_sent
            response = self.sdo.handle_frame(frame, now_s)
            self.counters.sdo_aborts += self.sdo.aborts_sent - before
            if response is not None:
                self._emit(response)
            return
        if cob & 0x780 == FunctionCode.HEARTBEAT and cob != 0x700:
            self._heartbeat_in(frame, now_s)
            return
        if self.nmt_state is NmtState.OPERATIONAL:
            r = self._pdo_plan().rx_by_cob.get(cob)
            if r is not None:
                self._rpdo_in(r, frame)

    def _heartbeat_in(self, frame: Frame, now_s: float) -> None:
        node, state = codec.decode_heartbeat(frame)
        entry = int(self.store.get(OD_CONSUMER_HEARTBEAT, 1))
        if entry & 0xFFFF and (entry >> 16) & 0x7F == node and state is not NmtState.BOOTUP:
            self._consumer_last_s = now_s

    def _nmt(self, command: NmtCommand, now_s: float) -> None:
        if command is NmtCommand.START:
            self.nmt_state = NmtState.OPERATIONAL
            self._rpdo_armed, self._rpdo_missed = False, 0
        elif command is NmtCommand.STOP:
            self._leave_operational()
            self.nmt_state = NmtState.STOPPED
            self._connection_lost()  # a stopped node can no longer be commanded
        elif command is NmtCommand.PRE_OPERATIONAL:
            self._leave_operational()
            self.nmt_state = NmtState.PRE_OPERATIONAL
        elif command is NmtCommand.RESET_NODE:
            self.store.restore()
            self._power_on()
            self._boot()
        else:  # reset communication: only the communication area 0x1000..0x1FFF
            self.store.restore(lambda index: 0x1000 <= index <= 0x1FFF)
            self._reset_comm_state()
            self._boot()

    def _leave_operational(self) -> None:
        # PDOs stop: a torque commanded by the last RPDO must not stay applied
        self._pending_rpdo.clear()
        if self._torque_source == OD_MOTOR_TORQUE_CMD:
            self.store.set(OD_MOTOR_TORQUE_CMD, 0, 0)
        self.store.set(OD_TARGET_TORQUE, 0, 0)
        self._update_torque()
