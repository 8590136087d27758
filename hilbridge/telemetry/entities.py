"""Where each signal lives in the rerun recording (entity paths), and the default layout (blueprint).

One recording holds every law of a run, told apart by the first path element::

    <law>/joint/<joint>/position     [q, q_d, theta]          rad (link side)
    <law>/joint/<joint>/error        [e, s]                   rad, rad/s
    <law>/joint/<joint>/velocity     [v_est]                  rad/s (the controller's estimate)
    <law>/joint/<joint>/torque       [tau, tau_m, tau_d]      N m
    <law>/joint/<joint>/torque_rate  [tau_dot]                N m/s
    <law>/joint/<joint>/clamped      [torque, desired]        0 / 1
    <law>/adaptation/<param>         [p_hat, p_true]          SI (kg, kg m, kg m^2)
    <law>/adaptation/adapting        [active]                 0 / 1 (outside the dead zone)
    <law>/drive/<node>/cia402        StateChange              CiA 402 state from the statusword
    <law>/drive/<node>/nmt           StateChange              NMT state from the heartbeats
    <law>/bus/...                    frames/s, load, SYNC lateness, TPDO arrival, misses
    <law>/events                     TextLog                  EMCY, SDO aborts, the miss policy, shutdown
    <law>/robot/...                  the URDF, its joints animated from the measured q

Timelines: ``cycle`` (the SYNC number, one row per control cycle) and ``time`` (the run's time,
cycle x period, s). Each entity with several values is one multi-series plot; its series names
are logged once, static, with :class:`rerun.SeriesLines`.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from hilbridge.rerunarrow import CYCLE, TIME  # the timelines, shared with the drive side

#: the per-joint plots: entity leaf -> series names (the order of the values sent)
JOINT_SERIES: dict[str, tuple[str, ...]] = {
    "position": ("q", "q_d", "theta"),
    "error": ("e", "s"),
    "velocity": ("v_est",),
    "torque": ("tau", "tau_m", "tau_d"),
    "torque_rate": ("tau_dot",),
    "clamped": ("torque", "desired"),
}

#: the bus plots: entity leaf -> series names
BUS_SERIES: dict[str, tuple[str, ...]] = {
    "frames_per_s": ("frames/s",),
    "load_percent": ("measured", "budget at the control rate", "limit"),
    "sync_late_us": ("SYNC after its tick",),
    "tpdo_arrival_us": ("last TPDO after SYNC", "RPDOs after SYNC"),
    "misses": ("missing TPDOs", "late TPDOs", "late SYNCs", "skipped ticks", "stale cycles"),
}


def joint(law: str, joint_name: str, leaf: str) -> str:
    return f"{law}/joint/{joint_name}/{leaf}"


def adaptation(law: str, param: str) -> str:
    return f"{law}/adaptation/{param}"


def drive(law: str, node_id: int, leaf: str) -> str:
    return f"{law}/drive/{node_id}/{leaf}"


def bus(law: str, leaf: str) -> str:
    return f"{law}/bus/{leaf}"


def events(law: str) -> str:
    return f"{law}/events"


def robot(law: str) -> str:
    return f"{law}/robot"


def law_view(law: str, joint_names: Sequence[str], *, adaptive: bool) -> rrb.Container:
    """One law's tab: the 3D view and the bus panel on the left, the per-joint plots in the
    middle, the adaptation on the right."""
    joints = [rrb.Vertical(*(rrb.TimeSeriesView(origin=joint(law, j, leaf), name=f"{j} {leaf}")
                             for leaf in ("position", "error", "torque", "clamped")), name=j)
              for j in joint_names]
    left = rrb.Vertical(
        rrb.Spatial3DView(origin=robot(law), name="robot"),
        rrb.Tabs(rrb.TimeSeriesView(origin=bus(law, "load_percent"), name="bus load %"),
                 rrb.TimeSeriesView(origin=bus(law, "frames_per_s"), name="frames/s"),
                 rrb.TimeSeriesView(origin=bus(law, "tpdo_arrival_us"), name="TPDO arrival µs"),
                 rrb.TimeSeriesView(origin=bus(law, "sync_late_us"), name="SYNC lateness µs"),
                 rrb.TimeSeriesView(origin=bus(law, "misses"), name="misses"), name="bus"),
        rrb.StateTimelineView(origin=f"{law}/drive", name="drive states"),
        rrb.TextLogView(origin=events(law), name="events"),
        row_shares=[3, 2, 1, 1], name="robot and bus")
    parts: list[rrb.Container | rrb.View] = [left, rrb.Horizontal(*joints, name="joints")]
    shares = [2.0, 1.0 + len(joint_names)]
    if adaptive:
        parts.append(rrb.TimeSeriesView(origin=f"{law}/adaptation", name="adaptation (p_hat, p_true, active)"))
        shares.append(1.5)
    return rrb.Horizontal(*parts, column_shares=shares, name=law)


def blueprint(laws: Sequence[str], joint_names: Sequence[str]) -> rrb.Blueprint:
    """The default dashboard: one tab per law (the adaptation panel on the adaptive law's)."""
    tabs = [law_view(law, joint_names, adaptive=(law == "adaptive")) for law in laws]
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(state="expanded"), collapse_panels=True)


__all__ = ["JOINT_SERIES", "BUS_SERIES", "CYCLE", "TIME", "blueprint", "law_view", "joint", "adaptation",
           "drive", "bus", "events", "robot"]
