"""The experiment through the CAN bus: the master as the controller's DriveLink.

``bus_link_factory`` gives, per control law, a context manager that yields a ``BusLink``:

- embedded (the demo): the emulated drives (``firmware_sim``) run in this process on their own
  python-can bus object of the same channel (python-can's ``virtual`` interface by default), so the
  two sides only meet on the bus. Each law gets a fresh plant at rest.
- external (``hilbridge run``): the drives are already on the bus (``firmware-sim`` in another
  process, or real drives). Before each law a broadcast NMT reset node restarts them; the
  emulator also restarts its plant at rest on it (a real robot must be brought to the start pose).

Every frame is recorded to ``<out>/<law>.log`` (candump format) by the master.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can

from firmware_sim.drive import DriveHost
from firmware_sim.physics import build_plant
from hilbridge.busopen import BusSettings, check_log_channel, open_bus, settings_from_config
from hilbridge.config import UNTIMED_INTERFACES, HilConfig
from hilbridge.errors import BringUpError, BusError, BusLoadError, BusTimeoutError, NodeFaultError, ProtocolError
from hilbridge.experiment.interrupt import deferred
from hilbridge.experiment.interrupt import describe as describe_interrupt
from hilbridge.control.laws import torque_sensor_note
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig
from hilbridge.master.plausibility import torque_plausibility
from hilbridge.protocol import busload
from hilbridge.protocol.constants import NmtCommand
from hilbridge.protocol.od import load_dictionary
from hilbridge.signals import DriveCommands, DriveMeasurements

_channel_counter = itertools.count()


@functools.lru_cache(maxsize=None)
def drive_identity() -> tuple[int, int]:
    """(vendor id, product code) of the hilbridge joint drive, from its EDS."""
    d = load_dictionary(1).defaults()
    vendor, product = d[(0x1018, 1)], d[(0x1018, 2)]
    if not isinstance(vendor, int) or not isinstance(product, int):
        raise ProtocolError("the drive's EDS has no integer identity 0x1018:01 / 0x1018:02")
    return vendor, product


def master_config(cfg: HilConfig) -> MasterConfig:
    vendor, product = drive_identity()
    b = cfg.bus
    bindings = cfg.drive_bindings()
    # a node of another drive type is expected to have the identity in its own EDS
    identities = {n: (int(d.dictionary.get(0x1018, 1).default), int(d.dictionary.get(0x1018, 2).default))  # type: ignore[union-attr, arg-type]
                  for n, d in bindings.items() if d.profile.name != "ours"
                  and b.vendor_id is None and b.product_code is None}
    vendor = b.vendor_id if b.vendor_id is not None else vendor
    product = b.product_code if b.product_code is not None else product
    bring = BringUpConfig(node_ids=cfg.node_ids, vendor_id=vendor, product_code=product,
                          torque_limits_nm=tuple(float(j.torque_limit_nm) for j in cfg.robot.joints),
                          master_id=b.master_node_id, master_heartbeat_s=b.heartbeat_period_s,
                          consumer_time_s=b.heartbeat_timeout_s, identities=identities,
                          rate_hz=1.0 / cfg.control.period_s, bitrate_bit_per_s=float(b.bitrate_bit_per_s),
                          link_speed_limit_rad_per_s=cfg.plausibility.link_speed_limit_rad_per_s,
                          deflection_limit_rad=cfg.plausibility.deflection_limit_rad)
    mode = ClockMode.LOCKSTEP if b.clock == "lockstep" else ClockMode.REALTIME
    return MasterConfig(bringup=bring, period_s=cfg.control.period_s, mode=mode,
                        deadline_s=b.tpdo_deadline_s if mode == ClockMode.LOCKSTEP else b.realtime_deadline_s,
                        max_consecutive_misses=b.max_consecutive_misses, max_stale_s=b.max_stale_s,
                        spin_s=b.spin_s, pdo_layout=cfg.pdo_layout(), torque_plausibility=torque_plausibility(cfg),
                        drive_bindings=bindings, sdo_timeout_s=b.sdo_timeout_s,
                        shutdown_sdo_timeout_s=b.shutdown_sdo_timeout_s)


class BusLink:
    """The controller's DriveLink over CANopen: ``sample`` = SYNC + TPDOs, ``command`` = RPDOs.

    After each ``sample``: ``stale`` (a joint's TPDOs missing: the runner holds the last command),
    ``late`` (realtime: the SYNC left over half a period after its tick, so the sample is not of
    this cycle's instant: held the same way) and ``skipped`` (realtime: ticks skipped before this
    SYNC, a stall of the master; the runner moves the trajectory on by as many cycles, recorded
    as missed).
    """

    #: timing rows beyond the run's cycles (the shutdown's cycles, a hold at the end)
    TIMING_MARGIN = 16

    def __init__(self, master: Master, transport: str):
        self.master = master
        self.transport = transport
        self.stale = False
        self.late = False
        self.skipped = 0
        self.realtime = master.config.mode == ClockMode.REALTIME

    def prepare(self, cycles: int) -> None:
        """Before the first SYNC: the timing rows of ``cycles`` cycles, the cycle's code paths run
        once on dummy data (the compiled codecs), and the receive thread paused now rather than
        in the first cycle (pausing waits up to one receive timeout, 50 ms)."""
        cycle = self.master.cycle
        cycle.start_timing(cycles + self.TIMING_MARGIN)
        layout = cycle.layout
        n = layout.n_joints
        if layout.encode_values is not None and layout.decode_slots is not None:
            layout.encode_values([0.0] * n, [0] * n)
            layout.decode_slots([None] * len(layout.tpdos))
        self.master.enter_cyclic()

    def sample(self) -> DriveMeasurements:
        s = self.master.sync_and_collect()
        self.stale = not s.complete
        self.late = s.late
        self.skipped = s.ticks_skipped
        if self.stale:
            self.master.cycle.raise_if_missing(s)
        return s.measurements  # stale joints are NaN; the runner skips the sample (never reused)

    def command(self, commands: DriveCommands) -> None:
        self.master.send_commands(commands.motor_torque_nm)

    def stats(self) -> dict:
        n = self.master.network.counters
        c = self.master.cycle.counters
        out: dict[str, Any] = {
            "frames": int(n.sent + n.received), "deadline_misses": int(c.missing_tpdos + c.late_tpdos),
            "late_syncs": int(c.late_syncs), "saturated_commands": int(c.saturated_commands),
            "foreign_frames": int(n.foreign), "unrouted_frames": int(n.unrouted)}
        timing = self.master.cycle.timing
        if timing is not None:
            out["timing"] = {**timing.summary(), "late_syncs": int(c.late_syncs),
                             "skipped_ticks": int(c.skipped_ticks), "stale_cycles": int(c.stale_cycles),
                             "late_cycles": int(c.late_cycles),
                             "missing_tpdos": int(c.missing_tpdos), "late_tpdos": int(c.late_tpdos),
                             "longest_stale_ms": round(c.longest_stale_s * 1e3, 3)}
        return out


def bus_link_factory(cfg: HilConfig, *, out_dir: Path, embedded: bool, settings: BusSettings | None = None,
                     interface: str | None = None, channel: str | None = None, bitrate: int | None = None,
                     log_channel: str | None = None):
    """(factory, transport name, summary extras) for ``run_experiment``.

    The bus: ``settings``, or the config's ``bus`` section with the given overrides.
    """
    settings = settings or settings_from_config(cfg.bus, interface=interface, channel=channel, bitrate=bitrate,
                                                source=cfg.source_path)
    factory = make_bus_factory(cfg, None, settings=settings, out_dir=out_dir, embedded=embedded,
                               log_channel=log_channel)
    return factory, settings.interface, bus_summary(cfg, interface=settings.interface, channel=settings.channel,
                                                    embedded=embedded)


def bus_summary(cfg: HilConfig, *, interface: str, channel: str | int | None, embedded: bool) -> dict:
    """The ``bus`` entry of summary.json; warns on stderr when the layout would not fit a real bus."""
    _warn_if_over_budget(cfg, interface)
    return {"bus": {"interface": interface, "channel": channel or cfg.bus.channel, "clock": cfg.bus.clock,
                    "embedded_drives": embedded}}


def _warn_if_over_budget(cfg: HilConfig, interface: str | None = None) -> None:
    """The configured PDO layout against the bus budget: on a bus with a bit rate a layout over the
    limit is an error (the config check on load applies to the config's own interface only, the
    command line may name another); on a virtual bus a warning."""
    interface = interface or cfg.bus.interface
    limit = cfg.bus.pdo.load_limit_percent / 100
    rate_hz = 1.0 / cfg.control.period_s
    b = busload.budget_for_layout(cfg.pdo_layout(), rate_hz, cfg.bus.bitrate_bit_per_s)
    if b.fits(limit):
        return
    text = (f"the PDO layout needs {b.load:.0%} of a {cfg.bus.bitrate_bit_per_s} bit/s bus at {rate_hz:g} Hz "
            f"(limit {limit:.0%}; see 'hilbridge busload --config ...')")
    if interface not in UNTIMED_INTERFACES:
        raise BusLoadError(f"{text}: too much for the {interface} bus")
    print(f"[hilbridge] warning: {text}; fine on a {interface} bus, not on a real one", file=sys.stderr)


def _check_layout_in_force(cfg: HilConfig, law: str, master: Master, interface: str) -> None:
    """The bus budget of the PDOs bring-up left in force (a drive kept its own mapping), per node,
    against ``bus.pdo.load_limit_percent``: over it an error on a bus with a bit rate, else a warning."""
    rate_hz, bitrate = 1.0 / cfg.control.period_s, cfg.bus.bitrate_bit_per_s
    nodes = master.layout.nodes
    b = busload.budget_for_layout(nodes, rate_hz, bitrate)
    shares = "; ".join(f"node {s.node_id} {100 * s.load:.1f} %" for s in busload.per_node(nodes, rate_hz, bitrate).values())
    limit = cfg.bus.pdo.load_limit_percent / 100
    text = (f"the PDOs in force need {100 * b.load:.1f} % of a {bitrate} bit/s bus at {rate_hz:g} Hz "
            f"(limit {100 * limit:.0f} %; per node: {shares})")
    if b.fits(limit):
        print(f"[hilbridge] {law}: {text}", file=sys.stderr, flush=True)
    elif interface not in UNTIMED_INTERFACES:
        raise BusLoadError(f"{text}: too much for the {interface} bus")
    else:
        print(f"[hilbridge] {law}: warning: {text}; fine on a {interface} bus, not on a real one", file=sys.stderr, flush=True)


def make_bus_factory(cfg: HilConfig, robot, *, out_dir: Path, embedded: bool, settings: BusSettings | None = None,
                     interface: str | None = None, channel: str | None = None, bitrate: int | None = None,
                     log_channel: str | None = None):
    """A LinkFactory through the bus (top-level, so worker processes can build it; ``robot`` unused).

    The bus: ``settings`` (picklable, for worker processes), or the config's ``bus`` section with
    the given overrides. ``log_channel``: the interface name written on every line of the candump
    logs (default: :func:`default_log_channel`). Raises :class:`~hilbridge.errors.BusOpenError`
    for an unknown interface at once, and from the factory when the bus cannot be opened.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = settings or settings_from_config(cfg.bus, interface=interface, channel=channel, bitrate=bitrate,
                                            source=cfg.source_path)
    transport = base.interface
    log_name = check_log_channel(log_channel) if log_channel is not None else default_log_channel(base)

    @contextlib.contextmanager
    def factory(law: str, traj):
        bus_settings = base
        if embedded and base.interface == "virtual":  # runs never share a virtual bus
            bus_settings = base.with_channel(f"{base.channel}-{os.getpid()}-{next(_channel_counter)}")
        stack = contextlib.ExitStack()
        master: Master | None = None
        failure: BaseException | None = None
        try:
            master_bus = open_bus(bus_settings)
            stack.callback(master_bus.shutdown)
            if embedded:
                drive_bus = open_bus(bus_settings)
                stack.callback(drive_bus.shutdown)
                plant = build_plant(cfg)
                plant.reset_at_rest(traj(0.0)[0])
                host = DriveHost(drive_bus, plant, cfg.node_ids, cfg.control.period_s, clock=cfg.bus.clock,
                                 profiles=cfg.drive_bindings())
                stack.enter_context(host)
            else:
                # power-cycle the drives (the emulator restarts its plant at rest) and let them boot
                reset = can.Message(arbitration_id=0, data=bytes([NmtCommand.RESET_NODE, 0]), is_extended_id=False)
                try:
                    master_bus.send(reset)
                except can.CanError as exc:
                    raise BusError(f"cannot send the NMT reset node ({reset.arbitration_id:03X}#"
                                   f"{reset.data.hex().upper()}) on {bus_settings.describe()}: {exc}") from exc
                time.sleep(0.3)
            master = Master(master_bus, master_config(cfg), log_path=out_dir / f"{law}.log")
            if master.network.recorder is not None:
                master.network.recorder.channel = log_name
            stack.enter_context(master)
            if not embedded:
                print(f"[hilbridge] {law}: bringing up nodes {list(cfg.node_ids)} on {bus_settings.describe()} "
                      "(NMT, identity, PDO mapping by SDO, CiA 402 enable)", file=sys.stderr, flush=True)
            t_up = time.monotonic()
            with _BringUpProgress(law, master) if not embedded else contextlib.nullcontext():
                master.bring_up()
            if not embedded:
                print(f"[hilbridge] {law}: drives up in {time.monotonic() - t_up:.1f} s, running",
                      file=sys.stderr, flush=True)
            for n, lines in master.report.kept_mappings.items():
                for line in lines:
                    print(f"[hilbridge] {law}: node {n}: {line}", file=sys.stderr, flush=True)
            if master.report.pdos:  # the layout in force is not the asked one: its budget, per node
                _check_layout_in_force(cfg, law, master, interface or base.interface)
            note = torque_sensor_note(cfg.torque_sensors(), cfg.node_ids)
            if note is not None:
                print(f"[hilbridge] {law}: {note}", file=sys.stderr, flush=True)
            yield BusLink(master, transport)
        except BaseException as exc:
            failure = exc
            raise
        finally:
            # an interrupt waits until the drives are safe and the bus is closed (the first one
            # already ends the run; a second must not cut the shutdown short)
            with deferred(reraise=failure is None):
                if master is not None:
                    master.shutdown(stop_reason(failure))  # the first reason stands (Master.shutdown)
                stack.close()
            report = master.shutdown_report if master is not None else None
            if master is not None and report is not None:
                print(f"[hilbridge] {law}: {_shutdown_line(master, report)}", file=sys.stderr, flush=True)

    return factory


class _BringUpProgress:
    """A line each time bring-up gets further (read from the master's report, which bring-up
    fills step by step), so that the seconds it takes on a real or emulated bus are not silent."""

    def __init__(self, law: str, master: Master, poll_s: float = 0.25):
        self._law, self._report, self._poll_s = law, master.report, poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hilbridge-bringup-progress", daemon=True)

    def _state(self) -> tuple[list[int], ...]:
        r = self._report  # sets another thread adds to: copied in one C call each (under the GIL)
        return sorted(r.booted | r.answered), sorted(r.configured), sorted(r.started), sorted(r.enabled)

    def _run(self) -> None:
        last = self._state()
        names = ("found", "identity checked and configured (PDOs, limits)", "started (NMT)", "enabled (CiA 402)")
        while not self._stop.wait(self._poll_s):
            state = self._state()
            if state != last:
                last = state
                done = [f"{name} {nodes}" for name, nodes in zip(names, state) if nodes]
                print(f"[hilbridge] {self._law}: bring-up: {'; '.join(done)}", file=sys.stderr, flush=True)

    def __enter__(self) -> "_BringUpProgress":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _shutdown_line(master: Master, report: object) -> str:
    """What the shutdown did, for the nodes it did it to (the ones bring-up reached)."""
    r = master.report
    reached = sorted(r.started | r.configured | set(r.device_type))  # as Master._make_safe
    if not reached:
        return f"stopped ({report}); no drive answered, none to leave safe"
    if reached == sorted(master.node_ids):
        return f"drives left safe (quick stop, disabled, pre-operational): {report}"
    return f"drives {reached} left safe (quick stop, disabled, pre-operational): {report}"


def default_log_channel(settings: BusSettings) -> str:
    """The interface name the candump logs carry: SocketCAN's own; ``vcan0`` for the buses that
    have none (python-can's virtual and udp_multicast), so that ``canplayer -I LOG`` replays a
    demo's log onto vcan0 as it is; ``can0`` for other hardware (``--log-channel`` to choose)."""
    if settings.interface == "socketcan" and isinstance(settings.channel, str):
        return check_log_channel(settings.channel)
    return "vcan0" if settings.interface in ("virtual", "udp_multicast") else "can0"


def stop_reason(exc: BaseException | None) -> str:
    """Why a run ended, as the drives' shutdown line says it: normal end, interrupted, node
    missing, bus error, fault of node N, or the error itself."""
    if exc is None:
        return "normal end"
    if isinstance(exc, KeyboardInterrupt):
        return f"interrupted ({describe_interrupt(exc)})"
    text = str(exc)
    if isinstance(exc, NodeFaultError):
        return f"fault of node {exc.node_id}: {_NODE_PREFIX.sub('', text, count=1)}"
    if isinstance(exc, BringUpError) and " not found " in text:
        return f"node missing: {text}"
    if isinstance(exc, BusError):
        return f"bus error: {text}"
    if isinstance(exc, BusTimeoutError):
        return f"drives silent: {text}"
    return f"{type(exc).__name__}: {text}"


_NODE_PREFIX = re.compile(r"^node \d+: ")
