"""``python -m hilbridge.conformance.faulty_sim``: ``firmware-sim`` with transport faults on the
drives' side of the bus, for the robustness campaign's runs with the drives in their own process.

The options are firmware-sim's (``--interface``, ``--channel``, ``--clock``, ...), plus
``--faults SPEC``: comma-separated ``drop=R``, ``duplicate=R``, ``delay=R``, ``reorder=R`` (rates
0..1 per frame), ``delay_s=S``, ``seed=N`` and ``directions=rx+tx`` (``rx``: what the drives
receive, SYNC, RPDOs, SDO requests, the master's heartbeat; ``tx``: what they send, TPDOs, EMCY,
SDO answers, heartbeats). The faults begin with the first SYNC (bring-up by SDO is untouched):
:class:`~hilbridge.conformance.faultbus.FaultyBus` around the bus firmware-sim opens.
firmware_sim itself never imports the conformance package (the layers); this wrapper, of the
orchestration layer, hands it the bus wrapper.
"""

from __future__ import annotations

import argparse
import sys

from hilbridge.errors import ConfigError

from .faultbus import FaultyBus, TransportFaults

_RATES = ("drop", "duplicate", "delay", "reorder")


def parse_faults(spec: str) -> TransportFaults:
    """``drop=0.05,delay=0.02,delay_s=0.002,directions=rx+tx,seed=1`` as faults from the first SYNC.

    Raises:
        ConfigError: naming the item that is wrong.
    """
    kw: dict = {"after_first_sync": True}
    for item in filter(None, (x.strip() for x in spec.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--faults: {item!r} is not KEY=VALUE")
        if key not in (*_RATES, "delay_s", "seed", "directions"):
            raise ConfigError(f"--faults: unknown key {key!r} (known: {', '.join((*_RATES, 'delay_s', 'seed', 'directions'))})")
        try:
            if key == "seed":
                kw[key] = int(value)
            elif key == "directions":
                kw[key] = tuple(value.split("+"))
            else:
                kw[key] = float(value)
        except ValueError as err:
            raise ConfigError(f"--faults: {item!r}: {err}") from err
    return TransportFaults(**kw)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(prog="python -m hilbridge.conformance.faulty_sim", add_help=False)
    pre.add_argument("--faults", default="", help="transport faults on the drives' side (see the module docstring)")
    pre.add_argument("-h", "--help", action="store_true")
    args, rest = pre.parse_known_args(argv)
    from firmware_sim import cli

    if args.help:
        print(__doc__.strip().split("\n\n")[0].replace("``", "'"))
        print("\n  --faults SPEC   drop=R,duplicate=R,delay=R,reorder=R,delay_s=S,seed=N,directions=rx+tx "
              "(from the first SYNC)\n\nfirmware-sim's options:\n")
        cli.build_parser().print_help()
        return 0
    try:
        faults = parse_faults(args.faults)
    except ConfigError as err:
        print(f"{pre.prog}: error: {err}", file=sys.stderr)
        return 2
    wrapped: list[FaultyBus] = []

    def wrap(bus):
        wrapped.append(FaultyBus(bus, faults))
        return wrapped[0]

    code = cli.main(rest, wrap_bus=wrap)
    if wrapped:
        c = wrapped[0].counters
        print(f"faulty_sim: faults: frames {c.frames}, dropped {c.dropped}, duplicated {c.duplicated}, "
              f"delayed {c.delayed}, reordered {c.reordered}", file=sys.stderr, flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
