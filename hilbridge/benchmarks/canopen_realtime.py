"""The canopen package as the master in real time at 1 kHz, so that a user sees the difference.

``measure(quick: bool = False) -> dict`` returns ``peer_canopen_realtime.*``: the adaptive law at
1 ms against ``firmware-sim --clock realtime`` in its own process on python-can's
``udp_multicast`` in a private network namespace (``tools/netns-run``), both processes set up as
the real-time run of :mod:`hilbridge.benchmarks.realtime` sets up ours (the emulator on CPU 0,
the master on CPU 1, SCHED_FIFO 10, mlockall), the master written the way the canopen package's
users write one: :func:`~hilbridge.benchmarks.canopen_peer.canopen_bring_up` (a ``RemoteNode``
per drive, PDOs configured by SDO), canopen's SYNC producer (``network.sync.start(period)``, a
python-can periodic task), and the control law in the TPDO callback that completes a cycle,
which sends the RPDOs (``rpdo.transmit()``), all on canopen's receive thread.

Figures (µs unless the key says otherwise), comparable with ``realtime_1khz`` (ours):

- ``cycles``: SYNCs sent (their copies received back: on udp_multicast every sender hears its
  own frames, with the kernel's receive time, which is the time base of every figure here);
- ``stale_cycles``: cycles whose TPDOs were not all in within ``deadline_s`` (ours: 0.8 ms, the
  same) of their SYNC; ``skipped_ticks``: whole periods without a SYNC (an interval of more than
  1.5 periods counts its extra periods); ``missed`` = the two;
- ``sync_interval_us.{p50,p99,max}`` and ``sync_jitter_us.{p50,p99,max}`` (|interval - period|):
  canopen's producer keeps no schedule a lateness could be measured against, so its SYNCs are
  judged by their intervals;
- ``tpdo_after_sync_us.*``, ``rpdo_after_sync_us.*``: the last TPDO and the RPDOs after the SYNC;
- ``m_hat_final_kg``: the load mass the law identified (true 5.1 kg);
- ``process``: what the real-time settings applied.

``python -m hilbridge.benchmarks.canopen_realtime [--seconds S] [--json FILE]`` prints the dict
(through ``tools/netns-run`` unless already in a private namespace).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hilbridge import rt
from hilbridge.benchmarks import print_figures
from hilbridge.benchmarks.canopen_peer import (
    GROUP, NETNS_RUN, PORT, CanopenPdos, _config, _law, canopen_bring_up, canopen_make_safe, only_loopback,
)
from hilbridge.benchmarks.processes import firmware_sim
from hilbridge.control import Desired, initial_state, step
from hilbridge.errors import HilbridgeError
from hilbridge.master.timing import percentiles_us
from hilbridge.protocol.constants import COB_SYNC

#: the same TPDO deadline as ours (bus.tpdo_deadline of the default config: 0.8 ms at 1 ms)
DEADLINE_S = 0.0008


@dataclass
class _Cycle:
    """The canopen master's cycle, shared by its callbacks (canopen's receive thread)."""

    state: Any
    k: int = -1  # the cycle of the last SYNC
    got: int = 0  # its TPDOs in so far
    errors: int = 0  # callbacks that raised


def run(seconds: float, *, deadline_s: float = DEADLINE_S) -> dict[str, Any]:
    """In a private namespace: the emulator in its own process, canopen's master in this one."""
    import canopen

    cfg = _config()
    period = cfg.control.period_s
    params, traj = _law()
    capacity = int(seconds / period * 1.2) + 1000
    q_d, v_d, a_d = traj.sample(np.arange(capacity) * period)
    sync_t = np.full(capacity, np.nan)  # receive time of each SYNC's copy (s, time.time())
    tpdo_t = np.full(capacity, np.nan)  # the cycle's last TPDO after its SYNC (s)
    rpdo_t = np.full(capacity, np.nan)  # the RPDOs sent after the SYNC (s)
    with tempfile.TemporaryDirectory(prefix="peer-rt-") as tmp, \
            firmware_sim(["--interface", "udp_multicast", "--channel", GROUP, "--bus-kwargs", f"port={PORT}",
                          "--clock", "realtime", "--status-s", "0", "--cpu", "0", "--rt-priority", "10"],
                         Path(tmp) / "stderr"):
        applied = rt.setup_process(rt.RtSettings(rt_priority=10, cpu=1, lock_memory=True), who="canopen master")
        network = canopen.Network()
        network.connect(interface="udp_multicast", channel=GROUP, port=PORT)
        try:
            nodes = canopen_bring_up(network, cfg)
            pdos = CanopenPdos(nodes)
            want = len(pdos.tpdos)
            lock = threading.Lock()
            cyc = _Cycle(state=initial_state(params))

            def on_sync(can_id: int, data: bytearray, timestamp: float) -> None:  # canopen's thread
                with lock:
                    k = cyc.k + 1
                    if k < capacity:
                        sync_t[k] = timestamp
                    cyc.k, cyc.got = k, 0

            def on_tpdo(pdo_map: Any) -> None:  # canopen's thread: the law when the cycle is complete
                with lock:
                    cyc.got += 1
                    k = cyc.k
                    if cyc.got != want or not 0 <= k < capacity:
                        return
                    tpdo_t[k] = pdo_map.timestamp - sync_t[k]
                try:
                    cmd, cyc.state, _ = step(params, cyc.state, pdos.measurements(), Desired(q_d[k], v_d[k], a_d[k]))
                    pdos.send(cmd.motor_torque_nm)
                    rpdo_t[k] = time.time() - sync_t[k]
                except Exception:  # noqa: BLE001 - counted; a canopen callback must not raise
                    cyc.errors += 1

            network.subscribe(COB_SYNC, on_sync)
            for t in pdos.tpdos:
                t.add_callback(on_tpdo)
            network.sync.start(period)
            time.sleep(seconds)
            network.sync.stop()
            time.sleep(0.05)
            p_hat = cyc.state.p_hat
            canopen_make_safe(nodes)
        finally:
            network.disconnect()
    n = min(cyc.k + 1, capacity)
    intervals = np.diff(sync_t[:n])
    stale = int(np.count_nonzero(~(tpdo_t[:n] <= deadline_s)))
    extra = np.maximum(np.floor((intervals - 0.5 * period) / period), 0.0)
    skipped = int(extra[intervals > 1.5 * period].sum())
    return {"cycles": n, "stale_cycles": stale, "skipped_ticks": skipped, "missed": stale + skipped,
            "deadline_s": deadline_s, "sync_interval_us": percentiles_us(intervals),
            "sync_jitter_us": percentiles_us(np.abs(intervals - period)),
            "late_syncs": int(np.count_nonzero(intervals > 1.5 * period)),
            "tpdo_after_sync_us": percentiles_us(tpdo_t[:n]), "rpdo_after_sync_us": percentiles_us(rpdo_t[:n]),
            "m_hat_final_kg": float(p_hat[0]), "callback_errors": cyc.errors, "process": list(applied)}


def in_namespace(seconds: float) -> dict[str, Any]:
    """:func:`run` in a process of its own (its real-time settings must not touch the caller), in
    a private namespace: this one, or one made by tools/netns-run; ``skipped`` where none can be."""
    with tempfile.TemporaryDirectory(prefix="peer-rt-") as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, "-m", "hilbridge.benchmarks.canopen_realtime", "--inside", "--seconds", f"{seconds:g}",
               "--json", str(out)]
        if not only_loopback():
            if not NETNS_RUN.exists():
                return {"skipped": f"no {NETNS_RUN}"}
            cmd = [str(NETNS_RUN), "--timeout", str(int(seconds + 120)), "--", *cmd]
        rc = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL).returncode
        if rc == 77:
            return {"skipped": "no private network namespace here"}
        if rc != 0 or not out.exists():
            raise HilbridgeError(f"the canopen master's real-time run failed (exit {rc})")
        return json.loads(out.read_text())


def measure(quick: bool = False) -> dict[str, Any]:
    """``peer_canopen_realtime``: 5 s (quick) or 60 s."""
    return {"peer_canopen_realtime": in_namespace(5.0 if quick else 60.0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hilbridge.benchmarks.canopen_realtime",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds of SYNCs at 1 kHz (default 5)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)  # in the namespace already
    args = ap.parse_args(argv)
    if args.seconds <= 0:
        ap.error("--seconds must be positive")
    try:
        figures = run(args.seconds) if args.inside else in_namespace(args.seconds)
    except HilbridgeError as err:
        print(f"{ap.prog}: error: {err}", file=sys.stderr)
        return 2
    print_figures(figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
