"""PDO engine of one drive (CiA 301 §7.2.2): RPDOs in, TPDOs out, at SYNC (§7.2.5).

RPDOs of a synchronous transmission type (0..240) are kept until the next SYNC, the latest per
RPDO winning, and written into the dictionary there (lowest RPDO number first); those of types
254/255 are written at once. An RPDO shorter than its mapping is not processed (EMCY 0x8210).
RPDO timeout (vendor object 0x2010, in SYNC periods; 0 disables it): armed by the first RPDO
after NMT start, it fires when more SYNCs than that pass without one, reports a communication
error once and disarms. TPDOs of type n (1..240) go out at every n-th SYNC.

PDOs exist only in NMT operational: the engine is told by ``start`` (entered operational),
``stop`` (left it: pending RPDO data dropped) and ``reset`` (communication reset); outside
operational it neither takes nor sends a PDO. The PDO parameters 0x1400..0x1BFF are compiled by
``pdo_rules`` and the compiled form is cached until ``store.pdo_version`` moves, so that a
remapping takes effect at the very next frame or SYNC.
"""

from __future__ import annotations

from collections.abc import Callable

from hilbridge.protocol import pdo
from hilbridge.protocol.constants import (
    OD_CONTROLWORD, OD_MOTOR_TORQUE_CMD, OD_RPDO_MAP, OD_RPDO_MAX_MISSED, OD_TARGET_TORQUE, EmcyCode, ErrorRegister,
)
from hilbridge.protocol.frames import Frame

from . import pdo_rules
from .counters import NodeCounters
from .emcy import EmcySignal
from .objects import ObjectStore


class PdoEngine:
    """RPDO reception, pending data, RPDO timeout and TPDO transmission of one node.

    Args:
        store: the node's object dictionary (PDO parameters, mapped objects, 0x2010); the engine
            installs the PDO parameter write rules (``pdo_rules.install``) on it.
        emit: where frames go (the node's output, in order with the other parts' frames).
        counters: the node's counters (``tpdos_sent``, ``rpdos_received``,
            ``rpdo_length_errors``, ``rpdo_timeouts``).
        emcy: the node's EMCY producer (the RPDO length error).
        on_controlword: called after an RPDO that maps the controlword 0x6040 was written.
        on_torque_command: called with 0x2000 or 0x6071 for each mapped torque command written
            (the latest one written is the torque source), before ``on_controlword``.
        on_comm_error: called with (EMCY code, reason) when the RPDO timeout fires.
    """

    def __init__(self, store: ObjectStore, emit: Callable[[Frame], None], counters: NodeCounters, emcy: EmcySignal, *,
                 on_controlword: Callable[[], None], on_torque_command: Callable[[int], None],
                 on_comm_error: Callable[[int, str], None]):
        pdo_rules.install(store)
        self._store = store
        self._emit = emit
        self._counters = counters
        self._emcy = emcy
        self._on_controlword = on_controlword
        self._on_torque_command = on_torque_command
        self._on_comm_error = on_comm_error
        self._pdos: pdo_rules.CompiledPdos | None = None  # rebuilt when store.pdo_version moves
        self._operational = False
        self._pending: dict[int, bytes] = {}  # RPDO number -> data of its latest frame since SYNC
        self._missed = 0  # SYNCs since the last RPDO
        self._armed = False  # RPDO timeout armed
        self._tpdo_syncs = [0] * pdo_rules.N_PDOS  # SYNCs since each TPDO was last sent
        self.reset()

    # ------------------------------------------------------------------ NMT
    def reset(self) -> None:
        """Communication reset: no PDOs, nothing pending, timeout disarmed, TPDO counts 0."""
        self._operational = False
        self._pending = {}
        self._missed = 0
        self._armed = False
        self._tpdo_syncs = [0] * pdo_rules.N_PDOS

    def start(self) -> None:
        """NMT operational entered (or a start repeated): PDOs on, RPDO timeout disarmed."""
        self._operational = True
        self._armed, self._missed = False, 0

    def stop(self) -> None:
        """NMT operational left: PDOs off, RPDO data not yet applied dropped."""
        self._operational = False
        self._pending.clear()

    # ------------------------------------------------------------------ compiled layout
    def plan(self) -> pdo_rules.CompiledPdos:
        """The compiled PDO parameters, rebuilt after any write to 0x1400..0x1BFF."""
        c = self._pdos
        if c is None or c.version != self._store.pdo_version:
            c = self._pdos = pdo_rules.compile_pdos(self._store)
        return c

    def listens_to(self, cob_id: int) -> bool:
        """Whether an enabled RPDO has this COB-ID (in any NMT state)."""
        return cob_id in self.plan().rx_by_cob

    # ------------------------------------------------------------------ RPDO
    def receive(self, frame: Frame) -> None:
        """A frame that may be one of this node's RPDOs (ignored outside operational)."""
        if not self._operational:
            return
        r = self.plan().rx_by_cob.get(frame.cob_id)
        if r is None:
            return
        if len(frame.data) < r.byte_length:
            self._counters.rpdo_length_errors += 1
            self._emcy.signal(EmcyCode.PDO_LENGTH, ErrorRegister.COMMUNICATION)
            return
        self._counters.rpdos_received += 1
        if r.transmission_type <= 240:
            self._pending[r.k] = frame.data  # latest before the SYNC wins
        else:
            self._write(r.k, frame.data)
            self._armed, self._missed = True, 0

    def apply_at_sync(self) -> None:
        """At SYNC: write the pending RPDO data, then check the RPDO timeout."""
        if not self._operational:
            return
        pending = self._pending
        if pending:
            for k, data in sorted(pending.items()):
                self._write(k, data)
            pending.clear()
            self._armed, self._missed = True, 0
        elif self._armed:
            self._missed += 1
            allowed = int(self._store.get(OD_RPDO_MAX_MISSED))
            if allowed and self._missed > allowed:
                self._armed = False
                self._counters.rpdo_timeouts += 1
                self._on_comm_error(EmcyCode.RPDO_TIMEOUT, f"no RPDO for {self._missed} SYNC cycles")

    def _write(self, k: int, data: bytes) -> None:
        r = self.plan().rx[k]
        if r is not None and len(data) >= r.byte_length:
            pairs = r.unpack(data)
        else:  # disabled or remapped since it came in: the mapping in force now, as it is
            mapping = pdo_rules.mapping_of(self._store, OD_RPDO_MAP + k)
            pairs = [((e.index, e.sub), v) for e, v in zip(mapping.objects, pdo.unpack(mapping, data))]
        cw_written = False
        st = self._store
        for (index, sub), v in pairs:
            st.set(index, sub, v)
            if index == OD_CONTROLWORD:
                cw_written = True
            elif index == OD_MOTOR_TORQUE_CMD or index == OD_TARGET_TORQUE:
                self._on_torque_command(index)
        if cw_written:
            self._on_controlword()

    # ------------------------------------------------------------------ TPDO
    def transmit_at_sync(self) -> None:
        """At SYNC, after the drive has updated its objects: send the TPDOs due."""
        if not self._operational:
            return
        values = self._store.values
        counts = self._tpdo_syncs
        for t in self.plan().tx:
            k = t.k
            counts[k] += 1
            if counts[k] < t.every:
                continue
            counts[k] = 0
            self._emit(Frame(t.cob_id, t.pack(values)))
            self._counters.tpdos_sent += 1
