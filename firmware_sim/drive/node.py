"""One emulated joint drive: CiA 301 (NMT, heartbeat, SDO, PDO, EMCY) and CiA 402 (state
machine, cyclic synchronous torque). A plain state machine: frames and time in, frames out.

The node never touches a bus or a clock; ``DriveHost`` feeds it. Times are seconds of any
monotonic clock. The plant's quantities come in per SYNC as a ``JointSample`` and the motor
torque to apply over the next period goes out as ``applied_torque_nm``.

Order at SYNC (the contract's lockstep order): the host samples the plant; ``on_sync``
stores the sample, applies the RPDO data received since the previous SYNC (controlword first,
so the statusword sent is the one after it), checks the RPDO timeout, sends the TPDOs due, and
leaves the torque for the period in ``applied_torque_nm``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from math import isfinite
from dataclasses import dataclass
from pathlib import Path

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol import cia402, codec, pdo, scaling
from hilbridge.protocol.constants import (
    OD_ABORT_CONNECTION, OD_CONSUMER_HEARTBEAT, OD_CONTROLWORD, OD_ERROR_HISTORY, OD_ERROR_REGISTER,
    OD_MAX_TORQUE, OD_MODES_DISPLAY, OD_MODES_OF_OPERATION, OD_MOTOR_TORQUE_CMD, OD_PRODUCER_HEARTBEAT,
    OD_QUICK_STOP_OPTION, OD_RATED_TORQUE, OD_RPDO_COMM, OD_RPDO_MAP, OD_RPDO_MAX_MISSED, OD_STATUSWORD,
    OD_TARGET_TORQUE, OD_TORQUE_ACTUAL, OD_TPDO_COMM, OD_TPDO_MAP, PDO_COB_DISABLED, AbortConnectionOption,
    Cia402State, EmcyCode, ErrorRegister, FunctionCode, NmtCommand, NmtState, OperationMode, SdoAbort,
)
from hilbridge.protocol.frames import Frame

from . import pdo_rules
from .objects import ObjectStore, Value, cached_dictionary
from .sdo_server import SdoServer

_SAMPLED = tuple(((sig.index, 0), sig.name, sig.resolution, sig.raw_min, sig.raw_max) for sig in (
    scaling.LINK_POSITION, scaling.MOTOR_POSITION, scaling.JOINT_TORQUE, scaling.JOINT_TORQUE_RATE))
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1


def _counts(x: float) -> int:
    return max(_I32_MIN, min(_I32_MAX, round(x / scaling.POSITION_RAD_PER_COUNT)))


OD_ERROR_CODE = 0x603F
OD_FAULT_INJECTION = 0x2011
OD_POSITION_ACTUAL, OD_VELOCITY_ACTUAL, OD_ADDITIONAL_POSITION = 0x6064, 0x606C, 0x60E4
S = Cia402State
_CW, _QSO, _RATED, _TARGET = (OD_CONTROLWORD, 0), (OD_QUICK_STOP_OPTION, 0), (OD_RATED_TORQUE, 0), (OD_TARGET_TORQUE, 0)
_MOTOR_CMD, _MAX_TQ, _TQ_ACT = (OD_MOTOR_TORQUE_CMD, 0), (OD_MAX_TORQUE, 0), (OD_TORQUE_ACTUAL, 0)
_STATUSWORDS: dict[tuple[Cia402State, bool], int] = {}  # cia402.statusword is pure: memoised
_SW, _POS_ACT, _ADD_POS, _VEL_ACT = (OD_STATUSWORD, 0), (OD_POSITION_ACTUAL, 0), (OD_ADDITIONAL_POSITION, 1), (OD_VELOCITY_ACTUAL, 0)


@dataclass(frozen=True, slots=True)
class JointSample:
    """One joint's sensed quantities at a SYNC instant (SI, link side)."""

    link_position_rad: float
    motor_position_rad: float
    joint_torque_nm: float
    joint_torque_rate_nm_per_s: float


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


class DriveNode:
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

    def _pdo_plan(self) -> pdo_rules.CompiledPdos:
        """The compiled PDO parameters, rebuilt after any write to 0x1400..0x1BFF."""
        c = self._pdos
        if c is None or c.version != self.store.pdo_version:
            c = self._pdos = pdo_rules.compile_pdos(self.store)
        return c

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

    # ------------------------------------------------------------------ PDOs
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
