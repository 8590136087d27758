"""``tools/bench [--quick] [--json FILE]``: every benchmark of the project in one run.

Figures (µs unless the key says otherwise; medians, with p99 where a distribution exists):

- ``controller_step_us.{2dof,7dof}``: one control step (:mod:`hilbridge.benchmarks.controller`);
- ``plant_step_us``, ``emulator_rtf``, ``peer_mujoco.*``: the emulator's physics per 1 ms step,
  both engines (:mod:`hilbridge.benchmarks.physics`);
- ``master_cycle_us``, ``realtime_1khz.*``: the master's work per cycle and a real-time run at
  1 kHz against the floor of this machine (:mod:`hilbridge.benchmarks.realtime`);
- ``lockstep_cycles_per_s.*``, ``peer_canopen.*``: lockstep throughput and the canopen package as
  the master (:mod:`hilbridge.benchmarks.canopen_peer`);
- ``peer_canopen_realtime.*``: the canopen package as the master in the real-time run, reported
  beside ours (:mod:`hilbridge.benchmarks.canopen_realtime`);
- ``telemetry_overhead_us`` and the telemetry thread's own CPU: what rerun telemetry costs the
  control loop (:mod:`hilbridge.benchmarks.telemetry`);
- ``lockstep_cycles_per_s.socketcan``, ``realtime_1khz_vcan.*``: the two-process runs on real
  SocketCAN (vcan0, through ``tools/vcan-run``; not in quick mode) (:mod:`hilbridge.benchmarks.socketcan`);
- ``bus_load_pct``: the worst-case bus load of the default layout (``hilbridge busload``);
- ``codec``: the PDO codec per cycle (``hilbridge bench``).

The quick mode (CI, in ``tools/test``) checks ratios against their targets and exits 1 when one
misses; it never fails on an absolute time, because these machines are shared. The targets not
met yet (:data:`OPEN_TARGETS`) are reported as open and do not fail it. ``docs/performance.md`` explains
each figure, how it is measured and what limits it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path
from typing import Any

from hilbridge.bench import measure_codec
from hilbridge.config import load_config
from hilbridge.protocol import busload

#: Checks whose targets are not met yet, or not with a margin that a loaded machine keeps (issue
#: 8): reported as "open", never failing the quick mode, so that the quick mode in tools/test
#: guards every target that is met against a regression. A check leaves this list in the commit
#: that meets it with a margin (the real-time run completes on a quiet machine but stopped once on
#: a loaded one, a stall of the whole machine longer than the miss policy allows).
OPEN_TARGETS = ("realtime_1khz.checks.completed", "realtime_1khz.checks.missed_vs_floor",
                "realtime_1khz.checks.sync_late_p99_vs_floor", "realtime_1khz.checks.load_identified",
                "peer_canopen.ratio_pass",
                # issue 9: met in some quick runs, missed in others (the pairs' quartiles span tens of
                # µs on the shared machine): not enforced until it holds with a margin
                "telemetry_overhead_pass",
                # issue 9, the real-time run with telemetry against the same run without, one round of
                # 5 s each: the misses of two runs next to each other differ by several times on this
                # machine (from 0.06 to 6 times over eight rounds), whichever has the telemetry
                "realtime_telemetry.checks.completed", "realtime_telemetry.checks.missed_vs_without")

#: The parts, in the order they run (module of hilbridge.benchmarks).
PARTS = ("controller", "physics", "realtime", "canopen_peer", "canopen_realtime", "telemetry", "socketcan")


def _checks(figures: dict[str, Any]) -> list[tuple[str, bool]]:
    """(name, passed) of every check a part reported (keys ending in ``_pass`` or a ``checks`` dict)."""
    out: list[tuple[str, bool]] = []

    def walk(d: dict[str, Any], prefix: str) -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            elif isinstance(v, bool) and (k.endswith("_pass") or k.endswith("_ok") or prefix.endswith("checks.")):
                out.append((f"{prefix}{k}", v))

    walk(figures, "")
    return out


def measure(quick: bool = False, parts: tuple[str, ...] = PARTS) -> dict[str, Any]:
    """Run the parts and gather their figures into one dict (see the module docstring)."""
    cfg = load_config()
    nodes = cfg.pdo_layout()
    b = busload.budget_for_layout(nodes, 1.0 / cfg.control.period_s, cfg.bus.bitrate_bit_per_s)
    out: dict[str, Any] = {"quick": quick, "python": sys.version.split()[0], "bus_load_pct": 100 * b.load}
    for name in parts:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        module = importlib.import_module(f"hilbridge.benchmarks.{name}")
        figures = module.measure(quick=quick)
        out.setdefault("parts", {})[name] = {"wall_s": time.perf_counter() - t0}
        for key, value in figures.items():  # parts return top-level keys of the JSON
            if isinstance(value, dict) and isinstance(out.get(key), dict):
                out[key].update(value)
            else:
                out[key] = value
    out["codec"] = measure_codec(1000 if quick else 5000)
    out["checks"] = dict(_checks(out))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="tools/bench", description="Every benchmark of the project in one run: controller, physics, "
        "real time at 1 kHz, the canopen package as a peer master, the PDO codec and the bus load "
        "(docs/performance.md explains each figure).")
    ap.add_argument("--quick", action="store_true", help="short runs (CI): check the ratios, exit 1 if one misses")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON to FILE")
    ap.add_argument("--only", action="append", choices=PARTS, help="run only this part (repeatable)")
    args = ap.parse_args(argv)
    parts = tuple(p for p in PARTS if p in args.only) if args.only else PARTS
    out = measure(quick=args.quick, parts=parts)
    text = json.dumps(out, indent=2, default=float)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    failed = [k for k, ok in out["checks"].items() if not ok and k not in OPEN_TARGETS]
    for k, ok in out["checks"].items():
        verdict = "pass" if ok else "open (not met yet, not enforced)" if k in OPEN_TARGETS else "FAIL"
        print(f"[bench] {verdict}: {k}", file=sys.stderr)
    if args.quick and failed:
        print(f"[bench] {len(failed)} check(s) missed their target: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
