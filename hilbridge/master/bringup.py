"""Bring-up of the drives: discovery, identity, PDO and parameter configuration, NMT start, enable.

Each step is a function of an :class:`SdoClient` / :class:`NmtMaster` so that the scripted tests
can check its frames one by one; :func:`bring_up` chains them. Every failure raises
:class:`BringUpError` naming the node and the step, chained to the :class:`SdoAbortError` that
names the object and the abort code; a failing bus raises :class:`BusError` as it is. The size
and type of every object read or written come from the node's object dictionary (the EDS).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from hilbridge.errors import BringUpError, BusError, HilbridgeError, NodeFaultError, SdoAbortError, without_node
from hilbridge.protocol import busload, signal_table
from hilbridge.protocol import pdo as pdo_codec
from hilbridge.protocol.cia402 import Command, state_from_statusword
from hilbridge.protocol.constants import (
    MASTER_NODE_ID,
    OD_ABORT_CONNECTION,
    OD_CONSUMER_HEARTBEAT,
    OD_CONTROLWORD,
    OD_DEVICE_TYPE,
    OD_IDENTITY,
    OD_MAX_TORQUE,
    OD_MODES_OF_OPERATION,
    OD_PRODUCER_HEARTBEAT,
    OD_RATED_TORQUE,
    OD_RPDO_COMM,
    OD_RPDO_MAP,
    OD_STATUSWORD,
    OD_TPDO_COMM,
    OD_TPDO_MAP,
    PDO_COB_DISABLED,
    AbortConnectionOption,
    Cia402State,
    FunctionCode,
    NmtCommand,
    OperationMode,
    SdoAbort,
)
from hilbridge.protocol.pdo import MapEntry, NodePdos, PdoConfig, PdoMapping
from hilbridge.protocol.profile import DriveBinding

from .nmt import NmtMaster
from .plausibility import write_encoder_limits
from .sdo_client import SdoClient

#: PDOs per direction a CiA 301 device may have in the pre-defined connection set
PDOS_PER_DIRECTION = 4


@dataclass(frozen=True, slots=True)
class BringUpConfig:
    """What the master expects of the drives and how it configures them.

    Attributes:
        node_ids: the drives, in joint order.
        vendor_id, product_code: expected identity (0x1018:01, 0x1018:02).
        torque_limit_nm: written to 0x6072 (per mille of 0x6076, read from the drive).
        master_id: the master's node id (its heartbeat is 0x700 + master_id).
        master_heartbeat_s: period of the master heartbeat (s).
        consumer_time_s: the drives' heartbeat consumer time for the master (0x1016), > period.
        drive_heartbeat_s: the drives' heartbeat producer time (0x1017, s); 0 disables it.
        abort_connection: 0x6007, what a drive does when it loses the master.
        bootup_timeout_s: how long to wait for the boot-ups after reset communication (s).
        enable_timeout_s: how long to wait for each CiA 402 transition (s).
    """

    node_ids: tuple[int, ...]
    vendor_id: int
    product_code: int
    torque_limit_nm: float = 10.0
    master_id: int = MASTER_NODE_ID
    master_heartbeat_s: float = 0.05
    consumer_time_s: float = 0.2
    drive_heartbeat_s: float = 0.1
    abort_connection: AbortConnectionOption = AbortConnectionOption.QUICK_STOP
    bootup_timeout_s: float = 1.0
    enable_timeout_s: float = 0.5
    torque_limits_nm: tuple[float, ...] = ()
    """Per-node torque limits (N m), in ``node_ids`` order; empty: ``torque_limit_nm`` for every node."""
    rate_hz: float = 0.0
    """The cycle rate (Hz) and ``bitrate_bit_per_s`` the bus: for the bus budget in the messages
    of a drive that has fewer PDOs than asked (0: not known, no budget given)."""
    bitrate_bit_per_s: float = 0.0
    identities: Mapping[int, tuple[int, int]] = field(default_factory=dict)
    """Per node, (vendor id, product code) where it differs from ``vendor_id``/``product_code``
    (a drive of another type: the identity in its EDS)."""
    link_speed_limit_rad_per_s: int = 0
    """The drives' link-encoder speed limit 0x2040 (rad/s; 0: off; :mod:`.plausibility`)."""
    deflection_limit_rad: float = 0.0
    """The drives' joint deflection limit 0x2041 (rad, written as whole mrad; 0: off)."""

    def __post_init__(self) -> None:
        if not self.node_ids or len(set(self.node_ids)) != len(self.node_ids):
            raise BringUpError(f"node ids {self.node_ids} must be non-empty and distinct")
        if self.torque_limits_nm and len(self.torque_limits_nm) != len(self.node_ids):
            raise BringUpError(f"torque_limits_nm has {len(self.torque_limits_nm)} values for "
                               f"{len(self.node_ids)} nodes")
        if self.consumer_time_s <= self.master_heartbeat_s:
            raise BringUpError(
                f"consumer time {self.consumer_time_s} s must exceed the master heartbeat {self.master_heartbeat_s} s")

    def identity_for(self, node_id: int) -> tuple[int, int]:
        """The (vendor id, product code) expected of this node."""
        return self.identities.get(node_id, (self.vendor_id, self.product_code))

    def torque_limit_for(self, node_id: int) -> float:
        """The torque limit (N m) to write to this node's 0x6072."""
        if self.torque_limits_nm:
            return self.torque_limits_nm[self.node_ids.index(node_id)]
        return self.torque_limit_nm


@dataclass(slots=True)
class BringUpReport:
    """What bring-up found and did (filled in step by step, so a failed one still says how far it got)."""

    booted: set[int] = field(default_factory=set)  # boot-up seen after the reset
    answered: set[int] = field(default_factory=set)  # found by SDO read of 0x1000 instead
    device_type: dict[int, int] = field(default_factory=dict)
    configured: set[int] = field(default_factory=set)
    started: set[int] = field(default_factory=set)
    enabled: set[int] = field(default_factory=set)
    fault_resets: set[int] = field(default_factory=set)
    pdos: dict[int, NodePdos] = field(default_factory=dict)
    """Per node, the PDOs in force after configuration where they differ from the ones asked for
    (a drive whose mapping is fixed or refused the change: its own mapping, used as it is)."""
    kept_mappings: dict[int, list[str]] = field(default_factory=dict)
    """Per node, which PDOs kept the drive's mapping and why (one line each)."""


# --- discovery and identity -----------------------------------------------------------------
def discover(nmt: NmtMaster, sdos: Mapping[int, SdoClient], timeout_s: float, report: BringUpReport) -> None:
    """Reset communication of all nodes, wait for their boot-ups, ask the silent ones for 0x1000."""
    nmt.command(NmtCommand.RESET_COMMUNICATION, 0)
    report.booted |= set(nmt.wait_bootup(sdos.keys(), timeout_s))
    missing = []
    for n, sdo in sdos.items():
        try:
            report.device_type[n] = sdo.read(OD_DEVICE_TYPE, 0)
        except SdoAbortError as exc:
            missing.append((n, exc))
            continue
        if n not in report.booted:
            report.answered.add(n)
    if missing:
        text = "; ".join(str(exc) for _, exc in missing)  # each names its node
        raise BringUpError(f"nodes {[n for n, _ in missing]} not found (no boot-up, no SDO answer): {text}") from missing[0][1]


def check_identity(sdo: SdoClient, vendor_id: int, product_code: int) -> None:
    """Compare 0x1018:01 vendor id and 0x1018:02 product code with the expected values."""
    vendor = _step(sdo, "identity", lambda: sdo.read(OD_IDENTITY, 1))
    product = _step(sdo, "identity", lambda: sdo.read(OD_IDENTITY, 2))
    if (vendor, product) != (vendor_id, product_code):
        raise BringUpError(
            f"node {sdo.node_id}: identity 0x1018 vendor 0x{vendor:08X} product 0x{product:08X}, "
            f"expected vendor 0x{vendor_id:08X} product 0x{product_code:08X}")


# --- PDO configuration (CiA 301 §7.4.8, mapping procedure) -----------------------------------
def configure_pdo(sdo: SdoClient, comm_index: int, map_index: int, config: PdoConfig) -> None:
    """Disable (COB-ID bit 31), set transmission type, clear mapping, write entries, count, enable."""
    def go() -> None:
        sdo.write(comm_index, 1, config.cob_entry | PDO_COB_DISABLED)
        sdo.write(comm_index, 2, config.transmission_type)
        sdo.write(map_index, 0, 0)
        for k, entry in enumerate(config.mapping.entries, start=1):
            sdo.write(map_index, k, entry.to_raw())
        sdo.write(map_index, 0, len(config.mapping.entries))
        if config.enabled:
            sdo.write(comm_index, 1, config.cob_entry)
    _step(sdo, f"PDO 0x{comm_index:04X}/0x{map_index:04X}", go)


def disable_pdo(sdo: SdoClient, comm_index: int) -> None:
    """Set bit 31 of a PDO's COB-ID entry; a PDO the device does not have is fine."""
    if comm_index not in sdo.dictionary.indices:
        return  # not in its EDS: nothing to disable (and nothing to ask)
    try:
        cob = sdo.read(comm_index, 1)
        if not cob & PDO_COB_DISABLED:
            sdo.write(comm_index, 1, cob | PDO_COB_DISABLED)
    except SdoAbortError as exc:
        if exc.code not in (SdoAbort.OBJECT_MISSING, SdoAbort.SUBINDEX_MISSING):
            raise BringUpError(f"node {sdo.node_id}: cannot disable PDO 0x{comm_index:04X}: {exc}") from exc


#: Aborts by which a drive says that a PDO's mapping cannot be changed (fixed, or not this way):
#: read-only sub-index 0 or entry, object not mappable, PDO length exceeded (CiA 301).
REFUSED_MAPPING = (SdoAbort.READ_ONLY, SdoAbort.NOT_MAPPABLE, SdoAbort.PDO_LENGTH)


def read_mapping(sdo: SdoClient, map_index: int) -> PdoMapping:
    """The mapping a PDO has now (sub 0 count, entries 1..count), signedness from the node's EDS."""
    count = sdo.read(map_index, 0)
    entries = []
    for k in range(1, count + 1):
        e = MapEntry.from_raw(sdo.read(map_index, k))
        if not e.is_dummy:
            o = sdo.dictionary.get(e.index, e.sub)
            e = MapEntry(e.index, e.sub, e.bit_length, bool(o is not None and o.signed))
        entries.append(e)
    return PdoMapping(tuple(entries))


def _offered(sdo: SdoClient, base_comm: int) -> int:
    """How many PDOs of this direction the node's EDS has (0x1800.. or 0x1400.. present)."""
    return sum(1 for k in range(PDOS_PER_DIRECTION) if base_comm + k in sdo.dictionary.indices)


def _entries_text(m: PdoMapping) -> str:
    return "[" + ", ".join(f"0x{e.index:04X}:{e.sub:02X}" for e in m.entries) + "]"


def _drive(sdo: SdoClient, binding: DriveBinding | None) -> str:
    return f"node {sdo.node_id}" + (f" ({binding.profile.name}, EDS {binding.eds.name})" if binding is not None else "")


def _keep_existing(sdo: SdoClient, comm_index: int, map_index: int, cfg: PdoConfig, existing: PdoMapping) -> PdoConfig:
    """The drive's own mapping, with the asked COB-ID and transmission type (enabled)."""
    kept = PdoConfig(cfg.cob_id, existing, cfg.transmission_type, cfg.enabled)

    def go() -> None:
        sdo.write(comm_index, 1, kept.cob_entry | PDO_COB_DISABLED)
        sdo.write(comm_index, 2, kept.transmission_type)
        if kept.enabled:
            sdo.write(comm_index, 1, kept.cob_entry)
    _step(sdo, f"PDO 0x{comm_index:04X}", go)
    return kept


def configure_pdos(sdo: SdoClient, pdos: NodePdos, binding: DriveBinding | None = None,
                   report: BringUpReport | None = None, *, budget: tuple[float, float] | None = None) -> NodePdos:
    """Configure the node's TPDOs and RPDOs in order (0x1800.., 0x1400..), disable the others, and
    return the PDOs in force.

    Each PDO's mapping is read first: one the drive already has is left as it is (only its
    COB-ID and transmission type are written). Where writing the mapping is refused (aborts
    0x06010002, 0x06040041, 0x06040042: fixed, or not this way) the drive's own mapping is kept
    and used if, all PDOs together, the node still carries every signal its profile needs (the
    master decodes whatever the drive maps, in the drive's order, skipping objects of no signal);
    a TPDO's asked objects that the kept mapping lacks move to the next TPDOs that take them
    (the drive's spare TPDOs too), and objects a TPDO in force already carries are not asked
    twice. Otherwise ``BringUpError`` names the drive, the PDO, what it maps and what would fit. Asking for more PDOs than the
    drive's EDS has is a ``BringUpError`` too, with the node's bus budget if ``budget`` (rate in
    Hz, bit rate in bit/s) is given.
    """
    used: dict[int, list[PdoConfig]] = {OD_TPDO_COMM: [], OD_RPDO_COMM: []}
    refusals: list[str] = []  # which PDO refused what, and what it keeps
    for base_comm, base_map, configs in ((OD_TPDO_COMM, OD_TPDO_MAP, pdos.tpdos), (OD_RPDO_COMM, OD_RPDO_MAP, pdos.rpdos)):
        kind = "TPDO" if base_comm == OD_TPDO_COMM else "RPDO"
        offered = _offered(sdo, base_comm)
        if len(configs) > offered:
            bits = sum(c.mapping.bit_length for c in configs)
            share = ""
            if budget is not None and budget[0] > 0 and budget[1] > 0:
                s = busload.per_node({pdos.node_id: pdos}, budget[0], budget[1])[pdos.node_id]
                share = (f"; as asked the node's PDOs take {s.frames} frames, {s.bits_per_cycle:.0f} bits a cycle, "
                         f"{100 * s.load:.1f} % of the {budget[1]:.0f} bit/s bus at {budget[0]:g} Hz")
            raise BringUpError(
                f"{_drive(sdo, binding)}: the layout asks for {len(configs)} {kind}s ({bits} bits of signals), "
                f"the drive has {offered} (0x{base_comm:04X}..0x{base_comm + offered - 1:04X} in its EDS){share}: map "
                f"fewer signals per joint (bus.pdo.nodes) or fewer PDOs; 'hilbridge busload --config FILE' gives the budget")
        carried: set[tuple[int, int]] = set()  # objects a TPDO in force carries already
        displaced: list[MapEntry] = []  # objects asked of a TPDO that kept the drive's mapping
        slots = offered if kind == "TPDO" else len(configs)
        for k in range(slots):
            comm, mapi = base_comm + k, base_map + k
            if kind == "TPDO":
                cfg = _tpdo_plan(configs[k] if k < len(configs) else None, k, pdos.node_id, carried, displaced)
                if cfg is None:
                    disable_pdo(sdo, comm)
                    continue
            else:
                cfg = configs[k]
            existing = _step(sdo, f"reading {kind}{k + 1} mapping 0x{mapi:04X}", lambda: read_mapping(sdo, mapi))
            if existing == cfg.mapping:
                used[base_comm].append(_keep_existing(sdo, comm, mapi, cfg, existing))
                carried |= {e.key for e in existing.objects}
                continue
            try:
                configure_pdo(sdo, comm, mapi, cfg)
                used[base_comm].append(cfg)
                carried |= {e.key for e in cfg.mapping.objects}
            except BringUpError as err:
                cause = err.__cause__
                if not (isinstance(cause, SdoAbortError) and cause.code in REFUSED_MAPPING):
                    raise
                known = binding.by_key if binding is not None else signal_table.BY_KEY
                alien = [e for e in existing.objects if e.key not in known]
                if kind == "RPDO" and alien:  # the master would have to make up their values
                    raise BringUpError(
                        f"{_drive(sdo, binding)}: {kind}{k + 1} 0x{mapi:04X} refused {_entries_text(cfg.mapping)} "
                        f"(abort 0x{cause.code:08X}) and maps {_entries_text(existing)}: "
                        f"{_entries_text(PdoMapping(tuple(alien)))} carry no signal of the profile, the master cannot "
                        f"command them; a fitting RPDO maps {_entries_text(cfg.mapping)}") from cause
                useless = kind == "TPDO" and not any(e.key in known for e in existing.objects)
                if useless:  # it would only load the bus: off
                    disable_pdo(sdo, comm)
                else:
                    used[base_comm].append(_keep_existing(sdo, comm, mapi, cfg, existing))
                    carried |= {e.key for e in existing.objects}
                moved = [e for e in cfg.mapping.objects if e.key not in carried] if kind == "TPDO" else []
                displaced += moved
                refusals.append(f"{kind}{k + 1} 0x{mapi:04X} refused {_entries_text(cfg.mapping)} "
                                f"(abort 0x{cause.code:08X}) and maps {_entries_text(existing)}")
                if report is not None:
                    tail = f"; {_entries_text(PdoMapping(tuple(moved)))} go in a later TPDO if one takes them" if moved else ""
                    what = ("it maps no signal of the profile and is disabled" if useless
                            else "is used")
                    report.kept_mappings.setdefault(sdo.node_id, []).append(
                        f"{kind}{k + 1} 0x{mapi:04X}: the drive refused {_entries_text(cfg.mapping)} "
                        f"(abort 0x{cause.code:08X}); its own {_entries_text(existing)} {what}{tail}")
        for k in range(slots, PDOS_PER_DIRECTION):
            disable_pdo(sdo, base_comm + k)
    out = NodePdos(pdos.node_id, tuple(used[OD_TPDO_COMM]), tuple(used[OD_RPDO_COMM]))
    if refusals:
        _check_carried(sdo, out, binding, refusals)
    return out


def _tpdo_plan(asked: PdoConfig | None, k: int, node_id: int, carried: set[tuple[int, int]],
               displaced: list[MapEntry]) -> PdoConfig | None:
    """TPDO k as it is to be asked of the drive: the asked one without the objects an earlier TPDO
    in force carries already, and then as many of the ``displaced`` objects (asked of a TPDO whose
    fixed mapping did not have them; taken from the list) as fit 64 bits. None: nothing left for it."""
    entries = [e for e in (asked.mapping.entries if asked is not None else ()) if e.key not in carried]
    while displaced and sum(e.bit_length for e in entries) + displaced[0].bit_length <= pdo_codec.MAX_PDO_BITS:
        entries.append(displaced.pop(0))
    if not entries:
        return None
    if asked is not None:
        return PdoConfig(asked.cob_id, PdoMapping(tuple(entries)), asked.transmission_type, asked.enabled)
    return PdoConfig(FunctionCode.TPDO1 + 0x100 * k + node_id, PdoMapping(tuple(entries)))


def _check_carried(sdo: SdoClient, used: NodePdos, binding: DriveBinding | None, refusals: list[str]) -> None:
    """``BringUpError`` unless the PDOs in force carry every signal the node's profile needs."""
    by_key = binding.by_key if binding is not None else {s.key: s for s in signal_table.SIGNALS}
    needed = binding.needed if binding is not None else tuple(s.name for s in signal_table.SIGNALS if s.needed)
    carried = {by_key[e.key].name for p in used.tpdos + used.rpdos for e in p.mapping.objects if e.key in by_key}
    missing = [x for x in needed if x not in carried]
    if not missing:
        return
    sig = binding.by_name if binding is not None else signal_table.BY_NAME
    would = ", ".join(f"{x} (0x{sig[x].index:04X}:{sig[x].sub:02X}, {sig[x].bits} bits)" for x in missing)
    raise BringUpError(f"{_drive(sdo, binding)}: {'; '.join(refusals)}: the PDOs in force do not carry {missing} "
                       f"and no other PDO of the drive took them; a PDO that would fit maps {would}: free a PDO "
                       f"the drive lets change (fewer signals in bus.pdo.nodes), or use a profile whose PDOs are "
                       f"the drive's own")


def torque_limit_permille(limit_nm: float, rated_mnm: int) -> int | None:
    """0x6072 (per mille of rated torque, UNSIGNED16) for a limit in N m, rounded down so that
    the drive never allows more than asked; None if it does not fit or the rated torque is 0."""
    if rated_mnm <= 0 or not 0 <= limit_nm < float("inf"):
        return None
    permille = math.floor(limit_nm * 1e6 / rated_mnm + 1e-9)
    return permille if permille <= 0xFFFF else None


def configure_drive(sdo: SdoClient, config: BringUpConfig) -> None:
    """Parameters: cyclic synchronous torque, torque limit, heartbeats, loss-of-master reaction."""
    def go() -> None:
        sdo.write(OD_MODES_OF_OPERATION, 0, OperationMode.CYCLIC_SYNC_TORQUE)
        rated_mnm = sdo.read(OD_RATED_TORQUE, 0)
        limit_nm = config.torque_limit_for(sdo.node_id)
        permille = torque_limit_permille(limit_nm, rated_mnm)
        if permille is None:
            raise BringUpError(f"node {sdo.node_id}: torque limit {limit_nm} N m does not fit 0x6072 "
                               f"(rated torque 0x6076 = {rated_mnm} mN m)")
        sdo.write(OD_MAX_TORQUE, 0, permille)
        sdo.write(OD_ABORT_CONNECTION, 0, config.abort_connection)
        consumer_ms = round(config.consumer_time_s * 1e3)
        sdo.write(OD_CONSUMER_HEARTBEAT, 1, (config.master_id << 16) | consumer_ms)
        sdo.write(OD_PRODUCER_HEARTBEAT, 0, round(config.drive_heartbeat_s * 1e3))
        write_encoder_limits(sdo, config.link_speed_limit_rad_per_s, config.deflection_limit_rad)
    _step(sdo, "parameters", go)


# --- CiA 402 enable -------------------------------------------------------------------------
def read_state(sdo: SdoClient) -> Cia402State:
    return state_from_statusword(sdo.read(OD_STATUSWORD, 0))


def _command_and_wait(sdo: SdoClient, command: int, want: Cia402State, timeout_s: float) -> None:
    sdo.write(OD_CONTROLWORD, 0, command)
    deadline = time.monotonic() + timeout_s
    while (state := read_state(sdo)) != want:
        if state == Cia402State.FAULT:
            raise NodeFaultError(sdo.node_id, None, f"node {sdo.node_id}: drive went to Fault after controlword 0x{command:04X}")
        if time.monotonic() > deadline:
            raise BringUpError(f"node {sdo.node_id}: after controlword 0x{command:04X} the drive is {state.name}, "
                               f"expected {want.name} within {timeout_s} s")
        time.sleep(0.002)


def enable_drive(sdo: SdoClient, timeout_s: float, report: BringUpReport | None = None) -> None:
    """Fault reset if in Fault, then shutdown -> switch on -> enable operation, checking the statusword."""
    def go() -> None:
        state = read_state(sdo)
        if state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
            sdo.write(OD_CONTROLWORD, 0, Command.DISABLE_VOLTAGE)  # bit 7 low, so the reset is a rising edge
            _command_and_wait(sdo, Command.FAULT_RESET, Cia402State.SWITCH_ON_DISABLED, timeout_s)
            if report is not None:
                report.fault_resets.add(sdo.node_id)
        elif state == Cia402State.OPERATION_ENABLED:
            return
        _command_and_wait(sdo, Command.SHUTDOWN, Cia402State.READY_TO_SWITCH_ON, timeout_s)
        _command_and_wait(sdo, Command.SWITCH_ON, Cia402State.SWITCHED_ON, timeout_s)
        _command_and_wait(sdo, Command.ENABLE_OPERATION, Cia402State.OPERATION_ENABLED, timeout_s)
    _step(sdo, "CiA 402 enable", go)


# --- all together ---------------------------------------------------------------------------
def bring_up(
    nmt: NmtMaster,
    sdos: Mapping[int, SdoClient],
    layout_nodes: Mapping[int, NodePdos],
    config: BringUpConfig,
    report: BringUpReport,
    *,
    start_master_heartbeat: bool = True,
    bindings: Mapping[int, DriveBinding] | None = None,
) -> BringUpReport:
    """Discovery, identity, PDOs, parameters, master heartbeat, NMT start, enable; fills ``report``
    (``report.pdos``: the nodes whose PDOs in force differ from ``layout_nodes``)."""
    discover(nmt, sdos, config.bootup_timeout_s, report)
    for n, sdo in sdos.items():
        vendor, product = config.identity_for(n)
        check_identity(sdo, vendor, product)
        in_force = configure_pdos(sdo, layout_nodes[n], (bindings or {}).get(n), report,
                                  budget=(config.rate_hz, config.bitrate_bit_per_s))
        if in_force != layout_nodes[n]:
            report.pdos[n] = in_force
        configure_drive(sdo, config)
        report.configured.add(n)
    if start_master_heartbeat:
        # before NMT start: the consumer of each drive is armed and must hear us from now on
        nmt.start_heartbeat(config.master_heartbeat_s, config.master_id)
    for n in sdos:
        nmt.command(NmtCommand.START, n)
        report.started.add(n)
    for n, sdo in sdos.items():
        enable_drive(sdo, config.enable_timeout_s, report)
        report.enabled.add(n)
    return report


def _step(sdo: SdoClient, what: str, fn):
    try:
        return fn()
    except (BringUpError, NodeFaultError, BusError):
        raise  # already say what they are (a bus error is no fault of this node)
    except SdoAbortError as exc:
        raise BringUpError(f"node {sdo.node_id}: {what} failed: {without_node(exc, sdo.node_id)}") from exc
    except HilbridgeError as exc:
        raise BringUpError(f"node {sdo.node_id}: {what} failed: {without_node(exc, sdo.node_id)}") from exc
