"""Typed, frozen configuration of a hilbridge experiment, loaded from YAML and validated on load.

Units are part of every key name (``period_s``, ``stiffness_nm_per_rad``). Frames: every joint
frame is placed in its parent's joint frame by ``origin_xyz_m``/``origin_rpy_rad``; link masses,
centres of mass and inertias are given in the link's own joint frame; the load in the flange frame.
Angles are link side (after the gear); motor quantities are reflected to the link side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

from hilbridge.configio import build, read_yaml
from hilbridge.errors import ConfigError, ProtocolError
from hilbridge.protocol import busload, pdo, profile
from hilbridge.protocol.pdo import NodePdos
from hilbridge.protocol.profile import DriveBinding
from hilbridge.resources import package_path

Vec3 = tuple[float, float, float]

CONFIG_DIR: Path = package_path("hilbridge.configs")
"""The bundled configs: the checkout's top-level ``configs/`` folder, shipped as the package
``hilbridge.configs`` (see ``[tool.setuptools.package-dir]`` in pyproject.toml)."""
DEFAULT_CONFIG: Path = CONFIG_DIR / "lwr2.yaml"

DYNAMIC_PARAMETER_NAMES = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")
"""Pinocchio's order of the 10 inertial parameters of a body, about the joint frame origin."""


def _positive(name: str, value: float) -> None:
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be > 0 (and finite), got {value}")


def _nonnegative(name: str, value: float) -> None:
    if not (value >= 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be >= 0 (and finite), got {value}")


@dataclass(frozen=True)
class LinkConfig:
    """A rigid link carried by a revolute joint."""

    name: str
    joint_axis: Vec3
    origin_xyz_m: Vec3
    mass_kg: float
    com_m: Vec3
    inertia_kg_m2: tuple[float, float, float, float, float, float]
    """(ixx, iyy, izz, ixy, ixz, iyz) about the centre of mass, in the joint frame."""
    origin_rpy_rad: Vec3 = (0.0, 0.0, 0.0)

    def _validate(self) -> None:
        _positive("mass_kg", self.mass_kg)
        if math.hypot(*self.joint_axis) < 1e-9:
            raise ValueError("joint_axis must be a non-zero vector")


@dataclass(frozen=True)
class JointConfig:
    """Elastic joint with its drive (link side quantities)."""

    name: str
    stiffness_nm_per_rad: float
    motor_inertia_kg_m2: float
    gear_ratio: float
    torque_limit_nm: float
    position_limit_rad: tuple[float, float]
    velocity_limit_rad_per_s: float
    damping_nm_s_per_rad: float = 0.0
    motor_friction_nm_s_per_rad: float = 0.0
    """Viscous motor friction B (link side): J w_dot = tau_m - tau - B w - F_c tanh(w / w_s)."""
    motor_coulomb_friction_nm: float = 0.0
    """Coulomb motor friction F_c (link side), smoothed over ``physics.coulomb_smoothing_rad_per_s``;
    the plant has it, the controller's model does not (firmware_sim.physics.plant)."""

    def _validate(self) -> None:
        _positive("stiffness_nm_per_rad", self.stiffness_nm_per_rad)
        _positive("motor_inertia_kg_m2", self.motor_inertia_kg_m2)
        _positive("gear_ratio", self.gear_ratio)
        _positive("torque_limit_nm", self.torque_limit_nm)
        _positive("velocity_limit_rad_per_s", self.velocity_limit_rad_per_s)
        _nonnegative("damping_nm_s_per_rad", self.damping_nm_s_per_rad)
        _nonnegative("motor_friction_nm_s_per_rad", self.motor_friction_nm_s_per_rad)
        _nonnegative("motor_coulomb_friction_nm", self.motor_coulomb_friction_nm)
        lo, hi = self.position_limit_rad
        if not lo < hi:
            raise ValueError(f"position_limit_rad must be [lower, upper] with lower < upper, got {[lo, hi]}")


@dataclass(frozen=True)
class RobotConfig:
    name: str
    gravity_m_per_s2: Vec3
    joints: tuple[JointConfig, ...]
    flange_xyz_m: Vec3
    links: tuple[LinkConfig, ...] = ()
    urdf: str | None = None
    """Optional URDF (path relative to the config file) giving the kinematic and inertial tree."""

    def _validate(self) -> None:
        if not self.joints:
            raise ValueError("joints must list at least one joint")
        if self.urdf is None and len(self.links) != len(self.joints):
            raise ValueError(f"links must have one entry per joint ({len(self.joints)}), got {len(self.links)}")
        if self.urdf is not None and self.links:
            raise ValueError("links must be empty when urdf is given (the URDF is the link description)")


@dataclass(frozen=True)
class LoadConfig:
    """The payload at the flange; the plant uses these true values, the controller does not."""

    mass_kg: float
    com_m: Vec3
    inertia_kg_m2: tuple[float, float, float, float, float, float]
    unknown_parameters: tuple[str, ...] = ("m", "mc_x", "mc_y", "I_zz")

    def _validate(self) -> None:
        _nonnegative("mass_kg", self.mass_kg)
        for name in self.unknown_parameters:
            if name not in DYNAMIC_PARAMETER_NAMES:
                raise ValueError(f"unknown_parameters has {name!r}; choose from {list(DYNAMIC_PARAMETER_NAMES)}")


@dataclass(frozen=True)
class SensorsConfig:
    """Drive sensors. Noise is Gaussian white per sample; ``seed`` makes runs reproducible."""

    link_encoder_resolution_rad: float
    motor_encoder_resolution_rad: float
    torque_resolution_nm: float
    link_encoder_noise_rad: float = 0.0
    motor_encoder_noise_rad: float = 0.0
    torque_noise_nm: float = 0.0
    link_encoder_offset_rad: float = 0.0
    motor_encoder_offset_rad: float = 0.0
    torque_offset_nm: float = 0.0
    torque_rate_filter_hz: float = 200.0
    """Cut-off of the drive's first-order low-pass on the differentiated torque signal."""
    seed: int = 1
    motor_torque_constant_nm_per_a: float = 17.6
    """Motor torque per ampere at the link side (gear included): the current sensor reads
    i = tau_m / k_t (0x6078). Assumed: 0x6076 rated torque 176 N m at 0x6075 rated current 10 A."""
    motor_current_noise_a: float = 0.0

    def _validate(self) -> None:
        for name in ("link_encoder_resolution_rad", "motor_encoder_resolution_rad", "torque_resolution_nm",
                     "link_encoder_noise_rad", "motor_encoder_noise_rad", "torque_noise_nm", "motor_current_noise_a"):
            _nonnegative(name, getattr(self, name))
        _positive("motor_torque_constant_nm_per_a", self.motor_torque_constant_nm_per_a)
        _positive("torque_rate_filter_hz", self.torque_rate_filter_hz)


PhysicsEngine = Literal["pinocchio", "mujoco"]
#: the emulator's physics engines (firmware_sim.physics); both integrate the same model the same way
PHYSICS_ENGINES: tuple[str, ...] = get_args(PhysicsEngine)


@dataclass(frozen=True)
class DisturbanceConfig:
    """A motor-side torque disturbance of the plant, per joint (link side, N m; empty: none):
    d_j(t) = bias_nm[j] + amplitude_nm[j] sin(2 pi frequency_hz[j] t), added to the motor torque
    and held over each control period like the command. The controller does not know it."""

    bias_nm: tuple[float, ...] = ()
    amplitude_nm: tuple[float, ...] = ()
    frequency_hz: tuple[float, ...] = ()

    def _validate(self) -> None:
        for v in self.frequency_hz:
            _nonnegative("frequency_hz", v)
        for name in ("bias_nm", "amplitude_nm"):
            for v in getattr(self, name):
                if not math.isfinite(v):
                    raise ValueError(f"{name} must be finite, got {v}")


@dataclass(frozen=True)
class PhysicsConfig:
    """The emulator's plant: Spong's flexible-joint model integrated by classical RK4 under a
    zero-order hold of the motor torque, by either engine (``firmware_sim.physics``):
    ``pinocchio`` (pinocchio's ABA for the links, the RK4 stages in numpy) or ``mujoco`` (the same
    model built with MuJoCo's model-editing API: a rotor joint with the motor inertia as armature
    and a fixed tendon with stiffness per joint, MuJoCo's own RK4). The two agree to rounding."""

    engine: PhysicsEngine = "pinocchio"
    substeps: int = 2
    """RK4 sub-steps per control period, both engines (see firmware_sim.physics.plant for the choice)."""
    coulomb_smoothing_rad_per_s: float = 0.01
    """w_s of the Coulomb friction F_c tanh(w / w_s) (link-side motor velocity); see
    firmware_sim.physics.plant for why smoothed and the bound it must respect."""
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)

    def _validate(self) -> None:
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        _positive("coulomb_smoothing_rad_per_s", self.coulomb_smoothing_rad_per_s)


@dataclass(frozen=True)
class ControlConfig:
    """Gains of the paper (section 6) and the controller-side estimator."""

    period_s: float
    kp: tuple[float, ...]
    eps_kd_s: tuple[float, ...]
    lambda_per_s: tuple[float, ...]
    ka_published: tuple[float, ...]
    dead_zone_c0_rad2_per_s2: float
    ka_reading: Literal["per_sample", "continuous_si"] = "per_sample"
    """How the published K_a is read (the paper states no units; docs/science.md): ``per_sample``
    p_hat[k+1] = p_hat[k] - K_a Y_m2^T s[k] (the update as implemented per sample, K_a / T in
    continuous time); ``continuous_si`` the continuous law (27) in SI units, p_hat_dot = -K_a Y_m2^T s."""
    ka_scale: float = 1.0
    """A multiplier on the read K_a (sensitivity studies; 1.0 = the reading itself)."""
    baseline_ks: Literal["rigid", "paper"] = "rigid"
    """K_s of the baseline (16): ``rigid`` (M_known + J) Lambda, the rigid model's own; ``paper``
    (M_known + (I + K_p)^-1 J) Lambda, the gain of the paper's laws (the equal-gain comparison)."""
    velocity_filter_hz: float = 200.0

    def _validate(self) -> None:
        _positive("period_s", self.period_s)
        _positive("ka_scale", self.ka_scale)
        _nonnegative("dead_zone_c0_rad2_per_s2", self.dead_zone_c0_rad2_per_s2)
        _positive("velocity_filter_hz", self.velocity_filter_hz)
        for name in ("kp", "eps_kd_s", "lambda_per_s", "ka_published"):
            for v in getattr(self, name):
                _nonnegative(name, v)


@dataclass(frozen=True)
class TrajectoryConfig:
    """Per joint a sum of three sinusoids, exactly periodic with period ``period_s``."""

    period_s: float = 10.0
    harmonics_max: int = 5
    """Frequencies are k / period_s with k drawn from 1..harmonics_max."""
    amplitude_rad: tuple[float, ...] = (0.5, 0.6)
    """Bound on the peak deviation per joint (the draw is scaled down to respect all limits)."""
    center_rad: tuple[float, ...] = (0.6, 0.8)
    seed: int = 7
    candidates: int = 1
    """Seeded draws to choose from: 1, the first draw scaled into the limits; more, the draw whose
    excitation (the smallest eigenvalue of the integral of Y_m2^T Y_m2 over a period) is largest,
    each scaled to the largest amplitude within the limits (hilbridge.trajectory)."""
    excitation_weights: tuple[float, ...] = ()
    """Weights G of the unknown parameters in that criterion, lambda_min(G^1/2 W G^1/2) (empty: 1
    each). The adaptation gain K_a makes the averaged law (27) converge at the eigenvalues of K_a W,
    so a config gives its K_a here (lwr2.yaml: a YAML alias of control.ka_published; scale-free)."""

    def _validate(self) -> None:
        _positive("period_s", self.period_s)
        if self.candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {self.candidates}")
        for v in self.excitation_weights:
            _positive("excitation_weights", v)
        if self.harmonics_max < 3:
            raise ValueError(f"harmonics_max must be >= 3 (three distinct sinusoids), got {self.harmonics_max}")


@dataclass(frozen=True)
class ExperimentConfig:
    periods: int = 4
    laws: tuple[str, ...] = ("baseline", "nonadaptive", "adaptive")
    comparison_viscous_friction_nm_s_per_rad: float = 20.0
    """Viscous motor friction B of the comparisons' "friction on" runs, every joint (link side)."""
    comparison_coulomb_friction_nm: float = 5.0
    """Coulomb motor friction F_c of the comparisons' "friction on" runs, every joint (link side)."""
    rms_claim: Literal["per_joint", "arm"] = "per_joint"
    """How "adaptation improves tracking" is judged: ``per_joint``, the last-period RMS(s) ratio of
    every joint (the paper's two joints, both loaded by the load); ``arm``, the ratio of the RMS of
    ||s|| over all joints (a 7-DOF arm, whose wrist joints the load barely loads: docs/science.md)."""

    def _validate(self) -> None:
        if self.periods < 1:
            raise ValueError(f"periods must be >= 1, got {self.periods}")
        _nonnegative("comparison_viscous_friction_nm_s_per_rad", self.comparison_viscous_friction_nm_s_per_rad)
        _nonnegative("comparison_coulomb_friction_nm", self.comparison_coulomb_friction_nm)
        for law in self.laws:
            if law not in ("baseline", "nonadaptive", "adaptive"):
                raise ValueError(f"laws has {law!r}; choose from baseline, nonadaptive, adaptive")


@dataclass(frozen=True)
class DriveConfig:
    """The drive type of one node where it differs from ``bus.drive_profile``."""

    node_id: int
    """The node (one of ``bus.node_ids``)."""
    profile: str = "ours"
    """A shipped drive profile (``ours``, ``generic_cia402``) or the path of a profile file (YAML,
    relative to the config file): which object of the drive's EDS carries each signal, and its
    scale (docs/drives.md)."""
    eds: str = ""
    """The drive's EDS (relative to the config file); empty: the profile's own EDS."""


@dataclass(frozen=True)
class NodePdoConfig:
    """The TPDOs of one node where it differs from ``bus.pdo.tpdos``."""

    node_id: int
    tpdos: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class PdoLayoutConfig:
    """Which cyclic signals each drive sends, in which TPDO (names of the signal table,
    ``hilbridge.protocol.signal_table``; e.g. ``motor_current_a`` is optional).

    Empty ``tpdos``: the table's default layout (TPDO1 link position, motor position, joint torque;
    TPDO2 torque rate, statusword). The layout is checked on load: known names, at most 4 TPDOs of
    at most 64 bits, every signal the controller needs carried once, and the worst-case bus load
    within ``load_limit_percent`` of the configured bit rate at the control rate (not checked on
    interfaces without a bit rate: virtual, udp_multicast).
    """

    tpdos: tuple[tuple[str, ...], ...] = ()
    nodes: tuple[NodePdoConfig, ...] = ()
    shared_rpdo: bool = True
    """Pairs of joints share one 8-byte RPDO by dummy mapping (CiA 301); false: one RPDO per joint."""
    load_limit_percent: float = 70.0

    def _validate(self) -> None:
        _positive("load_limit_percent", self.load_limit_percent)
        if self.load_limit_percent > 100:
            raise ValueError(f"load_limit_percent must be <= 100, got {self.load_limit_percent}")


#: python-can interfaces that have no bit rate (the bus-load budget does not apply to them)
UNTIMED_INTERFACES = ("virtual", "udp_multicast")


@dataclass(frozen=True)
class BusConfig:
    """Where the drives are: any python-can interface. ``virtual`` runs everything in-process."""

    interface: str = "virtual"
    channel: str = "hilbridge"
    bitrate_bit_per_s: int = 1_000_000
    node_ids: tuple[int, ...] = ()
    """One CANopen node id per joint; empty = 1..n."""
    clock: Literal["lockstep", "realtime"] = "lockstep"
    vendor_id: int | None = None
    """Expected 0x1018:01 of every drive; None: the value in the hilbridge joint drive's EDS."""
    product_code: int | None = None
    """Expected 0x1018:02 of every drive; None: the value in the EDS."""
    master_node_id: int = 127
    tpdo_deadline_s: float = 0.5
    """Lockstep: how long after SYNC the master waits for the TPDOs before counting them missing.
    Generous on purpose: in lockstep nothing is late by design, a miss means a lost frame or a
    stalled peer (a loaded CI machine under User-Mode Linux can pause a process for tens of ms)."""
    realtime_deadline_s: float | None = None
    """Realtime: how long after SYNC the master waits for the TPDOs (s); None: 0.8 of the period.
    The RPDOs computed from them are sent before the next SYNC (in order, so the drives have them
    at that SYNC): the deadline plus the control step and the send must fit the period, or the
    next SYNC is late."""
    max_consecutive_misses: int = 3
    """The miss policy in cycles. A cycle in which a joint's TPDOs did not all arrive (by
    ``tpdo_deadline_s`` in lockstep, ``realtime_deadline_s`` in realtime) is stale: the
    sample is never fed to the controller nor reused (its signals are NaN), the previous command
    is held (sent again; the drives also keep the last RPDO), the velocity and torque-rate
    estimators difference across the gap at the next sample, and the miss is counted; in realtime a
    sample whose SYNC left over half a period after its tick is set aside and counted the same
    way. Lockstep: a joint that misses this many cycles in a row stops the run.
    Realtime: it stops the run only once ``max_stale_s`` has passed as well (see there). Stopping
    is the safe state: the master sends quick stop by RPDO and SDO, disables the drives and puts
    them pre-operational, and says why."""
    max_stale_s: float = 0.05
    """The miss policy in time (realtime only, s): a joint may go this long without a fresh
    sample (wall time from the SYNC of its last fresh sample to the present SYNC) while the last
    command is held; past it (and ``max_consecutive_misses`` cycles) the run stops and the drives
    are put in the safe state. 50 ms is 50 cycles at 1 kHz: a host hiccup of a few ms (the floor
    of a shared machine is 3-7 ms at worst in 20 s) costs a few held commands, not the run; a
    drive or a bus that is gone stops the run within 50 ms. Ticks missed entirely by the master
    (a stall of a whole period) are skipped, not sent late in a burst, and counted."""
    spin_s: float = 0.0002
    """Realtime: the master sleeps (receiving) until this long before each tick, then spins on the
    clock to it (s); a sleep alone wakes 50-100 us late on a shared machine. 0: sleep only."""
    heartbeat_period_s: float = 0.1
    """Period of the master's heartbeat (0x700 + master node id), s."""
    heartbeat_timeout_s: float = 1.0
    """The drives' heartbeat consumer time for the master (0x1016), s: a drive that hears no
    master heartbeat this long reacts as 0x6007 says (quick stop). 1 s because whole-process
    stalls of 0.2-0.25 s were measured on shared machines (a consumer time of 0.4 s stopped runs
    there with HEARTBEAT_LOST); a real cell may want it shorter. Must exceed the period."""
    sdo_timeout_s: float = 0.5
    """How long the master waits for a drive's answer to an SDO request during bring-up (s): a
    real drive answers in a few ms, some take tens (they serve SDO beside their cyclic work)."""
    shutdown_sdo_timeout_s: float = 0.1
    """The same during the shutdown (s): short, so that a dead drive costs little before the
    others are made safe (each of its three safe-state writes waits this long); a drive slower
    than this keeps its master heartbeat consumer armed and faults on it after the run."""
    pdo: PdoLayoutConfig = field(default_factory=PdoLayoutConfig)
    drive_profile: str = "ours"
    """The drive profile of every node not in ``drives``: a shipped one (``ours``, the hilbridge
    joint; ``generic_cia402``, standard CiA 402 objects, no torque sensor) or the path of a
    profile file (relative to the config file). Checked against the EDS on load."""
    drive_eds: str = ""
    """The EDS of every node not in ``drives`` (relative to the config file); empty: the
    profile's own EDS."""
    drives: tuple[DriveConfig, ...] = ()
    """Per node, a drive profile and EDS other than ``drive_profile`` / ``drive_eds``."""

    def _validate(self) -> None:
        for nid in self.node_ids:
            if not 1 <= nid <= 127:
                raise ValueError(f"node_ids must be in 1..127, got {nid}")
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"node_ids must be distinct, got {list(self.node_ids)}")
        _positive("bitrate_bit_per_s", self.bitrate_bit_per_s)
        if self.max_consecutive_misses < 1:
            raise ValueError(f"max_consecutive_misses must be >= 1, got {self.max_consecutive_misses}")
        _nonnegative("max_stale_s", self.max_stale_s)
        if self.realtime_deadline_s is not None:
            _positive("realtime_deadline_s", self.realtime_deadline_s)
        _nonnegative("spin_s", self.spin_s)
        _positive("sdo_timeout_s", self.sdo_timeout_s)
        _positive("shutdown_sdo_timeout_s", self.shutdown_sdo_timeout_s)
        _positive("heartbeat_period_s", self.heartbeat_period_s)
        if not self.heartbeat_timeout_s > self.heartbeat_period_s:
            raise ValueError(f"heartbeat_timeout_s must exceed heartbeat_period_s ({self.heartbeat_period_s} s), "
                             f"got {self.heartbeat_timeout_s}")


@dataclass(frozen=True)
class PlausibilityConfig:
    """Plausibility checks of the drives' sensors, all off by default (their bounds depend on
    the robot and its sensors; ``docs/robustness.md`` gives the residuals measured with the
    bundled configs). See ``hilbridge/master/plausibility.py``."""

    link_speed_limit_rad_per_s: int = 0
    """The drives' own link-encoder check, written to 0x2040 at bring-up: a link position that
    moves faster than this between two SYNCs is a fault (EMCY 0x7305); 0: off."""
    deflection_limit_rad: float = 0.0
    """The drives' own link-encoder check, written to 0x2041 at bring-up (which holds whole mrad:
    rounded to the nearest, at least 1): a joint deflection |motor - link position| beyond this is
    a fault (EMCY 0x7305); 0: off."""
    torque_residual_limit_nm: float = 0.0
    """The master's joint-torque check: |measured torque - K (theta - q) - D (deflection rate)|
    beyond this in ``torque_residual_cycles`` consecutive cycles stops the run naming the joint
    (the drives are left safe); 0: off. Set it above the residual's own peak from the sensors'
    resolution and noise: 0.964 N m with lwr2.yaml ('python -m hilbridge.conformance.robustness
    --residuals out/demo/signals.npz' after tools/demo)."""
    torque_residual_cycles: int = 3
    """Consecutive cycles beyond ``torque_residual_limit_nm`` that stop the run."""

    def _validate(self) -> None:
        if not 0 <= self.link_speed_limit_rad_per_s <= 0xFFFFFFFF:
            raise ValueError(f"link_speed_limit_rad_per_s must be in 0..4294967295 (0x2040, UNSIGNED32), "
                             f"got {self.link_speed_limit_rad_per_s}")
        if not 0 <= self.deflection_limit_rad <= 4e6:
            raise ValueError(f"deflection_limit_rad must be in 0..4e6 (0x2041, UNSIGNED32 mrad), "
                             f"got {self.deflection_limit_rad}")
        _nonnegative("torque_residual_limit_nm", self.torque_residual_limit_nm)
        if self.torque_residual_cycles < 1:
            raise ValueError(f"torque_residual_cycles must be >= 1, got {self.torque_residual_cycles}")


@dataclass(frozen=True)
class HilConfig:
    robot: RobotConfig
    load: LoadConfig
    sensors: SensorsConfig
    control: ControlConfig
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    source_path: str = field(default="", metadata={"internal": True})
    """The file this was loaded from (set by the loader, not a key of the file; resolves relative
    paths such as the URDF)."""

    @property
    def n_joints(self) -> int:
        return len(self.robot.joints)

    @property
    def node_ids(self) -> tuple[int, ...]:
        return self.bus.node_ids or tuple(range(1, self.n_joints + 1))

    def _validate(self) -> None:
        n = len(self.robot.joints)
        per_joint = {
            "control.kp": self.control.kp,
            "control.eps_kd_s": self.control.eps_kd_s,
            "control.lambda_per_s": self.control.lambda_per_s,
            "trajectory.amplitude_rad": self.trajectory.amplitude_rad,
            "trajectory.center_rad": self.trajectory.center_rad,
        }
        d = self.physics.disturbance
        per_joint.update({f"physics.disturbance.{k}": v for k, v in
                          (("bias_nm", d.bias_nm), ("amplitude_nm", d.amplitude_nm), ("frequency_hz", d.frequency_hz))
                          if v})  # empty: no disturbance on any joint
        for key, seq in per_joint.items():
            if len(seq) != n:
                raise ConfigError(f"must have one value per joint ({n}), got {len(seq)}", path=self.source_path, key=key)
        if len(self.control.ka_published) != len(self.load.unknown_parameters):
            raise ConfigError(
                f"must have one value per unknown load parameter {list(self.load.unknown_parameters)}, "
                f"got {len(self.control.ka_published)}",
                path=self.source_path, key="control.ka_published")
        w = self.trajectory.excitation_weights
        if w and len(w) != len(self.load.unknown_parameters):
            raise ConfigError(f"must have one value per unknown load parameter {list(self.load.unknown_parameters)}, "
                              f"got {len(w)}", path=self.source_path, key="trajectory.excitation_weights")
        if self.bus.node_ids and len(self.bus.node_ids) != n:
            raise ConfigError(f"must have one node id per joint ({n}), got {len(self.bus.node_ids)}",
                              path=self.source_path, key="bus.node_ids")
        self._validate_pdo_layout()

    def pdo_layout(self) -> dict[int, NodePdos]:
        """The PDO layout this config configures, per node id (validated on load)."""
        p = self.bus.pdo
        per_node: dict[int, tuple[tuple[str, ...], ...]] = {}
        if p.tpdos:
            per_node = {nid: p.tpdos for nid in self.node_ids}
        for node in p.nodes:
            per_node[node.node_id] = node.tpdos
        return pdo.layout(self.node_ids, per_node, shared_rpdo=p.shared_rpdo, bindings=self.drive_bindings())

    def drive_bindings(self) -> dict[int, DriveBinding]:
        """Per node id, its drive profile checked against its EDS (validated on load)."""
        base = str(Path(self.source_path).resolve().parent) if self.source_path else ""
        per_node = {d.node_id: (d.profile, d.eds) for d in self.bus.drives}
        out = {}
        for n in self.node_ids:
            name, eds = per_node.get(n, (self.bus.drive_profile, self.bus.drive_eds))
            eds_path = str(Path(base) / eds) if eds and base and not Path(eds).is_absolute() else eds
            try:
                out[n] = profile.binding(name, n, eds_path, base)
            except ProtocolError as err:
                err.node_id = n  # type: ignore[attr-defined]  # which bus.drives entry (the check on load)
                raise
        return out

    def torque_sensors(self) -> tuple[bool, ...]:
        """Per joint, whether its drive measures the joint torque (else the controller estimates it)."""
        b = self.drive_bindings()
        return tuple(b[n].profile.torque_sensor for n in self.node_ids)

    def _validate_pdo_layout(self) -> None:
        p = self.bus.pdo
        seen: set[int] = set()
        for k, d in enumerate(self.bus.drives):
            if d.node_id not in self.node_ids:
                raise ConfigError(f"node {d.node_id} is not one of the joints' nodes {list(self.node_ids)}",
                                  path=self.source_path, key=f"bus.drives[{k}].node_id")
            if d.node_id in seen:
                raise ConfigError(f"node {d.node_id} given twice", path=self.source_path, key=f"bus.drives[{k}].node_id")
            seen.add(d.node_id)
        try:
            self.drive_bindings()
        except ProtocolError as err:
            bad = next((k for k, d in enumerate(self.bus.drives) if getattr(err, "node_id", None) == d.node_id), None)
            raise ConfigError(str(err), path=self.source_path,
                              key=f"bus.drives[{bad}]" if bad is not None else "bus.drive_profile") from err
        for k, node in enumerate(p.nodes):
            if node.node_id not in self.node_ids:
                raise ConfigError(f"node {node.node_id} is not one of the joints' nodes {list(self.node_ids)}",
                                  path=self.source_path, key=f"bus.pdo.nodes[{k}].node_id")
        try:
            nodes = self.pdo_layout()
        except ProtocolError as err:
            raise ConfigError(str(err), path=self.source_path, key="bus.pdo") from err

    def check_bus_load(self) -> None:
        """ConfigError if the PDO layout does not fit ``bus.pdo.load_limit_percent`` of the
        configured bus at the control rate (interfaces without a bit rate are not checked)."""
        p = self.bus.pdo
        if self.bus.interface in UNTIMED_INTERFACES:
            return
        rate_hz = 1.0 / self.control.period_s
        b = busload.budget_for_layout(self.pdo_layout(), rate_hz, self.bus.bitrate_bit_per_s)
        if not b.fits(p.load_limit_percent / 100):
            raise ConfigError(
                f"the PDO layout needs {100 * b.load:.1f} % of the {self.bus.bitrate_bit_per_s} bit/s bus at "
                f"{rate_hz:g} Hz (worst case), over the limit of {p.load_limit_percent:g} %; "
                f"'hilbridge busload --config FILE' says what would fit", path=self.source_path, key="bus.pdo")


def load_config(path: str | Path | None = None, *, check_bus_load: bool = True, **overrides: object) -> HilConfig:
    """Load and validate a config file (default: the bundled ``configs/lwr2.yaml``).

    A bare file name that is not in the current folder (``lwr7.yaml``) names a bundled config.
    ``overrides`` replace top-level sections after loading (used by tests and the CLI).
    ``check_bus_load=False`` skips the bus-load check of the PDO layout (``hilbridge busload``
    reports on a layout that does not fit instead of refusing to load it).
    Raises ConfigError naming the file and the key.
    """
    p = Path(path) if path is not None else DEFAULT_CONFIG
    if p.parent == Path() and not p.exists() and (CONFIG_DIR / p).is_file():
        p = CONFIG_DIR / p
    data = read_yaml(p)
    data = {**data, "source_path": str(p)}
    cfg = build(HilConfig, data, path=str(p))
    if overrides:
        import dataclasses

        cfg = dataclasses.replace(cfg, **overrides)
    if check_bus_load:
        cfg.check_bus_load()
    return cfg


def resolve_path(cfg: HilConfig, relative: str, *, key: str = "robot.urdf") -> Path:
    """A path in a config: an absolute one as it is; a relative one against the config file's
    folder, then the bundled configs' folder (so a copy of ``lwr7.yaml`` elsewhere still finds
    ``lwr7.urdf``).

    Raises:
        ConfigError: a relative path found in neither folder (both named).
    """
    p = Path(relative).expanduser()
    if p.is_absolute():
        return p
    bases = {Path(cfg.source_path).resolve().parent: "the config file's folder"} if cfg.source_path else {}
    bases.setdefault(CONFIG_DIR.resolve(), "the bundled configs")
    for base in bases:
        if (base / p).exists():
            return (base / p).resolve()
    where = " nor in ".join(f"{base}/ ({what})" for base, what in bases.items())
    raise ConfigError(f"{relative!r} is not in {where}; give a path relative to the config file, or an absolute one",
                      path=cfg.source_path or None, key=key)
