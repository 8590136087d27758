"""The arm in 3D: the project's URDF in rerun, its joints animated from the measured link positions.

The URDF is loaded with rerun's own parser (``rerun.urdf.UrdfTree``, static transforms and named
frames ``<law>/<link>``); every ``stride``-th cycle (about 50 Hz of run time) each revolute joint's
transform is computed from the measured q (the joint's origin, then the turn about its axis: what
rerun's ``compute_transform`` gives, tests/telemetry/test_urdf.py) and sent, with the motor frames,
as one Arrow batch. The project's URDFs carry no meshes, so the arm is drawn here in each link's frame:
a line from the joint to the next joint (the skeleton) and a sphere per joint; the load as an
ellipsoid at its centre of mass in the last link's frame, sized by its mass; the motor side as an
arrow per joint turned by the motor angle theta, its angle to the link the spring's deflection
magnified :data:`SPRING_GAIN` times.

Which URDF: the config's ``robot.urdf``, else ``<config name>.urdf`` beside the config
(``configs/lwr2.urdf`` for ``configs/lwr2.yaml``); none: no 3D view (said once).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from rerun.urdf import UrdfTree

from hilbridge.config import resolve_path

from . import columns as col
from . import entities as ent


def urdf_for(cfg: Any) -> Path | None:
    """The URDF that draws ``cfg``'s arm, or None."""
    if cfg.robot.urdf:
        path = resolve_path(cfg, cfg.robot.urdf)
        return path if path.is_file() else None
    if cfg.source_path:
        beside = Path(cfg.source_path).with_suffix(".urdf")
        if beside.is_file():
            return beside
    return None


class Robot3D:
    """One law's arm in the recording.

    Args:
        urdf: the URDF file (its revolute joints must be the config's joints, same names).
        law: the first element of the entity paths and the prefix of the frames.
        joint_names: the config's joints, in the order of the q columns.
        period_s: the control period (s), for the stride.
        rate_hz: transforms per second of run time (30-60 Hz is what the eye needs).
        load_com_m: the load's centre of mass in the last joint's frame (m); None: no load drawn.
        load_mass_kg: the load's mass (kg), for the size of its ellipsoid.
        up_axis: "X", "Y" or "Z": the world axis against gravity (lwr2: x up).
    """

    def __init__(self, urdf: str | Path, law: str, joint_names: tuple[str, ...], period_s: float, *,
                 rate_hz: float = 50.0, load_com_m: np.ndarray | None = None, load_mass_kg: float = 0.0,
                 up_axis: str = "Z"):
        self.law = law
        self.prefix = ent.robot(law)
        self.tree = UrdfTree.from_file_path(str(urdf), self.prefix, frame_prefix=f"{law}/",
                                            static_transform_entity_path=f"{self.prefix}/tf_static")
        by_name = {j.name: j for j in self.tree.joints()}
        missing = [n for n in joint_names if n not in by_name]
        if missing:
            raise ValueError(f"{urdf}: no joint(s) {missing} for the config's joints {list(joint_names)}")
        self.joints = [by_name[n] for n in joint_names]
        self._origin_quats = [_quat_rpy(j.origin_rpy) for j in self.joints]  # each joint's fixed turn
        self.all_joints = list(self.tree.joints())
        self.stride = max(1, int(round(1.0 / (rate_hz * period_s))))
        self.load_com_m = load_com_m
        self.load_mass_kg = load_mass_kg
        self.view_coordinates = getattr(rr.ViewCoordinates, f"RIGHT_HAND_{up_axis}_UP")

    def frame(self, link: str) -> str:
        return f"{self.law}/{link}"

    def log_static(self, rec: rr.RecordingStream) -> None:
        self.tree.log_to_recording(rec)
        rec.log(self.prefix, self.view_coordinates, static=True)
        children: dict[str, list[tuple[float, float, float]]] = {}
        for j in self.all_joints:
            children.setdefault(j.parent_link, []).append(j.origin_xyz)
        for j in self.all_joints:  # the skeleton: from each joint to the joints of its child link
            link = j.child_link
            ends = children.get(link, [])
            path = f"{self.prefix}/skeleton/{link}"
            rec.log(path, rr.CoordinateFrame(self.frame(link)), static=True)
            if ends:
                rec.log(path, rr.LineStrips3D([[(0.0, 0.0, 0.0), e] for e in ends], radii=0.025,
                                              colors=(120, 160, 220)), static=True)
            if j.joint_type != "fixed":
                rec.log(f"{path}/joint", rr.CoordinateFrame(self.frame(link)), static=True)
                rec.log(f"{path}/joint", rr.Points3D([(0.0, 0.0, 0.0)], radii=0.05, colors=(230, 160, 60),
                                                     labels=[j.name]), static=True)
        if self.load_com_m is not None and self.load_mass_kg > 0:
            last = self.joints[-1].child_link
            radius = 0.05 * (self.load_mass_kg / 5.0) ** (1.0 / 3.0)  # about 5 cm for the paper's 5.1 kg
            path = f"{self.prefix}/load"
            rec.log(path, rr.CoordinateFrame(self.frame(last)), static=True)
            rec.log(path, rr.Ellipsoids3D(centers=[tuple(float(x) for x in self.load_com_m)], radii=[radius],
                                          colors=(200, 70, 70), labels=[f"load {self.load_mass_kg:g} kg"],
                                          fill_mode="solid"), static=True)

        # the motor side: per joint an arrow in a frame turned by the motor angle instead of the link's,
        # along the link; its angle to the link is the spring's deflection, magnified SPRING_GAIN times
        for j in self.joints:
            path = f"{self.prefix}/motor/{j.name}"
            ends = children.get(j.child_link, [])
            tip = np.asarray(ends[0] if ends else (0.2, 0.0, 0.0), dtype=float)
            tip = 0.6 * tip if np.linalg.norm(tip) > 0 else np.array([0.2, 0.0, 0.0])
            rec.log(path, rr.CoordinateFrame(self.motor_frame(j.name)), static=True)
            rec.log(path, rr.Arrows3D(vectors=[tuple(tip)], radii=0.012, colors=(60, 200, 120),
                                      labels=[f"{j.name} motor (theta - q x{SPRING_GAIN:g})"]), static=True)

    def motor_frame(self, joint: str) -> str:
        return f"{self.law}/{joint}_motor"

    def send_block(self, rec: rr.RecordingStream, cycles: np.ndarray, period_s: float, q: np.ndarray,
                   theta: np.ndarray | None = None) -> None:
        """The joints' transforms (from q, rad) at the cycles of this block that fall on the stride
        (NaN rows skipped); with ``theta`` (motor positions, link side, rad) the motor arrows."""
        pick = np.flatnonzero((cycles % self.stride == 0) & np.all(np.isfinite(q), axis=1))
        if theta is not None:
            pick = pick[np.all(np.isfinite(theta[pick]), axis=1)]
        if not len(pick):
            return
        block = col.Block(cycles[pick], period_s)  # one batch for every joint and motor frame
        for j, (joint, rpy) in enumerate(zip(self.joints, self._origin_quats)):
            block.transforms(f"{self.prefix}/joints/{joint.name}", np.asarray(joint.origin_xyz),
                             _quat_mul(rpy, _quat_axis(joint.axis, q[pick, j])),
                             self.frame(joint.parent_link), self.frame(joint.child_link))
            if theta is not None:
                angle = q[pick, j] + SPRING_GAIN * (theta[pick, j] - q[pick, j])
                block.transforms(f"{self.prefix}/motor_joints/{joint.name}", np.asarray(joint.origin_xyz),
                                 _quat_mul(rpy, _quat_axis(joint.axis, angle)),
                                 self.frame(joint.parent_link), self.motor_frame(joint.name))
        block.send(rec)


#: how many times the spring's deflection (theta - q) is magnified in the view: 100 N m on a
#: 10^4 N m/rad joint turn the motor 0.01 rad from the link, invisible at true scale
SPRING_GAIN = 20.0


def _quat_rpy(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r)) as a quaternion (x, y, z, w)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def _quat_axis(axis, angle: np.ndarray) -> np.ndarray:
    """Rotations by ``angle`` (rad, (rows,)) about the unit ``axis``: (rows, 4) quaternions (x, y, z, w)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    half = 0.5 * np.asarray(angle, dtype=float)
    return np.column_stack([a[0] * np.sin(half), a[1] * np.sin(half), a[2] * np.sin(half), np.cos(half)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a * b for a (4,) and b (rows, 4), (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b.T
    return np.column_stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def robot3d_for(law: str, cfg: Any) -> Robot3D | None:
    """The 3D view of ``cfg``'s arm for one law (None, said once, without a URDF that fits)."""
    urdf = urdf_for(cfg)
    if urdf is None:
        print(f"[hilbridge] {law}: no 3D view: no URDF for {cfg.source_path} (robot.urdf, or one beside the config)",
              file=sys.stderr)
        return None
    try:
        return Robot3D(urdf, law, tuple(j.name for j in cfg.robot.joints), cfg.control.period_s,
                       load_com_m=np.asarray(cfg.load.com_m, dtype=float) + np.asarray(cfg.robot.flange_xyz_m),
                       load_mass_kg=float(cfg.load.mass_kg), up_axis=up_axis(cfg.robot.gravity_m_per_s2))
    except (ValueError, OSError) as err:
        print(f"[hilbridge] {law}: no 3D view: {err}", file=sys.stderr)
        return None


def up_axis(gravity_m_per_s2) -> str:
    """The world axis that points up (against the largest gravity component)."""
    return "XYZ"[int(np.argmax(np.abs(np.asarray(gravity_m_per_s2, dtype=float))))]


def forward_kinematics(urdf: str | Path, q: np.ndarray) -> dict[str, np.ndarray]:
    """Each link's pose in the root frame at ``q`` (joint order of the URDF's revolute joints) as
    rerun computes the joint transforms: link name -> 4x4 homogeneous matrix (m). For the test
    against the controller's pinocchio model."""
    tree = UrdfTree.from_file_path(str(urdf))
    poses = {tree.root_link().name: np.eye(4)}
    movable = [j for j in tree.joints() if j.joint_type != "fixed"]
    values = {j.name: float(v) for j, v in zip(movable, np.asarray(q, dtype=float))}
    pending = list(tree.joints())
    while pending:
        j = pending.pop(0)
        if j.parent_link not in poses:
            pending.append(j)
            continue
        t = j.compute_transform(values.get(j.name, 0.0), clamp=False)
        if t.quaternion is None or t.translation is None:
            raise ValueError(f"{urdf}: rerun gave joint {j.name} no rotation or translation")
        x, y, z, w = (float(v) for v in t.quaternion.as_arrow_array().to_pylist()[0])
        local = np.eye(4)
        local[:3, :3] = _rotation(x, y, z, w)
        local[:3, 3] = np.array(t.translation.as_arrow_array().to_pylist()[0], dtype=np.float64)
        poses[j.child_link] = poses[j.parent_link] @ local
    return poses


def _rotation(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


__all__ = ["Robot3D", "robot3d_for", "urdf_for", "up_axis", "forward_kinematics"]
