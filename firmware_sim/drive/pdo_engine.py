"""PDO engine of one drive (CiA 301 §7.2.2): RPDOs in, TPDOs out, at SYNC (§7.2.5).

RPDOs of a synchronous transmission type (0..240) are kept until the next SYNC, the latest per
RPDO winning, and written into the dictionary there (lowest RPDO number first); those of types
254/255 are written at once. An RPDO shorter than its mapping is not processed (EMCY 0x8210).
RPDO timeout (vendor object 0x2010, in SYNC periods; 0 disables it): armed by the first RPDO
after NMT start, it fires when more SYNCs than that pass without one, reports a communication
error once and disarms. TPDOs of type n (1..240) go out at every n-th SYNC; with the SYNC
counter in use (0x1019 > 1) and a SYNC start value (sub 6), the first at the SYNC whose counter
is the start value. Type 0 (acyclic synchronous): at a SYNC when the mapped data changed since the
TPDO was last sent. Types 254/255 (event-driven): as soon as the mapped data changed (looked at
after every frame handled, every SYNC and every tick) and every event timer (sub 5, ms; 0: never),
never sooner than the inhibit time (sub 3, 100 us) after the previous one.

SYNC: the synchronous window 0x1007 (us; 0: none): a synchronous RPDO received later than that
after the SYNC is discarded (counted), as CiA 301 allows. SYNC loss: with 0x1006 communication
cycle period (us) set, once a SYNC came in operational, more than 0x2010 periods of 0x1006
without a SYNC (looked at in ``tick``) report a communication error (EMCY 0x8100) once; the next
SYNC arms it again.
0x1019 may be written only while 0x1006 is 0 (0x08000022) and only 0, 2..240 (0x06090030).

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
    OD_COMM_CYCLE_PERIOD, OD_CONTROLWORD, OD_MOTOR_TORQUE_CMD, OD_RPDO_MAP, OD_RPDO_MAX_MISSED, OD_SYNC_OVERFLOW,
    OD_SYNC_WINDOW, OD_TARGET_TORQUE, EmcyCode, ErrorRegister, SdoAbort,
)
from hilbridge.protocol.frames import Frame

from . import pdo_rules
from .counters import NodeCounters
from .emcy import EmcySignal
from .objects import ObjectStore, Value

_WINDOW, _OVERFLOW = (OD_SYNC_WINDOW, 0), (OD_SYNC_OVERFLOW, 0)
_CYCLE, _MAX_MISSED = (OD_COMM_CYCLE_PERIOD, 0), (OD_RPDO_MAX_MISSED, 0)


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
        #: per RPDO of the compiled layout: whether its data may be stored directly (_direct_write)
        self._direct: list[bool | None] = [None] * pdo_rules.N_PDOS
        self._operational = False
        self._pending: dict[int, bytes] = {}  # RPDO number -> data of its latest frame since SYNC
        self._missed = 0  # SYNCs since the last RPDO
        self._armed = False  # RPDO timeout armed
        self._tpdo_syncs = [0] * pdo_rules.N_PDOS  # SYNCs since each TPDO was last sent
        self._last_data: list[bytes | None] = [None] * pdo_rules.N_PDOS  # what each TPDO last sent
        self._last_sent_s: list[float | None] = [None] * pdo_rules.N_PDOS
        self._started = [False] * pdo_rules.N_PDOS  # the SYNC start value was seen
        self._last_sync_s: float | None = None  # the last SYNC in operational (SYNC loss armed)
        store.validators[OD_SYNC_OVERFLOW] = self._check_overflow
        self.reset()

    # ------------------------------------------------------------------ NMT
    def reset(self) -> None:
        """Communication reset: no PDOs, nothing pending, timeout disarmed, TPDO counts 0."""
        self._operational = False
        self._pending = {}
        self._missed = 0
        self._armed = False
        self._tpdo_syncs = [0] * pdo_rules.N_PDOS
        self._forget_sent()

    def _forget_sent(self) -> None:
        self._last_data = [None] * pdo_rules.N_PDOS
        self._last_sent_s = [None] * pdo_rules.N_PDOS
        self._started = [False] * pdo_rules.N_PDOS
        self._last_sync_s = None

    def start(self) -> None:
        """NMT operational entered (or a start repeated): PDOs on, RPDO timeout disarmed."""
        if not self._operational:
            self._forget_sent()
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
            self._direct = [None] * pdo_rules.N_PDOS
        return c

    def listens_to(self, cob_id: int) -> bool:
        """Whether an enabled RPDO has this COB-ID (in any NMT state)."""
        return cob_id in self.plan().rx_by_cob

    # ------------------------------------------------------------------ RPDO
    def receive(self, frame: Frame, now_s: float = 0.0) -> None:
        """A frame that may be one of this node's RPDOs (ignored outside operational)."""
        if not self._operational:
            return
        r = self.plan().rx_by_cob.get(frame.cob_id)
        if r is None:
            return
        if r.transmission_type <= 240 and self._last_sync_s is not None:
            window_s = int(self._store.values[_WINDOW]) * 1e-6
            if window_s and now_s - self._last_sync_s > window_s:
                self._counters.rpdos_outside_window += 1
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

    def apply_at_sync(self, now_s: float = 0.0) -> None:
        """At SYNC: write the pending RPDO data, then check the RPDO timeout."""
        if not self._operational:
            return
        self._last_sync_s = now_s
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
        plan = self.plan()
        r = plan.rx[k]
        st = self._store
        if r is not None and len(data) >= r.byte_length:
            direct = self._direct[k]
            if direct is None:
                direct = self._direct[k] = _direct_write(st, r)
            keys, raw = r.codec.keys, r.codec.unpack(data)
        else:  # disabled or remapped since it came in: the mapping in force now, as it is
            direct = False
            mapping = pdo_rules.mapping_of(st, OD_RPDO_MAP + k)
            keys, raw = tuple((e.index, e.sub) for e in mapping.objects), pdo.unpack(mapping, data)
        # the usual mapping (cyclic objects only) is stored without set()'s checks
        values, put = st.values, st.set
        cw_written = False
        for key, v in zip(keys, raw):
            if direct:
                values[key] = v
            else:
                put(key[0], key[1], v)
            index = key[0]
            if index == OD_CONTROLWORD:
                cw_written = True
            elif index == OD_MOTOR_TORQUE_CMD or index == OD_TARGET_TORQUE:
                self._on_torque_command(index)
        if cw_written:
            self._on_controlword()

    # ------------------------------------------------------------------ TPDO
    def transmit_at_sync(self, counter: int | None = None, now_s: float = 0.0) -> None:
        """At SYNC (``counter``: its counter byte, None without), after the drive has updated its
        objects: send the TPDOs due."""
        if not self._operational:
            return
        values = self._store.values
        counts = self._tpdo_syncs
        if counter is not None and int(values[_OVERFLOW]) < 2:
            counter = None  # the node does not use the counter (0x1019 0): a SYNC like any other
        plan = self.plan()
        emit = self._emit
        for t in plan.tx:
            k, ttype = t.k, t.transmission_type
            if ttype == 1 and not t.start:  # every SYNC: the cyclic case, first
                emit(Frame(t.cob_id, t.pack(values)))
                counts[k] = 0
                self._counters.tpdos_sent += 1
                continue
            if ttype == 0:
                data = t.pack(values)
                if data != self._last_data[k]:
                    self._send(t, data, now_s)
                continue
            if ttype > 240:
                continue
            if counter is not None and t.start and not self._started[k]:
                if counter != t.start:
                    continue
                self._started[k] = True
                counts[k] = t.every - 1  # this SYNC is the first: the TPDO goes now
            counts[k] += 1
            if counts[k] < t.every:
                continue
            counts[k] = 0
            self._emit(Frame(t.cob_id, t.pack(values)))
            self._counters.tpdos_sent += 1
        if plan.tx_events:
            self.transmit_events(now_s)

    def _send(self, t: pdo_rules.TxPdo, data: bytes, now_s: float) -> None:
        self._emit(Frame(t.cob_id, data))
        self._last_data[t.k] = data
        self._last_sent_s[t.k] = now_s
        self._counters.tpdos_sent += 1

    @property
    def has_events(self) -> bool:
        """Event-driven TPDOs exist and PDOs are on: look for changes after every frame."""
        return self._operational and bool(self.plan().tx_events)

    def transmit_events(self, now_s: float) -> None:
        """Send the event-driven TPDOs whose data changed or whose event timer expired, if their
        inhibit time has passed (a change within the inhibit time goes out when it has)."""
        if not self._operational:
            return
        values = self._store.values
        for t in self.plan().tx_events:
            k = t.k
            data, last_s = t.pack(values), self._last_sent_s[k]
            if last_s is not None and now_s - last_s < t.inhibit_s:
                continue
            timer = t.event_s > 0 and (last_s is None or now_s - last_s >= t.event_s)
            if timer or data != self._last_data[k]:
                self._send(t, data, now_s)

    def tick(self, now_s: float) -> None:
        """Time-driven PDO work: event-driven TPDOs (event timer, inhibit), the SYNC loss."""
        if not self._operational:
            return
        if self.plan().tx_events:
            self.transmit_events(now_s)
        values = self._store.values
        period_us = int(values[_CYCLE])
        last = self._last_sync_s
        if not period_us or last is None:
            return
        allowed = int(values[_MAX_MISSED])
        if allowed and now_s - last > allowed * period_us * 1e-6:
            self._last_sync_s = None  # reported once; the next SYNC arms it again
            self._counters.sync_losses += 1
            self._on_comm_error(EmcyCode.COMMUNICATION, f"no SYNC for {(now_s - last) * 1e3:.0f} ms "
                                                        f"(0x1006 = {period_us} us)")

    def _check_overflow(self, index: int, sub: int, value: Value) -> None:
        if int(self._store.get(OD_COMM_CYCLE_PERIOD)):
            raise self._store.abort(index, sub, SdoAbort.CANNOT_STORE_STATE)
        if int(value) == 1 or int(value) > 240:
            raise self._store.abort(index, sub, SdoAbort.INVALID_VALUE)


def _direct_write(store: ObjectStore, r: pdo_rules.RxPdo) -> bool:
    """Whether ``store.set`` of each object of RPDO ``r`` is a plain store: every mapped object
    exists and none is a PDO parameter (whose write moves ``store.pdo_version``)."""
    return all(key in store.values and not 0x1400 <= key[0] < 0x1C00 for key in r.codec.keys)
