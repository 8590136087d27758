"""One emulated joint drive: CiA 301 (NMT, heartbeat, SDO, PDO, EMCY) and CiA 402 (state
machine, cyclic synchronous torque). A plain state machine: frames and time in, frames out.

The node never touches a bus or a clock; ``DriveHost`` feeds it. Times are seconds of any
monotonic clock. The plant's quantities come in per SYNC as a ``JointSample`` and the motor
torque to apply over the next period goes out as ``applied_torque_nm`` (N m).

``DriveNode`` is a facade over parts that each own their state, in the shape of canopen's
``LocalNode``: ``sdo`` (``SdoServer``), ``nmt`` (``NmtSlave``), ``pdo`` (``PdoEngine``), ``axis``
(``Cia402Axis``) and ``emcy`` (``EmcyProducer``), all on one ``ObjectStore``. The parts do not
know each other's classes: the facade wires them with callables and small protocols (the
axis and the PDO engine signal errors through ``EmcySignal``; the PDO engine tells the axis
about written controlwords and torque commands; the NMT slave tells the facade about state
changes and resets, which it passes on). The facade routes frames by COB-ID and owns the
output queue every part emits into, so the frames of one call come out in the order they
were produced.

Order at SYNC (the contract's lockstep order): the host samples the plant; ``on_sync``
stores the sample, applies the RPDO data received since the previous SYNC (controlword first,
so the statusword sent is the one after it), checks the RPDO timeout, evaluates the state
machine and the torque, sends the TPDOs due, and leaves the torque for the period in
``applied_torque_nm``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

from hilbridge.errors import ProtocolError
from hilbridge.protocol.constants import (
    OD_DEFLECTION_LIMIT, OD_LINK_SPEED_LIMIT, Cia402State, EmcyCode, FunctionCode, NmtState,
)
from hilbridge.protocol.frames import Frame
from hilbridge.protocol.profile import DriveBinding

from .cia402_axis import Cia402Axis
from .counters import NodeCounters as NodeCounters
from .emcy import EmcyProducer
from .nmt_slave import NmtSlave
from .objects import ObjectStore, Value, cached_dictionary
from .pdo_engine import PdoEngine
from .sample import JointSample as JointSample
from .sample import sample_plan, store_sample
from .sdo_server import SdoServer
from .sensor_faults import SensorFaults, implausible

# Re-exported: these lived in node.py before the split, and importers still find them here.
from hilbridge.protocol.constants import OD_ADDITIONAL_POSITION as OD_ADDITIONAL_POSITION
from hilbridge.protocol.constants import OD_POSITION_ACTUAL as OD_POSITION_ACTUAL
from hilbridge.protocol.constants import OD_VELOCITY_ACTUAL as OD_VELOCITY_ACTUAL
from .cia402_axis import OD_ERROR_CODE as OD_ERROR_CODE
from .process_data import layout_overrides as layout_overrides

#: Vendor object: writing an EMCY code raises a drive fault with it (as ``inject_fault``).
OD_FAULT_INJECTION = 0x2011
_SPEED_LIMIT, _DEFLECTION_LIMIT = (OD_LINK_SPEED_LIMIT, 0), (OD_DEFLECTION_LIMIT, 0)


class DriveNode:
    """The behaviour of one drive. Feed it with ``boot``, ``handle``, ``on_sync`` and ``tick``.

    Args:
        node_id: CANopen node id (1..127).
        od_path: the EDS (default: the hilbridge joint drive).
        overrides: dictionary defaults replacing the EDS's, e.g. ``layout_overrides(...)``.
        period_s: the SYNC period (s), for the velocity actual value 0x606C.
        log: the logger (default ``firmware_sim.drive.node<id>``).
        profile: the drive profile on ``od_path`` (:func:`hilbridge.protocol.profile.bind`):
            which objects hold the plant's sample; None: the signal table's (the hilbridge joint).
    """

    def __init__(self, node_id: int, *, od_path: str | Path | None = None,
                 overrides: Mapping[tuple[int, int], Value] | None = None,
                 period_s: float = 1e-3, log: logging.Logger | None = None, profile: DriveBinding | None = None):
        self.node_id = node_id
        self.period_s = period_s
        self.log = log or logging.getLogger(f"firmware_sim.drive.node{node_id}")
        self.store = ObjectStore(node_id, cached_dictionary(node_id, str(od_path) if od_path else None), overrides)
        self.counters = NodeCounters()
        self._out: list[Frame] = []
        emit = self._out.append
        self.sdo = SdoServer(node_id, self.store)
        self.nmt = NmtSlave(node_id, self.store, emit, self.counters, on_change=self._nmt_changed,
                            on_reset=self._nmt_reset, on_heartbeat_lost=self._heartbeat_lost)
        self._now_s = 0.0  # the time of the frame, SYNC or tick being handled (s)
        self.emcy = EmcyProducer(node_id, self.store, emit, self.counters, self.nmt, clock=lambda: self._now_s)
        self.axis = Cia402Axis(node_id, self.store, self.emcy, self.counters, self.log)
        self.pdo = PdoEngine(self.store, emit, self.counters, self.emcy,
                             on_controlword=self.axis.controlword_written,
                             on_torque_command=self.axis.torque_command_written,
                             on_comm_error=self.axis.comm_error)
        self.store.after_write[OD_FAULT_INJECTION] = lambda i, s, v: self.axis.fault(int(v))
        self._last_link_counts: int | None = None  # 0x6064 at the previous sample
        self._sample_plan = sample_plan(profile)
        if profile is not None and profile.profile.name != "ours":  # as many real drives: map in pre-operational only
            self.store.mapping_allowed = lambda: self.nmt.state is NmtState.PRE_OPERATIONAL
        #: injected sensor faults (tests, fault campaigns: firmware_sim.drive.sensor_faults)
        self.sensor_faults = SensorFaults()
        self._last_link_rad: float | None = None  # the link position and time of the previous sample
        self._last_sample_s = 0.0

    # ------------------------------------------------------------------ what the host reads
    @property
    def nmt_state(self) -> NmtState:
        """The NMT state of the node."""
        return self.nmt.state

    @property
    def state(self) -> Cia402State:
        """The CiA 402 state of the axis."""
        return self.axis.state

    @property
    def applied_torque_nm(self) -> float:
        """The motor torque (N m) to apply over the present period."""
        return self.axis.applied_torque_nm

    @property
    def internal_limit(self) -> bool:
        """Whether the torque is limited by 0x6072 (statusword bit 11)."""
        return self.axis.internal_limit

    # ------------------------------------------------------------------ entry points
    def boot(self, now_s: float) -> list[Frame]:
        """Initialisation done: send the boot-up message and enter pre-operational."""
        self._now_s = now_s
        self.nmt.boot()
        return self._take()

    def handle(self, frame: Frame, now_s: float) -> list[Frame]:
        """React to one received frame (anything but SYNC, which goes to ``on_sync``)."""
        self._now_s = now_s
        try:
            self._handle(frame, now_s)
        except ProtocolError as err:
            self.counters.malformed += 1
            self.log.warning("node %d: malformed frame %s: %s", self.node_id, frame, err)
        if self.pdo.has_events:
            self.pdo.transmit_events(now_s)  # an event-driven TPDO whose data this frame changed
        return self._take()

    def tick(self, now_s: float) -> list[Frame]:
        """Time-driven work: heartbeat producer and consumer, SDO timeout, EMCY inhibit time,
        event-driven TPDOs, SYNC loss."""
        self._now_s = now_s
        self.nmt.tick(now_s)
        frame = self.sdo.tick(now_s)
        if frame is not None:
            self._out.append(frame)
        self.emcy.tick(now_s)
        self.pdo.tick(now_s)
        return self._take()

    def on_sync(self, sample: JointSample | None, now_s: float, counter: int | None = None) -> list[Frame]:
        """A SYNC (``counter``: its counter byte, None without): store the sample, apply RPDOs,
        check the RPDO timeout, send due TPDOs."""
        self._now_s = now_s
        self.counters.syncs += 1
        if sample is not None:
            if self.sensor_faults.active:
                sample = self.sensor_faults.apply(sample)
            self._check_sensors(sample, now_s)
            self._last_link_counts = store_sample(self.store, sample, self.counters, period_s=self.period_s,
                                                  previous_link_counts=self._last_link_counts,
                                                  plan=self._sample_plan)
        self.pdo.apply_at_sync(now_s)
        self.axis.on_sync()
        self.pdo.transmit_at_sync(counter, now_s)
        return self._take()

    def _check_sensors(self, sample: JointSample, now_s: float) -> None:
        values = self.store.values
        speed, deflection = int(values[_SPEED_LIMIT]), int(values[_DEFLECTION_LIMIT])
        last, self._last_link_rad = self._last_link_rad, sample.get("link_position_rad")
        dt, self._last_sample_s = max(now_s - self._last_sample_s, self.period_s), now_s
        if not (speed or deflection) or self.axis.state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
            return
        why = implausible(last, sample, period_s=dt, speed_limit_rad_per_s=speed, deflection_limit_rad=deflection * 1e-3)
        if why is not None:
            self.log.warning("node %d: %s", self.node_id, why)
            self.counters.sensor_faults += 1
            self.axis.fault(EmcyCode.LINK_ENCODER)

    def inject_fault(self, code: int = EmcyCode.GENERIC) -> list[Frame]:
        """Fault injection (also reachable by SDO write of 0x2011): a drive fault with ``code``."""
        self.axis.fault(code)
        return self._take()

    def listens_to(self, cob_id: int) -> bool:
        """Whether a frame with this COB-ID concerns this node (NMT, its SDO, heartbeats, its RPDOs)."""
        if cob_id == 0x000 or cob_id == 0x600 + self.node_id or (cob_id & 0x780 == 0x700 and cob_id != 0x700):
            return True
        return self.pdo.listens_to(cob_id)

    # ------------------------------------------------------------------ wiring
    def _take(self) -> list[Frame]:
        out = self._out.copy()  # the parts hold self._out.append: keep the list itself
        self._out.clear()
        return out

    def _handle(self, frame: Frame, now_s: float) -> None:
        cob, nmt = frame.cob_id, self.nmt
        if cob == 0x000:
            nmt.on_command(frame)
            return
        if nmt.state is NmtState.STOPPED:  # only NMT and error control in stopped
            if cob & 0x780 == FunctionCode.HEARTBEAT:
                nmt.on_heartbeat(frame, now_s)
            return
        if cob == FunctionCode.SDO_RX + self.node_id:
            self.counters.sdo_requests += 1
            before = self.sdo.aborts_sent
            self._out.extend(self.sdo.handle_frame(frame, now_s))
            self.counters.sdo_aborts += self.sdo.aborts_sent - before
            return
        if cob & 0x780 == FunctionCode.HEARTBEAT and cob != 0x700:
            nmt.on_heartbeat(frame, now_s)
            return
        self.pdo.receive(frame, now_s)

    def _nmt_changed(self, old: NmtState, new: NmtState) -> None:
        if new is NmtState.OPERATIONAL:
            self.pdo.start()
            return
        # PDOs stop: a torque commanded by the last RPDO must not stay applied
        self.pdo.stop()
        self.axis.drop_commands()
        if new is NmtState.STOPPED:
            self.axis.nmt_left()  # a stopped node can no longer be commanded: the 0x6007 reaction

    def _nmt_reset(self, application: bool) -> None:
        self.sdo.reset()
        self.pdo.reset()
        self.emcy.reset()
        if application:
            self.axis.power_on()
            self._last_link_counts = None
            return
        # reset communication: the PDOs are gone, so is what they commanded (CiA 402 0x6007)
        self.axis.drop_commands()
        self.axis.nmt_left()

    def _heartbeat_lost(self, why: str) -> None:
        self.axis.comm_error(EmcyCode.HEARTBEAT_LOST, why)
