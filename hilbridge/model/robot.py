"""Robot description (YAML or URDF) -> pinocchio models of the arm with and without its load.

Two models of the same arm are built: ``known`` (the robot alone, what the controller knows from
CAD) and ``true`` (the robot with the load as a separate body on the last link, what the plant
simulates). Their kinematics are identical, so one regressor serves both; the load's inertial
parameters, expressed in the last joint's frame about its origin, are the "unknown" ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from hilbridge.config import DYNAMIC_PARAMETER_NAMES, HilConfig, LinkConfig, LoadConfig, resolve_path
from hilbridge.errors import ConfigError


@dataclass(frozen=True)
class RobotModel:
    """Both pinocchio models plus the drive parameters, all per joint in joint order.

    Attributes:
        known: pinocchio model of the arm without the load (the controller's model).
        true: the arm with the load appended to the last joint (the plant's model).
        stiffness_nm_per_rad, motor_inertia_kg_m2, damping_nm_s_per_rad, motor_friction_nm_s_per_rad,
        torque_limit_nm, velocity_limit_rad_per_s: arrays of length n (link side).
        position_limit_rad: array (n, 2) of [lower, upper].
        load_parameters: the load's 10 inertial parameters in the last joint frame (pinocchio order).
        unknown_index: indices (into the 10) of the parameters the controller treats as unknown.
        unknown_names: their names.
    """

    known: pin.Model
    true: pin.Model
    joint_names: tuple[str, ...]
    stiffness_nm_per_rad: np.ndarray
    motor_inertia_kg_m2: np.ndarray
    damping_nm_s_per_rad: np.ndarray
    motor_friction_nm_s_per_rad: np.ndarray
    torque_limit_nm: np.ndarray
    velocity_limit_rad_per_s: np.ndarray
    position_limit_rad: np.ndarray
    load_parameters: np.ndarray
    unknown_index: tuple[int, ...]
    unknown_names: tuple[str, ...]
    flange_placement: pin.SE3

    @property
    def n(self) -> int:
        return self.known.nv

    @property
    def p_true_unknown(self) -> np.ndarray:
        """True values of the unknown parameters (same order as the controller's p_hat)."""
        return self.load_parameters[list(self.unknown_index)].copy()


def _inertia(mass_kg: float, com_m, inertia6) -> pin.Inertia:
    ixx, iyy, izz, ixy, ixz, iyz = inertia6
    i3 = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)
    return pin.Inertia(float(mass_kg), np.asarray(com_m, dtype=float), i3)


def _joint_model(axis) -> pin.JointModel:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    for i, jm in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        e = np.zeros(3)
        e[i] = 1.0
        if np.allclose(a, e):
            return jm()
    return pin.JointModelRevoluteUnaligned(a)


def _model_from_links(links: tuple[LinkConfig, ...], names) -> pin.Model:
    model = pin.Model()
    parent = 0
    for link, jname in zip(links, names):
        placement = pin.SE3(pin.rpy.rpyToMatrix(np.asarray(link.origin_rpy_rad, dtype=float)),
                            np.asarray(link.origin_xyz_m, dtype=float))
        jid = model.addJoint(parent, _joint_model(link.joint_axis), placement, jname)
        model.appendBodyToJoint(jid, _inertia(link.mass_kg, link.com_m, link.inertia_kg_m2), pin.SE3.Identity())
        model.addFrame(pin.Frame(link.name, jid, pin.SE3.Identity(), pin.FrameType.BODY))
        parent = jid
    return model


def _model_from_urdf(cfg: HilConfig) -> pin.Model:
    path = resolve_path(cfg, cfg.robot.urdf or "")
    if not path.is_file():
        raise ConfigError(f"URDF file not found: {path}", path=cfg.source_path, key="robot.urdf")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as err:
        raise ConfigError(f"pinocchio cannot read the URDF {path}: {err}", path=cfg.source_path,
                          key="robot.urdf") from err
    names = tuple(model.names[1:])
    want = tuple(j.name for j in cfg.robot.joints)
    if names != want or model.nq != model.nv:
        raise ConfigError(f"URDF joints {list(names)} do not match robot.joints {list(want)} "
                          "(revolute joints, same names, same order)", path=cfg.source_path, key="robot.joints")
    return model


def build_robot(cfg: HilConfig) -> RobotModel:
    """Build the known and true pinocchio models from a validated config."""
    names = tuple(j.name for j in cfg.robot.joints)
    if cfg.robot.urdf:
        known = _model_from_urdf(cfg)
    else:
        known = _model_from_links(cfg.robot.links, names)
    known.gravity = pin.Motion(np.asarray(cfg.robot.gravity_m_per_s2, dtype=float), np.zeros(3))
    last = known.njoints - 1
    flange = pin.SE3(np.eye(3), np.asarray(cfg.robot.flange_xyz_m, dtype=float))
    known.addFrame(pin.Frame("flange", last, flange, pin.FrameType.OP_FRAME))

    true = known.copy()
    load_inertia = _load_inertia(cfg.load)
    true.appendBodyToJoint(last, load_inertia, flange)
    load_in_joint = flange.act(load_inertia)

    joints = cfg.robot.joints
    unknown_index = tuple(DYNAMIC_PARAMETER_NAMES.index(p) for p in cfg.load.unknown_parameters)
    return RobotModel(
        known=known,
        true=true,
        joint_names=names,
        stiffness_nm_per_rad=np.array([j.stiffness_nm_per_rad for j in joints]),
        motor_inertia_kg_m2=np.array([j.motor_inertia_kg_m2 for j in joints]),
        damping_nm_s_per_rad=np.array([j.damping_nm_s_per_rad for j in joints]),
        motor_friction_nm_s_per_rad=np.array([j.motor_friction_nm_s_per_rad for j in joints]),
        torque_limit_nm=np.array([j.torque_limit_nm for j in joints]),
        velocity_limit_rad_per_s=np.array([j.velocity_limit_rad_per_s for j in joints]),
        position_limit_rad=np.array([j.position_limit_rad for j in joints]),
        load_parameters=np.asarray(load_in_joint.toDynamicParameters()).copy(),
        unknown_index=unknown_index,
        unknown_names=tuple(cfg.load.unknown_parameters),
        flange_placement=flange,
    )


def _load_inertia(load: LoadConfig) -> pin.Inertia:
    if load.mass_kg == 0.0:
        return pin.Inertia.Zero()
    return _inertia(load.mass_kg, load.com_m, load.inertia_kg_m2)
