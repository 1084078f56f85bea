"""RobotModel: rigid-body dynamics of the OpenArm v10 right arm (7 joints + gripper) with Pinocchio.

Pure: imports Pinocchio and NumPy only (no zenoh, no python-can). Every vector is ordered
joint1..joint7, gripper (`JOINT_NAMES`); units rad, rad/s, rad/s^2, N*m; the gripper is in motor
radians (see description.py). Gravity is along -z of the mount's root frame.

One RobotModel holds one pinocchio.Data scratch buffer: use one model per thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from hw_core.robot.description import (
    HAND_FRAME,
    JOINT_NAMES,
    TCP_FRAME,
    Mount,
    build_urdf,
    load_data,
    load_plant_data,
    resolve_mount,
)

N_JOINTS = len(JOINT_NAMES)  # 8


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, ordered as JOINT_NAMES."""

    lower: np.ndarray  # rad
    upper: np.ndarray  # rad
    velocity: np.ndarray  # rad/s
    effort: np.ndarray  # N*m


def motor_armature(data: dict | None = None) -> np.ndarray:
    """Reflected rotor inertia per joint [kg*m^2] from data/plant.json (an estimate, see there)."""
    plant = load_plant_data()
    data = load_data() if data is None else data
    motors = [data["joints"][n]["motor"] for n in JOINT_NAMES[:-1]] + [data["gripper"]["motor"]]
    return np.array([plant["armature_kgm2"][m] for m in motors], dtype=float)


class RobotModel:
    """Gravity, dynamics, limits and kinematics of the arm on one mount."""

    joint_names: tuple[str, ...] = JOINT_NAMES

    def __init__(self, urdf_xml: str, mount_name: str = "custom",
                 armature: Sequence[float] | None = None, gravity_m_s2: float = 9.81):
        """Build from URDF text whose movable joints are exactly JOINT_NAMES.

        armature: rotor inertia [kg*m^2] added to each joint's diagonal of M (None = none): used
        by mass_matrix, forward_dynamics and inverse_dynamics, never by gravity.
        """
        self.pin_model = pin.buildModelFromXML(urdf_xml)
        names = tuple(self.pin_model.names)[1:]  # [0] is 'universe'
        if names != JOINT_NAMES or self.pin_model.nq != N_JOINTS or self.pin_model.nv != N_JOINTS:
            raise ValueError(f"URDF joints {names} do not match the expected {JOINT_NAMES}")
        self.pin_model.gravity = pin.Motion(np.array([0.0, 0.0, -gravity_m_s2]), np.zeros(3))
        if armature is not None:
            self.pin_model.armature = self._vector(armature, "armature")
        self.pin_data = self.pin_model.createData()
        self.mount_name = mount_name
        self.limits = JointLimits(
            lower=np.array(self.pin_model.lowerPositionLimit, dtype=float),
            upper=np.array(self.pin_model.upperPositionLimit, dtype=float),
            velocity=np.array(self.pin_model.velocityLimit, dtype=float),
            effort=np.array(self.pin_model.effortLimit, dtype=float),
        )

    @classmethod
    def load(cls, mount: Mount | str | None = None, with_armature: bool = False) -> "RobotModel":
        """The project's description on `mount` ('body' default, 'table', or a Mount)."""
        mount = resolve_mount(mount)
        data = load_data()
        armature = motor_armature(data) if with_armature else None
        return cls(build_urdf(mount, data), mount.name, armature, data["gravity_m_s2"])

    @classmethod
    def from_urdf_file(cls, path: str | Path, **kwargs) -> "RobotModel":
        return cls(Path(path).read_text(), **kwargs)

    # ---- input checks: cheap, and they say what is wrong ----

    @staticmethod
    def _vector(x, what: str) -> np.ndarray:
        v = np.asarray(x, dtype=float)
        if v.shape != (N_JOINTS,):
            raise ValueError(f"{what} must have {N_JOINTS} values ({', '.join(JOINT_NAMES)}), "
                             f"got shape {v.shape}")
        if not np.isfinite(v).all():
            raise ValueError(f"{what} must be finite, got {v.tolist()}")
        return v

    # ---- dynamics ----

    def gravity(self, q) -> np.ndarray:
        """g(q) [N*m]: the joint torques that hold the arm still at q."""
        q = self._vector(q, "q")
        return pin.computeGeneralizedGravity(self.pin_model, self.pin_data, q).copy()

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """tau [N*m] = M(q) ddq + C(q, dq) dq + g(q) (RNEA)."""
        q, dq, ddq = self._vector(q, "q"), self._vector(dq, "dq"), self._vector(ddq, "ddq")
        return pin.rnea(self.pin_model, self.pin_data, q, dq, ddq).copy()

    def nonlinear_effects(self, q, dq) -> np.ndarray:
        """C(q, dq) dq + g(q) [N*m]."""
        q, dq = self._vector(q, "q"), self._vector(dq, "dq")
        return pin.nonLinearEffects(self.pin_model, self.pin_data, q, dq).copy()

    def forward_dynamics(self, q, dq, tau) -> np.ndarray:
        """ddq [rad/s^2] from joint torques tau [N*m] (ABA)."""
        q, dq, tau = self._vector(q, "q"), self._vector(dq, "dq"), self._vector(tau, "tau")
        return pin.aba(self.pin_model, self.pin_data, q, dq, tau).copy()

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) [kg*m^2], symmetric 8x8 (CRBA fills only the upper triangle)."""
        q = self._vector(q, "q")
        upper = pin.crba(self.pin_model, self.pin_data, q)
        return np.triu(upper) + np.triu(upper, 1).T

    def kinetic_energy(self, q, dq) -> float:
        """0.5 dq^T M dq [J], rotor inertia (armature) included."""
        dq = self._vector(dq, "dq")
        return 0.5 * float(dq @ self.mass_matrix(q) @ dq)

    def potential_energy(self, q) -> float:
        """Gravitational potential energy [J] relative to the root frame's z = 0."""
        q = self._vector(q, "q")
        return float(pin.computePotentialEnergy(self.pin_model, self.pin_data, q))

    # ---- limits ----

    def clamp_to_limits(self, q) -> np.ndarray:
        """q [rad] clipped into [lower, upper] per joint."""
        return np.clip(self._vector(q, "q"), self.limits.lower, self.limits.upper)

    def clamp_velocity(self, dq) -> np.ndarray:
        """dq [rad/s] clipped to +-velocity limit per joint."""
        return np.clip(self._vector(dq, "dq"), -self.limits.velocity, self.limits.velocity)

    def clamp_effort(self, tau) -> np.ndarray:
        """tau [N*m] clipped to +-effort limit per joint."""
        return np.clip(self._vector(tau, "tau"), -self.limits.effort, self.limits.effort)

    def within_limits(self, q) -> np.ndarray:
        """Per joint: is q inside [lower, upper]?"""
        q = self._vector(q, "q")
        return (q >= self.limits.lower) & (q <= self.limits.upper)

    # ---- kinematics ----

    def frame_pose(self, q, frame: str = TCP_FRAME) -> np.ndarray:
        """4x4 homogeneous pose [m] of a frame ('hand_tcp', 'hand', 'link3', ...) in the root frame."""
        q = self._vector(q, "q")
        if not self.pin_model.existFrame(frame):
            raise ValueError(f"no frame {frame!r} in the model")
        frame_id = self.pin_model.getFrameId(frame)
        pin.forwardKinematics(self.pin_model, self.pin_data, q)
        return pin.updateFramePlacement(self.pin_model, self.pin_data, frame_id).homogeneous.copy()

    def tcp_pose(self, q) -> np.ndarray:
        """4x4 pose of the tool centre point (between the fingertips) in the root frame."""
        return self.frame_pose(q, TCP_FRAME)

    def hand_pose(self, q) -> np.ndarray:
        return self.frame_pose(q, HAND_FRAME)

    def frame_jacobian(self, q, frame: str = TCP_FRAME) -> np.ndarray:
        """6x8 Jacobian [linear; angular] of a frame, expressed in the root frame axes at the frame
        origin (LOCAL_WORLD_ALIGNED): for IK."""
        q = self._vector(q, "q")
        frame_id = self.pin_model.getFrameId(frame)
        return pin.computeFrameJacobian(self.pin_model, self.pin_data, q, frame_id,
                                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()

    # ---- description facts ----

    def link_masses(self) -> dict[str, float]:
        """Mass [kg] of each body moved by a joint (fixed children merged, as Pinocchio sees them)."""
        return {JOINT_NAMES[i - 1]: float(self.pin_model.inertias[i].mass)
                for i in range(1, self.pin_model.njoints)}

    def moving_mass(self) -> float:
        """Total mass [kg] carried by the joints (link0 is fixed to the mount)."""
        return sum(self.link_masses().values())
