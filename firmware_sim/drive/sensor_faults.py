"""Drive sensor faults: injected into one joint's samples, and the drive's own plausibility
check of its link encoder.

Injection (tests, fault campaigns; a real drive would not be told): ``SensorFaults`` on a node
(``node.sensor_faults``) changes what the drive senses from the next SYNC on: the link encoder
stuck at its last value, the link encoder jumped by an offset (an encoder that slipped: the
offset stays), the joint torque sensor offset by a constant.

Detection (the drive's firmware, from the samples alone, CiA 402 error code 0x7305 'incremental
sensor 1 fault'), opt-in, both off by default (the limits depend on the robot, which the drive
does not know, and a diverging control law must stay observable as such): the link position
moving between two SYNCs faster than 0x2040 link speed limit (rad/s, over the time between the
SYNCs, at least one period), or the joint deflection |motor position - link position| beyond
0x2041 (mrad). A stuck link
encoder is seen by the deflection check once the motor has moved on, a jump by the speed check
at the next SYNC. A torque sensor offset is not detectable from the drive's own samples (it
needs a model of the joint: from them it looks like a load); the master detects it against the
spring K (theta - q) it knows (``hilbridge.master.plausibility``). The master writes both limits
at bring-up from the config's ``plausibility`` section.
"""

from __future__ import annotations

from dataclasses import dataclass

from .sample import JointSample


@dataclass(slots=True)
class SensorFaults:
    """What is wrong with one joint's sensors (all off by default)."""

    stuck_link: bool = False
    link_offset_rad: float = 0.0
    torque_offset_nm: float = 0.0
    _held_link_rad: float | None = None

    @property
    def active(self) -> bool:
        return self.stuck_link or self.link_offset_rad != 0.0 or self.torque_offset_nm != 0.0

    def stick_link(self) -> None:
        """The link encoder sticks at the value of the next sample."""
        self.stuck_link, self._held_link_rad = True, None

    def jump_link(self, offset_rad: float) -> None:
        """The link encoder jumps by ``offset_rad`` and stays off by it."""
        self.link_offset_rad += offset_rad

    def offset_torque(self, offset_nm: float) -> None:
        self.torque_offset_nm = offset_nm

    def clear(self) -> None:
        self.stuck_link, self.link_offset_rad, self.torque_offset_nm, self._held_link_rad = False, 0.0, 0.0, None

    def apply(self, sample: JointSample) -> dict[str, float]:
        """The sample as the faulty sensors report it."""
        out = dict(sample)
        q = out.get("link_position_rad")
        if q is not None:
            if self.stuck_link:
                if self._held_link_rad is None:
                    self._held_link_rad = q + self.link_offset_rad
                out["link_position_rad"] = self._held_link_rad
            else:
                out["link_position_rad"] = q + self.link_offset_rad
        if self.torque_offset_nm and "joint_torque_nm" in out:
            out["joint_torque_nm"] += self.torque_offset_nm
        return out


def implausible(previous_link_rad: float | None, sample: JointSample, *, period_s: float,
                speed_limit_rad_per_s: float, deflection_limit_rad: float) -> str | None:
    """Why the sample is implausible for the drive (None if it is not): the link moved faster
    than the speed limit since the previous SYNC, or the joint deflection exceeds its limit."""
    q = sample.get("link_position_rad")
    if q is None:
        return None
    if speed_limit_rad_per_s and previous_link_rad is not None and period_s > 0:
        speed = abs(q - previous_link_rad) / period_s
        if speed > speed_limit_rad_per_s:
            return f"link encoder: {speed:.1f} rad/s between two SYNCs, limit {speed_limit_rad_per_s:g} rad/s (0x2040)"
    theta = sample.get("motor_position_rad")
    if deflection_limit_rad and theta is not None and abs(theta - q) > deflection_limit_rad:
        return (f"link encoder: deflection {abs(theta - q) * 1e3:.1f} mrad, limit {deflection_limit_rad * 1e3:g} mrad "
                f"(0x2041)")
    return None
