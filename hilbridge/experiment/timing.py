"""The ``timing`` entry of summary.json: a realtime run against the floor measured before it.

``timing.floor``: the bare loop of :func:`hilbridge.rt.measure_floor` (what the machine itself
forces: late ticks, lateness p50/p99/max). ``timing.runs.<law>``: the master's figures of the run
(``CycleTiming.summary`` and the counters, from the ``BusLink``). ``timing.checks``: per run, the
issue's targets as measured ratios against the floor of the same invocation:

- missed cycles (ticks skipped by the master + stale cycles + cycles whose SYNC was over half a
  period late, set aside by the controller) <= 2x the floor's late ticks, as rates (the floor runs
  a few seconds, the run a minute): missed / cycles <= 2 x late / ticks;
- SYNC lateness p99 <= 2x the floor's lateness p99 + 50 us.
"""

from __future__ import annotations

MISSED_FACTOR = 2.0
LATE_P99_FACTOR = 2.0
LATE_P99_ALLOWANCE_US = 50.0


def timing_checks(floor: dict | None, run: dict, cycles: int) -> list[dict]:
    """The checks of one realtime run against its floor (empty without a floor)."""
    if not floor or not cycles:
        return []
    missed = int(run.get("skipped_ticks", 0)) + int(run.get("stale_cycles", 0)) + int(run.get("late_cycles", 0))
    floor_rate = floor["late_ticks"] / max(floor["ticks"], 1)
    allowed = MISSED_FACTOR * floor_rate * cycles
    late_p99 = (run.get("sync_late_us") or {}).get("p99")
    late_limit = LATE_P99_FACTOR * floor["late_us_p99"] + LATE_P99_ALLOWANCE_US
    return [
        {"check": "missed cycles (skipped ticks + stale + late cycles) <= 2x the floor's late ticks (same rate)",
         "measured": missed, "threshold": f"<= {allowed:.1f} ({MISSED_FACTOR:g} x {floor['late_ticks']} late of "
                                          f"{floor['ticks']} floor ticks, over {cycles} cycles)",
         "passed": missed <= allowed},
        {"check": "SYNC lateness p99 <= 2x the floor's p99 + 50 us",
         "measured": None if late_p99 is None else round(late_p99, 1),
         "threshold": f"<= {late_limit:.1f} us", "passed": late_p99 is not None and late_p99 <= late_limit},
    ]


def timing_summary(base: dict | None, runs: dict[str, dict], cycles: dict[str, int]) -> dict:
    """``base`` (the floor and the process settings, from the command line) with each run's
    figures and checks."""
    out = dict(base or {})
    out["runs"] = runs
    floor = out.get("floor")
    checks = {law: timing_checks(floor, r, cycles.get(law, 0)) for law, r in runs.items()}
    if any(checks.values()):
        out["checks"] = checks
    return out


__all__ = ["timing_checks", "timing_summary"]
