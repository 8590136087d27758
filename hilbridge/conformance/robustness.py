"""``python -m hilbridge.conformance.robustness``: the transport- and drive-fault campaign of
``docs/robustness.md``: master and emulated drives on python-can's virtual bus, lockstep (the
default); or ``--clock realtime`` (SYNC on the wall clock), on the virtual bus in this process, or
with ``--interface udp_multicast`` (through tools/netns-run) with the drives in their own process
(:mod:`.process_campaign`). Faults on the master's side of the bus and on the drives' side (a
``FaultyBus`` around the drive host's bus). ``--residuals`` instead reports the torque residual of
a demo's signals (the bound of the master's torque plausibility check must exceed it).

Each scenario brings two emulated drives up with the project's master, runs ``--cycles``
cyclic exchanges with a constant torque command, with the fault switched on after bring-up
(and, for the drive faults, at cycle 50), and reports: the frames the fault acted on, the cycles
run, the stale cycles (a joint without its TPDOs by the deadline: the last command held), how the
run ended (completed, or the error the master raised, which names the nodes), the cycle of the
error after the fault began, and whether every drive was left safe (not Operation enabled, no
torque). The faults are seeded: the same seed gives the same decisions for the same frames (the
delays depend on the host's timing).
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import sys
import time
import uuid
from collections.abc import Callable

import can
import numpy as np

from hilbridge.errors import BusTimeoutError, DriveFaultError, HilbridgeError

from .faultbus import FaultyBus, TransportFaults
from .process_campaign import process_campaign, process_scenario
from .scenarios import (
    DEADLINE_S,
    FAULT_AT,
    HEARTBEAT_TIMEOUT_S,
    MAX_STALE_S,
    NODES,
    PERIOD_S,
    STIFFNESS_NM_PER_RAD,
    TORQUE_CHECK,
    BusSpec,
    Outcome,
    _faults,
    _Gate,
    _MovingPlant,
    table,
)

__all__ = ["BusSpec", "Outcome", "campaign", "drive_side", "main", "process_campaign", "process_scenario",
           "realtime_campaign", "residual_peaks", "scenario", "table"]

def scenario(name: str, cycles: int, *, faults: TransportFaults | None = None,
             drive_faults: TransportFaults | None = None,
             at_cycle: Callable[[int, object], None] | None = None,
             limits: tuple[int, int] | None = None, torque_check: bool = False,
             clock: str = "lockstep", where: BusSpec = BusSpec()) -> Outcome:
    """One run (see the module docstring). ``faults``: on the master's bus; ``drive_faults``: on
    the drives' bus (a ``FaultyBus`` around the ``DriveHost``'s bus: what the drives receive,
    ``rx``, and send, ``tx``); ``at_cycle(k, host)`` before cycle k (drive faults); ``limits``:
    the drives' link speed (rad/s) and deflection (mrad) limits, written by the master's bring-up
    (0x2040, 0x2041; off otherwise); ``torque_check``: the master's joint-torque plausibility check
    (:data:`TORQUE_CHECK`) on; ``clock``: ``lockstep`` (TPDO deadline :data:`DEADLINE_S`) or
    ``realtime`` (SYNC on the wall clock every :data:`PERIOD_S`, the deadline 0.8 of it, the miss
    policy 3 cycles and :data:`MAX_STALE_S`)."""
    from firmware_sim.drive import DriveHost
    from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig
    from hilbridge.master.plausibility import TorquePlausibility
    from hilbridge.protocol.constants import Cia402State
    from hilbridge.protocol.od import load_dictionary
    from hilbridge.signals import DriveCommands

    d = load_dictionary(1).defaults()
    vendor, product = d[(0x1018, 1)], d[(0x1018, 2)]
    assert isinstance(vendor, int) and isinstance(product, int)
    speed, deflection = limits if limits is not None else (0, 0)
    check = TorquePlausibility((STIFFNESS_NM_PER_RAD,) * len(NODES), *TORQUE_CHECK) if torque_check else None
    realtime = clock == "realtime"
    cfg = MasterConfig(BringUpConfig(NODES, vendor, product, torque_limit_nm=20.0,
                                     bootup_timeout_s=1.0, link_speed_limit_rad_per_s=speed,
                                     deflection_limit_rad=deflection * 1e-3, consumer_time_s=HEARTBEAT_TIMEOUT_S),
                       period_s=PERIOD_S, mode=ClockMode.REALTIME if realtime else ClockMode.LOCKSTEP,
                       deadline_s=None if realtime else DEADLINE_S, max_stale_s=MAX_STALE_S if realtime else 0.0,
                       torque_plausibility=check)
    channel = f"robustness-{uuid.uuid4().hex[:8]}"
    gates = [f.match for f in (faults, drive_faults) if f is not None and isinstance(f.match, _Gate)]
    bus = FaultyBus(where.open(channel), faults or TransportFaults())
    drive_bus: can.BusABC = where.open(channel)
    if drive_faults is not None:
        drive_bus = FaultyBus(drive_bus, drive_faults)
    log = logging.getLogger("hilbridge.conformance.robustness.drives")
    log.setLevel(logging.ERROR)
    done, err, began = 0, None, None
    try:
        with DriveHost(drive_bus, _MovingPlant(), NODES, PERIOD_S, clock="realtime" if realtime else "lockstep",
                       log=log) as host:
            with Master(bus, cfg) as m:
                m.bring_up()
                for gate in gates:
                    gate.on = True
                    began = 0
                cmd = DriveCommands(np.full(len(NODES), 1.0))
                try:
                    for k in range(cycles):
                        if at_cycle is not None:
                            at_cycle(k, host)
                            if k == FAULT_AT:
                                began = k
                        m.exchange(cmd)
                        done += 1
                except (BusTimeoutError, DriveFaultError) as e:
                    err = e
                stale = m.cycle.counters.stale_cycles
            # a drive the master's shutdown cannot reach (silenced) gets safe by its own heartbeat
            # consumer (0x6007 quick stop): waited for up to that time, and said how long it took
            t_end = time.monotonic()
            while not (safe := all(n.state is not Cia402State.OPERATION_ENABLED and n.applied_torque_nm == 0.0
                                   for n in host.nodes.values())) and time.monotonic() < t_end + HEARTBEAT_TIMEOUT_S + 0.5:
                time.sleep(0.01)
            safe_after_s = time.monotonic() - t_end
    finally:
        bus.shutdown()
        drive_bus.shutdown()
    ended = "completed" if err is None else f"{type(err).__name__}: {str(err).split(' (last at')[0]}"
    detected = None if err is None or began is None else done - began + 1
    frames = sum(b.counters.frames for b, f in ((bus, faults), (drive_bus, drive_faults))
                 if f is not None and isinstance(b, FaultyBus))
    return Outcome(name, frames, done, stale, ended, detected, safe, round(safe_after_s, 2) if safe_after_s > 0.015 else 0.0)


def campaign(cycles: int, seed: int) -> list[Outcome]:
    """The lockstep campaign of docs/robustness.md (virtual bus)."""
    out = []
    for kind in ("drop", "duplicate", "delay", "reorder"):
        for rate in (0.01, 0.05):
            out.append(scenario(f"received frames: {kind} {rate:.0%}", cycles, faults=_faults(seed, rates={kind: rate})))
    out.append(scenario("received frames: all four at 2 % each", cycles,
                        faults=_faults(seed, drop=0.02, duplicate=0.02, delay=0.02, reorder=0.02)))
    out.append(scenario("sent frames (RPDOs, SYNC): drop 5 %", cycles, faults=_faults(seed, ("tx",), drop=0.05)))
    out.extend(drive_side(cycles, seed))
    out.append(scenario("joint 2's TPDOs all lost", cycles,
                        faults=_faults(seed, drop=1.0, match=lambda m: m.arbitration_id in (0x182, 0x282))))

    def silence(k: int, host) -> None:
        if k == FAULT_AT:
            host.faults.silence(1)

    out.append(scenario(f"drive 1 stops answering at cycle {FAULT_AT}", cycles, at_cycle=silence))

    def fault(k: int, host) -> None:
        if k == FAULT_AT:
            host.inject_fault(2, 0x5000)

    out.append(scenario(f"drive 2 faults (EMCY 0x5000) at cycle {FAULT_AT}", cycles, at_cycle=fault))

    def sensor(what: str) -> Callable[[int, object], None]:
        def act(k: int, host) -> None:
            if k == FAULT_AT:
                f = host.nodes[2].sensor_faults
                f.jump_link(0.2) if what == "jump" else f.stick_link() if what == "stuck" else f.offset_torque(5.0)
        return act

    limits = (20, 10)
    bound, n = TORQUE_CHECK
    drive_checks, master_check = "limits 20 rad/s, 10 mrad", f"torque residual {bound:g} N m in {n} cycles"
    for what, text, torque_check in (("jump", "jumps by 0.2 rad", False), ("stuck", "sticks", False),
                                     ("stuck", "sticks", True), ("torque", "torque sensor +5 N m", False),
                                     ("torque", "torque sensor +5 N m", True)):
        label = f"joint 2's link encoder {text}" if what != "torque" else f"joint 2's {text}"
        checks = f"{drive_checks}; {master_check}" if torque_check else drive_checks
        out.append(scenario(f"{label} at cycle {FAULT_AT} ({checks})", cycles,
                            at_cycle=sensor(what), limits=limits, torque_check=torque_check))
    return out


def drive_side(cycles: int, seed: int, clock: str = "lockstep", where: BusSpec = BusSpec()) -> list[Outcome]:
    """Faults on the drives' side of the bus: what the drive host receives (SYNC, RPDOs, SDO
    requests, the master's heartbeat) and what it sends (TPDOs, EMCY, heartbeats)."""
    out = []
    for direction, what in (("rx", "received by the drives (SYNC, RPDOs)"), ("tx", "sent by the drives (TPDOs)")):
        for kind in ("drop", "delay"):
            out.append(scenario(f"frames {what}: {kind} 5%", cycles,
                                drive_faults=_faults(seed, (direction,), rates={kind: 0.05}), clock=clock, where=where))
    out.append(scenario("frames received and sent by the drives: all four at 2 % each", cycles,
                        drive_faults=_faults(seed, ("rx", "tx"), drop=0.02, duplicate=0.02, delay=0.02, reorder=0.02),
                        clock=clock, where=where))
    return out


def realtime_campaign(cycles: int, seed: int, where: BusSpec) -> list[Outcome]:
    """Realtime (SYNC on the wall clock) on ``where``: the floor without faults, then faults on
    the master's side and on the drives' side, and a drive that stops answering."""
    out = [scenario("no fault (the floor of this machine)", cycles, clock="realtime", where=where)]
    for rate in (0.01, 0.05):
        out.append(scenario(f"received by the master: drop {rate:.0%}", cycles, faults=_faults(seed, drop=rate), clock="realtime", where=where))
    out.append(scenario("received by the master: delay 5% by 2 ms (beyond the deadline)", cycles,
                        faults=_faults(seed, delay=0.05, delay_s=0.002), clock="realtime", where=where))
    out.extend(drive_side(cycles, seed, "realtime", where))

    def silence(k: int, host) -> None:
        if k == FAULT_AT:
            host.faults.silence(1)

    out.append(scenario(f"drive 1 stops answering at cycle {FAULT_AT}", cycles, at_cycle=silence, clock="realtime", where=where))
    return out


def residual_peaks(signals_path: str, config_path: str | None) -> list[tuple[str, list[float]]]:
    """Per law of a demo's ``signals.npz``, the peak |measured torque - K (theta - q) - D (deflection
    rate)| per joint (N m) over its fresh samples: the residual the master's torque check must stay
    above (``plausibility.torque_residual_limit_nm``), for the config the demo ran."""
    from hilbridge.config import load_config

    cfg = load_config(config_path)
    k = np.array([j.stiffness_nm_per_rad for j in cfg.robot.joints])
    d = np.array([j.damping_nm_s_per_rad for j in cfg.robot.joints])
    out = []
    with np.load(signals_path) as z:
        laws = [name[: -len("_measured_joint_torque_nm")] for name in z.files
                if name.endswith("_measured_joint_torque_nm")]
        for law in laws:
            tau, theta, q = (z[f"{law}_measured_{s}"] for s in ("joint_torque_nm", "motor_position_rad",
                                                                 "link_position_rad"))
            delta = theta - q
            r = tau - k * delta
            r[1:] -= d * np.diff(delta, axis=0) / cfg.control.period_s
            fresh = np.isfinite(r).all(axis=1)
            out.append((law, np.abs(r[fresh]).max(axis=0).round(3).tolist()))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hilbridge.conformance.robustness", description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=300, help="cyclic exchanges per scenario (default 300)")
    p.add_argument("--seed", type=int, default=1, help="seed of the fault decisions (default 1)")
    p.add_argument("--json", metavar="FILE", help="also write the outcomes as JSON")
    p.add_argument("--residuals", metavar="SIGNALS_NPZ",
                   help="instead of the campaign: the peak torque residual per law and joint of a demo's "
                        "signals.npz (N m; the bound of the master's torque check must exceed it)")
    p.add_argument("--config", metavar="FILE", help="with --residuals: the config the demo ran (default lwr2.yaml)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (default: the whole campaign, virtual bus) or realtime (SYNC on the wall clock: "
                        "the floor, transport faults on both sides, a silent drive)")
    p.add_argument("--interface", choices=["virtual", "udp_multicast"], default="virtual",
                   help="realtime: the bus (udp_multicast only in a private network namespace: run through "
                        "tools/netns-run)")
    p.add_argument("--channel", default="239.74.163.2", help="udp_multicast: the IPv4 group (default 239.74.163.2)")
    p.add_argument("--port", type=int, default=43999, help="udp_multicast: the port (default 43999)")
    p.add_argument("--period-s", type=float, default=PERIOD_S,
                   help="realtime with udp_multicast: the SYNC period (s; default 0.001, the config's)")
    args = p.parse_args(argv)
    if args.residuals:
        try:
            for law, peaks in residual_peaks(args.residuals, args.config):
                print(f"{law}: peak |tau - K (theta - q) - D (deflection rate)| per joint {peaks} N m")
        except (OSError, KeyError) as err:
            print(f"{p.prog}: error: {args.residuals}: {err}", file=sys.stderr)
            return 2
        except HilbridgeError as err:
            print(f"{p.prog}: error: {err}", file=sys.stderr)
            return 2
        return 0
    if args.cycles < FAULT_AT + 10:
        print(f"{p.prog}: error: --cycles must be >= {FAULT_AT + 10}", file=sys.stderr)
        return 2
    if args.interface == "udp_multicast":
        names = [name for _, name in socket.if_nameindex()]
        if names != ["lo"]:  # never join a group on a real network
            print(f"{p.prog}: error: --interface udp_multicast needs a private network namespace with lo alone "
                  f"(interfaces here: {names}): run it through tools/netns-run", file=sys.stderr)
            return 2
    if args.clock == "lockstep" and args.interface != "virtual":
        print(f"{p.prog}: error: the lockstep campaign runs on the virtual bus; --interface is for --clock realtime",
              file=sys.stderr)
        return 2
    try:
        if args.clock == "realtime" and args.interface == "udp_multicast":
            outcomes = process_campaign(args.cycles, args.seed, BusSpec(args.interface, args.channel, args.port),
                                        args.period_s)
        elif args.clock == "realtime":
            outcomes = realtime_campaign(args.cycles, args.seed, BusSpec(args.interface, args.channel, args.port))
        else:
            outcomes = campaign(args.cycles, args.seed)
    except HilbridgeError as err:
        print(f"{p.prog}: error: {err}", file=sys.stderr)
        return 2
    print(table(outcomes))
    if args.json:
        with open(args.json, "w") as f:
            json.dump([o.__dict__ for o in outcomes], f, indent=1)
    return 0 if all(o.drives_safe or o.safe_text for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
