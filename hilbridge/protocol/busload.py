"""Worst-case bus-load arithmetic (pure) and the ``hilbridge busload`` command.

Classic CAN, 11-bit identifier, n data bytes, worst-case bit stuffing (Davis et al. 2007):
``bits = 47 + 8 n + floor((34 + 8 n - 1) / 4)``; this counts SOF..EOF and the 3-bit
intermission. SYNC (0 bytes) is 55 bits, a 4-byte PDO 95, an 8-byte PDO 135.

CAN FD model (stated, worst case, 11-bit identifier, bit-rate switch on):
arbitration phase at the nominal rate: SOF, 11-bit id, RRS, IDE, FDF, res, BRS = 17 bits plus
``floor((17 - 1) / 4)`` = 4 stuff bits, then CRC delimiter, ACK slot, ACK delimiter, EOF (7),
intermission (3) = 13 bits; data phase at the data rate: ESI, DLC (4), 8 n data bits with
``floor((5 + 8 n - 1) / 4)`` stuff bits, stuff count (4) and CRC (17 bits up to 16 bytes, 21
above) with one fixed stuff bit per 4 bits (6 or 7). Payloads are rounded up to a valid FD
length (0..8, 12, 16, 20, 24, 32, 48, 64).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from hilbridge.errors import BusLoadError, ProtocolError
from hilbridge.protocol import pdo, signal_table
from hilbridge.protocol.constants import COB_SYNC
from hilbridge.protocol.pdo import NodePdos

DEFAULT_LIMIT = 0.70
DEFAULT_FD_DATA_BITRATE = 5_000_000
_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def classic_frame_bits(n_bytes: int) -> int:
    """Worst-case length in bits of a classic CAN 11-bit data frame with ``n_bytes`` (0..8)."""
    if not 0 <= n_bytes <= 8:
        raise ProtocolError(f"classic CAN carries 0..8 bytes, got {n_bytes}")
    return 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4


def fd_length(n_bytes: int) -> int:
    """The smallest valid CAN FD payload length >= n_bytes."""
    for length in _FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise ProtocolError(f"CAN FD carries at most 64 bytes, got {n_bytes}")


def fd_frame_time_s(n_bytes: int, nominal_bitrate: float, data_bitrate: float) -> float:
    """Worst-case duration in seconds of a CAN FD frame (model in the module docstring)."""
    n = fd_length(n_bytes)
    nominal_bits = 17 + 4 + 13
    crc_bits, fixed_stuff = (17, 6) if n <= 16 else (21, 7)
    data_bits = 1 + 4 + 8 * n + (5 + 8 * n - 1) // 4 + 4 + crc_bits + fixed_stuff
    return nominal_bits / nominal_bitrate + data_bits / data_bitrate


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """One frame sent every cycle (``per_cycle`` times; < 1 for frames sent every n-th SYNC)."""

    name: str
    cob_id: int
    data_bytes: int
    per_cycle: float = 1.0


@dataclass(frozen=True, slots=True)
class BudgetRow:
    """One frame of the budget: bits per frame (worst case) and its share of the bus."""

    frame: FrameSpec
    bits: int
    bits_per_cycle: float
    load: float


@dataclass(frozen=True, slots=True)
class BusBudget:
    """The bus-load budget of one cycle: rows, total bits per cycle and load (0..1+)."""

    rows: tuple[BudgetRow, ...]
    rate_hz: float
    bitrate: float
    bits_per_cycle: float
    load: float

    def fits(self, limit: float = DEFAULT_LIMIT) -> bool:
        return self.load <= limit + 1e-12


def budget(layout: Sequence[FrameSpec], rate_hz: float, bitrate: float) -> BusBudget:
    """Worst-case classic-CAN budget of ``layout`` at ``rate_hz`` cycles per second on ``bitrate`` bit/s."""
    if rate_hz <= 0 or bitrate <= 0:
        raise BusLoadError(f"rate and bit rate must be positive, got {rate_hz} Hz and {bitrate} bit/s")
    rows = []
    for f in layout:
        bits = classic_frame_bits(f.data_bytes)
        per_cycle = bits * f.per_cycle
        rows.append(BudgetRow(f, bits, per_cycle, per_cycle * rate_hz / bitrate))
    total = sum(r.bits_per_cycle for r in rows)
    return BusBudget(tuple(rows), rate_hz, bitrate, total, total * rate_hz / bitrate)


def fd_load(layout: Sequence[FrameSpec], rate_hz: float, bitrate: float, data_bitrate: float) -> float:
    """Load of the same frames as CAN FD with bit-rate switch (SYNC too), worst case."""
    t = sum(fd_frame_time_s(f.data_bytes, bitrate, data_bitrate) * f.per_cycle for f in layout)
    return t * rate_hz


def layout_frames(node_pdos: Mapping[int, NodePdos], *, sync: bool = True) -> tuple[FrameSpec, ...]:
    """The frames of one cycle of a per-node PDO layout (:func:`hilbridge.protocol.pdo.layout`).

    Each enabled TPDO counts once per node with the bytes its mapping needs, each RPDO COB-ID once
    per bus (shared RPDOs are one frame); synchronous transmission type t counts 1/t per cycle.
    """
    frames = [FrameSpec("SYNC", COB_SYNC, 0)] if sync else []
    seen: set[int] = set()
    for node_id, cfg in sorted(node_pdos.items()):
        for k, p in enumerate(cfg.tpdos):
            if p.enabled:
                rate = 1.0 / p.transmission_type if 1 <= p.transmission_type <= 240 else 1.0
                frames.append(FrameSpec(f"TPDO{k + 1} node {node_id}", p.cob_id, p.mapping.byte_length, rate))
    for node_id, cfg in sorted(node_pdos.items()):
        for p in cfg.rpdos:
            if p.enabled and p.cob_id not in seen:
                seen.add(p.cob_id)
                length = max(q.mapping.byte_length for c in node_pdos.values() for q in c.rpdos
                             if q.enabled and q.cob_id == p.cob_id)
                sharers = sorted(n for n, c in node_pdos.items() if any(q.cob_id == p.cob_id for q in c.rpdos))
                frames.append(FrameSpec(f"RPDO nodes {'+'.join(map(str, sharers))}", p.cob_id, length))
    return tuple(frames)


def default_frames(n_joints: int, first_node: int = 1) -> tuple[FrameSpec, ...]:
    """The frames of the default layout for joints ``first_node .. first_node + n - 1``."""
    if n_joints < 1:
        raise BusLoadError(f"need at least one joint, got {n_joints}")
    return layout_frames(pdo.default_layout(range(first_node, first_node + n_joints)))


def budget_for_layout(node_pdos: Mapping[int, NodePdos], rate_hz: float, bitrate: float, *,
                      sync: bool = True) -> BusBudget:
    """Budget of a per-node PDO layout (see :func:`layout_frames`)."""
    return budget(layout_frames(node_pdos, sync=sync), rate_hz, bitrate)


@dataclass(frozen=True, slots=True)
class NodeShare:
    """One node's part of the cyclic frames: its TPDOs, and its share of each RPDO it is in (a
    shared RPDO split evenly among the nodes sharing it; SYNC belongs to no node)."""

    node_id: int
    frames: int
    bits_per_cycle: float
    load: float


def per_node(node_pdos: Mapping[int, NodePdos], rate_hz: float, bitrate: float) -> dict[int, NodeShare]:
    """Each node's share of the budget of the layout in force (:func:`budget_for_layout`, no SYNC)."""
    b = budget_for_layout(node_pdos, rate_hz, bitrate, sync=False)
    out = {}
    for n, cfg in sorted(node_pdos.items()):
        tp = {p.cob_id for p in cfg.tpdos if p.enabled}
        rp = {p.cob_id for p in cfg.rpdos if p.enabled}
        bits, frames = 0.0, 0
        for r in b.rows:
            if r.frame.cob_id in tp:
                bits += r.bits_per_cycle
                frames += 1
            elif r.frame.cob_id in rp:
                sharers = sum(1 for c in node_pdos.values() if any(q.enabled and q.cob_id == r.frame.cob_id for q in c.rpdos))
                bits += r.bits_per_cycle / sharers
                frames += 1
        out[n] = NodeShare(n, frames, bits, bits * rate_hz / bitrate)
    return out


def format_per_node(shares: Mapping[int, NodeShare]) -> str:
    """One line per node: its frames, bits per cycle and share of the bus."""
    return "\n".join(f"node {s.node_id:<3} {s.frames} frames {s.bits_per_cycle:>7.1f} bits/cycle {100 * s.load:>6.2f}%"
                     for s in shares.values())


def lean_layout(node_pdos: Mapping[int, NodePdos]) -> dict[int, NodePdos]:
    """The same nodes mapping only the signals the controller needs, packed into as few TPDOs as fit."""
    needed = [s for s in signal_table.MEASURED if s.needed]
    groups: list[list[str]] = [[]]
    bits = 0
    for s in needed:
        if bits + s.bits > pdo.MAX_PDO_BITS:
            groups.append([])
            bits = 0
        groups[-1].append(s.name)
        bits += s.bits
    ids = list(node_pdos)
    shared = any(len([n for n, c in node_pdos.items() if any(q.cob_id == p.cob_id for q in c.rpdos)]) > 1
                 for cfg in node_pdos.values() for p in cfg.rpdos)
    return pdo.layout(ids, {n: groups for n in ids}, shared_rpdo=shared)


@dataclass(frozen=True, slots=True)
class Suggestions:
    """What would make a layout fit ``limit``.

    Attributes:
        max_rate_hz: the highest cycle rate at which the layout fits.
        fd_load: load of the same frames on CAN FD (``fd_data_bitrate``).
        fd_data_bitrate: data-phase bit rate assumed for ``fd_load``.
        buses_needed: number of classic buses with the joints split evenly (SYNC on each).
        lean_load: load if every node mapped only the signals the controller needs, densely packed
            (None: no layout given, or the layout is lean already).
    """

    max_rate_hz: float
    fd_load: float
    fd_data_bitrate: float
    buses_needed: int | None
    lean_load: float | None


def suggest(
    layout: Sequence[FrameSpec],
    rate_hz: float,
    bitrate: float,
    *,
    limit: float = DEFAULT_LIMIT,
    n_joints: int | None = None,
    fd_data_bitrate: float = DEFAULT_FD_DATA_BITRATE,
    node_pdos: Mapping[int, NodePdos] | None = None,
) -> Suggestions:
    """Alternatives for a layout that does not fit ``limit`` (see ``Suggestions``)."""
    b = budget(layout, rate_hz, bitrate)
    max_rate = limit * bitrate / b.bits_per_cycle
    buses = None
    if n_joints:
        for k in range(1, n_joints + 1):
            per_bus = math.ceil(n_joints / k)
            if budget(default_frames(per_bus), rate_hz, bitrate).fits(limit):
                buses = k
                break
    # the lean layout is the signal table's drive's: not for a layout of other objects (a drive profile)
    ours = node_pdos is not None and all(e.key in signal_table.BY_KEY for c in node_pdos.values()
                                         for q in c.tpdos + c.rpdos for e in q.mapping.objects)
    lean = budget_for_layout(lean_layout(node_pdos), rate_hz, bitrate).load if node_pdos and ours else None
    if lean is not None and lean >= b.load - 1e-12:
        lean = None  # the layout maps nothing the controller could do without
    return Suggestions(max_rate, fd_load(layout, rate_hz, bitrate, fd_data_bitrate), fd_data_bitrate, buses, lean)


def format_budget(b: BusBudget) -> str:
    """The budget as a text table, one line per frame and the total."""
    lines = [f"{'frame':<22} {'COB-ID':>6} {'bytes':>5} {'bits':>5} {'per cycle':>9} {'load':>7}"]
    for r in b.rows:
        f = r.frame
        lines.append(
            f"{f.name:<22} 0x{f.cob_id:03X}  {f.data_bytes:>5} {r.bits:>5} {r.bits_per_cycle:>9.1f} {100 * r.load:>6.2f}%"
        )
    lines.append(
        f"{'total':<22} {'':>6} {'':>5} {'':>5} {b.bits_per_cycle:>9.1f} {100 * b.load:>6.2f}%"
        f"   ({b.rate_hz:g} Hz, {b.bitrate / 1e6:g} Mbit/s)"
    )
    return "\n".join(lines)


def format_suggestions(s: Suggestions, limit: float) -> str:
    out = [
        f"- lower the rate: fits up to {s.max_rate_hz:.0f} Hz",
        f"- CAN FD (arbitration at the nominal rate, data at {s.fd_data_bitrate / 1e6:g} Mbit/s): "
        f"{100 * s.fd_load:.1f}%",
    ]
    if s.lean_load is not None:
        out.append(f"- fewer signals (only those the controller needs, densely packed): {100 * s.lean_load:.1f}%")
    if s.buses_needed:
        out.append(f"- split the joints over {s.buses_needed} buses")
    return "\n".join(out)


#: ``--config FILE`` -> the PDO layout that config configures (per node)
LayoutLoader = Callable[[str], Mapping[int, NodePdos]]


def main(argv: Sequence[str] | None = None, *, load_layout: LayoutLoader | None = None) -> int:
    """``hilbridge busload``: print the budget; exit 0 if it fits the limit, 2 if not (or bad input).

    ``load_layout`` turns ``--config FILE`` into the layout it configures; the project CLI passes its
    loader (and the config's rate and bit rate as ``--rate-hz``/``--bitrate``).
    """
    ap = argparse.ArgumentParser(prog="hilbridge busload", description="Worst-case CAN bus-load budget of the PDO layout.")
    ap.add_argument("--joints", type=int, default=2, help="number of joints (default 2)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="cycle (SYNC) rate in Hz (default 1000)")
    ap.add_argument("--bitrate", type=float, default=1_000_000, help="nominal bit rate in bit/s (default 1000000)")
    ap.add_argument("--limit", type=float, default=DEFAULT_LIMIT, help="allowed load, fraction (default 0.70)")
    ap.add_argument("--fd-data-bitrate", type=float, default=DEFAULT_FD_DATA_BITRATE,
                    help="CAN FD data-phase bit rate for the suggestion (default 5000000)")
    ap.add_argument("--config", default=None, help="a hilbridge configuration file with the layout")
    args = ap.parse_args(argv)
    if args.joints < 1 or args.rate_hz <= 0 or args.bitrate <= 0 or not 0 < args.limit <= 1:
        print("error: --joints >= 1, --rate-hz > 0, --bitrate > 0 and 0 < --limit <= 1 are required")
        return 2
    if args.config is not None:
        if load_layout is None:
            print("error: --config needs the project CLI (hilbridge busload); use --joints here")
            return 2
        nodes = load_layout(args.config)
    else:
        nodes = pdo.default_layout(range(1, args.joints + 1))
    layout = layout_frames(nodes)
    n_joints = len(nodes)
    b = budget(layout, args.rate_hz, args.bitrate)
    print(format_budget(b))
    print(format_per_node(per_node(nodes, args.rate_hz, args.bitrate)))
    if b.fits(args.limit):
        print(f"fits: {100 * b.load:.1f}% <= {100 * args.limit:.0f}%")
        return 0
    print(f"does not fit: {100 * b.load:.1f}% > {100 * args.limit:.0f}%. What would:")
    s = suggest(layout, args.rate_hz, args.bitrate, limit=args.limit, n_joints=n_joints,
                fd_data_bitrate=args.fd_data_bitrate, node_pdos=nodes)
    print(format_suggestions(s, args.limit))
    return 2


__all__ = [
    "BudgetRow", "BusBudget", "FrameSpec", "NodeShare", "Suggestions", "budget", "budget_for_layout",
    "format_per_node", "per_node",
    "classic_frame_bits", "default_frames", "layout_frames", "lean_layout", "fd_frame_time_s", "fd_load", "format_budget",
    "main", "suggest",
]
