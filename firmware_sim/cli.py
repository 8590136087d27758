"""``firmware-sim``: the emulated joint drives of a robot on any python-can bus, until stopped.

Without ``--config`` it runs the default 2-DOF robot with the 5.1 kg load (configs/lwr2.yaml).
The plant starts at rest at the experiment's start pose; a broadcast NMT "reset node" (what
``hilbridge run`` sends before each run) restarts it there, as a power cycle of the robot would
after it was moved back. Stop with Ctrl-C or SIGTERM: the drives stop, the bus is closed, the
final counters are printed.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Callable

import can

from hilbridge import version_line
from hilbridge import rerunio, rt
from hilbridge.busopen import (OneLineErrorParser, add_bus_arguments, debug_wanted, one_line_warnings, open_bus,
                              report_error, settings_from_namespace)


def _make_host_class():
    from firmware_sim.drive import DriveHost

    class ResettingDriveHost(DriveHost):
        """DriveHost whose plant restarts at rest on a broadcast NMT reset node."""

        def __init__(self, *args, reset_plant, **kwargs):
            super().__init__(*args, **kwargs)
            self._reset_plant = reset_plant
            self.plant_resets = 0

        def _on_message(self, msg: can.Message) -> None:
            if (msg.arbitration_id == 0 and not msg.is_extended_id and msg.dlc == 2
                    and msg.data[0] == 0x81 and msg.data[1] == 0):
                with self._plant_lock:
                    self._reset_plant()
                self.hold_plant()  # realtime: at rest until the master's first SYNC, as after a power cycle
                self.plant_resets += 1
            super()._on_message(msg)

    return ResettingDriveHost


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog="firmware-sim", description=(
        "The emulated joint drives of a robot (CANopen CiA 301/402) on any python-can bus, until stopped "
        "(Ctrl-C or SIGTERM). A broadcast NMT reset node (what 'hilbridge run' sends before each run) "
        "restarts the plant at rest at the experiment's start pose. The bus options default to the "
        "config's bus section."))
    p.add_argument("--version", action="version", version=version_line("firmware-sim"))
    p.add_argument("--debug", action="store_true",
                   help="print the traceback of an error (also: environment HILBRIDGE_DEBUG=1)")
    p.add_argument("--config", metavar="FILE", help="robot/experiment config (default configs/lwr2.yaml)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="default: bus.clock of the config")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this many seconds (0: run until stopped)")
    p.add_argument("--status-s", type=float, default=5.0, help="print counters every this many seconds (0: never)")
    p.add_argument("--ready-file", help="write this file once the drives are on the bus (for scripts)")
    rt.add_realtime_arguments(p)  # give the master the other CPU (hilbridge run --cpu)
    rerunio.add_arguments(p, default_save=False)  # the drive side (firmware_sim.telemetry, docs/telemetry.md)
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None, *, wrap_bus: Callable[[can.BusABC], can.BusABC] | None = None) -> int:
    """``wrap_bus``: applied to the opened bus (a fault-injecting wrapper of the robustness
    campaign, ``hilbridge.conformance.faulty_sim``); the wrapper is shut down at the end."""
    args = build_parser().parse_args(argv)
    one_line_warnings("firmware-sim")
    try:
        return _run(args, wrap_bus)
    except KeyboardInterrupt:  # before the drives are up (the signal handlers stop them after)
        print("firmware-sim: interrupted before the drives were on the bus", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - one line, the traceback only with --debug
        return report_error("firmware-sim", err, debug_wanted(args))


def _run(args: argparse.Namespace, wrap_bus: Callable[[can.BusABC], can.BusABC] | None = None) -> int:
    from firmware_sim.physics import build_plant
    from hilbridge.config import load_config
    from hilbridge.trajectory import make_trajectory
    from hilbridge.model import build_robot

    # before any thread starts (the bus's, the host's): threads inherit the policy and the CPU
    applied = rt.setup_process(rt.settings_from_args(args), who="firmware-sim")
    cfg = load_config(args.config)
    settings = settings_from_namespace(args, cfg.bus, source=cfg.source_path)
    robot = build_robot(cfg)
    start = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)(0.0)[0]
    plant = build_plant(cfg, robot=robot)
    plant.reset_at_rest(start)
    bus = open_bus(settings)
    if wrap_bus is not None:
        bus = wrap_bus(bus)
    if settings.interface == "virtual":
        print("firmware-sim: note: a virtual bus reaches only this process; give the bus of the master, "
              "e.g. --interface socketcan --channel vcan0", file=sys.stderr)
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    host_cls = _make_host_class()
    clock = args.clock or cfg.bus.clock
    mode, target = rerunio.parse_choice(args.rerun, out_dir=".", default_save=False)
    tel: contextlib.AbstractContextManager = contextlib.nullcontext(None)
    if mode != "off":  # imported only when asked: the first import of rerun takes seconds
        from firmware_sim.telemetry import DriveTelemetry, recording_host

        host_cls = recording_host(host_cls)
        tel = DriveTelemetry(mode, target, node_ids=tuple(cfg.node_ids), period_s=cfg.control.period_s,
                             joint_names=tuple(j.name for j in cfg.robot.joints))
    t0 = time.monotonic()
    try:
        # tick_s: heartbeats and timeouts are checked every 10 ms (their times are >= 100 ms); a finer
        # tick only costs context switches, which are expensive under User-Mode Linux
        host = host_cls(bus, plant, cfg.node_ids, cfg.control.period_s, clock=clock, tick_s=0.01,
                        reset_plant=lambda: plant.reset_at_rest(start), profiles=cfg.drive_bindings())
        with tel as telemetry, host:
            if telemetry is not None and telemetry.rec is not None:
                host.recorder = telemetry.recorder
                telemetry.start()
            print(f"firmware-sim: {len(cfg.node_ids)} drives (nodes {list(cfg.node_ids)}) of {cfg.robot.name} on "
                  f"{settings.describe()}, {clock} clock, period {cfg.control.period_s * 1e3:g} ms"
                  + (f" ({', '.join(applied)})" if applied else ""),
                  file=sys.stderr, flush=True)
            if args.ready_file:
                with open(args.ready_file, "w") as f:
                    f.write("ready\n")
            last = t0
            while not stop.wait(0.05):
                now = time.monotonic()
                if args.duration_s and now - t0 >= args.duration_s:
                    break
                if args.status_s and now - last >= args.status_s:
                    last = now
                    _status(host)
    finally:
        bus.shutdown()
    _status(host, final=True)
    return 0


def _status(host, *, final: bool = False) -> None:
    c = host.counters
    tail = f", last error: {c.errors[-1]}" if c.errors else ""
    print(f"firmware-sim: {'final ' if final else ''}syncs {c.syncs}, frames in {c.frames_in} out {c.frames_out}, "
          f"malformed {c.malformed}, foreign {c.foreign}, plant resets {getattr(host, 'plant_resets', 0)}{tail}",
          file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
