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
import functools
import json
import logging
import os
import re
import signal
import socket
import subprocess
import tempfile
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from hilbridge.errors import BusTimeoutError, DriveFaultError, HilbridgeError, SdoTimeoutError

from .faultbus import FaultyBus, TransportFaults

NODES = (1, 2)
PERIOD_S = 0.001
DEADLINE_S = 0.1
FAULT_AT = 50  # drive faults begin at this cycle
MAX_STALE_S = 0.05  # realtime: the miss policy in time (bus.max_stale_s's default)
HEARTBEAT_TIMEOUT_S = 1.0  # the drives' consumer time for the master (bus.heartbeat_timeout_s's default)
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
    safe_after_s: float = 0.0  # after the master's exit, when a drive got safe only by its own timeout
    safe_text: str | None = None  # instead of yes/NO where the drives cannot be asked

    def row(self) -> str:
        det = "" if self.detected_after_cycles is None else str(self.detected_after_cycles)
        safe = "yes" if self.drives_safe else "NO"
        if self.drives_safe and self.safe_after_s:
            safe += f" ({self.safe_after_s:.2f} s after the master's exit)"
        if self.safe_text is not None:
            safe = self.safe_text
        return (f"| {self.scenario} | {self.faulted_frames} | {self.cycles} | {self.stale_cycles} | {self.ended} | "
                f"{det} | {safe} |")


class _Gate:
    """A match that lets the fault act only once switched on (after bring-up)."""

    def __init__(self, match: Callable[[can.Message], bool] = lambda m: True):
        self.on = False
        self.match = match

    def __call__(self, msg: can.Message) -> bool:
        return self.on and self.match(msg)


@dataclass(frozen=True)
class BusSpec:
    """Where a scenario runs: python-can's ``virtual`` (a fresh channel per scenario) or
    ``udp_multicast`` on an IPv4 group and port (in a private network namespace: tools/netns-run)."""

    interface: str = "virtual"
    channel: str = ""
    port: int = 43999

    def open(self, channel: str) -> can.BusABC:
        if self.interface == "virtual":
            return VirtualBus(channel=channel, receive_own_messages=False)
        return can.Bus(interface="udp_multicast", channel=self.channel, port=self.port)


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


def _faults(seed: int, directions: tuple[str, ...] = ("rx",), match: Callable[[can.Message], bool] | None = None,
            delay_s: float = 0.02, rates: dict[str, float] | None = None, **more: float) -> TransportFaults:
    """Faults at ``rates`` switched on after bring-up (a :class:`_Gate`), delays of ``delay_s``."""
    rates = {**(rates or {}), **more}
    unknown = set(rates) - {"drop", "duplicate", "delay", "reorder"}
    if unknown:
        raise TypeError(f"unknown fault rates {sorted(unknown)}")
    return TransportFaults(rates.get("drop", 0.0), rates.get("duplicate", 0.0), rates.get("delay", 0.0),
                           rates.get("reorder", 0.0), delay_s=delay_s, directions=directions, seed=seed,
                           match=_Gate(match) if match is not None else _Gate())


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


def _drive_process(where: BusSpec, faults_spec: str, err_path: str, ready: str, period_s: float) -> subprocess.Popen:
    """``faulty_sim`` (firmware-sim with drive-side faults) on ``where`` in realtime, once ready;
    the default config with ``control.period_s`` = ``period_s``."""
    import yaml

    from hilbridge.config import DEFAULT_CONFIG

    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["control"]["period_s"] = period_s
    config = os.path.join(os.path.dirname(ready), "drives.yaml")
    with open(config, "w") as f:
        yaml.safe_dump(data, f)
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbridge.conformance.faulty_sim", "--faults", faults_spec, "--config", config,
         "--interface",
         where.interface, "--channel", where.channel, "--bus-kwargs", f"port={where.port}", "--clock", "realtime",
         "--status-s", "0", "--ready-file", ready], stdout=subprocess.DEVNULL, stderr=open(err_path, "w"))
    t0 = time.monotonic()
    while not os.path.exists(ready):
        if proc.poll() is not None or time.monotonic() - t0 > 60:
            proc.kill()
            raise HilbridgeError(f"the drive process did not start: {open(err_path).read()}")
        time.sleep(0.05)
    return proc


def drives_safe_by_sdo(where: BusSpec, channel: str) -> tuple[bool, str]:
    """Every drive answers SDO and is out of Operation enabled with no torque (0x6041, 0x6077):
    the drives' state as a fresh master sees it, over the bus; and what each reported."""
    from hilbridge.master.network import Network
    from hilbridge.master.sdo_client import SdoClient
    from hilbridge.protocol.cia402 import state_from_statusword
    from hilbridge.protocol.constants import OD_STATUSWORD, OD_TORQUE_ACTUAL, Cia402State

    bus = where.open(channel)
    net = Network(bus)
    ok, seen = True, []
    try:
        net.start()
        for n in NODES:
            sdo = SdoClient(net, n, timeout_s=0.2)

            def read(index: int) -> int:
                # the drive-side faults may lose a request or its answer: that says nothing of the state
                for attempt in range(5):
                    try:
                        return sdo.read(index, 0)
                    except SdoTimeoutError:
                        if attempt == 4:
                            raise
                raise AssertionError("unreachable")
            try:
                state = state_from_statusword(read(OD_STATUSWORD))
                torque = read(OD_TORQUE_ACTUAL)
            except HilbridgeError as exc:
                ok = False
                seen.append(str(exc))
                continue
            finally:
                sdo.close()
            seen.append(f"node {n}: {state.name}, 0x6077 {torque}")
            ok = ok and state is not Cia402State.OPERATION_ENABLED and torque == 0
        return ok, "; ".join(seen)
    finally:
        net.close()
        bus.shutdown()


def process_scenario(name: str, cycles: int, where: BusSpec, *, faults: TransportFaults | None = None,
                     drive_faults: str = "", signal_at: tuple[int, int] | None = None,
                     period_s: float = PERIOD_S) -> Outcome:
    """Realtime, the drives in their own process (``faulty_sim``, drive-side faults ``drive_faults``
    from the first SYNC), the master here (``faults`` on its bus); ``signal_at = (cycle, signal)``
    sends the drive process that signal before that cycle (SIGSTOP: a drive that stops
    answering; SIGKILL: the drive process killed). The drives' state at the end is read by SDO
    after the master's exit (n/a for a process that is gone or stopped)."""
    from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig
    from hilbridge.protocol.od import load_dictionary
    from hilbridge.signals import DriveCommands

    d = load_dictionary(1).defaults()
    vendor, product = d[(0x1018, 1)], d[(0x1018, 2)]
    assert isinstance(vendor, int) and isinstance(product, int)
    cfg = MasterConfig(BringUpConfig(NODES, vendor, product, torque_limit_nm=20.0, bootup_timeout_s=1.0,
                                     consumer_time_s=HEARTBEAT_TIMEOUT_S, master_heartbeat_s=0.1),
                       period_s=period_s, mode=ClockMode.REALTIME, max_stale_s=MAX_STALE_S)
    tmp = tempfile.mkdtemp(prefix="hilbridge-robustness-")
    proc = _drive_process(where, drive_faults or "drop=0", os.path.join(tmp, "drives.stderr"),
                          os.path.join(tmp, "drives.ready"), period_s)
    bus = FaultyBus(where.open(""), faults or TransportFaults())
    done, err, began, safe, gone, safe_after_s = 0, None, None, False, False, 0.0
    log = logging.getLogger("hilbridge.conformance.robustness")
    try:
        with Master(bus, cfg) as m:
            m.bring_up()
            if faults is not None and isinstance(faults.match, _Gate):
                faults.match.on = True
            began = 0 if (faults is not None or drive_faults) else None
            cmd = DriveCommands(np.zeros(len(NODES)))
            try:
                for k in range(cycles):
                    if signal_at is not None and k == signal_at[0]:
                        os.kill(proc.pid, signal_at[1])
                        gone, began = True, k
                    m.exchange(cmd)
                    done += 1
            except (BusTimeoutError, DriveFaultError) as e:
                err = e
            stale = m.cycle.counters.stale_cycles
        if not gone:
            # a drive the shutdown did not reach gets safe by its own heartbeat consumer: asked again
            # until then
            t_end = time.monotonic()
            first = None
            while not (check := drives_safe_by_sdo(where, ""))[0] and time.monotonic() < t_end + HEARTBEAT_TIMEOUT_S + 0.5:
                first = first or check[1]
                time.sleep(0.05)
            safe = check[0]
            safe_after_s = time.monotonic() - t_end if first else 0.0
            if first:
                log.warning("%s: right after the master's exit: %s", name, first)
            if not safe:
                log.error("%s: drives not safe: %s", name, drives_safe_by_sdo(where, "")[1])
    finally:
        bus.shutdown()
        if proc.poll() is None:
            if gone:
                os.kill(proc.pid, signal.SIGCONT)
            proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    ended = "completed" if err is None else f"{type(err).__name__}: {str(err).split(' (last at')[0]}"
    detected = None if err is None or began is None else done - began + 1
    frames = bus.counters.frames if faults is not None else 0
    if drive_faults:
        m_ = re.search(r"faulty_sim: faults: frames (\d+)", open(os.path.join(tmp, "drives.stderr")).read())
        frames += int(m_.group(1)) if m_ else 0
    out = Outcome(name, frames, done, stale, ended, detected, safe, round(safe_after_s, 2) if safe_after_s > 0.06 else 0.0)
    out.safe_text = (f"n/a (drive process {signal.Signals(signal_at[1]).name}ed)" if gone and signal_at else None)
    return out


def process_campaign(cycles: int, seed: int, where: BusSpec, period_s: float = PERIOD_S) -> list[Outcome]:
    """Realtime with the drives in their own process on ``where`` (udp_multicast in a network
    namespace): the floor, faults on either side, a drive process stopped and killed."""
    run = functools.partial(process_scenario, period_s=period_s)
    out = [run("no fault (the floor)", cycles, where)]
    for rate in (0.01, 0.05):
        out.append(run(f"received by the master: drop {rate:.0%}", cycles, where,
                                    faults=_faults(seed, drop=rate)))
    out.append(run("received by the master: delay 5% by 2 ms (beyond the deadline)", cycles, where,
                                faults=_faults(seed, delay=0.05, delay_s=0.002)))
    for direction, what in (("rx", "received by the drives (SYNC, RPDOs)"), ("tx", "sent by the drives (TPDOs)")):
        for kind in ("drop", "delay"):
            spec = f"{kind}=0.05,delay_s=0.002,directions={direction},seed={seed}"
            out.append(run(f"frames {what}: {kind} 5%" + (" by 2 ms" if kind == "delay" else ""),
                                        cycles, where, drive_faults=spec))
    out.append(run("frames received and sent by the drives: all four at 2 % each", cycles, where,
                                drive_faults=f"drop=0.02,duplicate=0.02,delay=0.02,reorder=0.02,delay_s=0.002,"
                                             f"directions=rx+tx,seed={seed}"))
    out.append(run(f"drive process stopped (SIGSTOP) at cycle {FAULT_AT}", cycles, where,
                                signal_at=(FAULT_AT, signal.SIGSTOP)))
    out.append(run(f"drive process killed (SIGKILL) at cycle {FAULT_AT}", cycles, where,
                                signal_at=(FAULT_AT, signal.SIGKILL)))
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
