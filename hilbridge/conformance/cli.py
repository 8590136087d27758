"""``hilbridge conformance``: the CiA 301/402 conformance suite against one node on any bus.

Prints one line per check (PASS, FAIL or N/A, the clause, the title; for a failure what was
expected, what came, and the frames sent and received); exit status 1 if any check failed, 2 on
a usage or bus error. ``--json FILE`` writes the results as JSON (``checks``: ``id``, ``group``,
``clause``, ``result``, ``detail``).
"""

from __future__ import annotations

import argparse
import sys

from hilbridge.busopen import OneLineErrorParser, add_bus_arguments, open_bus, settings_from_namespace
from hilbridge.errors import ConfigError, HilbridgeError

from .framework import GROUPS


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The subcommand's options (shared by ``hilbridge conformance`` and ``python -m``)."""
    p.add_argument("--node", type=int, required=True, help="node id of the device under test (1..127)")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON to FILE")
    p.add_argument("--group", action="append", choices=GROUPS, metavar="G",
                   help=f"run only this group (repeatable): {', '.join(GROUPS)}")
    p.add_argument("--check", action="append", metavar="ID", help="run only the check with this id (repeatable)")
    p.add_argument("--config", metavar="FILE", help="config whose bus section fills the bus options not given "
                                                    "(default configs/lwr2.yaml)")
    p.add_argument("--quiet", action="store_true", help="print only failures and the summary")
    p.add_argument("--timing-slack-ms", type=float, default=10.0, metavar="MS",
                   help="how far a measured period (heartbeat, event timer) may be off on top of 10 %% "
                        "(default 10 ms; more for an emulated node on a loaded host)")
    p.add_argument("--boot-timeout-s", type=float, default=5.0, metavar="S",
                   help="how long to wait for the node's boot-up after the first NMT reset node (default 5)")
    p.add_argument("--emulator", action="store_true",
                   help="run against the emulated drives of the config (firmware-sim) started in this process on "
                        "a private virtual bus; the bus options are then ignored")
    add_bus_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog="hilbridge conformance", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return p


def run_from_args(args: argparse.Namespace) -> int:
    """Run the suite as the options say; the exit status (0 all passed, 1 a check failed)."""
    from hilbridge.config import load_config

    from .runner import line, run, summary, to_json, write_json

    if not 1 <= args.node <= 127:
        raise ConfigError(f"--node must be 1..127, got {args.node}")
    if not args.timing_slack_ms >= 0:
        raise ConfigError(f"--timing-slack-ms must be >= 0, got {args.timing_slack_ms}")
    if not args.boot_timeout_s > 0:
        raise ConfigError(f"--boot-timeout-s must be > 0, got {args.boot_timeout_s}")
    cfg = load_config(args.config)

    def progress(r) -> None:
        if not args.quiet or r.result == "fail":
            print(line(r), flush=True)

    if args.emulator:
        where = "the emulated drives in this process, virtual bus"
        report = _against_emulator(cfg, args, progress)
    else:
        settings = settings_from_namespace(args, cfg.bus, source=cfg.source_path)
        where = settings.describe()
        bus = open_bus(settings)
        try:
            report = run(bus, args.node, groups=args.group, ids=args.check, progress=progress,
                          timing_slack_s=args.timing_slack_ms / 1000, boot_timeout_s=args.boot_timeout_s)
        finally:
            bus.shutdown()
    s = summary(report.results)
    print(f"\n{len(report.results)} checks on node {args.node} ({where}"
          f"{', the hilbridge emulated drive' if report.emulator else ''}): "
          f"{s['pass']} pass, {s['fail']} fail, {s['n/a']} n/a")
    if args.json:
        write_json(args.json, to_json(report, bus=where))
        print(f"wrote {args.json}")
    return 1 if report.failed else 0


def _against_emulator(cfg, args: argparse.Namespace, progress):
    """The suite against the config's emulated drives (as ``firmware-sim`` runs them), started
    here on a virtual bus of their own."""
    import logging
    import uuid

    from can.interfaces.virtual import VirtualBus

    from firmware_sim.drive import DriveHost
    from firmware_sim.physics import build_plant
    from hilbridge.model import build_robot
    from hilbridge.trajectory import make_trajectory

    from .runner import run

    if args.node not in cfg.node_ids:
        raise ConfigError(f"--node {args.node} is not one of the emulated drives {list(cfg.node_ids)} "
                          f"({cfg.source_path}: bus.node_ids)")
    robot = build_robot(cfg)
    plant = build_plant(cfg, robot=robot)
    plant.reset_at_rest(make_trajectory(cfg.trajectory, robot, source=cfg.source_path)(0.0)[0])
    channel = f"hilbridge-conformance-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    try:
        log = logging.getLogger("hilbridge.conformance.emulator")
        log.setLevel(logging.ERROR)  # the suite provokes warnings on purpose (bad frames, lost heartbeats)
        with DriveHost(drive_bus, plant, cfg.node_ids, cfg.control.period_s, tick_s=0.002, log=log,
                       profiles=cfg.drive_bindings()):  # the drives of the config's profiles
            return run(bus, args.node, groups=args.group, ids=args.check, progress=progress,
                          timing_slack_s=args.timing_slack_ms / 1000, boot_timeout_s=args.boot_timeout_s)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run_from_args(args)
    except HilbridgeError as err:
        print(f"hilbridge conformance: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
