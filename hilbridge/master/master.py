"""The CANopen master as one context manager: bring-up, cyclic exchange, safe shutdown.

``with Master(bus, config) as m: m.bring_up(); ... m.exchange(cmd) ...`` -- leaving the block by
any route (normal end, Ctrl-C, an error, a drive fault) runs :meth:`Master.shutdown`, which puts
every drive that was reached into a safe state and says why in the returned reason string.
The bus is injected and is not shut down here: whoever built it owns it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import can

from hilbridge.errors import HilbridgeError, without_node
from hilbridge.protocol import codec
from hilbridge.protocol.cia402 import Command
from hilbridge.protocol.constants import OD_CONSUMER_HEARTBEAT, OD_CONTROLWORD, NmtCommand
from hilbridge.protocol.pdo import NodePdos
from hilbridge.protocol.profile import DriveBinding
from hilbridge.rt import DEFAULT_SPIN_S
from hilbridge.signals import DriveCommands, DriveMeasurements

from .bringup import BringUpConfig, BringUpReport, bring_up
from .cycle import ClockMode, CycleSample, CyclicExchange, safe_commands
from .emcy import EmcyConsumer
from .layout import CycleLayout, make_layout
from .network import Network
from .nmt import NmtMaster
from .plausibility import TorqueMonitor, TorquePlausibility
from .recording import FrameRecorder
from .sdo_client import SdoClient

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class MasterConfig:
    """Everything the master needs besides the bus.

    Attributes:
        bringup: identity, limits, heartbeats, timeouts of bring-up.
        period_s: control period (s).
        mode: lockstep (emulator advances one period per SYNC) or realtime (SYNC on the wall clock).
        deadline_s: TPDO wait after SYNC (s); None for the mode's default.
        max_consecutive_misses: the miss policy in cycles (see :mod:`.cycle`).
        max_stale_s: the miss policy in realtime, in time (s): a joint without a fresh sample for
            this long (and ``max_consecutive_misses`` cycles) stops the run; 0: cycles only.
        spin_s: realtime: spin on the clock this long before each tick (s).
        sdo_timeout_s: SDO answer timeout during bring-up (s).
        shutdown_sdo_timeout_s: SDO answer timeout during shutdown (s), short: a dead node must
            not hold up the others.
        poll_cycle: receive on the control thread during the cyclic phase (the network's notifier
            thread is paused from the first cycle until shutdown or an error), saving a thread
            hand-off per cycle; False keeps the notifier thread (the former behaviour).
    """

    bringup: BringUpConfig
    period_s: float = 0.001
    mode: ClockMode = ClockMode.LOCKSTEP
    deadline_s: float | None = None
    max_consecutive_misses: int = 3
    max_stale_s: float = 0.0
    spin_s: float = DEFAULT_SPIN_S
    sdo_timeout_s: float = 0.5
    shutdown_sdo_timeout_s: float = 0.1
    poll_cycle: bool = True
    pdo_layout: Mapping[int, NodePdos] | None = None
    """The PDO layout to configure, per node (``HilConfig.pdo_layout()``); None: the default layout."""
    drive_bindings: Mapping[int, DriveBinding] | None = None
    """Per node, its drive profile on its EDS (``HilConfig.drive_bindings()``); None: the hilbridge joint."""
    torque_plausibility: TorquePlausibility | None = None
    """The joint-torque sensor check of every cycle (:mod:`.plausibility`); None: off."""


@dataclass(slots=True)
class ShutdownReport:
    """What shutdown did: the reason and, per node, anything that failed on the way."""

    reason: str
    problems: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        tail = f"; problems: {'; '.join(self.problems)}" if self.problems else ""
        return f"{self.reason}{tail}"


class Master:
    """Bring-up, cyclic exchange and shutdown of the drives on an injected bus.

    Args:
        bus: an open python-can bus; not shut down by the master.
        config: the master configuration.
        log_path: candump log of every frame sent and received (None: no recording).
    """

    def __init__(self, bus: can.BusABC, config: MasterConfig, *, log_path: str | os.PathLike[str] | None = None):
        self.config = config
        self.node_ids = tuple(config.bringup.node_ids)
        self.layout: CycleLayout = make_layout(self.node_ids, config.pdo_layout, bindings=config.drive_bindings)
        recorder = FrameRecorder(log_path) if log_path is not None else None
        self.network = Network(bus, recorder=recorder)
        self.nmt = NmtMaster(self.network, self.node_ids)
        self.emcy = EmcyConsumer(self.network, self.node_ids)
        bindings = config.drive_bindings or {}
        self.sdos = {n: SdoClient(self.network, n, timeout_s=config.sdo_timeout_s,
                                  dictionary=bindings[n].dictionary if n in bindings else None) for n in self.node_ids}
        self.cycle = CyclicExchange(
            self.network, self.layout, period_s=config.period_s, mode=config.mode, emcy=self.emcy,
            deadline_s=config.deadline_s, max_consecutive_misses=config.max_consecutive_misses,
            max_stale_s=config.max_stale_s, spin_s=config.spin_s,
        )
        if config.torque_plausibility is not None:
            self.cycle.plausibility = TorqueMonitor(config.torque_plausibility, self.node_ids, config.period_s)
        self.report = BringUpReport()
        self.shutdown_report: ShutdownReport | None = None

    # --- life cycle -----------------------------------------------------------------------------
    def __enter__(self) -> "Master":
        self.network.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is None:
            reason = "normal end"
        elif isinstance(exc, KeyboardInterrupt):
            reason = "interrupted (Ctrl-C)"
        else:
            reason = f"{type(exc).__name__}: {exc}"
        self.shutdown(reason)

    def bring_up(self) -> BringUpReport:
        """Discover, check, configure, start and enable every drive (see :mod:`.bringup`)."""
        self.network.start()
        report = bring_up(self.nmt, self.sdos, self.layout.nodes, self.config.bringup, self.report,
                          bindings=self.layout.bindings)
        self._scale_from_drives()
        return report

    def _scale_from_drives(self) -> None:
        # signals scaled per mille of a rated value (0x6078 of 0x6075) use the drive's own value
        rated = {(n, key): float(self.sdos[n].read(*key))
                 for n, keys in self.layout.rated_objects().items() for key in keys}
        # the PDOs bring-up found in force where a drive refused the asked ones (fixed mappings)
        nodes = {**self.layout.nodes, **self.report.pdos}
        if rated or nodes != dict(self.layout.nodes):
            self.layout = make_layout(self.node_ids, nodes, rated=rated, bindings=self.layout.bindings)
            self.cycle.layout = self.layout

    # --- cycle (delegates) ----------------------------------------------------------------------
    # The cyclic phase receives on the calling thread (see ``MasterConfig.poll_cycle``): the first
    # cycle pauses the notifier thread; an error of a cycle and shutdown start it again (SDO, NMT
    # waits and anything the caller does after a failed cycle need it). Plain try/except, not a
    # context manager: these run every cycle (a generator-based one costs about 2 us a call).
    def enter_cyclic(self) -> None:
        """Enter the cyclic phase now (the first cycle does it otherwise): with ``poll_cycle`` the
        receive thread is paused, which waits up to its receive timeout; the log is flushed once a
        cycle from now on (every frame before)."""
        self.network.flush_each_frame = False
        if self.config.poll_cycle and not self.network.paused and self.network.running:
            self.network.pause_thread()

    def sync_and_collect(self, deadline_s: float | None = None) -> CycleSample:
        if not self.network.paused:
            self.enter_cyclic()
        try:
            return self.cycle.sync_and_collect(deadline_s)
        except BaseException:
            self.network.resume_thread()
            raise

    def send_commands(self, tau_m_nm, controlwords=None) -> None:
        try:
            self.cycle.send_commands(tau_m_nm, controlwords)
        except BaseException:
            self.network.resume_thread()
            raise

    def exchange(self, commands: DriveCommands | None) -> DriveMeasurements:
        if not self.network.paused:
            self.enter_cyclic()
        try:
            return self.cycle.exchange(commands)
        except BaseException:
            self.network.resume_thread()
            raise

    # --- shutdown -------------------------------------------------------------------------------
    def shutdown(self, reason: str = "shutdown requested") -> str:
        """Leave every reached drive safe: quick stop, disable voltage, NMT pre-operational.

        Idempotent and safe in a ``finally``: the first call does the work and its reason
        stands; later calls return the same string. Never raises for a drive that does not
        answer; what failed is listed in the returned string and in ``shutdown_report``.
        """
        if self.shutdown_report is not None:
            return str(self.shutdown_report)
        rep = ShutdownReport(reason)
        self.shutdown_report = rep
        try:
            self.network.resume_thread()  # the SDO and NMT steps below wait on the receive thread
            if self.network.running:
                self._make_safe(rep)
        finally:
            closers = [self.cycle.close, self.emcy.close, *(s.close for s in self.sdos.values()), self.nmt.close]
            for close in closers:
                close()
            self.network.close()
        text = str(rep)
        log.warning("master shutdown: %s", text) if rep.problems else log.info("master shutdown: %s", text)
        return text

    def _make_safe(self, rep: ShutdownReport) -> None:
        reached = self.report.started | self.report.configured | set(self.report.device_type)
        nodes = [n for n in self.node_ids if n in reached]
        if self.report.started:
            # cyclic path first: works even if SDO is slow; the SYNC makes synchronous RPDOs apply
            tau, cws = safe_commands(len(self.node_ids), Command.QUICK_STOP)
            try:
                self.cycle.send_commands(tau, cws)
                self.network.send(codec.encode_sync())
            except HilbridgeError as exc:
                rep.problems.append(f"quick-stop RPDO: {exc}")
            except can.CanError as exc:
                rep.problems.append(f"quick-stop RPDO: {exc}")
        for n in nodes:
            sdo = self.sdos[n]
            sdo.timeout_s = self.config.shutdown_sdo_timeout_s
            # each step on its own: a write answered later than the short timeout (a busy or slow
            # drive carries it out all the same) must not skip the next ones, least of all the
            # disarming of the consumer of the master heartbeat, which stops with us (else the
            # drive faults on it after the run); a dead node costs one timeout per step
            steps = ((OD_CONTROLWORD, 0, Command.QUICK_STOP), (OD_CONTROLWORD, 0, Command.DISABLE_VOLTAGE),
                     (OD_CONSUMER_HEARTBEAT, 1, 0))
            for index, sub, value in steps:
                try:
                    sdo.write(index, sub, value)
                except (HilbridgeError, can.CanError) as exc:
                    rep.problems.append(f"node {n}: {without_node(exc, n)}")
        for n in nodes:
            try:
                self.nmt.command(NmtCommand.PRE_OPERATIONAL, n)
            except (HilbridgeError, can.CanError) as exc:
                rep.problems.append(f"node {n}: NMT pre-operational: {exc}")
        self.nmt.stop_heartbeat()
        self.network.flush()


__all__ = ["Master", "MasterConfig", "ShutdownReport", "ClockMode"]
