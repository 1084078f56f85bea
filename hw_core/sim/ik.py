"""Damped-least-squares inverse kinematics of a tool point, on the project's RobotModel.

    dq = J^+ e,     J^+ = J^T (J J^T + lambda^2 I)^-1

J is the arm Jacobian (7 joints) of a point fixed in the tcp frame (`point`, e.g. the eraser's
pad or the fingertips) together with the tcp's angular rows; e = [position error (m);
w * orientation error (rad)]. The orientation goal is either a full rotation, or one tool axis
along a world direction (the rotation about that direction left free: a pad kept flat on a
board may turn about the board's normal), or none. Each update is clipped to a step size and the
result to the joint limits, so a few iterations per 10 Hz step from the previous solution (warm
start) are safe. The gripper (q[7]) passes through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hw_core.robot.model import RobotModel

N_ARM = 7


def rotation_error(r_target: np.ndarray, r_now: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] (world axes) that turns r_now into r_target: log(R_t R_now^T)."""
    r = r_target @ r_now.T
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    axis_sin = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    if angle < 1e-6:
        return axis_sin
    if np.pi - angle < 1e-4:  # near 180 deg: axis from the symmetric part
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(axis))
        signs = np.sign(r[k] + r[:, k])
        signs[k] = 1.0
        return angle * axis * signs / np.linalg.norm(axis)
    return angle * axis_sin / np.sin(angle)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass
class IKResult:
    q: np.ndarray               # (8,) rad
    position_error_m: float
    rotation_error_rad: float


class TcpIK:
    """DLS IK of a tool point (and optionally the tool orientation) for the 7 arm joints."""

    def __init__(self, model: RobotModel | None = None, damping: float = 0.05,
                 rotation_weight: float = 0.3, max_step_rad: float = 0.2):
        self.model = model or RobotModel.load()
        self.damping = damping                  # lambda, in units of the weighted error
        self.rotation_weight = rotation_weight  # 1 rad of orientation error ~ this many m
        self.max_step_rad = max_step_rad        # largest joint change per iteration
        self.lower = self.model.limits.lower
        self.upper = self.model.limits.upper

    def tcp(self, q: np.ndarray) -> np.ndarray:
        """4x4 pose of the tcp at q."""
        return self.model.tcp_pose(q)

    def point(self, q: np.ndarray, point=(0.0, 0.0, 0.0)) -> np.ndarray:
        """World position [m] of a point given in the tcp frame, at q."""
        pose = self.model.tcp_pose(q)
        return pose[:3, 3] + pose[:3, :3] @ np.asarray(point, float)

    def _errors(self, pose, position, point, rotation, axis, direction):
        p = pose[:3, 3] + pose[:3, :3] @ point
        e_pos = position - p
        if rotation is not None:
            e_rot = rotation_error(rotation, pose[:3, :3])
        elif axis is not None:  # the small rotation that turns the tool axis onto `direction`
            e_rot = np.cross(pose[:3, :3] @ axis, direction)
        else:
            e_rot = None
        return p, e_pos, e_rot

    def solve(self, q_start, position, rotation: np.ndarray | None = None, *,
              axis=None, direction=None, point=(0.0, 0.0, 0.0),
              iterations: int = 30, tolerance_m: float = 1e-4) -> IKResult:
        """Joint positions that put the tool point `point` (tcp frame) at `position` (3,) [m],
        starting from q_start (8,), with the tcp orientation `rotation` (3x3), or the tool-frame
        `axis` along the world `direction`, or neither (position only)."""
        q = np.array(q_start, dtype=float)
        position = np.asarray(position, dtype=float)
        point = np.asarray(point, dtype=float)
        if axis is not None:
            axis = np.asarray(axis, float) / np.linalg.norm(axis)
            direction = np.asarray(direction, float) / np.linalg.norm(direction)
        w = self.rotation_weight
        for _ in range(iterations):
            pose = self.model.tcp_pose(q)
            p, e_pos, e_rot = self._errors(pose, position, point, rotation, axis, direction)
            full = self.model.frame_jacobian(q)[:, :N_ARM]
            jac_pos = full[:3] - skew(p - pose[:3, 3]) @ full[3:]  # velocity of the tool point
            if e_rot is None:
                e, jac = e_pos, jac_pos
            else:
                e, jac = np.concatenate([e_pos, w * e_rot]), np.vstack([jac_pos, w * full[3:]])
            if np.linalg.norm(e_pos) < tolerance_m and (e_rot is None or np.linalg.norm(e_rot) < 1e-3):
                break
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self.damping ** 2 * np.eye(len(e)), e)
            biggest = np.max(np.abs(dq))
            if biggest > self.max_step_rad:
                dq *= self.max_step_rad / biggest
            q[:N_ARM] = np.clip(q[:N_ARM] + dq, self.lower[:N_ARM], self.upper[:N_ARM])
        pose = self.model.tcp_pose(q)
        p, e_pos, e_rot = self._errors(pose, position, point, rotation, axis, direction)
        if rotation is not None:
            rot_err = float(np.linalg.norm(e_rot))
        elif axis is not None:
            rot_err = float(np.arccos(np.clip((pose[:3, :3] @ axis) @ direction, -1.0, 1.0)))
        else:
            rot_err = 0.0
        return IKResult(q, float(np.linalg.norm(e_pos)), rot_err)


def tool_rotation(pointing, finger_axis_hint=(0.0, 1.0, 0.0)) -> np.ndarray:
    """A 3x3 tcp orientation whose z axis points along `pointing` (world) and whose y axis (the
    direction the fingers open along) is as close as possible to `finger_axis_hint`."""
    z = np.asarray(pointing, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(finger_axis_hint, dtype=float)
    y = y - z * (y @ z)
    if np.linalg.norm(y) < 1e-6:  # hint along the pointing direction: pick any perpendicular
        y = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])
