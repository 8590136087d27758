"""``hilbridge bench``: the cost of one control cycle, directly coupled and through the CAN bus.

Measures in one run, on this machine (ratios of one run are what counts: machines are noisy):

- ``direct``: controller + plant coupled directly (``DirectLink``), the floor;
- ``bus``: the same through the master and the emulated drives (``DriveHost``) on python-can's
  ``virtual`` bus, lockstep, without recording;
- ``bus+log``: the same with the candump recording of every frame (the demo's setting).

Each variant runs the same law on the same trajectory for ``--cycles`` cycles (after a short
warm-up) and reports cycles/s, wall µs per cycle, CPU µs per cycle (``time.process_time``, all
threads of this process) and the ratio to ``direct``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import can

from firmware_sim.drive import DriveHost
from firmware_sim.physics import build_plant
from hilbridge.busrun import BusLink, master_config
from hilbridge.config import load_config
from hilbridge.control import Desired, initial_state, make_params, step
from hilbridge.experiment.runner import DirectLink
from hilbridge.master import Master
from hilbridge.model.robot import build_robot
from hilbridge.trajectory import make_trajectory

VARIANTS = ("direct", "bus", "bus+log")


def _run(link, params, traj, period_s: float, cycles: int, warmup: int) -> dict:
    """``cycles`` control cycles through ``link`` (after ``warmup`` unmeasured ones)."""
    state = initial_state(params)
    k = 0

    def one() -> None:
        nonlocal state, k
        q_d, v_d, a_d = traj(k * period_s)
        meas = link.sample()
        cmd, state, _ = step(params, state, meas, Desired(q_d, v_d, a_d))
        link.command(cmd)
        k += 1

    for _ in range(warmup):
        one()
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(cycles):
        one()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"cycles": cycles, "wall_s": wall, "cpu_s": cpu, "cycles_per_s": cycles / wall,
            "us_per_cycle": wall / cycles * 1e6, "cpu_us_per_cycle": cpu / cycles * 1e6}


@contextlib.contextmanager
def _bus_link(cfg, plant, log_path: Path | None, channel: str):
    master_bus = can.Bus(interface="virtual", channel=channel)
    drive_bus = can.Bus(interface="virtual", channel=channel)
    try:
        with DriveHost(drive_bus, plant, cfg.node_ids, cfg.control.period_s, clock="lockstep"):
            with Master(master_bus, master_config(cfg), log_path=log_path) as master:
                master.bring_up()
                yield BusLink(master, "virtual")
    finally:
        drive_bus.shutdown()
        master_bus.shutdown()


def measure(cycles: int = 3000, *, law: str = "adaptive", warmup: int = 200,
            variants: tuple[str, ...] = VARIANTS) -> dict:
    """Run every variant of ``variants`` and return the figures (see the module docstring)."""
    cfg = load_config()
    if cfg.bus.clock != "lockstep":
        cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, clock="lockstep"))
    robot = build_robot(cfg)
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    params = make_params(cfg, robot, law)  # type: ignore[arg-type]
    period = cfg.control.period_s
    out: dict = {"cycles": cycles, "law": law, "period_s": period, "n_joints": len(cfg.node_ids),
                 "python": sys.version.split()[0], "can": can.__version__, "results": {}}
    with tempfile.TemporaryDirectory(prefix="hilbridge-bench-") as tmp:
        for k, name in enumerate(variants):
            plant = build_plant(cfg, robot=robot)
            plant.reset_at_rest(traj(0.0)[0])
            if name == "direct":
                res = _run(DirectLink(plant, period), params, traj, period, cycles, warmup)
            else:
                log_path = Path(tmp) / f"bench{k}.log" if name == "bus+log" else None
                with _bus_link(cfg, plant, log_path, f"bench-{id(out)}-{k}") as link:
                    res = _run(link, params, traj, period, cycles, warmup)
                    res["frames"] = link.stats()["frames"]
                    res["deadline_misses"] = link.stats()["deadline_misses"]
                if log_path is not None:
                    res["log_bytes"] = log_path.stat().st_size
            out["results"][name] = res
    base = out["results"].get("direct")
    if base:
        for res in out["results"].values():
            res["ratio_to_direct"] = res["cpu_us_per_cycle"] / base["cpu_us_per_cycle"]
            res["wall_ratio_to_direct"] = res["us_per_cycle"] / base["us_per_cycle"]
    return out


def format_table(out: dict) -> str:
    lines = [f"hilbridge bench: {out['cycles']} cycles, law {out['law']}, {out['n_joints']} joints, "
             f"period {out['period_s'] * 1e3:g} ms (python {out['python']}, python-can {out['can']})",
             f"{'variant':<9} {'cycles/s':>10} {'us/cycle':>10} {'cpu us/cycle':>13} {'cpu x direct':>13} {'wall x direct':>14}"]
    for name, r in out["results"].items():
        lines.append(f"{name:<9} {r['cycles_per_s']:>10.0f} {r['us_per_cycle']:>10.1f} {r['cpu_us_per_cycle']:>13.1f} "
                     f"{r.get('ratio_to_direct', float('nan')):>13.2f} {r.get('wall_ratio_to_direct', float('nan')):>14.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilbridge bench", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000, help="measured cycles per variant (default 3000)")
    ap.add_argument("--warmup", type=int, default=200, help="unmeasured cycles before each measurement (default 200)")
    ap.add_argument("--law", default="adaptive", choices=("baseline", "nonadaptive", "adaptive"),
                    help="control law (default adaptive)")
    ap.add_argument("--only", action="append", choices=VARIANTS, help="run only this variant (repeatable)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")
    args = ap.parse_args(argv)
    if args.cycles <= 0 or args.warmup < 0:
        ap.error("--cycles must be positive and --warmup not negative")
    variants = tuple(v for v in VARIANTS if v in args.only) if args.only else VARIANTS
    out = measure(args.cycles, law=args.law, warmup=args.warmup, variants=variants)
    print(format_table(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
