"""The pieces the robustness campaigns share (``robustness``, ``process_campaign``): the
scenario's constants, the moving plant, the outcome of a scenario and its table row, where a
scenario runs, and the switched faults."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from .faultbus import TransportFaults

NODES = (1, 2)
PERIOD_S = 0.001
DEADLINE_S = 0.1
FAULT_AT = 50  # drive faults begin at this cycle
MAX_STALE_S = 0.05  # realtime: the miss policy in time (bus.max_stale_s's default)
HEARTBEAT_TIMEOUT_S = 1.0  # the drives' consumer time for the master (bus.heartbeat_timeout_s's default)
STIFFNESS_NM_PER_RAD = 1.0e4  # the joints' K for the master's torque check (lwr2.yaml's)
TORQUE_CHECK = (2.0, 3)  # the master's torque check: bound (N m), consecutive cycles


class _MovingPlant:
    """PlantPort of joints moving at 2 rad/s, link = motor (the campaign is about the protocol
    and the drives' checks, not the physics)."""

    n_joints = len(NODES)

    def __init__(self) -> None:
        self.q = np.zeros(self.n_joints)

    def sense(self):
        from hilbridge.signals import DriveMeasurements

        z = np.zeros(self.n_joints)
        return DriveMeasurements(link_position_rad=self.q.copy(), motor_position_rad=self.q.copy(),
                                 joint_torque_nm=z, joint_torque_rate_nm_per_s=z)

    def advance(self, motor_torque_nm, period_s) -> None:
        self.q += 2.0 * period_s


@dataclass
class Outcome:
    scenario: str
    faulted_frames: int
    cycles: int
    stale_cycles: int
    ended: str
    detected_after_cycles: int | None
    drives_safe: bool
    safe_after_s: float = 0.0  # after the master's exit, when a drive got safe only by its own timeout
    safe_text: str | None = None  # instead of yes/NO where the drives cannot be asked

    def row(self) -> str:
        det = "" if self.detected_after_cycles is None else str(self.detected_after_cycles)
        safe = "yes" if self.drives_safe else "NO"
        if self.drives_safe and self.safe_after_s:
            safe += f" ({self.safe_after_s:.2f} s after the master's exit)"
        if self.safe_text is not None:
            safe = self.safe_text
        return (f"| {self.scenario} | {self.faulted_frames} | {self.cycles} | {self.stale_cycles} | {self.ended} | "
                f"{det} | {safe} |")


class _Gate:
    """A match that lets the fault act only once switched on (after bring-up)."""

    def __init__(self, match: Callable[[can.Message], bool] = lambda m: True):
        self.on = False
        self.match = match

    def __call__(self, msg: can.Message) -> bool:
        return self.on and self.match(msg)


@dataclass(frozen=True)
class BusSpec:
    """Where a scenario runs: python-can's ``virtual`` (a fresh channel per scenario) or
    ``udp_multicast`` on an IPv4 group and port (in a private network namespace: tools/netns-run)."""

    interface: str = "virtual"
    channel: str = ""
    port: int = 43999

    def open(self, channel: str) -> can.BusABC:
        if self.interface == "virtual":
            return VirtualBus(channel=channel, receive_own_messages=False)
        return can.Bus(interface="udp_multicast", channel=self.channel, port=self.port)


def _faults(seed: int, directions: tuple[str, ...] = ("rx",), match: Callable[[can.Message], bool] | None = None,
            delay_s: float = 0.02, rates: dict[str, float] | None = None, **more: float) -> TransportFaults:
    """Faults at ``rates`` switched on after bring-up (a :class:`_Gate`), delays of ``delay_s``."""
    rates = {**(rates or {}), **more}
    unknown = set(rates) - {"drop", "duplicate", "delay", "reorder"}
    if unknown:
        raise TypeError(f"unknown fault rates {sorted(unknown)}")
    return TransportFaults(rates.get("drop", 0.0), rates.get("duplicate", 0.0), rates.get("delay", 0.0),
                           rates.get("reorder", 0.0), delay_s=delay_s, directions=directions, seed=seed,
                           match=_Gate(match) if match is not None else _Gate())


def table(outcomes: list[Outcome]) -> str:
    head = ("| scenario | frames subject to the fault | cycles run | stale cycles | how the run ended | cycles to detect | "
            "drives safe |\n|---|---|---|---|---|---|---|")
    return "\n".join([head] + [o.row() for o in outcomes])
