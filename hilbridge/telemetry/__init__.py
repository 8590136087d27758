"""Live telemetry and recordings in rerun: every cycle's signals, the arm in 3D, the bus health.

Layer: orchestration (pyproject.toml). It reads what the run and the master record (the runner's
rows, the master's counters and timing rows) and is wired in by the commands (``hilbridge run``,
``hilbridge demo``) around their link factories, so it sits above the controller side; the
runner reaches it only through the link's ``telemetry`` attribute, never by an import.

- :mod:`.options`: ``--rerun spawn | connect URL | save FILE | serve | off`` and the command's session
- :mod:`.stream`: one law's run, the control process's side: the shared rows, the monitor
  thread (the master's counters and events), the sender process's life
- :mod:`.shared`: the run's rows in shared memory (the loop writes, the sender reads)
- :mod:`.sender`: the sender process: the shared rows -> rerun (``send_record_batch``, the 3D view)
- :mod:`.columns`, :mod:`.entities`: the entity layout, shared by a live run and a replayed log;
  the blueprint
- :mod:`.robot3d`: the URDF in rerun, animated
- :mod:`.readback`: an .rrd back to arrays (tests, checks)
- :mod:`.view`: ``hilbridge view LOG``, the dashboard rebuilt from a candump log

docs/telemetry.md has the layout, the costs and how to use it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Sequence

from .options import TelemetrySession, TelemetrySpec, add_arguments, parse_choice


def session(args: argparse.Namespace, cfg: Any, laws: Sequence[str] | None, out_dir: str | Path, *,
            default_save: bool) -> TelemetrySession:
    """The telemetry of a command from its ``--rerun`` option; use as a context manager around
    the runs (it starts the endpoint, and at the end merges the saved parts)."""
    mode, arg = parse_choice(getattr(args, "rerun", None), out_dir=out_dir, default_save=default_save)
    laws = tuple(laws or cfg.experiment.laws)
    return TelemetrySession(mode, arg, laws=laws, joint_names=[j.name for j in cfg.robot.joints])


def add_view_command(sub: Any) -> argparse.ArgumentParser:
    """``hilbridge view LOG...`` on the command's subparsers; its work is :func:`.view.main`
    (imported when run: it needs the controller, which ``--help`` does not)."""
    p = sub.add_parser("view", help="the dashboard of a run rebuilt from its candump logs, into rerun",
                       description="The dashboard of a run rebuilt from its candump logs (one per law: baseline.log, "
                                   "...), into a rerun viewer or an .rrd. The law (from --law or the file name) "
                                   "lets the controller run again on the log for s, tau_d, p_hat.",
                       epilog="default --rerun: save LOG.rrd beside the first log")
    p.add_argument("logs", nargs="+", metavar="LOG", help="candump log(s) of 'hilbridge run' or 'demo' (or candump -L)")
    p.add_argument("--config", metavar="FILE", help="the run's config (YAML); default configs/lwr2.yaml")
    p.add_argument("--law", choices=["baseline", "nonadaptive", "adaptive"],
                   help="the law of the log(s) (default: from the file name; unknown: the measured signals only)")
    p.add_argument("--trajectory-period-s", type=float, help="the run's trajectory period, if it was overridden")
    p.add_argument("--clock", choices=["lockstep", "realtime"],
                   help="the run's bus.clock, if it was overridden: a realtime log's cycles are put on the master's "
                        "ticks (skipped ticks, samples set aside for a late SYNC or TPDOs past the deadline)")
    add_arguments(p, default_save=False)
    p.set_defaults(func=_view_main)
    return p


def _view_main(args: argparse.Namespace) -> int:
    from .view import main

    return main(args)


__all__ = ["TelemetrySession", "TelemetrySpec", "add_arguments", "add_view_command", "parse_choice", "session"]
