"""The ``canopen`` package as the master against the same emulated drives, and lockstep throughput.

Figures (returned by :func:`measure`; µs unless the key says otherwise):

- ``peer_canopen.ours_cpu_us`` / ``theirs_cpu_us``: CPU time of the master's process per cycle
  (``time.process_time`` of that process, all its threads, over the measured cycles divided by
  their number), with ``*_p50`` / ``*_p99`` of the per-cycle differences. Ours is the
  ``hilbridge run`` path (``Master`` + ``BusLink`` of :mod:`hilbridge.busrun`, no recording);
  theirs is the canopen package used the way its users write a master: a ``RemoteNode`` per
  drive from our EDS, the PDOs read, configured and saved by SDO (``node.tpdo.read()``,
  ``clear``/``add_variable``/``save()``), the physical values through the EDS factors
  (``.phys``), a callback per TPDO, ``network.sync.transmit()`` every cycle, ``rpdo.transmit()``,
  NMT and CiA 402 enable by SDO. Both drive the same control law (``hilbridge.control.step``,
  adaptive) on the same trajectory, lockstep, against the same ``firmware-sim`` process on
  python-can's ``udp_multicast`` in a private network namespace (``tools/netns-run``); each
  master runs in its own process, one after the other, so that neither the emulator's CPU nor
  the other master's is counted. ``ratio`` = theirs / ours (target >= 3), ``*_cycles_per_s``
  the wall-clock rate of each (the emulator's cost is in it, shared by both). The control law
  is the same function in both and part of both figures: ``ours_law_us`` / ``theirs_law_us`` is
  its CPU per cycle in each, ``ratio_without_law`` the ratio of what remains (the masters' own work
  and python-can's). The drives' consumer of our master heartbeat is 5 s in these runs (a shared
  machine stalls a process for a few hundred ms now and then); the heartbeat is sent as configured.
- ``lockstep_cycles_per_s.netns``: ours in that two-process setup (= ``ours_cycles_per_s``);
  ``lockstep_cycles_per_s.virtual``: the master and the emulated drives in one process on
  python-can's virtual bus (``hilbridge bench``'s ``bus`` variant, the same loop);
  ``lockstep_cycles_per_s.virtual_python_can``: the same with python-can's own receive and send
  everywhere (``HILBRIDGE_BUSPORT=generic``: no :mod:`hilbridge.busport`, no inline delivery), run
  right after it: what the ports bought.
- ``lockstep_over_aba.{virtual,netns}``: wall µs per lockstep cycle over one pinocchio ABA call on
  the 2-DOF arm timed in the same run (the physics floor); the issue's 2000 and 1500 cycles/s at
  its 0.9 µs ABA are 556 and 741 ABA a cycle (``LOCKSTEP_ABA_TARGETS``); quick mode:
  ``lockstep_checks.{virtual,netns}_pass``.

Layouts: ours uses the project's default layout (two joints share one RPDO); the canopen
master configures one RPDO per joint, as a canopen user does (``peer_canopen.theirs_frames``
per cycle says so). ``ours_same_layout_cpu_us`` is ours with one RPDO per joint too, so that the
ratio at equal traffic is there as well (``ratio_same_layout``).

Quick mode (``tools/bench --quick``): a few hundred cycles; ``peer_canopen.ratio_pass`` checks
the ratio against its target (a ratio of one run, never an absolute time). Outside a private
namespace the two-process part re-runs itself through ``tools/netns-run`` (found in the
checkout); where no namespace can be made the netns figures are None with the reason in
``peer_canopen.skipped`` (under ``HILBRIDGE_CI=1`` that fails the check instead).

Run one part by hand: ``python -m hilbridge.benchmarks.canopen_peer [--quick]`` (everything),
``tools/netns-run python -m hilbridge.benchmarks.canopen_peer netns [--cycles N --rounds R]``
(the two-process part).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import can
import numpy as np

from hilbridge.benchmarks.processes import firmware_sim
from hilbridge.busport import GENERIC_ENV
from hilbridge.busrun import BusLink, master_config
from hilbridge.config import HilConfig, load_config
from hilbridge.control import Desired, initial_state, make_params, step
from hilbridge.errors import BusTimeoutError, HilbridgeError
from hilbridge.master import Master
from hilbridge.model import build_robot
from hilbridge.protocol import pdo, signal_table
from hilbridge.protocol.constants import Cia402State, NmtCommand, OperationMode
from hilbridge.protocol.cia402 import Command, state_from_statusword
from hilbridge.protocol.od import DEFAULT_EDS_PATH
from hilbridge.signals import DriveCommands, DriveMeasurements
from hilbridge.trajectory import make_trajectory

#: the IPv4 group of the two-process runs (tools/netns-run routes 224.0.0.0/4 on lo only)
GROUP = "239.74.163.2"
PORT = 43117  # not python-can's default port: a forgotten firmware-sim elsewhere never answers
RATIO_TARGET = 3.0
#: lockstep wall µs per cycle over the ABA floor: the issue's 2000 (one process) and 1500 (two
#: processes) cycles/s at its 0.9 µs ABA
LOCKSTEP_ABA_TARGETS = {"virtual": 1e6 / 2000 / 0.9, "netns": 1e6 / 1500 / 0.9}
LAW: Literal["adaptive"] = "adaptive"
#: (measured cycles, warm-up cycles, rounds of ours-then-theirs)
QUICK = (500, 50, 3)
#: the per-cycle CPU distribution and the law's CPU are read on every CPU_EVERY-th cycle (see control_loop)
CPU_EVERY = 8
FULL = (2000, 200, 5)

_CONSUMER_TIME_S = 5.0

ROOT = Path(__file__).resolve().parents[2]
NETNS_RUN = ROOT / "tools" / "netns-run"

Sampler = Callable[[], DriveMeasurements | None]
Commander = Callable[[np.ndarray], None]


# --- the control loop both masters run --------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _config() -> HilConfig:
    cfg = load_config()
    if cfg.bus.clock != "lockstep":
        cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, clock="lockstep"))
    return cfg


@functools.lru_cache(maxsize=1)
def _law() -> tuple[Any, Any]:
    """(controller parameters, trajectory) of the default config, built once per process."""
    cfg = _config()
    robot = build_robot(cfg)
    return make_params(cfg, robot, LAW), make_trajectory(cfg.trajectory, robot, source=cfg.source_path)


def control_loop(cfg: HilConfig, sample: Sampler, command: Commander, cycles: int, warmup: int) -> dict[str, Any]:
    """``warmup`` + ``cycles`` cycles of the adaptive law through ``sample``/``command``; the
    figures of the measured ``cycles``: wall rate and the process's CPU per cycle.

    The mean CPU per cycle is the process's CPU over all measured cycles (two clock reads); the
    per-cycle distribution and the law's share come from every ``CPU_EVERY``-th cycle: a process
    CPU clock read is a system call (5-20 us on this machine), and three a cycle, in both
    masters, would add the same time to ours and theirs and pull their ratio towards 1."""
    params, traj = _law()
    state = initial_state(params)
    total = warmup + cycles
    q_d, v_d, a_d = traj.sample(np.arange(total) * cfg.control.period_s)
    samples = (cycles + CPU_EVERY - 1) // CPU_EVERY
    per = np.full(samples, np.nan)  # CPU of the sampled cycles (s)
    law = np.full(samples, np.nan)  # CPU of the control law alone in them (the same function in both masters)
    n = len(cfg.node_ids)
    last = np.zeros(n)
    stale = 0
    w0 = cpu_first = 0.0
    clock = time.process_time
    for k in range(total):
        j = k - warmup
        if j == 0:
            w0, cpu_first = time.perf_counter(), clock()
        timed = j >= 0 and j % CPU_EVERY == 0
        if timed:
            t_start = clock()
        meas = sample()
        if meas is None:  # a stale sample: hold the command (as the runner does)
            command(last)
            stale += 1
        else:
            if timed:
                c0 = clock()
            cmd, state, _ = step(params, state, meas, Desired(q_d[k], v_d[k], a_d[k]))
            if timed:
                law[j // CPU_EVERY] = clock() - c0
            last = cmd.motor_torque_nm
            command(last)
        if timed:
            per[j // CPU_EVERY] = clock() - t_start
    cpu_last = clock()
    wall = time.perf_counter() - w0
    if not np.isfinite(law).any():
        raise HilbridgeError(f"every timed cycle of {cycles} was stale: no figure of the control law")
    per_us = per[np.isfinite(per)] * 1e6
    return {"cycles": cycles, "cycles_per_s": cycles / wall, "cpu_us": (cpu_last - cpu_first) / cycles * 1e6,
            "cpu_us_p50": float(np.percentile(per_us, 50)), "cpu_us_p99": float(np.percentile(per_us, 99)),
            "law_cpu_us": float(np.nanmean(law) * 1e6), "stale": stale}


# --- ours ---------------------------------------------------------------------------------------
def _ours(cfg: HilConfig, bus: can.BusABC, cycles: int, warmup: int, *, shared_rpdo: bool = True) -> dict[str, Any]:
    mc = master_config(cfg)
    # The drives' consumer of the master heartbeat, 5 s instead of the config's: a shared machine
    # stalls a whole process for a few hundred ms now and then (seen here: 0.2-0.25 s), and a
    # throughput figure must not die of it. The heartbeat itself is sent as configured.
    mc = dataclasses.replace(mc, bringup=dataclasses.replace(mc.bringup, consumer_time_s=_CONSUMER_TIME_S))
    if not shared_rpdo:
        mc = dataclasses.replace(mc, pdo_layout=pdo.layout(cfg.node_ids, shared_rpdo=False))
    with Master(bus, mc) as master:
        master.bring_up()
        link = BusLink(master, bus.__class__.__name__)

        def sample() -> DriveMeasurements | None:
            m = link.sample()
            return None if link.stale else m

        def command(tau: np.ndarray) -> None:
            link.command(DriveCommands(tau))

        out = control_loop(cfg, sample, command, cycles, warmup)
        n = master.network.counters
        out["sent"], out["received"] = n.sent, n.received
    return out


def run_ours(channel: str, port: int, cycles: int, warmup: int, *, shared_rpdo: bool = True) -> dict[str, Any]:
    """Our master in this process against drives already on the bus (``hilbridge run``'s way:
    a broadcast NMT reset node first, which restarts the emulator's plant at rest)."""
    cfg = _config()
    bus = can.Bus(interface="udp_multicast", channel=channel, port=port)
    try:
        bus.send(can.Message(arbitration_id=0, data=bytes([NmtCommand.RESET_NODE, 0]), is_extended_id=False))
        time.sleep(0.3)
        return _ours(cfg, bus, cycles, warmup, shared_rpdo=shared_rpdo)
    finally:
        bus.shutdown()


# --- theirs: the canopen package ------------------------------------------------------------------
_TPDO_NAMES = (("Link position", "Motor position", "Joint torque"), ("Joint torque rate", "Statusword"))
_RPDO_NAMES = ("Motor torque command", "Controlword")
_MEASURED = ("link_position_rad", "motor_position_rad", "joint_torque_nm", "joint_torque_rate_nm_per_s")


def run_theirs(channel: str, port: int, cycles: int, warmup: int, *, timeout_s: float = 0.5) -> dict[str, Any]:
    """The canopen package as the master, written the way its documentation shows (see the module
    docstring), in this process, against drives already on the bus."""
    import canopen

    cfg = _config()
    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=channel, port=port)
    try:
        nodes = canopen_bring_up(network, cfg)
        cond = threading.Condition()
        got = [0]

        def on_tpdo(_map: Any) -> None:  # on canopen's notifier thread
            with cond:
                got[0] += 1
                cond.notify()

        pdos = CanopenPdos(nodes)
        tpdos, rpdos = pdos.tpdos, pdos.rpdos
        for t in tpdos:
            t.add_callback(on_tpdo)
        want = len(tpdos)
        misses = [0]

        def sample() -> DriveMeasurements | None:
            with cond:
                got[0] = 0
            network.sync.transmit()
            with cond:
                ok = cond.wait_for(lambda: got[0] >= want, timeout_s)
            if not ok:
                misses[0] += 1
                if misses[0] >= cfg.bus.max_consecutive_misses:
                    raise BusTimeoutError(f"canopen master: TPDOs missing in {misses[0]} consecutive cycles")
                return None
            misses[0] = 0
            return pdos.measurements()

        def command(tau: np.ndarray) -> None:
            pdos.send(tau)

        out = control_loop(cfg, sample, command, cycles, warmup)
        out["frames_per_cycle"] = 1 + len(tpdos) + len(rpdos)
        canopen_make_safe(nodes)
        return out
    finally:
        network.disconnect()


class CanopenPdos:
    """The canopen master's PDOs of ``nodes`` (configured by :func:`canopen_bring_up`): per node
    TPDO1 and TPDO2 in, RPDO1 out (its controlword set to enable operation)."""

    def __init__(self, nodes: list[Any]):
        self.tpdos = [node.tpdo[k] for node in nodes for k in (1, 2)]
        self._variables = [[node.tpdo[k][name] for k, names in enumerate(_TPDO_NAMES, start=1) for name in names]
                           for node in nodes]
        self.rpdos = [node.rpdo[1] for node in nodes]
        self._torques = [r[_RPDO_NAMES[0]] for r in self.rpdos]
        for r in self.rpdos:
            r[_RPDO_NAMES[1]].raw = Command.ENABLE_OPERATION

    def measurements(self) -> DriveMeasurements:
        """The last TPDOs' values, in SI through the EDS factors (``.phys``), as the law takes them."""
        values = np.array([[v.phys for v in per_node] for per_node in self._variables])  # joints x 5
        return DriveMeasurements(**{name: values[:, i].astype(float) for i, name in enumerate(_MEASURED)},
                                 statusword=values[:, 4].astype(float))

    def send(self, tau_nm: np.ndarray) -> None:
        """The motor torques (N m) into the RPDOs, each sent."""
        for var, r, t in zip(self._torques, self.rpdos, tau_nm):
            var.phys = float(t)
            r.transmit()


def canopen_bring_up(network: Any, cfg: HilConfig) -> list[Any]:
    """The canopen package's bring-up of the drives of ``cfg`` on ``network`` (a connected
    ``canopen.Network``): a ``RemoteNode`` per drive from our EDS with the physical factors, NMT
    reset node (the emulator's plant restarts at rest), the PDOs configured by SDO, operational,
    CiA 402 enabled by SDO. Returns the nodes in joint order."""
    import canopen

    nodes = [network.add_node(n, str(DEFAULT_EDS_PATH)) for n in cfg.node_ids]
    for node in nodes:  # the physical scaling, as an EDS Factor would give it
        od = node.object_dictionary
        for s in signal_table.SIGNALS:
            var = od[s.index]
            if not s.integer and s.rated_by is None and isinstance(var, canopen.objectdictionary.ODVariable):
                var.factor = s.resolution
    network.nmt.send_command(NmtCommand.RESET_NODE)  # all nodes: the emulator's plant restarts at rest
    time.sleep(0.3)
    limits = [float(j.torque_limit_nm) for j in cfg.robot.joints]
    for node, limit in zip(nodes, limits):
        _canopen_configure(node, limit, cfg.bus.heartbeat_period_s)
    for node in nodes:
        node.nmt.state = "OPERATIONAL"
    for node in nodes:
        _canopen_enable(node)
    return nodes


def canopen_make_safe(nodes: list[Any]) -> None:
    """Leave the drives safe, as ours does: quick stop, disable voltage, pre-operational (by SDO
    and NMT; errors ignored, this runs on the way out)."""
    for node in nodes:
        with contextlib.suppress(Exception):
            node.sdo["Controlword"].raw = Command.QUICK_STOP
            node.sdo["Controlword"].raw = Command.DISABLE_VOLTAGE
            node.nmt.state = "PRE-OPERATIONAL"


def _canopen_configure(node: Any, torque_limit_nm: float, heartbeat_s: float) -> None:
    node.sdo["Device type"].raw  # noqa: B018 - present? (an SDO timeout says no)
    node.tpdo.read()
    node.rpdo.read()
    for k, names in enumerate(_TPDO_NAMES, start=1):
        t = node.tpdo[k]
        t.clear()
        for name in names:
            t.add_variable(name)
        t.trans_type = 1
        t.enabled = True
    for k in range(len(_TPDO_NAMES) + 1, 5):
        node.tpdo[k].enabled = False
    r = node.rpdo[1]
    r.clear()
    for name in _RPDO_NAMES:
        r.add_variable(name)
    r.cob_id = 0x200 + node.id
    r.trans_type = 1
    r.enabled = True
    for k in range(2, 5):
        node.rpdo[k].enabled = False
    node.tpdo.save()
    node.rpdo.save()
    node.sdo["Modes of operation"].raw = OperationMode.CYCLIC_SYNC_TORQUE
    rated_mnm = node.sdo["Motor rated torque"].raw
    node.sdo["Max torque"].raw = int(torque_limit_nm * 1e6 / rated_mnm)
    node.sdo["Producer heartbeat time"].raw = round(heartbeat_s * 1e3)


def _canopen_enable(node: Any, timeout_s: float = 1.0) -> None:
    for command, want in ((Command.SHUTDOWN, Cia402State.READY_TO_SWITCH_ON),
                          (Command.SWITCH_ON, Cia402State.SWITCHED_ON),
                          (Command.ENABLE_OPERATION, Cia402State.OPERATION_ENABLED)):
        node.sdo["Controlword"].raw = command
        deadline = time.monotonic() + timeout_s
        while state_from_statusword(node.sdo["Statusword"].raw) != want:
            if time.monotonic() > deadline:
                raise HilbridgeError(f"canopen master: node {node.id} not {want.name} after controlword 0x{command:04X}")
            time.sleep(0.002)


# --- one process, virtual bus ---------------------------------------------------------------------
def lockstep_virtual(cycles: int, warmup: int) -> dict[str, Any]:
    """Master and emulated drives in this process on python-can's virtual bus."""
    from firmware_sim.drive import DriveHost
    from firmware_sim.physics import build_plant

    cfg = _config()
    robot = build_robot(cfg)
    plant = build_plant(cfg, robot=robot)
    plant.reset_at_rest(make_trajectory(cfg.trajectory, robot, source=cfg.source_path)(0.0)[0])
    channel = f"peer-bench-{os.getpid()}-{time.monotonic_ns()}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    try:
        with DriveHost(drive_bus, plant, cfg.node_ids, cfg.control.period_s, clock="lockstep"):
            return _ours(cfg, master_bus, cycles, warmup)
    finally:
        drive_bus.shutdown()
        master_bus.shutdown()


# --- two processes in a private network namespace ------------------------------------------------
def only_loopback() -> bool:
    """This process's network namespace has ``lo`` alone (a multicast group joins nothing else)."""
    return [name for _, name in socket.if_nameindex()] == ["lo"]


@contextlib.contextmanager
def _emulator(port: int) -> Iterator[subprocess.Popen]:
    with tempfile.TemporaryDirectory(prefix="peer-bench-") as tmp:
        with firmware_sim(["--interface", "udp_multicast", "--channel", GROUP, "--bus-kwargs", f"port={port}",
                           "--status-s", "0"], Path(tmp) / "stderr", stop_signal=signal.SIGINT) as proc:
            yield proc


class _Worker:
    """One master in its own process (``... canopen_peer worker WHICH``), kept for all rounds: it
    imports and loads once, then runs a round (reset, bring-up, cycles, safe stop) per request."""

    def __init__(self, which: str, port: int):
        self.which = which
        self.proc = subprocess.Popen([sys.executable, "-m", "hilbridge.benchmarks.canopen_peer", "worker", which,
                                      "--port", str(port)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)

    def wait_ready(self) -> None:
        self._line()

    def run(self, cycles: int, warmup: int) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"{cycles} {warmup}\n")
        self.proc.stdin.flush()
        return json.loads(self._line())

    def _line(self) -> str:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait(timeout=30)
            err = self.proc.stderr.read() if self.proc.stderr is not None else ""
            raise HilbridgeError(f"{self.which} master failed (exit {self.proc.returncode}): {err.strip()[-2000:]}")
        return line

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _serve(which: str, port: int) -> int:
    """The worker's side: 'ready', then one JSON line per request line 'CYCLES WARMUP'."""
    _law()  # load and build what every round needs before saying ready
    print("ready", flush=True)
    for line in sys.stdin:
        cycles, warmup = (int(x) for x in line.split())
        if which == "theirs":
            out = run_theirs(GROUP, port, cycles, warmup)
        else:
            out = run_ours(GROUP, port, cycles, warmup, shared_rpdo=which == "ours")
        print(json.dumps(out, default=float), flush=True)
    return 0


def netns_figures(cycles: int, warmup: int, rounds: int, *, port: int = PORT,
                  sides: tuple[str, ...] = ("ours", "theirs", "ours_same_layout")) -> dict[str, Any]:
    """The two-process part, in a private namespace: one emulator; each master in its own
    process, the masters taking turns round by round (so that a slow spell of a shared machine
    falls on both), the medians over the rounds."""
    if not only_loopback():
        raise HilbridgeError("not in a private network namespace with lo alone (run through tools/netns-run)")
    runs: dict[str, list[dict[str, Any]]] = {which: [] for which in sides}
    workers = [_Worker(which, port) for which in sides]
    try:
        with _emulator(port):
            for w in workers:
                w.wait_ready()
            for _ in range(rounds):
                for w in workers:
                    runs[w.which].append(w.run(cycles, warmup))
    finally:
        for w in workers:
            w.close()

    def med(which: str, key: str) -> float:
        return float(np.median([r[key] for r in runs[which]]))

    def ratio(a: str, b: str, key: Callable[[dict[str, Any]], float]) -> float:
        return float(np.median([key(y) / key(x) for x, y in zip(runs[a], runs[b])]))

    out = {
        "ours_cpu_us": med("ours", "cpu_us"), "theirs_cpu_us": med("theirs", "cpu_us"),
        "ratio": ratio("ours", "theirs", lambda r: r["cpu_us"]),
        "ours_cycles_per_s": med("ours", "cycles_per_s"), "theirs_cycles_per_s": med("theirs", "cycles_per_s"),
        "ours_cpu_us_p50": med("ours", "cpu_us_p50"), "ours_cpu_us_p99": med("ours", "cpu_us_p99"),
        "theirs_cpu_us_p50": med("theirs", "cpu_us_p50"), "theirs_cpu_us_p99": med("theirs", "cpu_us_p99"),
        "ours_law_us": med("ours", "law_cpu_us"), "theirs_law_us": med("theirs", "law_cpu_us"),
        "ratio_without_law": ratio("ours", "theirs", lambda r: r["cpu_us"] - r["law_cpu_us"]),
        "theirs_frames": runs["theirs"][0]["frames_per_cycle"],
        "cycles": cycles, "rounds": rounds,
    }
    if "ours_same_layout" in runs:
        out["ours_same_layout_cpu_us"] = med("ours_same_layout", "cpu_us")
        out["ratio_same_layout"] = ratio("ours_same_layout", "theirs", lambda r: r["cpu_us"])
    return out


def _netns_via_tool(cycles: int, warmup: int, rounds: int, *, same_layout: bool) -> dict[str, Any]:
    """The two-process part: here if this is a private namespace, else through tools/netns-run."""
    sides = ("ours", "theirs", "ours_same_layout") if same_layout else ("ours", "theirs")
    if only_loopback():
        return netns_figures(cycles, warmup, rounds, sides=sides)
    if not NETNS_RUN.exists():
        raise HilbridgeError(f"no {NETNS_RUN} (the two-process part needs the checkout's tools/netns-run)")
    r = subprocess.run([str(NETNS_RUN), "--timeout", "900", sys.executable, "-m", "hilbridge.benchmarks.canopen_peer",
                        "netns", "--cycles", str(cycles), "--warmup", str(warmup), "--rounds", str(rounds),
                        *([] if same_layout else ["--no-same-layout"])],
                       capture_output=True, text=True, timeout=1000)
    if r.returncode != 0:
        raise HilbridgeError(f"tools/netns-run exit {r.returncode}: {r.stderr.strip()[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def aba_us(blocks: int = 200, per_block: int = 100) -> float:
    """One pinocchio ABA call on the default 2-DOF arm (µs, median of ``blocks`` timed blocks)."""
    import pinocchio as pin

    robot = build_robot(_config())
    model = robot.known
    data = model.createData()
    q, v, a = np.full(robot.n, 0.3), np.full(robot.n, 0.1), np.full(robot.n, 0.2)
    times = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(per_block):
            pin.aba(model, data, q, v, a)
        times.append((time.perf_counter() - t0) / per_block * 1e6)
    return float(np.median(times))


def measure(quick: bool = False) -> dict[str, Any]:
    """The figures of the module docstring: ``peer_canopen``, ``lockstep_cycles_per_s``, ``lockstep_over_aba``."""
    cycles, warmup, rounds = QUICK if quick else FULL
    # the one-process rates get more cycles in quick mode (cheap; a rate of a few hundred is noise)
    one_process = max(cycles, 1000)
    aba = aba_us()
    virtual = lockstep_virtual(one_process, warmup)
    previous = os.environ.get(GENERIC_ENV)
    os.environ[GENERIC_ENV] = "generic"  # python-can's own paths: what the ports bought
    try:
        virtual_generic = lockstep_virtual(one_process, warmup)
    finally:
        if previous is None:
            del os.environ[GENERIC_ENV]
        else:
            os.environ[GENERIC_ENV] = previous
    peer: dict[str, Any]
    try:
        peer = _netns_via_tool(cycles, warmup, rounds, same_layout=not quick)
    except HilbridgeError as err:
        keys = ("ours_cpu_us", "theirs_cpu_us", "ratio", "ours_cycles_per_s", "theirs_cycles_per_s")
        peer = {k: None for k in keys}
        peer["skipped"] = str(err)
        print(f"[bench] canopen_peer: two-process part not measured: {err}", file=sys.stderr)
    if peer.get("ratio") is not None:
        peer["ratio_target"] = RATIO_TARGET
        peer["ratio_pass"] = bool(peer["ratio"] >= RATIO_TARGET)
    elif os.environ.get("HILBRIDGE_CI") == "1":
        peer["ratio_pass"] = False
    aba = (aba + aba_us()) / 2  # before and after: the machine's speed over the whole part
    rates = {"virtual": virtual["cycles_per_s"], "netns": peer.get("ours_cycles_per_s")}
    over = {k: (1e6 / r / aba if r else None) for k, r in rates.items()}
    out: dict[str, Any] = {
        "peer_canopen": peer,
        "lockstep_cycles_per_s": {**rates, "virtual_python_can": virtual_generic["cycles_per_s"]},
        "lockstep_over_aba": {**over, "aba_us": aba, "targets": LOCKSTEP_ABA_TARGETS},
    }
    if quick:
        out["lockstep_checks"] = {f"{k}_pass": bool(v is not None and v <= LOCKSTEP_ABA_TARGETS[k])
                                  for k, v in over.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hilbridge.benchmarks.canopen_peer",
                                 description="The canopen package as the master, and lockstep throughput.")
    ap.add_argument("--quick", action="store_true", help="a few hundred cycles")
    sub = ap.add_subparsers(dest="part")
    ns = sub.add_parser("netns", help="the two-process part (inside tools/netns-run); prints JSON")
    ws = sub.add_parser("worker", help="one master against drives already on the bus, a round per stdin line "
                        "'CYCLES WARMUP' (JSON out); used by 'netns'")
    ws.add_argument("which", choices=["ours", "theirs", "ours_same_layout"])
    ws.add_argument("--port", type=int, default=PORT)
    ns.add_argument("--cycles", type=int, default=FULL[0])
    ns.add_argument("--warmup", type=int, default=FULL[1])
    ns.add_argument("--rounds", type=int, default=FULL[2])
    ns.add_argument("--no-same-layout", action="store_true", help="skip ours with one RPDO per joint")
    args = ap.parse_args(argv)
    if args.part == "worker":
        if not only_loopback():
            print("refusing to join a multicast group outside a private namespace (use tools/netns-run)",
                  file=sys.stderr)
            return 2
        return _serve(args.which, args.port)
    if args.part == "netns":
        sides = ("ours", "theirs") if args.no_same_layout else ("ours", "theirs", "ours_same_layout")
        out = netns_figures(args.cycles, args.warmup, args.rounds, sides=sides)
    else:
        out = measure(quick=args.quick)
    print(json.dumps(out, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
