"""The same two-process runs on real SocketCAN (vcan0), through ``tools/vcan-run``.

``measure(quick: bool = False) -> dict`` returns:

- ``lockstep_cycles_per_s.socketcan``: ``hilbridge run --clock lockstep`` (adaptive law, 2-DOF
  default) against ``firmware-sim`` in its own process, both on ``socketcan`` ``vcan0``: cycles of
  the run over its wall time (summary.json ``runs.adaptive.wall_time_s``, the cyclic phase only);
- ``realtime_1khz_vcan.*``: the real-time run of :func:`hilbridge.benchmarks.realtime.realtime_1khz`
  (every means: own CPUs, SCHED_FIFO 10, mlockall) on ``vcan0`` instead of ``udp_multicast``, the
  same figures (:func:`~hilbridge.benchmarks.realtime._figures`), with its own floor; reported,
  never checked;
- ``socketcan.where``: ``native`` (this kernel has vcan) or ``uml`` (User-Mode Linux), as
  ``tools/vcan-run`` ran it.

What it holds: this machine's kernel has no CAN, so ``tools/vcan-run`` runs both processes inside
User-Mode Linux, where every system call of every process is a ptrace round trip to the host
(the real SocketCAN stack, for protocol fidelity; docs/performance.md gives the figures and
what they mean). Quick mode (``tools/bench --quick``) leaves this part out: it reports
``socketcan.skipped`` (booting UML and the two runs take about a minute, and CI runs the vcan tier
anyway); ``tools/bench`` and ``tools/bench --only socketcan`` run it.

``python -m hilbridge.benchmarks.socketcan [--seconds S] [--json FILE]`` prints the dict.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from hilbridge.benchmarks import print_figures
from hilbridge.benchmarks.realtime import MEANS_ALL, ROOT, _figures, _run_pair
from hilbridge.errors import HilbridgeError

VCAN_RUN = ROOT / "tools" / "vcan-run"
BUS = ("socketcan", "vcan0")
#: the lockstep run: one trajectory period of this many seconds at 1 ms (cycles = 1000 x it)
LOCKSTEP_S = 3.0


def _inside(out: Path, seconds: float, floor_s: float) -> dict[str, Any]:
    """Where vcan0 is up: the lockstep run, then the real-time run."""
    print("[bench] socketcan: lockstep on vcan0", file=sys.stderr, flush=True)
    lock = _run_pair(out / "lockstep", LOCKSTEP_S, 0.0, fw_args=[], hb_args=[], bus=BUS, clock="lockstep")
    run = lock.get("runs", {}).get("adaptive", {})
    wall = run.get("wall_time_s") or 0.0
    rate = run.get("cycles", 0) / wall if wall > 0 and not lock.get("failed") else None
    print("[bench] socketcan: real time at 1 kHz on vcan0", file=sys.stderr, flush=True)
    fw, hb = MEANS_ALL["fw"], MEANS_ALL["hb"]
    assert isinstance(fw, list) and isinstance(hb, list)
    real = _run_pair(out / "realtime", seconds, floor_s, fw_args=fw, hb_args=hb, bus=BUS)
    figures = _figures(real, where="vcan")
    figures["note"] = ("vcan0 " + ("inside User-Mode Linux: every system call is a ptrace round trip to the "
                                   "host; protocol fidelity, not timing" if os.environ.get("VCAN_RUN") == "uml"
                                   else "of this kernel"))
    return {"lockstep_cycles_per_s": {"socketcan": rate},
            "lockstep_socketcan_failed": (lock.get("failed") or {}).get("error"),
            "realtime_1khz_vcan": figures, "socketcan": {"where": os.environ.get("VCAN_RUN", "native")}}


def run(seconds: float = 5.0, floor_s: float = 2.0) -> dict[str, Any]:
    """The figures of the module docstring, through tools/vcan-run unless vcan0 is here already."""
    with tempfile.TemporaryDirectory(prefix="hilbridge-vcan-") as tmp:
        out = Path(tmp)
        if os.environ.get("VCAN_RUN"):
            return _inside(out, seconds, floor_s)
        if not VCAN_RUN.exists():
            raise HilbridgeError(f"no {VCAN_RUN} (the socketcan part needs the checkout's tools/vcan-run)")
        result = out / "result.json"
        cmd = [str(VCAN_RUN), "--timeout", str(int(seconds + floor_s + LOCKSTEP_S * 20 + 300)), "--",
               sys.executable, "-m", "hilbridge.benchmarks.socketcan", "--seconds", f"{seconds:g}",
               "--floor-s", f"{floor_s:g}", "--json", str(result)]
        rc = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL).returncode
        if rc == 77:
            return {"socketcan": {"skipped": "tools/vcan-run cannot provide vcan0 here (see its message)"}}
        if rc != 0 or not result.exists():
            raise HilbridgeError(f"tools/vcan-run failed (exit {rc})")
        return json.loads(result.read_text())


def measure(quick: bool = False) -> dict[str, Any]:
    """See the module docstring (quick mode: skipped, with the reason)."""
    if quick:
        return {"socketcan": {"skipped": "not in quick mode (User-Mode Linux boot and two runs); "
                                         "tools/bench --only socketcan runs it"}}
    return run(60.0, 5.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hilbridge.benchmarks.socketcan", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds of the real-time run (default 5)")
    ap.add_argument("--floor-s", type=float, default=2.0, help="seconds of its floor (default 2)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.floor_s < 0:
        ap.error("--seconds must be positive and --floor-s not negative")
    try:
        figures = run(args.seconds, args.floor_s)
    except HilbridgeError as err:
        print(f"{ap.prog}: error: {err}", file=sys.stderr)
        return 2
    print_figures(figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
