"""PDO (CiA 301 §7.2.2, objects 0x1400..0x1BFF), EMCY (§7.2.7, 0x1001, 0x1003, 0x1014, 0x1015)
and SYNC (§7.2.5, 0x1005, 0x1006, 0x1007, 0x1019).

The PDO checks work on TPDO1 and RPDO1 of the node; a check that remaps a PDO (with the CiA 301
procedure: disable, count 0, entries, count, enable) takes the first TPDO or RPDO whose mapping
the node lets change (CiA 301 allows fixed mappings: a drive may refuse the count with abort
0x06010002, the generic CiA 402 drive does for TPDO1 and RPDO1), and is n/a where every mapping
is fixed. The checks restore nothing: every check starts from NMT reset node.
"""

from __future__ import annotations

import time

from hilbridge.protocol import codec
from hilbridge.protocol.constants import NmtCommand, SdoAbort as A
from hilbridge.protocol.frames import Frame

from .framework import S, Context, check

PDO_COMM = "CiA 301 §7.5.2.35/37 (PDO communication parameter)"
PDO_MAP = "CiA 301 §7.5.2.36/38 (PDO mapping parameter)"
PDO_TX = "CiA 301 §7.2.2.2 (PDO transmission types)"
EMCY = "CiA 301 §7.2.7 (EMCY)"
SYNC = "CiA 301 §7.2.5 (SYNC)"
DISABLED = 0x8000_0000
STATUSWORD_ENTRY = 0x6041_0010


def _tpdo1(ctx: Context) -> int:
    cob = ctx.tpdo_cob(0)
    ctx.need(cob is not None, "TPDO1 is not enabled")
    assert cob is not None
    return cob


def _open_map(ctx: Context, comm: int = 0x1800) -> int:
    """The mapping of the first PDO from ``comm`` on (0x1800: TPDOs, 0x1400: RPDOs) that the node
    lets change, opened: the PDO disabled, its count 0. Returns its communication index. A PDO
    whose count is refused with 0x06010002 (a fixed mapping) is skipped; n/a when all are."""
    kind = "TPDO" if comm >= 0x1800 else "RPDO"
    fixed = []
    for c in range(comm, (comm & 0xFF00) + 4):
        if not ctx.has(c, 1):
            continue
        entry = ctx.read(c, 1)
        if not ctx.try_write(c, 1, entry | DISABLED, 4).ok:
            fixed.append(f"0x{c:04X}")  # cannot even be disabled: not to be remapped
            continue
        r = ctx.try_write(c + 0x200, 0, 0, 1)
        if r.ok:
            return c
        ctx.expect(r.answered and r.abort == A.READ_ONLY,
                   f"write of 0 to 0x{c + 0x200:04X}:00 of a disabled {kind} answered {r.describe()} "
                   "(a mapping is changeable or fixed: 0x06010002)")
        fixed.append(f"0x{c + 0x200:04X}")
        ctx.write(c, 1, entry, 4)  # as it was: enabled PDOs of a fixed mapping stay in use
    ctx.need(False, f"every {kind} mapping of the node is fixed ({', '.join(fixed) or 'none found'}: "
                    "sub-index 0 read-only, as CiA 301 allows)")
    raise AssertionError  # unreachable: need(False) raises


def _remap_tpdo1(ctx: Context, entries: list[int], ttype: int | None = None, *, inhibit: int | None = None,
                 event_ms: int | None = None) -> int:
    """A TPDO remapped to ``entries`` (and transmission type etc.) by the CiA 301 procedure and
    enabled: TPDO1, or the first one whose mapping the node lets change (:func:`_open_map`); its COB-ID."""
    comm = _open_map(ctx, 0x1800)
    entry = ctx.read(comm, 1)
    cob = entry & 0x7FF
    ctx.need(cob != 0, f"0x{comm:04X}:01 has no COB-ID to enable the TPDO with")
    for k, e in enumerate(entries, 1):
        ctx.write(comm + 0x200, k, e, 4)
    ctx.write(comm + 0x200, 0, len(entries), 1)
    if ttype is not None:
        ctx.write(comm, 2, ttype, 1)
    if inhibit is not None:
        ctx.require(comm, 3)
        ctx.write(comm, 3, inhibit, 2)
    if event_ms is not None:
        ctx.require(comm, 5)
        ctx.write(comm, 5, event_ms, 2)
    ctx.write(comm, 1, entry & ~DISABLED, 4)
    return cob


def _syncs_tpdos(ctx: Context, cob: int, n: int, *, counter: int | None = None) -> list[int]:
    """Send ``n`` SYNCs; the numbers (1-based) of those followed by the TPDO. After each SYNC an
    SDO upload is the barrier: a node answers in order, so a TPDO of that SYNC is in by then."""
    hits = []
    for k in range(1, n + 1):
        ctx.probe.drain()
        ctx.sync(None if counter is None else counter + k - 1)
        ctx.read(0x1000)
        if ctx.probe.expect(lambda f: f.cob_id == cob, 0.005) is not None:
            hits.append(k)
    return hits


@check("pdo.tpdo1_cob_id", "pdo", PDO_COMM + "; §7.3.5 pre-defined connection set", "TPDO1 COB-ID 0x180+n")
def tpdo1_cob(ctx: Context) -> None:
    ctx.fresh()
    cob = _tpdo1(ctx)
    ctx.expect(cob == 0x180 + ctx.node, f"0x{0x180 + ctx.node:03X}, got 0x{cob:03X}")


@check("pdo.rpdo1_cob_id", "pdo", PDO_COMM + "; §7.3.5 pre-defined connection set", "RPDO1 COB-ID 0x200+n")
def rpdo1_cob(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1400, 1)
    cob = ctx.read(0x1400, 1) & 0x7FF
    ctx.expect(cob == 0x200 + ctx.node, f"0x{0x200 + ctx.node:03X}, got 0x{cob:03X}")


@check("pdo.type_1", "pdo", PDO_TX + " type 1", "transmission type 1: one TPDO per SYNC")
def type_1(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 1)
    ctx.nmt(NmtCommand.START)
    hits = _syncs_tpdos(ctx, cob, 4)
    ctx.expect(hits == [1, 2, 3, 4], f"a TPDO after each of 4 SYNCs, got after {hits}")


@check("pdo.type_n", "pdo", PDO_TX + " types 2..240", "transmission type 3: a TPDO every third SYNC")
def type_n(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 3)
    ctx.nmt(NmtCommand.START)
    hits = _syncs_tpdos(ctx, cob, 9)
    ctx.expect(hits == [3, 6, 9], f"TPDOs after SYNCs 3, 6, 9, got {hits}")


@check("pdo.type_0", "pdo", PDO_TX + " type 0 (acyclic synchronous)",
       "transmission type 0: sent at a SYNC only when the mapped data changed")
def type_0(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 0)
    ctx.nmt(NmtCommand.START)
    _syncs_tpdos(ctx, cob, 1)  # a first transmission is allowed
    quiet = _syncs_tpdos(ctx, cob, 2)
    ctx.expect(quiet == [], f"no TPDO while the statusword stays, got after SYNC {quiet}")
    ctx.command(0x06)
    changed = _syncs_tpdos(ctx, cob, 2)
    ctx.expect(changed == [1], f"one TPDO at the SYNC after the statusword changed, got {changed}")


@check("pdo.type_255_change", "pdo", PDO_TX + " types 254/255 (event-driven)",
       "transmission type 255: a TPDO when the mapped data changes, without SYNC")
def type_255_change(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 255, event_ms=0)
    ctx.nmt(NmtCommand.START)
    ctx.probe.collect(0.05)
    ctx.command(0x06)
    frame = ctx.probe.expect(lambda f: f.cob_id == cob, 0.1)
    ctx.expect(frame is not None, "a TPDO within 100 ms of the statusword's change")
    assert frame is not None
    sw = ctx.statusword()
    ctx.expect(int.from_bytes(frame.data[:2], "little") == sw, f"the TPDO carries the statusword 0x{sw:04X}")


@check("pdo.event_timer", "pdo", PDO_COMM + " sub 5 (event timer)", "type 255 with event timer 50 ms: a TPDO every 50 ms")
def event_timer(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 255, event_ms=50)
    ctx.nmt(NmtCommand.START)
    got = ctx.probe.collect(0.55, lambda f: f.cob_id == cob)
    ctx.expect(len(got) >= 3, f"TPDOs every 50 ms for 0.55 s, got {len(got)}")
    iv = [b[0] - a[0] for a, b in zip(got, got[1:])]
    mean, tol = sum(iv) / len(iv), ctx.tolerance_s(0.05)
    ctx.expect(abs(mean - 0.05) <= tol, f"mean interval 50 ms +-{tol * 1e3:.0f} ms, got {mean * 1e3:.1f} ms")
    ctx.expect(min(iv) >= 0.025, f"none closer than half the event time, got {min(iv) * 1e3:.1f} ms")


@check("pdo.inhibit_time", "pdo", PDO_COMM + " sub 3 (inhibit time)",
       "type 255, event timer 10 ms, inhibit time 50 ms: no two TPDOs closer than 50 ms")
def inhibit_time(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 255, inhibit=500, event_ms=10)
    ctx.nmt(NmtCommand.START)
    got = ctx.probe.collect(0.5, lambda f: f.cob_id == cob)
    gaps = [b[0] - a[0] for a, b in zip(got, got[1:])]
    ctx.expect(len(got) >= 5, f"TPDOs keep coming (event timer), got {len(got)}")
    ctx.expect(min(gaps) >= 0.045, f"gaps >= 50 ms (inhibit time), smallest {min(gaps) * 1e3:.1f} ms")


@check("pdo.remap", "pdo", PDO_MAP + " (mapping procedure)", "a TPDO remapped to the statusword carries it, 2 bytes")
def remap(ctx: Context) -> None:
    ctx.fresh()
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 1)
    ctx.nmt(NmtCommand.START)
    sw = ctx.statusword()
    ctx.probe.drain()
    ctx.sync()
    f = ctx.probe.expect(lambda f: f.cob_id == cob, 0.1)
    ctx.expect(f is not None and f.data == sw.to_bytes(2, "little"), f"TPDO {cob:03X}#{sw.to_bytes(2, 'little').hex()},"
                                                                     f" got {f}")


@check("pdo.map_enabled", "pdo", PDO_MAP, "mapping of an enabled PDO refused, mapping unchanged")
def map_enabled(ctx: Context) -> None:
    ctx.fresh()
    _tpdo1(ctx)
    before = ctx.read(0x1A00, 1)
    r = ctx.try_write(0x1A00, 1, STATUSWORD_ENTRY, 4)
    ctx.expect(r.abort is not None, f"an abort, got {r.describe()}")
    ctx.expect(ctx.read(0x1A00, 1) == before, "0x1A00:01 unchanged")


@check("pdo.map_count_nonzero", "pdo", PDO_MAP, "an entry written while sub 0 is not 0: refused")
def map_count_nonzero(ctx: Context) -> None:
    ctx.fresh()
    _tpdo1(ctx)
    ctx.write(0x1800, 1, ctx.read(0x1800, 1) | DISABLED, 4)
    ctx.need(ctx.read(0x1A00, 0) > 0, "TPDO1 maps nothing")
    r = ctx.try_write(0x1A00, 1, STATUSWORD_ENTRY, 4)
    ctx.expect(r.abort is not None, f"an abort, got {r.describe()}")


def _map_refused(ctx: Context, entry: int, codes: tuple[int, ...], comm: int = 0x1800) -> None:
    ctx.fresh()
    ctx.require(comm, 1)
    comm = _open_map(ctx, comm)
    r = ctx.try_write(comm + 0x200, 1, entry, 4)
    ctx.expect_abort(r, codes, f"map 0x{entry:08X}")


@check("pdo.map_not_mappable", "pdo", PDO_MAP + "; abort 0x06040041", "map 0x1000 (not mappable): abort 0x06040041")
def map_not_mappable(ctx: Context) -> None:
    _map_refused(ctx, 0x1000_0020, (A.NOT_MAPPABLE,))


@check("pdo.map_missing", "pdo", PDO_MAP + "; abort 0x06040041", "map a missing object 0x5FFF: refused")
def map_missing(ctx: Context) -> None:
    _map_refused(ctx, 0x5FFF_0010, (A.NOT_MAPPABLE, A.OBJECT_MISSING))


@check("pdo.map_wrong_length", "pdo", PDO_MAP + "; abort 0x06040041", "map the 16-bit statusword as 32 bits: refused")
def map_wrong_length(ctx: Context) -> None:
    _map_refused(ctx, 0x6041_0020, (A.NOT_MAPPABLE, A.LENGTH_MISMATCH))


@check("pdo.map_rpdo_read_only", "pdo", PDO_MAP + "; abort 0x06040041", "map the read-only statusword into RPDO1: refused")
def map_rpdo_ro(ctx: Context) -> None:
    _map_refused(ctx, STATUSWORD_ENTRY, (A.NOT_MAPPABLE,), comm=0x1400)


@check("pdo.map_too_long", "pdo", PDO_MAP + "; abort 0x06040042", "more than 64 bits mapped: abort 0x06040042")
def map_too_long(ctx: Context) -> None:
    ctx.fresh()
    _tpdo1(ctx)
    entry = ctx.read(0x1A00, 1)
    bits = entry & 0xFF
    ctx.need(bits >= 8, "TPDO1's first entry is shorter than 8 bits")
    k = 64 // bits + 1
    ctx.need(k <= 8, "eight entries do not exceed 64 bits")
    comm = _open_map(ctx)
    for j in range(1, k + 1):
        ctx.write(comm + 0x200, j, entry, 4)
    r = ctx.try_write(comm + 0x200, 0, k, 1)
    ctx.expect_abort(r, (A.PDO_LENGTH,), f"{k} entries of {bits} bits")


@check("pdo.cob_id_enabled", "pdo", PDO_COMM, "a new COB-ID for an enabled PDO is refused")
def cob_id_enabled(ctx: Context) -> None:
    ctx.fresh()
    cob = _tpdo1(ctx)
    entry = ctx.read(0x1800, 1)
    r = ctx.try_write(0x1800, 1, (entry & ~0x7FF) | (cob ^ 0x001), 4)
    ctx.expect(r.abort is not None, f"an abort, got {r.describe()}")
    ctx.expect(ctx.read(0x1800, 1) == entry, "0x1800:01 unchanged")


@check("pdo.type_reserved", "pdo", PDO_TX + "; abort 0x06090030", "TPDO transmission type 241 (reserved): refused")
def type_reserved(ctx: Context) -> None:
    ctx.fresh()
    _tpdo1(ctx)
    ctx.write(0x1800, 1, ctx.read(0x1800, 1) | DISABLED, 4)
    ctx.expect_abort(ctx.try_write(0x1800, 2, 241, 1), (A.INVALID_VALUE,), "type 241")


def _short_rpdo(ctx: Context) -> Frame:
    found = ctx.rpdo_with(0x6040)
    ctx.need(found is not None and found[3] > 1, "no enabled RPDO with the controlword")
    assert found is not None
    return Frame(found[1], bytes(found[3] - 1))


@check("pdo.rpdo_length_error", "pdo", PDO_COMM + "; EMCY 0x8210", "an RPDO shorter than its mapping: EMCY 0x8210, not applied")
def rpdo_length_error(ctx: Context) -> None:
    ctx.fresh()
    frame = _short_rpdo(ctx)
    ctx.nmt(NmtCommand.START)
    ctx.probe.send(frame)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f), 0.2)
    ctx.expect(e is not None and e.data[:2] == b"\x10\x82", f"EMCY 0x8210, got {e}")


@check("pdo.rpdo_at_sync", "pdo", PDO_TX + " (synchronous RPDO)", "a synchronous RPDO takes effect at the next SYNC, not before")
def rpdo_at_sync(ctx: Context) -> None:
    ctx.fresh()
    frame = ctx.rpdo_frame(0x6040, 0x06, 2)
    k = ctx.rpdo_with(0x6040)
    assert k is not None
    ctx.need(ctx.read(0x1400 + k[0], 2) <= 240, "the RPDO is event-driven")
    ctx.nmt(NmtCommand.START)
    ctx.probe.send(frame)
    time.sleep(0.02)
    ctx.expect_state(S.SWITCH_ON_DISABLED, "the RPDO with 'shutdown' before the SYNC")
    ctx.sync()
    time.sleep(0.02)
    ctx.expect_state(S.READY_TO_SWITCH_ON, "after the SYNC")


@check("pdo.rpdo_event", "pdo", PDO_TX + " (event-driven RPDO, 255)", "an RPDO of type 255 takes effect at once")
def rpdo_event(ctx: Context) -> None:
    ctx.fresh()
    frame = ctx.rpdo_frame(0x6040, 0x06, 2)
    k = ctx.rpdo_with(0x6040)
    assert k is not None
    comm = 0x1400 + k[0]
    entry = ctx.read(comm, 1)
    ctx.write(comm, 1, entry | DISABLED, 4)
    ctx.write(comm, 2, 255, 1)
    ctx.write(comm, 1, entry, 4)
    ctx.nmt(NmtCommand.START)
    ctx.probe.send(frame)
    time.sleep(0.02)
    ctx.expect_state(S.READY_TO_SWITCH_ON, "an RPDO of type 255 with 'shutdown', no SYNC")


@check("pdo.rpdo_timeout", "pdo", "CiA 301 §7.2.2 (RPDO timeout); EMCY 0x8250", "no RPDO for more SYNCs than 0x2010: EMCY 0x8250")
def rpdo_timeout(ctx: Context) -> None:
    ctx.emulator_only("0x2010 RPDO timeout cycles")
    ctx.fresh()
    ctx.write(0x2010, 0, 3, 1)
    frame = ctx.rpdo_frame(0x6040, 0x00, 2)
    ctx.nmt(NmtCommand.START)
    ctx.probe.send(frame)
    ctx.sync()
    for _ in range(5):
        ctx.sync()
        time.sleep(0.005)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f), 0.2)
    ctx.expect(e is not None and e.data[:2] == b"\x50\x82", f"EMCY 0x8250, got {e}")


# ---------------------------------------------------------------------------------- EMCY
def _provoke_emcy(ctx: Context) -> None:
    """One EMCY: an RPDO length error (operational), or the emulator's fault injection."""
    found = ctx.rpdo_with(0x6040)
    if found is not None and found[3] > 1:
        ctx.nmt(NmtCommand.START)
        ctx.probe.send(Frame(found[1], bytes(found[3] - 1)))
        return
    ctx.fault_injection(0x5000)


@check("emcy.cob_id_object", "emcy", EMCY + "; 0x1014 COB-ID EMCY", "0x1014 exists and is 0x80+n, EMCY valid")
def cob_id_object(ctx: Context) -> None:
    ctx.fresh()
    ctx.expect(ctx.has(0x1014), "0x1014 COB-ID EMCY present (the node sends EMCY)")
    v = ctx.read(0x1014)
    ctx.expect(v == 0x80 + ctx.node, f"0x{0x80 + ctx.node:08X}, got 0x{v:08X}")


@check("emcy.frame", "emcy", EMCY + " (frame: code, 0x1001, 5 bytes)", "EMCY frame: 8 bytes, code LE, byte 2 the error register")
def emcy_frame(ctx: Context) -> None:
    ctx.fresh()
    _provoke_emcy(ctx)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f), 0.2)
    ctx.expect(e is not None and len(e.data) == 8, f"an 8-byte EMCY, got {e}")
    assert e is not None
    reg = ctx.read(0x1001)
    ctx.expect(e.data[2] & 0x01 and e.data[2] & reg == reg or e.data[2] == reg,
               f"byte 2 = 0x1001 (0x{reg:02X}) with bit 0, got 0x{e.data[2]:02X}")


@check("emcy.register_fault", "emcy", EMCY + "; 0x1001", "0x1001 bit 0 set while a fault persists, 0 and EMCY 0000 after the reset")
def register_fault(ctx: Context) -> None:
    ctx.fresh()
    ctx.fault_injection(0x5000)
    ctx.expect(ctx.read(0x1001) & 0x01 == 1, "0x1001 bit 0 while in Fault")
    ctx.probe.drain()
    ctx.command(0x80)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f), 0.2)
    ctx.expect(e is not None and e.data[:3] == b"\x00\x00\x00", f"EMCY 0000 (error reset), register 0, got {e}")
    ctx.expect(ctx.read(0x1001) == 0, "0x1001 = 0 after the fault reset")


@check("emcy.register_reset_comm", "emcy", EMCY + "; 0x1001; §7.2.8.3.1 reset communication",
       "0x1001 still shows a fault that persists across NMT reset communication")
def register_reset_comm(ctx: Context) -> None:
    ctx.fresh()
    ctx.fault_injection(0x5000)
    ctx.expect(ctx.probe.reset(NmtCommand.RESET_COMMUNICATION) is not None, "a boot-up")
    ctx.expect_state(S.FAULT, "the fault persists")
    reg = ctx.read(0x1001)
    ctx.expect(reg & 0x01 == 1, f"0x1001 bit 0 still set, got 0x{reg:02X}")


@check("emcy.history", "emcy", EMCY + "; 0x1003 pre-defined error field", "0x1003: count, newest error at sub 1")
def history(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1003, 0)
    ctx.fault_injection(0x5000)
    ctx.command(0x80)
    ctx.fault_injection(0x4000)
    n, newest, older = ctx.read(0x1003, 0), ctx.read(0x1003, 1) & 0xFFFF, ctx.read(0x1003, 2) & 0xFFFF
    ctx.expect(n >= 2 and newest == 0x4000 and older == 0x5000,
               f"count >= 2, sub 1 = 0x4000, sub 2 = 0x5000; got {n}, 0x{newest:04X}, 0x{older:04X}")


@check("emcy.history_clear", "emcy", EMCY + "; 0x1003", "0x1003:00 = 0 clears the history")
def history_clear(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1003, 0)
    _provoke_emcy(ctx)
    ctx.probe.collect(0.02)
    ctx.write(0x1003, 0, 0, 1)
    ctx.expect(ctx.read(0x1003, 0) == 0, "0x1003:00 = 0")


@check("emcy.history_clear_other", "emcy", EMCY + "; 0x1003; abort 0x06090030", "0x1003:00 = 1 refused (only 0 clears)")
def history_clear_other(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1003, 0)
    ctx.expect_abort(ctx.try_write(0x1003, 0, 1, 1), (A.INVALID_VALUE,), "0x1003:00 = 1")


@check("emcy.history_read_only", "emcy", EMCY + "; 0x1003; abort 0x06010002", "0x1003:01 is read-only")
def history_read_only(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1003, 1)
    ctx.expect_abort(ctx.try_write(0x1003, 1, 0x1234, 4), (A.READ_ONLY,), "write 0x1003:01")


@check("emcy.cob_id_disable", "emcy", EMCY + "; 0x1014 bit 31", "0x1014 bit 31 set: no EMCY frame")
def cob_id_disable(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1014)
    ctx.write(0x1014, 0, ctx.read(0x1014) | DISABLED, 4)
    _provoke_emcy(ctx)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f), 0.2)
    ctx.expect(e is None, f"no EMCY, got {e}")


@check("emcy.cob_id_change", "emcy", EMCY + "; 0x1014", "a new COB-ID (disable, then set): EMCY sent on it")
def cob_id_change(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1014)
    new = 0x7D0
    ctx.write(0x1014, 0, ctx.read(0x1014) | DISABLED, 4)
    ctx.write(0x1014, 0, new, 4)
    _provoke_emcy(ctx)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f, new), 0.2)
    ctx.expect(e is not None, f"an EMCY on 0x{new:03X}")


@check("emcy.cob_id_enabled_change", "emcy", EMCY + "; 0x1014", "a new COB-ID while EMCY is valid: refused")
def cob_id_enabled_change(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1014)
    r = ctx.try_write(0x1014, 0, 0x7D0, 4)
    ctx.expect(r.abort is not None, f"an abort, got {r.describe()}")


@check("emcy.inhibit_time", "emcy", EMCY + "; 0x1015 inhibit time EMCY", "0x1015 = 100 ms: the second EMCY not within 100 ms")
def inhibit(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1015)
    frame = _short_rpdo(ctx)
    ctx.write(0x1015, 0, 1000, 2)
    ctx.nmt(NmtCommand.START)
    ctx.probe.send(frame)
    ctx.probe.send(frame)
    got = ctx.probe.collect(0.3, lambda f: ctx.probe.is_emcy(f))
    ctx.expect(len(got) >= 1, "an EMCY")
    if len(got) >= 2:
        gap = got[1][0] - got[0][0]
        ctx.expect(gap >= 0.095, f"the second EMCY >= 100 ms after the first, came after {gap * 1e3:.1f} ms")


# ---------------------------------------------------------------------------------- SYNC
def _sync_tpdo(ctx: Context) -> int:
    cob = _remap_tpdo1(ctx, [STATUSWORD_ENTRY], 1)
    ctx.nmt(NmtCommand.START)
    return cob


@check("sync.cob_id", "sync", SYNC + "; 0x1005", "0x1005 = 0x80, the node consumes SYNC (bit 30 = 0)")
def sync_cob(ctx: Context) -> None:
    ctx.fresh()
    v = ctx.read(0x1005)
    ctx.expect(v & 0x7FF == 0x80 and not v & 0x4000_0000, f"0x00000080, got 0x{v:08X}")


@check("sync.without_counter", "sync", SYNC + " (SYNC without counter, DLC 0)", "a SYNC of 0 bytes triggers the TPDOs")
def without_counter(ctx: Context) -> None:
    ctx.fresh()
    cob = _sync_tpdo(ctx)
    ctx.expect(_syncs_tpdos(ctx, cob, 2) == [1, 2], "a TPDO after each SYNC")


@check("sync.counter", "sync", SYNC + "; 0x1019 synchronous counter overflow", "0x1019 = 10: SYNCs with a counter byte trigger the TPDOs")
def counter(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1019)
    ctx.write(0x1019, 0, 10, 1)
    cob = _sync_tpdo(ctx)
    hits = _syncs_tpdos(ctx, cob, 3, counter=1)
    ctx.expect(hits == [1, 2, 3], f"a TPDO after each SYNC with counter, got {hits}")


@check("sync.start_value", "sync", SYNC + "; 0x1800 sub 6 SYNC start value",
       "type 2 with start value 3: the first TPDO at counter 3, then every second")
def start_value(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1019)
    ctx.require(0x1800, 6)
    ctx.write(0x1019, 0, 10, 1)
    cob = _tpdo1(ctx)
    entry = ctx.read(0x1800, 1)
    ctx.write(0x1800, 1, entry | DISABLED, 4)
    ctx.write(0x1800, 2, 2, 1)
    ctx.write(0x1800, 6, 3, 1)
    ctx.write(0x1800, 1, entry, 4)
    ctx.nmt(NmtCommand.START)
    hits = _syncs_tpdos(ctx, cob, 8, counter=1)
    ctx.expect(hits == [3, 5, 7], f"TPDOs at counters 3, 5, 7, got {hits}")


@check("sync.counter_refused", "sync", SYNC + "; 0x1019; abort 0x08000022",
       "0x1019 refused while 0x1006 communication cycle period is not 0")
def counter_refused(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1019)
    ctx.require(0x1006)
    ctx.write(0x1006, 0, 10000, 4)
    ctx.expect_abort(ctx.try_write(0x1019, 0, 10, 1), (A.CANNOT_STORE_STATE,), "0x1019 with 0x1006 = 10 ms")


@check("sync.bad_length", "sync", SYNC + " (DLC 0 or 1)", "a SYNC of 2 bytes is not a SYNC: no TPDO")
def bad_length(ctx: Context) -> None:
    ctx.fresh()
    cob = _sync_tpdo(ctx)
    ctx.probe.drain()
    ctx.probe.send(Frame(0x080, b"\x01\x02"))
    f = ctx.probe.expect(lambda f: f.cob_id == cob, 0.1)
    ctx.expect(f is None, f"no TPDO after a 2-byte SYNC, got {f}")


@check("sync.stops", "sync", SYNC, "when SYNC stops, synchronous TPDOs stop")
def stops(ctx: Context) -> None:
    ctx.fresh()
    cob = _sync_tpdo(ctx)
    _syncs_tpdos(ctx, cob, 3)
    f = ctx.probe.expect(lambda f: f.cob_id == cob, 0.2)
    ctx.expect(f is None, f"no TPDO without SYNC, got {f}")


@check("sync.window", "sync", SYNC + "; 0x1007 synchronous window length",
       "0x1007 = 100 ms: the TPDOs come within the window; an RPDO after it is not applied")
def window(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1007)
    ctx.write(0x1007, 0, 100000, 4)
    frame = ctx.rpdo_frame(0x6040, 0x06, 2)
    cob = _sync_tpdo(ctx)
    ctx.probe.drain()
    t0 = time.monotonic()
    ctx.sync()
    f = ctx.probe.expect(lambda f: f.cob_id == cob, 0.2)
    ctx.expect(f is not None and time.monotonic() - t0 <= 0.1, "the TPDO within 100 ms of the SYNC")
    time.sleep(0.2)
    ctx.probe.send(frame)  # 200 ms after the SYNC: outside the window
    ctx.sync()
    time.sleep(0.02)
    ctx.expect_state(S.SWITCH_ON_DISABLED, "the RPDO sent outside the window (CiA 301: may be discarded)")


@check("sync.loss", "sync", SYNC + "; 0x1006; CiA 402 (cyclic synchronous modes)",
       "SYNC lost (0x1006 = 10 ms) in Operation enabled: EMCY and the 0x6007 reaction")
def loss(ctx: Context) -> None:
    ctx.fresh()
    ctx.require(0x1006)
    ctx.require(0x6007)
    ctx.write(0x1006, 0, 10000, 4)
    ctx.write(0x6007, 0, 2, 2, signed=True)
    ctx.go(S.OPERATION_ENABLED)
    ctx.nmt(NmtCommand.START)
    for _ in range(5):
        ctx.sync()
        time.sleep(0.01)
    e = ctx.probe.expect(lambda f: ctx.probe.is_emcy(f), 0.5)
    ctx.expect(e is not None and e.data[1] == 0x81, f"a communication EMCY 0x81xx within 0.5 s, got {e}")
    ctx.expect_state(S.SWITCH_ON_DISABLED, "0x6007 = 2 after the SYNC loss")
