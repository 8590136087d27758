"""What the rerun telemetry costs the control loop: runs with and without it, in one process.

``measure(quick=False)`` runs the adaptive law (2-DOF, 1 kHz) against the plant coupled directly
(the cheapest loop: what telemetry adds is the largest share of it) in pairs of runs, one without
and one with telemetry (``--rerun save`` into a temporary file, the demo's default), the two of a
pair next to each other in time and in alternating order (the load of a shared machine drifts
over seconds: a pair sees about the same load, and a drift within pairs cancels out). Each run is
timed over its cyclic phase only, from the first sample to the last command (what the run does
before its first cycle and after its last, the telemetry's static parts and last flush, is not
the loop's). Quick: 6 pairs of 2000-cycle runs; full: 15 pairs of 5000. Returns (µs a cycle):

- ``telemetry_overhead_us``: the control thread's CPU time with telemetry minus without, the
  median of the pairs' differences: what the loop itself pays (the step's signals it puts into
  the shared rows, the row counter, the monitor thread's rounds, and what the sender's work on
  the other core costs it through the shared caches and cores).
  ``telemetry_overhead_quartiles_us``: the first and third quartile of the pairs' differences: the
  spread, which says whether the median can be trusted on this machine at this load.
  ``telemetry_overhead_pass``: the median within the issue's 10 µs (:data:`TARGET_US`).
- ``telemetry_overhead_wall_us``: the same in wall time (median of the pairs): it also holds the
  waits for the interpreter lock and what the telemetry's threads take from a shared machine's cores.
- ``telemetry_process_cpu_us``: the control process's CPU time with minus without (median of the
  pairs): what the telemetry costs in the control process, on any thread (the loop's hand-over,
  the monitor thread).
- ``telemetry_sender_cpu_us_per_cycle``: the sender process's own CPU time from the run's start
  on (its flushes, rerun's threads; not its imports before the run; another process: not in the
  process figures above).
- ``loop_us``: the loop's CPU time without telemetry, for scale.
- ``telemetry_handover_us``: what the loop does more with a telemetry, timed alone: ``put`` of a
  real step's info into the shared rows (:mod:`hilbridge.telemetry.shared`): the part of the
  overhead that is neither noise nor contention; ``loop_record_us``: the loop's own recording of
  a cycle (the stores that land in the shared block with a telemetry), for scale.

Each run is the runner's own loop (``run_law``), so the cost measured is the cost of the real path.

- ``realtime_telemetry``: the real-time 1 kHz run (firmware-sim in its own process, every means of
  :mod:`hilbridge.benchmarks.realtime`) without telemetry and with ``--rerun save``, one round
  (:func:`realtime`): each run's misses, lateness and floor, the recording's rows, and
  ``checks.{completed,recorded,missed_vs_without}``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from firmware_sim.physics import build_plant
from hilbridge.config import load_config
from hilbridge.experiment.runner import DirectLink, run_law
from hilbridge.model import build_robot
from hilbridge.telemetry.options import TelemetrySpec, open_run
from hilbridge.trajectory import make_trajectory


class _TimedLink(DirectLink):
    """The direct link, also timing the cyclic phase: from the first sample to the last command
    (control thread CPU, whole process CPU, wall; s). What the run does before its first cycle
    and after its last (the telemetry's static parts, its last flush) is not the loop's cost."""

    def __init__(self, plant: Any, period_s: float):
        super().__init__(plant, period_s)
        self.first: tuple[float, float, float] | None = None
        self.last: tuple[float, float, float] | None = None

    def sample(self) -> Any:
        if self.first is None:
            self.first = (time.thread_time(), time.process_time(), time.perf_counter())
        return super().sample()

    def command(self, commands: Any) -> None:
        super().command(commands)
        self.last = (time.thread_time(), time.process_time(), time.perf_counter())

    def cyclic(self) -> tuple[float, float, float]:
        assert self.first is not None and self.last is not None
        return tuple(b - a for a, b in zip(self.first, self.last))  # type: ignore[return-value]


def _one_run(cfg: Any, robot: Any, traj: Any, periods: int, spec: TelemetrySpec | None) -> tuple[float, float, float, float, int]:
    """(control-thread CPU s, process CPU s, wall s of the cyclic phase, the sender process's
    CPU s, cycles) of one run of the adaptive law."""
    plant = build_plant(cfg, robot=robot)
    plant.reset_at_rest(traj(0.0)[0])
    link = _TimedLink(plant, cfg.control.period_s)
    tel = open_run(spec, "adaptive", cfg, link) if spec is not None else None
    if tel is not None:
        link.telemetry = tel  # type: ignore[attr-defined]
    rec = run_law(cfg, robot, "adaptive", link, traj, periods=periods)
    cpu, process, wall = link.cyclic()
    sender = 0.0
    if tel is not None:
        tel.close()
        sender = tel.sender_cpu_s
        if tel.failed is not None or tel.sent != rec.cycles:
            raise RuntimeError(f"telemetry run incomplete: {tel.sent} of {rec.cycles} rows sent ({tel.failed})")
    return cpu, process, wall, sender, rec.cycles


def handover_us(cfg: Any, robot: Any, cycles: int = 20000) -> dict[str, float]:
    """What the loop itself does with a telemetry, timed alone (µs a cycle, median of blocks of
    1000): ``put`` of a real step's info into the shared rows (five row stores, a flag, the row
    counter) as ``run_law`` does it, and, for scale, the loop's own recording of a cycle without
    telemetry (the run's four rows and p_hat: the stores the shared block takes over)."""
    import numpy as np

    from hilbridge.control import Desired, initial_state, make_params, step
    from hilbridge.experiment.runner import RunResult
    from hilbridge.protocol import signal_table
    from hilbridge.signals import DriveMeasurements
    from hilbridge.telemetry.shared import SharedRows

    n = robot.n
    params = make_params(cfg, robot, "adaptive")
    zeros = np.zeros(n)
    meas = DriveMeasurements(**{s.name: zeros for s in signal_table.MEASURED if s.needed and not s.integer})
    _, _, info = step(params, initial_state(params), meas, Desired(zeros, zeros, zeros))
    m = len(params.unknown_columns)
    rec = RunResult(law="adaptive", period_s=0.001, trajectory_period_s=1.0, t=np.zeros(cycles),
                    q_d=np.zeros((cycles, n)), q=np.full((cycles, n), np.nan), s=np.full((cycles, n), np.nan),
                    tau=np.full((cycles, n), np.nan), tau_m=np.full((cycles, n), np.nan),
                    p_hat=np.full((cycles, m), np.nan))
    shared = SharedRows(rec, m)
    try:
        put, record = [], []
        p_hat = np.zeros(m)
        for b in range(0, cycles, 1000):
            t0 = time.perf_counter()
            for k in range(b, b + 1000):
                shared.put(k, info)
            t1 = time.perf_counter()
            for k in range(b, b + 1000):
                rec.q[k] = meas.link_position_rad
                rec.s[k] = info.s
                rec.tau[k] = meas.joint_torque_nm
                rec.tau_m[k] = info.tau_d
                rec.p_hat[k] = p_hat
            t2 = time.perf_counter()
            put.append((t1 - t0) / 1000)
            record.append((t2 - t1) / 1000)
    finally:
        shared.close()
    return {"telemetry_handover_us": round(statistics.median(put) * 1e6, 2),
            "loop_record_us": round(statistics.median(record) * 1e6, 2)}


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    q = statistics.quantiles(values, n=4, method="inclusive") if len(values) > 1 else [values[0]] * 3
    return q[0], statistics.median(values), q[2]


def measure(quick: bool = False) -> dict[str, Any]:
    """See the module docstring. ``quick``: 6 pairs of 2 s runs; full: 15 pairs of 5 s runs."""
    pairs, seconds = (6, 2.0) if quick else (15, 5.0)
    cfg = load_config("lwr2.yaml")
    cfg = dataclasses.replace(cfg, trajectory=dataclasses.replace(cfg.trajectory, period_s=seconds))
    robot = build_robot(cfg)
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    loop, wall, process, threads, off_loop = [], [], [], [], []
    with tempfile.TemporaryDirectory(prefix="hilbridge-telemetry-") as tmp:
        spec = TelemetrySpec("save", tmp, recording_id="benchmark")

        def run(with_telemetry: bool) -> tuple[float, float, float, float]:
            with contextlib.suppress(FileNotFoundError):
                (Path(tmp) / "adaptive.rrd").unlink()
            cpu, process, w, thread, n = _one_run(cfg, robot, traj, 1, spec if with_telemetry else None)
            return cpu / n, w / n, process / n, thread / n

        # warm-up: the first runs pay numba's, pinocchio's and rerun's first calls
        run(False)
        run(True)
        for i in range(pairs):
            # a pair of runs next to each other in time (the load of a shared machine drifts over
            # seconds); which goes first alternates, so that a drift within a pair cancels out
            order = (False, True) if i % 2 == 0 else (True, False)
            got = {flag: run(flag) for flag in order}
            off, on = got[False], got[True]
            loop.append(on[0] - off[0])
            wall.append(on[1] - off[1])
            process.append(on[2] - off[2])
            threads.append(on[3])
            off_loop.append(off[0])
    us = 1e6
    q1, med, q3 = (round(v * us, 2) for v in _quartiles(loop))
    return {
        "telemetry_overhead_us": med,
        "telemetry_overhead_quartiles_us": [q1, q3],
        "telemetry_overhead_wall_us": round(statistics.median(wall) * us, 2),
        "telemetry_process_cpu_us": round(statistics.median(process) * us, 2),
        "telemetry_sender_cpu_us_per_cycle": round(statistics.median(threads) * us, 2),
        "loop_us": round(statistics.median(off_loop) * us, 2),
        **handover_us(cfg, robot),
        "telemetry_pairs": pairs,
        "telemetry_cycles_per_run": int(round(seconds / cfg.control.period_s)),
        "telemetry_overhead_pass": bool(med <= TARGET_US),
        **realtime(quick),
    }


#: the issue's bound on what telemetry adds to the control loop (µs a cycle)
TARGET_US = 10.0


#: the figures of a real-time run kept per round (hilbridge.benchmarks.realtime's names)
_RT_KEYS = ("cycles", "missed", "late_syncs", "skipped_ticks", "stale_cycles", "late_cycles", "sync_late_us_p50",
            "sync_late_us_p99", "sync_late_us_max", "woke_late_us_p99", "sync_path_us_p99", "tpdo_after_sync_us_p50",
            "tpdo_after_sync_us_p99", "rpdo_after_sync_us_p99", "master_cpu_us_p50", "floor_late_ticks",
            "floor_late_us_p99", "m_hat_rel_error", "failed")


def realtime(quick: bool = False, *, rounds: int = 1, seconds: float | None = None) -> dict[str, Any]:
    """The real-time 1 kHz run of :mod:`hilbridge.benchmarks.realtime` (every means, firmware-sim in
    its own process, in a private network namespace) without telemetry and with ``--rerun save
    FILE``, one after the other, ``rounds`` times (which goes first alternates: the load of a
    shared machine drifts over minutes). Per round and variant the run's figures (missed cycles,
    SYNC lateness, the floor of the same run, its checks) and for the run with telemetry the
    recording's rows against its cycles (``telemetry_rows``: the cycles of the recording's
    ``adaptive/joint/<first>/position``); over the rounds whose two runs both completed the
    totals and ``missed_ratio_with_to_without`` (the runs that did not complete counted apart),
    and ``checks``: ``completed`` (every run), ``recorded`` (every cycle in the recording) and
    ``missed_vs_without`` (the issue's "the real-time run holds with telemetry on": at most twice
    the misses without, over the rounds whose two runs completed). Quick: 5 s each (2 s of floor);
    full: 60 s (5 s of floor); ``seconds`` overrides. :func:`measure` runs one round of it after
    the pairs (``tools/bench``: about 30 s in quick mode)."""
    from hilbridge.benchmarks import realtime as rt
    from hilbridge.telemetry import entities as ent
    from hilbridge.telemetry import readback

    seconds, floor_s = (seconds or (5.0 if quick else 60.0)), (2.0 if quick else 5.0)
    joint = load_config().robot.joints[0].name
    per_round: list[dict[str, Any]] = []
    for i in range(rounds):
        with tempfile.TemporaryDirectory(prefix="hilbridge-rt-telemetry-") as tmp:
            rrd = Path(tmp) / "telemetry.rrd"
            hb: list[str] = list(rt.MEANS_ALL["hb"] or [])
            variants = {"without_telemetry": rt.MEANS_ALL,
                        "with_telemetry": dict(rt.MEANS_ALL, hb=[*hb, "--rerun", "save", str(rrd)])}
            order = list(variants) if i % 2 == 0 else list(reversed(variants))
            figures = rt.compare({name: variants[name] for name in order}, seconds, floor_s)
            if figures is None:
                return {"realtime_telemetry": {"note": "no private network namespace here (tools/netns-run): not run"}}
            got: dict[str, Any] = {"first": order[0]}
            for name in variants:
                fig = figures[name]
                got[name] = {k: fig.get(k) for k in _RT_KEYS} | {"checks": fig.get("checks")}
            on = got["with_telemetry"]
            rows = len(readback.read(rrd).cycles.get(ent.joint("adaptive", joint, "position"), ())) if rrd.exists() else 0
            on["telemetry_rows"] = rows
            on["telemetry_complete"] = bool(rows > 0 and rows == on["cycles"])
            per_round.append(got)
    # the totals over the rounds whose two runs both completed (a run stopped by a stall of the
    # machine has fewer cycles, not comparable); the others are counted
    names = ("without_telemetry", "with_telemetry")
    both = [r for r in per_round if all((r[name]["checks"] or {}).get("completed") for name in names)]
    total = {name: sum(int(r[name]["missed"] or 0) for r in both) for name in names}
    cycles = {name: sum(int(r[name]["cycles"] or 0) for r in both) for name in names}
    # no cycle dropped: as many rows as the run had cycles, also in a run that stopped early
    recorded = all(r["with_telemetry"]["telemetry_rows"] == (r["with_telemetry"]["cycles"] or 0) for r in per_round)
    return {"realtime_telemetry": {
        "checks": {
            # every run of both variants completed (a stall of the whole machine can stop one)
            "completed": len(both) == len(per_round),
            # the recording has every cycle of every run with telemetry, none dropped (a run that
            # stopped early: up to where it stopped)
            "recorded": recorded,
            # the 'the real-time run holds with telemetry on': no more than twice the
            # misses of the runs without, over the rounds whose two runs completed
            "missed_vs_without": bool(both) and total["with_telemetry"] <= 2 * total["without_telemetry"]},
        "seconds_per_run": seconds, "rounds": per_round,
        "rounds_both_completed": len(both),
        "runs_not_completed": {name: sum(not (r[name]["checks"] or {}).get("completed") for r in per_round)
                               for name in names},
        "missed_total": total, "cycles_total": cycles,
        "missed_ratio_with_to_without": round(total["with_telemetry"] / total["without_telemetry"], 2)
        if total["without_telemetry"] else None,
        "telemetry_complete_every_round": all(r["with_telemetry"]["telemetry_complete"] for r in per_round)}}


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m hilbridge.benchmarks.telemetry",
                                 description="What the rerun telemetry costs the control loop (see the module docstring).")
    ap.add_argument("--quick", action="store_true", help="short runs (6 pairs of 2 s instead of 15 of 5 s; 5 s of real time)")
    ap.add_argument("--realtime", action="store_true",
                    help="instead: the real-time 1 kHz run without and with --rerun save, one after the other")
    ap.add_argument("--rounds", type=int, default=1, metavar="R",
                    help="--realtime: R rounds of the two runs, the order alternating (default 1)")
    ap.add_argument("--seconds", type=float, metavar="S", help="--realtime: S seconds each run (default 60, --quick 5)")
    args = ap.parse_args()
    if args.rounds < 1 or (args.seconds is not None and args.seconds <= 0):
        ap.error("--rounds must be at least 1 and --seconds positive")
    figures = realtime(args.quick, rounds=args.rounds, seconds=args.seconds) if args.realtime else measure(quick=args.quick)
    print(json.dumps(figures, indent=2))
