"""``python -m hilbridge.conformance.robustness``: the transport- and drive-fault campaign of
``docs/robustness.md``, master and emulated drives on python-can's virtual bus, lockstep.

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
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from hilbridge.errors import BusTimeoutError, DriveFaultError, HilbridgeError

from .faultbus import FaultyBus, TransportFaults

NODES = (1, 2)
PERIOD_S = 0.001
DEADLINE_S = 0.1
FAULT_AT = 50  # drive faults begin at this cycle
STIFFNESS_NM_PER_RAD = 1.0e4  # the joints' K for the master's torque check (lwr2.yaml's)
TORQUE_CHECK = (2.0, 3)  # the master's torque check: bound (N m), consecutive cycles


class _MovingPlant:
    """PlantPort of joints moving at 2 rad/s, link = motor (the campaign is about the protocol
    and the drives' checks, not the physics)."""

    n_joints = len(NODES)

    def __init__(self) -> None:
        self.q = np.zeros(self.n_joints)

    def sense(self):
        from hilbridge.signals import DriveMeasurements

        z = np.zeros(self.n_joints)
        return DriveMeasurements(link_position_rad=self.q.copy(), motor_position_rad=self.q.copy(),
                                 joint_torque_nm=z, joint_torque_rate_nm_per_s=z)

    def advance(self, motor_torque_nm, period_s) -> None:
        self.q += 2.0 * period_s


@dataclass
class Outcome:
    scenario: str
    faulted_frames: int
    cycles: int
    stale_cycles: int
    ended: str
    detected_after_cycles: int | None
    drives_safe: bool

    def row(self) -> str:
        det = "" if self.detected_after_cycles is None else str(self.detected_after_cycles)
        return (f"| {self.scenario} | {self.faulted_frames} | {self.cycles} | {self.stale_cycles} | {self.ended} | "
                f"{det} | {'yes' if self.drives_safe else 'NO'} |")


class _Gate:
    """A match that lets the fault act only once switched on (after bring-up)."""

    def __init__(self, match: Callable[[can.Message], bool] = lambda m: True):
        self.on = False
        self.match = match

    def __call__(self, msg: can.Message) -> bool:
        return self.on and self.match(msg)


def scenario(name: str, cycles: int, *, faults: TransportFaults | None = None,
             at_cycle: Callable[[int, object], None] | None = None,
             limits: tuple[int, int] | None = None, torque_check: bool = False) -> Outcome:
    """One run (see the module docstring); ``at_cycle(k, host)`` before cycle k (drive faults);
    ``limits``: the drives' link speed (rad/s) and deflection (mrad) limits, written by the
    master's bring-up (0x2040, 0x2041; off otherwise); ``torque_check``: the master's joint-torque
    plausibility check (:data:`TORQUE_CHECK`) on."""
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
    cfg = MasterConfig(BringUpConfig(NODES, vendor, product, torque_limit_nm=20.0,
                                     bootup_timeout_s=1.0, link_speed_limit_rad_per_s=speed,
                                     deflection_limit_rad=deflection * 1e-3),
                       period_s=PERIOD_S, mode=ClockMode.LOCKSTEP, deadline_s=DEADLINE_S,
                       torque_plausibility=check)
    channel = f"robustness-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    inner = VirtualBus(channel=channel, receive_own_messages=False)
    gate = faults.match if faults is not None and isinstance(faults.match, _Gate) else None
    bus = FaultyBus(inner, faults or TransportFaults())
    import logging

    log = logging.getLogger("hilbridge.conformance.robustness.drives")
    log.setLevel(logging.ERROR)
    done, err, began = 0, None, None
    try:
        with DriveHost(drive_bus, _MovingPlant(), NODES, PERIOD_S, clock="lockstep", log=log) as host:
            with Master(bus, cfg) as m:
                m.bring_up()
                if gate is not None:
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
            safe = all(n.state is not Cia402State.OPERATION_ENABLED and n.applied_torque_nm == 0.0
                       for n in host.nodes.values())
    finally:
        bus.shutdown()
        drive_bus.shutdown()
    ended = "completed" if err is None else f"{type(err).__name__}: {str(err).split(' (last at')[0]}"
    detected = None if err is None or began is None else done - began + 1
    return Outcome(name, bus.counters.frames if faults is not None else 0, done, stale, ended, detected, safe)


def campaign(cycles: int, seed: int) -> list[Outcome]:
    out = []
    for kind in ("drop", "duplicate", "delay", "reorder"):
        for rate in (0.01, 0.05):
            rates = {"drop": 0.0, "duplicate": 0.0, "delay": 0.0, "reorder": 0.0, kind: rate}
            f = TransportFaults(rates["drop"], rates["duplicate"], rates["delay"], rates["reorder"], delay_s=0.02,
                                seed=seed, match=_Gate())
            out.append(scenario(f"received frames: {kind} {rate:.0%}", cycles, faults=f))
    out.append(scenario("received frames: all four at 2 % each", cycles,
                        faults=TransportFaults(drop=0.02, duplicate=0.02, delay=0.02, reorder=0.02, delay_s=0.02,
                                               seed=seed, match=_Gate())))
    out.append(scenario("sent frames (RPDOs, SYNC): drop 5 %", cycles,
                        faults=TransportFaults(drop=0.05, directions=("tx",), seed=seed, match=_Gate())))
    out.append(scenario("joint 2's TPDOs all lost", cycles,
                        faults=TransportFaults(drop=1.0, seed=seed,
                                               match=_Gate(lambda m: m.arbitration_id in (0x182, 0x282)))))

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


def table(outcomes: list[Outcome]) -> str:
    head = ("| scenario | frames subject to the fault | cycles run | stale cycles | how the run ended | cycles to detect | "
            "drives safe |\n|---|---|---|---|---|---|---|")
    return "\n".join([head] + [o.row() for o in outcomes])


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
    try:
        outcomes = campaign(args.cycles, args.seed)
    except HilbridgeError as err:
        print(f"{p.prog}: error: {err}", file=sys.stderr)
        return 2
    print(table(outcomes))
    if args.json:
        with open(args.json, "w") as f:
            json.dump([o.__dict__ for o in outcomes], f, indent=1)
    return 0 if all(o.drives_safe for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
