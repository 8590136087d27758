"""The real-time campaign with the drives in their own process (``python -m
hilbridge.conformance.robustness --clock realtime --interface udp_multicast``, in a network
namespace: tools/netns-run): ``faulty_sim`` (firmware-sim with drive-side faults) in one process,
the master here, the drives' state read back by SDO at the end."""

from __future__ import annotations

import functools
import logging
import os
import re
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from hilbridge.errors import BusTimeoutError, DriveFaultError, HilbridgeError, SdoTimeoutError

from .faultbus import FaultyBus, TransportFaults
from .scenarios import FAULT_AT, HEARTBEAT_TIMEOUT_S, MAX_STALE_S, NODES, PERIOD_S, BusSpec, Outcome, _faults, _Gate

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
    proc = _drive_process(where, drive_faults, os.path.join(tmp, "drives.stderr"),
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
    out = [run("no fault (the floor)", cycles, where),
           run("no fault, the drives' bus wrapped (drop=0: the wrapper's own cost)", cycles, where,
               drive_faults=f"drop=0,seed={seed}")]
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
