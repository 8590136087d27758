"""``hilbridge view LOG...``: the dashboard of a run rebuilt from its candump logs (the bus is the record).

Each log is decoded cycle by cycle by :func:`hilbridge.master.replay.replay` (the same decoder as
the live cycle): the measurements of every SYNC and the commands that followed. When the law is
known (``--law``, or the log's name: ``adaptive.log``), the control step is run again on the
decoded measurements (it is a pure function; lockstep runs replay exactly), which gives back
what only the controller knew: e, s, v_est, tau_d, the clamp flags, p_hat, the dead zone; the
recomputed motor torque is compared with the one on the bus and the largest difference is said
(against the wire's resolution: 0.01 N m for the hilbridge joint, a per mille of the rated torque
for a CiA 402 drive's 0x6071). The bus panel comes from the log's timestamps (frames per
second, the last TPDO after each SYNC) and its EMCY, SDO abort and heartbeat frames.

The entity layout is the live one (:mod:`.entities`), into a viewer or an .rrd (``--rerun``,
default ``save LOG.rrd`` beside the first log).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import numpy as np

from hilbridge.control import LAWS, Desired, initial_state, make_params, missed, step
from hilbridge.errors import ConfigError, ProtocolError
from hilbridge.master.cycle import next_tick
from hilbridge.master.emcy import EmcyRecord
from hilbridge.master.layout import make_layout
from hilbridge.master.replay import ReplayedRun, replay
from hilbridge.master.replay import has_directions  # replay's rule for what a SYNC is, not a copy of it
from hilbridge.protocol import codec
from hilbridge.protocol.constants import COB_SYNC, FunctionCode, describe
from hilbridge.protocol.frames import Frame
from hilbridge.signals import DriveMeasurements

from . import columns as col
from . import entities as ent
from .options import TelemetrySession, open_stream, parse_choice, say
from .robot3d import robot3d_for

#: rows sent to rerun at a time (the viewer gets a long log in pieces, not in one message)
BLOCK_ROWS = 2000


def main(args: argparse.Namespace) -> int:
    from hilbridge.config import load_config
    from hilbridge.model import build_robot
    from hilbridge.trajectory import make_trajectory

    cfg = load_config(args.config)
    if args.trajectory_period_s is not None:
        if not args.trajectory_period_s > 0:
            raise ConfigError(f"--trajectory-period-s must be > 0, got {args.trajectory_period_s}")
        cfg = replace(cfg, trajectory=replace(cfg.trajectory, period_s=args.trajectory_period_s))
    if getattr(args, "clock", None) is not None:
        cfg = replace(cfg, bus=replace(cfg.bus, clock=args.clock))
    logs = [Path(x) for x in args.logs]
    for log in logs:
        if not log.is_file():
            raise ConfigError(f"view: no such log file: {log}")
    laws = [_law_of(log, args.law) for log in logs]
    names = [law or log.stem for law, log in zip(laws, logs)]
    if len(set(names)) != len(names):
        raise ConfigError(f"view: two logs give the same name {names}: one log per law")
    robot = build_robot(cfg)
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    layout = make_layout(cfg.node_ids, cfg.pdo_layout(), bindings=cfg.drive_bindings())
    words = args.rerun or ["save", str(logs[0].with_suffix(".rrd"))]
    mode, arg = parse_choice(words, out_dir=logs[0].parent, default_save=False)
    session = TelemetrySession(mode, arg, laws=names, joint_names=[j.name for j in cfg.robot.joints])
    with session:
        if session.spec is None:
            return 0 if mode == "off" else 1
        for log, law, name in zip(logs, laws, names):
            try:
                run = replay(log, layout)
            except (ValueError, OSError, can.CanError) as err:
                raise ProtocolError(f"view: cannot read {log}: {err}") from err
            say(f"view: {log}: {len(run.cycles)} cycles" + (f", law {law}" if law else ", law unknown"))
            rec = _stream(session, name)
            try:
                _send_run(rec, name, law, cfg, robot, traj, run, log, wire_nm=_torque_resolution_nm(layout))
            finally:
                rec.flush(timeout_sec=10.0)
                rec.disconnect()
    return 0


def _law_of(log: Path, law: str | None) -> str | None:
    if law is not None:
        return law
    return log.stem if log.stem in LAWS else None


def _stream(session: TelemetrySession, name: str) -> Any:
    assert session.spec is not None
    return open_stream(session.spec, name)


def realtime_ticks(stamps_s: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Realtime logs: the tick of each SYNC and its lateness (s), from the log's SYNC stamps.

    The master's own rule (:func:`hilbridge.master.cycle.next_tick`) run on the stamps: tick 0 at the first
    SYNC, each next SYNC on the next tick unless it is over a whole period past it, when the
    ticks gone by are skipped. The grid is then moved to where the SYNCs on time are (the 5th
    percentile of the lateness: the first SYNC's stamp is late by its own path) and the rule run
    again. The master decides on its clock when it starts waiting, a stamp is taken as the SYNC
    is handed to the bus: a SYNC within a few tens of µs of a whole period late may be put a tick
    off, and the lateness read here is short of the master's by the send (tens of µs)."""
    stamps = np.asarray(stamps_s, dtype=float)
    ticks, late = _ticks_from(stamps, period_s, float(stamps[0]) if len(stamps) else 0.0)
    if len(stamps) > 20:
        ticks, late = _ticks_from(stamps, period_s, float(stamps[0]) + float(np.percentile(late[1:], 5)))
    return ticks, late


def ticks_skipped(ticks: np.ndarray, commands: np.ndarray) -> int:
    """The ticks the master skipped in a realtime run, from the ticks of its SYNCs (:func:`realtime_ticks`)
    and the commands after each ((cycles, n), NaN where none came). A last SYNC with no command
    after it is the shutdown's (it applies the drives' quick stop), not a cycle of the run: the
    gap before it is not counted."""
    n = len(ticks)
    if n > 1 and not np.isfinite(np.asarray(commands, dtype=float)[-1]).any():
        n -= 1
    return int(ticks[n - 1]) + 1 - n if n else 0


def _ticks_from(stamps: np.ndarray, period_s: float, t0: float) -> tuple[np.ndarray, np.ndarray]:
    n = len(stamps)
    ticks = np.zeros(n, dtype=np.int64)
    late = np.zeros(n)
    if n == 0:
        return ticks, late
    late[0] = stamps[0] - t0
    tick = 0
    for i in range(1, n):
        t = float(stamps[i])
        tick = next_tick(t0, tick, t, period_s)
        ticks[i], late[i] = tick, t - (t0 + tick * period_s)
    return ticks, late


#: realtime: within this fraction of a period of a rule's edge (SYNC lateness half a period; the
#: TPDOs' deadline) the stamps cannot tell which side the master saw (the SYNC's stamp is short
#: of the master's time by the send; a frame's stamp is where the backend takes it); there the
#: log's own mark decides: the live run set a sample aside iff the command after it repeats the
#: one before, to the bit
_EDGE_LATE, _EDGE_DEADLINE = 0.15, 0.1


def _stale(run: ReplayedRun) -> np.ndarray:
    # per cycle: a joint's TPDOs missing (the runner holds the command for such a cycle)
    return np.array([not bool(np.all(c.fresh)) for c in run.cycles], dtype=bool)


def set_aside(cfg: Any, run: ReplayedRun, tpdo_after_sync_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tick of each replayed cycle and whether the live run set its sample aside (the runner
    held the last command): a joint's TPDOs missing; in realtime also TPDOs after the deadline
    or a SYNC over half a period late (the master's rules, read from the log's stamps; near a
    rule's edge, whether the command on the bus was held: a repeat of the one before, to the bit)."""
    stale = _stale(run)
    if cfg.bus.clock != "realtime":
        return np.arange(len(run.cycles)), stale
    period = cfg.control.period_s
    deadline = cfg.bus.realtime_deadline_s if cfg.bus.realtime_deadline_s is not None else 0.8 * period
    ticks, late_s = realtime_ticks(np.array([c.timestamp_s for c in run.cycles]), period)
    tpdo_s = tpdo_after_sync_us * 1e-6
    with np.errstate(invalid="ignore"):
        by_rule = (tpdo_s > deadline) | (late_s > 0.5 * period)
        edge = ((np.abs(late_s - 0.5 * period) < _EDGE_LATE * period)
                | (np.abs(tpdo_s - deadline) < _EDGE_DEADLINE * period))
    cmds = np.array([c.commands.motor_torque_nm for c in run.cycles])
    held = np.zeros(len(cmds), dtype=bool)
    if len(cmds) > 1:
        held[1:] = (cmds[1:] == cmds[:-1]).all(axis=1)  # NaN (no RPDO) never equals
    return ticks, stale | np.where(edge, held, by_rule)


def recompute(cfg: Any, robot: Any, law: str, traj: Any, run: ReplayedRun, *,
              ticks: np.ndarray | None = None, aside: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The control step again on the replayed measurements: the controller's signals per cycle,
    as the live run had them (NaN / held where the sample was set aside, as the runner does).

    ``ticks``: the tick (trajectory index) of each cycle (default: one per cycle; a realtime log
    skips ticks where the master stalled); ``aside``: the cycles whose sample the live run set
    aside (default: those with a joint stale). See :func:`set_aside`."""
    params = make_params(cfg, robot, law)  # type: ignore[arg-type]
    state = initial_state(params)
    n, N = robot.n, len(run.cycles)
    ticks = np.arange(N) if ticks is None else ticks
    if aside is None:
        aside = _stale(run)
    times = ticks * cfg.control.period_s
    q_d, v_d, a_d = traj.sample(times)
    out = {k: np.full((N, n), np.nan) for k in ("e", "s", "v_est", "tau_d", "tau_m_recomputed")}
    out.update(torque=np.zeros((N, n)), desired=np.zeros((N, n)), p_hat=np.full((N, len(params.unknown_columns)), np.nan),
               adapting=np.zeros(N), q_d=q_d)
    prev_tick = -1
    for k, c in enumerate(run.cycles):
        hole = int(ticks[k]) - prev_tick - 1
        prev_tick = int(ticks[k])
        if hole > 0:
            state = missed(state, hole)  # ticks the master skipped, as the runner does
        if aside[k]:
            state = missed(state)  # as the runner does
            out["p_hat"][k] = state.p_hat
            continue
        meas = DriveMeasurements(**{name: getattr(c.measurements, name) for name in
                                    ("link_position_rad", "motor_position_rad", "joint_torque_nm",
                                     "joint_torque_rate_nm_per_s")})
        cmd, state, info = step(params, state, meas, Desired(q_d[k], v_d[k], a_d[k]))
        out["e"][k], out["s"][k], out["v_est"][k], out["tau_d"][k] = info.q_error, info.s, info.v_est, info.tau_d
        out["torque"][k], out["desired"][k], out["adapting"][k] = info.torque_clamped, info.desired_clamped, info.adapting
        out["tau_m_recomputed"][k] = cmd.motor_torque_nm
        out["p_hat"][k] = state.p_hat
    return out


def _torque_resolution_nm(layout: Any) -> float:
    """The coarsest resolution (N m) of the motor torque commands of ``layout``'s RPDOs (0.01 N m
    for the hilbridge joint's 0x2000, one per mille of the rated torque for a CiA 402 0x6071)."""
    res = [r for plan in layout.rpdos for name, r in zip(plan.codec.names, plan.codec.resolutions)
           if name == "motor_torque_nm" and r]
    return max(res, default=0.01)


def _send_run(rec: Any, name: str, law: str | None, cfg: Any, robot: Any, traj: Any, run: ReplayedRun,
              log: Path, *, wire_nm: float = 0.01) -> None:
    period = cfg.control.period_s
    joints = [j.name for j in cfg.robot.joints]
    stacked = run.stacked()
    if not run.cycles:
        say(f"view: {log}: no cycle (no SYNC after the bring-up)")
        return
    timing = _bus_timing(log, len(run.cycles))
    ticks, aside = set_aside(cfg, run, timing["tpdo_us"])
    ctrl = recompute(cfg, robot, law, traj, run, ticks=ticks, aside=aside) if law is not None else None
    adaptive = law == "adaptive"
    col.log_series_names(rec, name, joints, robot.unknown_names if adaptive else (), bus=True)
    signals: dict[str, np.ndarray] = {"q": stacked["link_position_rad"], "theta": stacked["motor_position_rad"],
                                      "tau": stacked["joint_torque_nm"], "tau_dot": stacked["joint_torque_rate_nm_per_s"],
                                      "tau_m": stacked["motor_torque_nm"]}
    if ctrl is not None:
        signals.update({k: ctrl[k] for k in ("q_d", "e", "s", "v_est", "tau_d", "torque", "desired")})
        diff = np.abs(ctrl["tau_m_recomputed"] - stacked["motor_torque_nm"])
        worst = float(np.nanmax(diff)) if np.isfinite(diff).any() else float("nan")
        if cfg.bus.clock != "realtime":
            say(f"view: {log}: the controller run again on the log gives the commands on the bus within "
                f"{worst:.3g} N m" + ("" if worst <= 1.1 * wire_nm else
                                       f" (more than the wire's {wire_nm:.3g} N m: another law, config or "
                                       "trajectory period?)"))
        else:
            compared = np.isfinite(diff).all(axis=1)
            same = int((diff[compared] <= 1.1 * wire_nm).all(axis=1).sum())
            say(f"view: {log}: realtime: the ticks and the samples set aside (TPDOs missing or past the deadline, "
                f"SYNC over half a period late) read from the log's stamps and, near a rule's edge, its held "
                f"commands: {int(aside.sum())} set aside, {ticks_skipped(ticks, stacked['motor_torque_nm'])} ticks "
                f"skipped; the controller run again gives the command on the bus within the "
                f"wire's {wire_nm:.3g} N m in {same} of {int(compared.sum())} cycles"
                + ("" if same == int(compared.sum()) else
                   f" (at most {worst:.3g} N m off: from a cycle taken otherwise than live on, the estimators "
                   "and the adaptation differ)"))
    view3d = robot3d_for(name, cfg)
    if view3d is not None:
        view3d.log_static(rec)
    total = len(run.cycles)
    states: dict[int, str | None] = {}
    for a in range(0, total, BLOCK_ROWS):
        b = min(a + BLOCK_ROWS, total)
        cycles = ticks[a:b]  # the time axis is the master's ticks, as live (a skipped tick has no row)
        block = col.Block(cycles, period)
        col.add_joints(block, name, joints, {k: v[a:b] for k, v in signals.items()})
        if ctrl is not None and adaptive:
            col.add_adaptation(block, name, robot.unknown_names, ctrl["p_hat"][a:b], robot.p_true_unknown,
                               ctrl["adapting"][a:b])
        block.scalars(ent.bus(name, "tpdo_arrival_us"), np.stack([timing["tpdo_us"][a:b], timing["rpdo_us"][a:b]], axis=1))
        block.scalars(ent.bus(name, "frames_per_s"), timing["frames_per_s"][a:b])
        block.send(rec)
        if view3d is not None:
            view3d.send_block(rec, cycles, period, signals["q"][a:b], signals["theta"][a:b])
        if "statusword" in stacked:
            col.send_drive_states(rec, name, cfg.node_ids, cycles, period, stacked["statusword"][a:b], states)
    # the events at the tick of their cycle
    _send_events(rec, name, period, [(int(ticks[at]), level, text) for at, level, text in timing["events"]],
                 [(int(ticks[at]), node, state) for at, node, state in timing["nmt"]])


def _bus_timing(log: Path, n_cycles: int) -> dict[str, Any]:
    """Per cycle from the log's timestamps: the last TPDO of the set (the first of each COB-ID)
    and the RPDOs after the SYNC (µs), the frames per second over the cycle; and the events
    (EMCY, SDO aborts) and NMT states seen."""
    tpdo = np.full(n_cycles, np.nan)
    rpdo = np.full(n_cycles, np.nan)
    frames = np.zeros(n_cycles)
    sync_t = np.full(n_cycles, np.nan)
    events: list[tuple[int, str, str]] = []
    nmt: list[tuple[int, int, str]] = []
    k = -1
    seen: set[int] = set()  # the TPDOs of the present cycle so far
    directions = has_directions(log)  # replay's rule: a SYNC is one the master sent, where the log says so
    for msg in can.LogReader(os.fspath(log)):
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            continue
        cob, data = msg.arbitration_id, bytes(msg.data)
        if cob == COB_SYNC and len(data) <= 1 and (not msg.is_rx or not directions):
            k += 1
            if k >= n_cycles:
                break
            sync_t[k] = msg.timestamp
            seen.clear()
            continue
        at = max(k, 0)
        if k >= 0:
            frames[k] += 1
        fc = cob & 0x780
        if k >= 0 and fc in (FunctionCode.TPDO1, FunctionCode.TPDO2, FunctionCode.TPDO3, FunctionCode.TPDO4):
            if cob not in seen:  # the first of each TPDO after the SYNC, as the cycle takes them
                seen.add(cob)
                tpdo[k] = (msg.timestamp - sync_t[k]) * 1e6
        elif k >= 0 and fc in (FunctionCode.RPDO1, FunctionCode.RPDO2, FunctionCode.RPDO3, FunctionCode.RPDO4):
            if np.isnan(rpdo[k]):
                rpdo[k] = (msg.timestamp - sync_t[k]) * 1e6
        elif fc == FunctionCode.EMCY and cob != COB_SYNC:
            try:
                emcy = codec.decode_emcy(Frame(cob, data))
            except (ProtocolError, ValueError):
                continue
            events.append((at, "WARN" if emcy.code == 0 else "ERROR", EmcyRecord(emcy, msg.timestamp).describe()))
        elif fc in (FunctionCode.SDO_TX, FunctionCode.SDO_RX) and data[:1] == b"\x80":
            try:
                sdo = codec.decode_sdo(Frame(cob, data))
            except (ProtocolError, ValueError):
                continue
            who = "drive" if sdo.from_server else "master"
            events.append((at, "ERROR", f"node {sdo.node_id}: SDO abort by the {who} 0x{sdo.index:04X}:{sdo.sub:02X} "
                                        f"0x{sdo.abort_code:08X} ({describe(sdo.abort_code)})"))
        elif fc == FunctionCode.HEARTBEAT and len(data) == 1:
            try:
                node, state = codec.decode_heartbeat(Frame(cob, data))
            except (ProtocolError, ValueError):
                continue
            nmt.append((at, node, col.nmt_name(int(state))))
    period = np.diff(sync_t, append=np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        fps = np.where(period > 0, frames / period, np.nan)
    return {"tpdo_us": tpdo, "rpdo_us": rpdo, "frames_per_s": fps, "events": events, "nmt": nmt}


def _send_events(rec: Any, name: str, period: float, events: list[tuple[int, str, str]],
                 nmt: list[tuple[int, int, str]]) -> None:
    import rerun as rr

    for at, level, text in events:
        rec.send_columns(ent.events(name), indexes=col.index_columns(np.array([at]), period),
                         columns=rr.TextLog.columns(text=[text], level=[level]))
    last: dict[int, str] = {}
    for at, node, state in nmt:
        if last.get(node) == state:
            continue
        last[node] = state
        rec.send_columns(ent.drive(name, node, "nmt"), indexes=col.index_columns(np.array([at]), period),
                         columns=rr.StateChange.columns(state=[state]))


__all__ = ["main", "recompute"]
