"""The master's plausibility checks of the drives' sensors: the joint torque sensor against the
spring, and the drives' own link-encoder limits written at bring-up.

Joint torque sensor (checked by the master, every cycle): a flexible joint's torque is the
spring's, ``tau = K (theta - q) + D (theta_dot - q_dot)`` (link side; ``firmware_sim.physics``
integrates exactly this), so the three sensors of a joint are redundant: the measured torque
must agree with what the two encoders and the joint's stiffness K (and damping D) say, whatever
the load and the link dynamics. The master checks it, not the drive, because K and D are the
robot's, identified per joint and kept in the master's config; a drive knows its encoders and
its torque sensor but not the spring between them (the drive's own check, 0x2040/0x2041, needs
no model and cannot see a torque sensor offset: a load looks the same). The residual
``r = tau_measured - K (theta - q) - D (delta_k - delta_{k-1}) / T`` (delta = theta - q, T the
period times the ticks since the previous sample) is bounded by the sensors' resolution and
noise: with ``configs/lwr2.yaml`` (link encoder 0.01 deg: K times half a step is 0.87 N m) its
peak over the three laws of ``tools/demo`` is 0.964 N m (``python -m
hilbridge.conformance.robustness --residuals out/demo/signals.npz``). A joint whose residual exceeds
``limit_nm`` in ``cycles`` consecutive fresh samples stops the run with :class:`NodeFaultError`
naming the node, the joint and the residual; the master's exit then leaves every drive safe. An
offset larger than the limit plus that peak is therefore detected in exactly ``cycles`` cycles
(the cycle that first samples it counts as the first). A stale joint (no TPDO: NaN) is not
judged and keeps its count.

The check is pure arithmetic on the decoded sample (floats, no numpy per joint): it runs inside
the cycle, after the statusword check, only when configured (``MasterConfig.torque_plausibility``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hilbridge.errors import ConfigError, NodeFaultError
from hilbridge.protocol.constants import OD_DEFLECTION_LIMIT, OD_LINK_SPEED_LIMIT

if TYPE_CHECKING:
    from hilbridge.config import HilConfig

    from .cycle import CycleSample
    from .sdo_client import SdoClient


@dataclass(frozen=True, slots=True)
class TorquePlausibility:
    """The torque-sensor check of the joints, in joint order.

    Attributes:
        stiffness_nm_per_rad: K per joint (link side).
        damping_nm_s_per_rad: D per joint (link side); empty: none.
        limit_nm: the bound on |residual| (N m), > 0.
        cycles: consecutive fresh samples beyond the bound that stop the run, >= 1.
        joint_names: for the error message; empty: "joint <index + 1>".
    """

    stiffness_nm_per_rad: tuple[float, ...]
    limit_nm: float
    cycles: int = 3
    damping_nm_s_per_rad: tuple[float, ...] = ()
    joint_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.stiffness_nm_per_rad)
        if not (self.limit_nm > 0 and math.isfinite(self.limit_nm)):
            raise ConfigError(f"must be > 0, got {self.limit_nm}", key="plausibility.torque_residual_limit_nm")
        if self.cycles < 1:
            raise ConfigError(f"must be >= 1, got {self.cycles}", key="plausibility.torque_residual_cycles")
        for name, seq in (("damping_nm_s_per_rad", self.damping_nm_s_per_rad), ("joint_names", self.joint_names)):
            if seq and len(seq) != n:
                raise ConfigError(f"{name} has {len(seq)} values for {n} joints")


def torque_residual(tau_nm: float, theta_rad: float, q_rad: float, k_nm_per_rad: float,
                    d_nm_s_per_rad: float = 0.0, deflection_rate_rad_per_s: float = 0.0) -> float:
    """Measured joint torque minus the spring's, ``tau - K (theta - q) - D * deflection rate``
    (N m; link side)."""
    return tau_nm - k_nm_per_rad * (theta_rad - q_rad) - d_nm_s_per_rad * deflection_rate_rad_per_s


class TorqueMonitor:
    """Applies a :class:`TorquePlausibility` to every cycle's sample (the cycle calls it).

    Args:
        config: the check.
        node_ids: the joints' nodes, in joint order (the sample's order).
        period_s: the control period (s), for the deflection rate (damping only).
    """

    def __init__(self, config: TorquePlausibility, node_ids: Sequence[int], period_s: float):
        if len(config.stiffness_nm_per_rad) != len(node_ids):
            raise ConfigError(f"the torque plausibility check has {len(config.stiffness_nm_per_rad)} joints, "
                              f"the master {len(node_ids)} nodes")
        self.config = config
        self.node_ids = tuple(node_ids)
        self.period_s = period_s
        n = len(self.node_ids)
        self._k = list(config.stiffness_nm_per_rad)
        self._d = list(config.damping_nm_s_per_rad) or [0.0] * n
        self._damped = any(self._d)
        self._names = list(config.joint_names) or [f"joint {j + 1}" for j in range(n)]
        self.beyond = [0] * n  # consecutive fresh samples beyond the bound, per joint
        self.worst_nm = [0.0] * n  # the largest |residual| seen, per joint (for reports)
        self._prev: list[float | None] = [None] * n  # deflection of the previous fresh sample (damping)
        self._prev_cycle = [-2] * n

    def __call__(self, sample: CycleSample) -> None:
        """Judge one sample.

        Raises:
            NodeFaultError: a joint's residual beyond the bound for ``cycles`` samples in a row.
        """
        m = sample.measurements
        taus = m.joint_torque_nm.tolist()
        thetas = m.motor_position_rad.tolist()
        qs = m.link_position_rad.tolist()
        limit = self.config.limit_nm
        for j, (tau, theta, q) in enumerate(zip(taus, thetas, qs)):
            if not (tau == tau and theta == theta and q == q):  # NaN: stale, not judged
                if sample.fresh[j] and tau != tau and theta == theta and q == q:
                    # every TPDO of the joint came, and none carries its torque: no torque sensor
                    n = self.node_ids[j]
                    raise ConfigError(f"node {n} ({self._names[j]}) sends no joint torque (no joint_torque_nm in "
                                      f"its PDOs: a drive without a torque sensor), so the torque check cannot "
                                      f"judge it: turn it off (0) or map the signal",
                                      key="plausibility.torque_residual_limit_nm")
                continue
            delta = theta - q
            rate = 0.0
            if self._damped:
                prev = self._prev[j]
                gap = sample.cycle - self._prev_cycle[j]
                self._prev[j], self._prev_cycle[j] = delta, sample.cycle
                if prev is None or gap < 1:
                    continue  # no rate yet: the damping term is unknown
                rate = (delta - prev) / (self.period_s * (gap + sample.ticks_skipped))
            r = tau - self._k[j] * delta - self._d[j] * rate
            a = abs(r)
            if a > self.worst_nm[j]:
                self.worst_nm[j] = a
            if a <= limit:
                self.beyond[j] = 0
                continue
            self.beyond[j] += 1
            if self.beyond[j] >= self.config.cycles:
                n = self.node_ids[j]
                raise NodeFaultError(
                    n, None,
                    f"node {n}: {self._names[j]}: torque sensor and encoders disagree (a torque sensor offset "
                    f"or an encoder fault): measured {tau:+.2f} N m, the spring K (theta - q) "
                    f"{self._k[j] * delta:+.2f} N m, residual {r:+.2f} N m beyond {limit:g} N m in "
                    f"{self.beyond[j]} consecutive cycles (plausibility.torque_residual_limit_nm; at cycle "
                    f"{sample.cycle})")


def torque_plausibility(cfg: HilConfig) -> TorquePlausibility | None:
    """The config's torque-sensor check (``plausibility`` section), None when it is off."""
    p = cfg.plausibility
    if not p.torque_residual_limit_nm:
        return None
    joints = cfg.robot.joints
    damping = tuple(float(j.damping_nm_s_per_rad) for j in joints)
    return TorquePlausibility(tuple(float(j.stiffness_nm_per_rad) for j in joints), p.torque_residual_limit_nm,
                              p.torque_residual_cycles, damping if any(damping) else (),
                              tuple(j.name for j in joints))


def deflection_limit_mrad(deflection_limit_rad: float) -> int:
    """0x2041 (whole mrad) for a limit in rad: the nearest, at least 1 for a non-zero limit; 0: off."""
    if deflection_limit_rad <= 0:
        return 0
    return max(1, round(deflection_limit_rad * 1e3))


def write_encoder_limits(sdo: SdoClient, link_speed_limit_rad_per_s: int, deflection_limit_rad: float) -> None:
    """Write the drive's link-encoder plausibility limits, 0x2040 (rad/s) and 0x2041 (mrad), at
    bring-up, when either is on. Both off: nothing is written (a drive that is not the hilbridge
    drive has no such objects; the hilbridge drive has both at 0 after power-on and NMT reset
    node, which ``hilbridge run`` sends before each law).

    Raises:
        SdoAbortError: the drive refused a limit, or lacks the object.
    """
    speed, mrad = int(link_speed_limit_rad_per_s), deflection_limit_mrad(deflection_limit_rad)
    if speed or mrad:
        sdo.write(OD_LINK_SPEED_LIMIT, 0, speed)
        sdo.write(OD_DEFLECTION_LIMIT, 0, mrad)


__all__ = ["TorqueMonitor", "TorquePlausibility", "deflection_limit_mrad", "torque_plausibility", "torque_residual",
           "write_encoder_limits"]
