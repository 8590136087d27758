"""The master's work per cycle, and real time at 1 kHz against the floor of this machine.

``measure(quick: bool = False) -> dict`` returns (µs unless the key says otherwise):

- ``master_cycle_us.{median,p99}``: the master's own work per cycle on the 2-DOF default (SYNC
  out, TPDO collection and decode, RPDO encode and send, the bookkeeping of the cycle and of
  ``BusLink``: ``BusLink.sample`` + ``BusLink.command``), wall time per cycle in a loop of
  lockstep cycles on a null bus (a ``can.BusABC`` that answers each SYNC at once with the four
  TPDOs of two enabled drives, prebuilt: no transport, no emulator, no controller), gc frozen;
  ``master_cycle_recorded_us.{median,p99}`` the same with the candump recording (apart, as
  the issue asks); ``master_cycle_us.cpu_median`` the thread's CPU time.
- ``realtime_1khz.{cycles,missed,sync_late_us_p99,sync_late_us_max,tpdo_after_sync_us_p99,
  floor_late_ticks,floor_late_us_p99,...}``: ``hilbridge run --clock realtime`` of the adaptive
  law at 1 ms against ``firmware-sim`` in its own process on python-can's ``udp_multicast``
  inside a private network namespace (``tools/netns-run``), each on its own CPU at SCHED_FIFO 10
  (degraded to warnings where not permitted); the floor is measured by the run itself just before
  it (``timing.floor`` of its summary.json). ``missed`` = ticks skipped by the master + stale
  cycles. Quick: 5 s (a 5 s trajectory period, 2 s of floor); full: 60 s (six 10 s periods, 5 s
  of floor). Without a namespace (no tools/netns-run, or it cannot make one) the emulator runs in
  this process on the virtual bus instead, with a ``note``: that one does not keep 1 kHz (the
  issue's starting point) and is reported, not checked.
- ``realtime_1khz.checks.{completed,missed_vs_floor,sync_late_p99_vs_floor}``: the issue's
  targets as ratios against the floor of the same run (missed cycles <= 2x the floor's late
  ticks at the same rate; SYNC lateness p99 <= 2x the floor's p99 + 50 µs). Never an absolute time.

``means(seconds)`` (``--part means``, not in ``measure``): what each means bought, the same
real-time run once per step of :data:`MEANS_STEPS`, each with the steps before it (sleep only,
SCHED_OTHER, any CPU; + sleep-then-spin; + SCHED_FIFO; + each process on its own CPU; +
mlockall), each against its own floor. The warm-up, ``gc.freeze()`` and the preallocation are in
every run and reported by it (``before_first_sync``: what the preparation took before the first
SYNC, the lateness the first cycles would have had; ``cyclic_phase``: collections, page faults).

``python -m hilbridge.benchmarks.realtime [--quick] [--part all|master|realtime|means] [--json FILE]``
prints the dict.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import gc
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from hilbridge.benchmarks import print_figures
from hilbridge.benchmarks.processes import firmware_sim
from hilbridge.busrun import BusLink, master_config
from hilbridge.config import load_config
from hilbridge.master import Master
from hilbridge.master.layout import make_layout
from hilbridge.protocol.constants import COB_SYNC
from hilbridge.signals import DriveCommands

ROOT = Path(__file__).resolve().parents[2]
NETNS_RUN = ROOT / "tools" / "netns-run"
GROUP = "239.74.163.2"  # an IPv4 group: netns-run routes 224.0.0.0/4 on lo only
#: operation enabled (CiA 402 statusword), what an enabled drive reports
_STATUSWORD_ENABLED = 0x0027


class NullDriveBus(can.BusABC):
    """A bus on which every SYNC is answered at once by the TPDOs of ``replies`` (prebuilt
    messages, the same objects every cycle): the master's cycle with no transport cost."""

    def __init__(self, replies: list[can.Message]):
        super().__init__(channel="null")
        self.channel_info = "null drive bus"
        self._replies = replies
        self._queue: collections.deque[can.Message] = collections.deque()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == COB_SYNC:
            self._queue.extend(self._replies)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._queue.popleft() if self._queue else None), True

    def recv(self, timeout: float | None = None) -> can.Message | None:  # no filters: skip BusABC's loop
        q = self._queue
        return q.popleft() if q else None


def _tpdo_replies(cfg) -> list[can.Message]:
    """The TPDOs of the default layout for joints at rest at 0.5 rad, drives enabled."""
    layout = make_layout(cfg.node_ids, cfg.pdo_layout(), bindings=cfg.drive_bindings())
    out = []
    for plan in layout.tpdos:
        values = [_STATUSWORD_ENABLED if name == "statusword" else 0.5 if name.endswith("_rad") else 1.0
                  for name in plan.codec.names]
        data, _ = plan.codec.encode(values)
        out.append(can.Message(arbitration_id=plan.cob_id, data=data, is_extended_id=False, timestamp=1.0))
    return out


def master_cycle(cycles: int = 20000, *, warmup: int = 500, log_path: Path | None = None) -> dict[str, float]:
    """µs per cycle of ``BusLink.sample`` + ``BusLink.command`` on the null bus (see the module docstring)."""
    cfg = load_config()
    bus = NullDriveBus(_tpdo_replies(cfg))
    master = Master(bus, master_config(cfg), log_path=log_path)
    wall = np.zeros(cycles)
    cpu = np.zeros(cycles)
    try:
        master.network.start()
        link = BusLink(master, "null")
        link.prepare(cycles + warmup)
        cmd = DriveCommands(np.array([1.0, -2.0])[: len(cfg.node_ids)])
        for _ in range(warmup):
            link.sample()
            link.command(cmd)
        master.cycle.timing = None  # the loop times itself: no timing rows inside the measured work
        pc, tt = time.perf_counter, time.thread_time
        gc.freeze()
        try:
            for k in range(cycles):
                t0, c0 = pc(), tt()
                link.sample()
                link.command(cmd)
                wall[k], cpu[k] = pc() - t0, tt() - c0
        finally:
            gc.unfreeze()
        if link.stale:
            raise RuntimeError("null bus: a cycle was stale")
    finally:
        master.shutdown("benchmark done")
        bus.shutdown()
    return {"median": float(np.median(wall) * 1e6), "p99": float(np.percentile(wall, 99) * 1e6),
            "cpu_median": float(np.median(cpu) * 1e6), "cycles": cycles}


# --------------------------------------------------------------------------- real time at 1 kHz
#: the process settings of the real-time run: each process on its own CPU at SCHED_FIFO 10
MEANS_ALL = {"fw": ["--cpu", "0", "--rt-priority", "10"], "hb": ["--cpu", "1", "--rt-priority", "10", "--mlockall"],
             "spin_s": None}


def _run_pair(out: Path, seconds: float, floor_s: float, *, fw_args: list[str], hb_args: list[str],
              spin_s: float | None = None, bus: tuple[str, str] = ("udp_multicast", GROUP),
              clock: str = "realtime") -> dict:
    """Inside a namespace (or where vcan0 is): firmware-sim and ``hilbridge run --clock CLOCK``
    on ``bus`` (interface, channel), with these extra options each (``spin_s`` None: the
    config's); returns the run's summary.json."""
    from hilbridge.cli import main as hilbridge_main

    out.mkdir(parents=True, exist_ok=True)
    config: list[str] = []
    if spin_s is not None:  # a copy of the default config with bus.spin_s set
        import yaml

        from hilbridge.config import DEFAULT_CONFIG

        data = yaml.safe_load(DEFAULT_CONFIG.read_text())
        data.setdefault("bus", {})["spin_s"] = spin_s
        (out / "config.yaml").write_text(yaml.safe_dump(data))
        config = ["--config", str(out / "config.yaml")]
    interface, channel = bus
    with firmware_sim(["--interface", interface, "--channel", channel, "--clock", clock,
                       "--status-s", "0", *fw_args], out / "firmware-sim.err", start_timeout_s=60):
        # one trajectory period of `seconds` (quick) or 10 s periods (full): the adaptive law
        period = seconds if seconds < 10 else 10.0
        rc = hilbridge_main(["run", *config, "--interface", interface, "--channel", channel, "--clock", clock,
                             "--laws", "adaptive", "--periods", str(max(1, round(seconds / period))),
                             "--trajectory-period-s", f"{period:g}", "--floor-s", f"{floor_s:g}",
                             *hb_args, "--no-figures", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    summary["exit_code"] = rc
    return summary


#: the means, added one at a time (each variant has all the ones before it); warm-up, gc.freeze
#: and the preallocation are always on and measured inside each run (timing.runs.*.before_first_sync
#: and cyclic_phase: the time they took before the first SYNC, collections and page faults)
MEANS_STEPS: tuple[tuple[str, dict], ...] = (
    ("sleep only, SCHED_OTHER, any CPU", {"fw": [], "hb": [], "spin_s": 0.0}),
    ("+ sleep-then-spin (200 us)", {"fw": [], "hb": [], "spin_s": None}),
    ("+ SCHED_FIFO 10 (both processes)", {"fw": ["--rt-priority", "10"], "hb": ["--rt-priority", "10"], "spin_s": None}),
    ("+ each on its own CPU (emulator 0, master 1)",
     {"fw": ["--cpu", "0", "--rt-priority", "10"], "hb": ["--cpu", "1", "--rt-priority", "10"], "spin_s": None}),
    ("+ mlockall (master)", MEANS_ALL),
)


def _in_process(out: Path, seconds: float, floor_s: float) -> dict:
    """No namespace: the emulated drives in this process on the virtual bus (reported, not checked)."""
    from hilbridge.cli import main as hilbridge_main

    period = seconds if seconds < 10 else 10.0
    rc = hilbridge_main(["demo", "--transport", "virtual", "--clock", "realtime", "--laws", "adaptive",
                         "--periods", str(max(1, round(seconds / period))), "--trajectory-period-s", f"{period:g}",
                         "--floor-s", f"{floor_s:g}", "--jobs", "1", "--no-figures", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    summary["exit_code"] = rc
    return summary


def _figures(summary: dict, *, where: str) -> dict[str, Any]:
    t = summary.get("timing", {})
    floor = t.get("floor", {})
    run = t.get("runs", {}).get("adaptive", {})
    runs = summary.get("runs", {}).get("adaptive", {})
    failed = summary.get("failed")
    cycles = runs.get("cycles", 0)
    missed = int(run.get("skipped_ticks", 0)) + int(run.get("stale_cycles", 0)) + int(run.get("late_cycles", 0))
    late = run.get("sync_late_us") or {}
    woke = run.get("woke_late_us") or {}  # the lateness split: waking late / the SYNC's own path
    path = run.get("sync_path_us") or {}
    tpdo = run.get("tpdo_after_sync_us") or {}
    cpu = run.get("master_cpu_us") or {}
    rpdo = run.get("rpdo_after_sync_us") or {}
    checks = {c["check"]: c["passed"] for c in t.get("checks", {}).get("adaptive", [])}
    # the load identified as in lockstep: the run's own claim (|m_hat - m| / m within its tolerance)
    identified = next((c for c in summary.get("claims", []) if c["claim"].startswith("m_hat ends within")), None)
    fig: dict[str, Any] = {
        "where": where, "cycles": cycles, "missed": missed, "late_syncs": run.get("late_syncs"),
        "skipped_ticks": run.get("skipped_ticks"), "stale_cycles": run.get("stale_cycles"),
        "late_cycles": run.get("late_cycles"),
        "sync_late_us_p50": late.get("p50"), "sync_late_us_p99": late.get("p99"), "sync_late_us_max": late.get("max"),
        "woke_late_us_p50": woke.get("p50"), "woke_late_us_p99": woke.get("p99"),
        "sync_path_us_p50": path.get("p50"), "sync_path_us_p99": path.get("p99"),
        "tpdo_after_sync_us_p50": tpdo.get("p50"), "tpdo_after_sync_us_p99": tpdo.get("p99"),
        "tpdo_after_sync_us_max": tpdo.get("max"), "rpdo_after_sync_us_p50": rpdo.get("p50"),
        "rpdo_after_sync_us_p99": rpdo.get("p99"), "master_cpu_us_p50": cpu.get("p50"),
        "master_cpu_us_p99": cpu.get("p99"), "floor_ticks": floor.get("ticks"),
        "floor_late_ticks": floor.get("late_ticks"), "floor_late_us_p99": floor.get("late_us_p99"),
        "floor_late_us_max": floor.get("late_us_max"), "m_hat_final_kg": (runs.get("p_hat_final") or [None])[0],
        "m_hat_rel_error": identified["measured"] if identified else None,
        "process": t.get("process"), "failed": failed["error"] if failed else None,
        "before_first_sync": run.get("before_first_sync"), "cyclic_phase": run.get("cyclic_phase"),
    }
    if where == "netns":
        values = list(checks.values())
        fig["checks"] = {"completed": failed is None and cycles > 0,
                         "missed_vs_floor": bool(values and values[0]),
                         "sync_late_p99_vs_floor": bool(len(values) > 1 and values[1]),
                         "load_identified": bool(identified and identified["passed"])}
    else:
        fig["note"] = ("no private network namespace here: the emulated drives ran in this process on the "
                       "virtual bus, which does not keep 1 kHz; reported, not checked")
    return fig


def _in_namespace(variants: dict[str, dict], seconds: float, floor_s: float, tmp: Path) -> dict[str, dict] | None:
    """Each variant's summary, run in one private namespace (None: no namespace could be made)."""
    spec = tmp / "variants.json"
    spec.write_text(json.dumps({"variants": variants, "seconds": seconds, "floor_s": floor_s, "out": str(tmp)}))
    if os.environ.get("NETNS_RUN") == "1":  # already inside one
        return _inside(spec)
    if not NETNS_RUN.exists():
        return None
    cmd = [str(NETNS_RUN), "--timeout", str(int(len(variants) * (seconds + floor_s + 60) + 60)), "--",
           sys.executable, "-m", "hilbridge.benchmarks.realtime", "--inside", str(spec)]
    rc = subprocess.run(cmd, stdin=subprocess.DEVNULL).returncode
    if rc == 77:
        return None
    if rc != 0:
        raise RuntimeError(f"{NETNS_RUN.name} failed (exit {rc})")
    return json.loads((tmp / "results.json").read_text())


def _inside(spec_path: Path) -> dict[str, dict]:
    spec = json.loads(spec_path.read_text())
    out = Path(spec["out"])
    results = {}
    for k, (name, v) in enumerate(spec["variants"].items()):
        print(f"[bench] realtime: {name}", file=sys.stderr, flush=True)
        # the run's own report (its claims, where it wrote) on stderr: the benchmark's stdout is its JSON
        with contextlib.redirect_stdout(sys.stderr):
            results[name] = _run_pair(out / f"run{k}", spec["seconds"], spec["floor_s"], fw_args=v["fw"],
                                      hb_args=v["hb"], spin_s=v["spin_s"])
    (out / "results.json").write_text(json.dumps(results))
    return results


def realtime_1khz(seconds: float, floor_s: float) -> dict[str, Any]:
    """The real-time run with every means (see the module docstring), through tools/netns-run when it can."""
    with tempfile.TemporaryDirectory(prefix="hilbridge-rt-") as tmp:
        results = _in_namespace({"all means": MEANS_ALL}, seconds, floor_s, Path(tmp))
        if results is not None:
            return _figures(results["all means"], where="netns")
        return _figures(_in_process(Path(tmp) / "run", seconds, floor_s), where="in-process")


def compare(variants: dict[str, dict], seconds: float, floor_s: float) -> dict[str, dict] | None:
    """The real-time run once per variant (``{"fw": [...], "hb": [...], "spin_s": ...}``: extra
    options of firmware-sim and ``hilbridge run``, as :data:`MEANS_ALL`), in one namespace, one
    after the other: each variant's figures (those of :func:`realtime_1khz`); None: no namespace."""
    with tempfile.TemporaryDirectory(prefix="hilbridge-rt-") as tmp:
        results = _in_namespace(variants, seconds, floor_s, Path(tmp))
        return None if results is None else {name: _figures(s, where="netns") for name, s in results.items()}


def means(seconds: float = 5.0, floor_s: float = 2.0) -> dict[str, Any]:
    """What each means bought: the real-time run once per step of :data:`MEANS_STEPS` (each with
    the steps before it), in one namespace, one after the other; per step the figures of
    :func:`realtime_1khz` (and that run's own floor)."""
    with tempfile.TemporaryDirectory(prefix="hilbridge-rt-") as tmp:
        results = _in_namespace(dict(MEANS_STEPS), seconds, floor_s, Path(tmp))
        if results is None:
            return {"note": "no private network namespace here: the means are measured between two processes"}
        return {name: _figures(summary, where="netns") for name, summary in results.items()}


def measure(quick: bool = False) -> dict[str, Any]:
    """The figures of this module (see the module docstring)."""
    cycles = 5000 if quick else 20000
    with tempfile.TemporaryDirectory(prefix="hilbridge-bench-") as tmp:
        recorded = master_cycle(cycles, log_path=Path(tmp) / "cycle.log")
    bare = master_cycle(cycles)
    return {"master_cycle_us": bare,
            "master_cycle_recorded_us": {"median": recorded["median"], "p99": recorded["p99"]},
            "realtime_1khz": realtime_1khz(5.0 if quick else 60.0, 2.0 if quick else 5.0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hilbridge.benchmarks.realtime", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="5 s of real time instead of 60 s")
    ap.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    ap.add_argument("--part", choices=["all", "master", "realtime", "means"], default="all",
                    help="one part only; 'means': the real-time run once per means added (not in 'all')")
    # the second stage, inside the namespace (used by realtime_1khz and means)
    ap.add_argument("--inside", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.inside:
        _inside(Path(args.inside))
        return 0
    if args.part == "master":
        figures: dict[str, Any] = {"master_cycle_us": master_cycle(5000 if args.quick else 20000)}
    elif args.part == "realtime":
        figures = {"realtime_1khz": realtime_1khz(5.0 if args.quick else 60.0, 2.0 if args.quick else 5.0)}
    elif args.part == "means":
        figures = {"realtime_means": means(5.0 if args.quick else 20.0, 2.0 if args.quick else 5.0)}
    else:
        figures = measure(args.quick)
    print_figures(figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
