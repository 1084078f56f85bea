"""What every task scene provides: its objects, how it is randomised, its state and success check.

A Task is plain data plus MuJoCo lookups; SimWorld (follower.py) owns the model and data and
calls, in this order: the XML methods (before compiling), `bind(model)` (after), then per
episode `reset(model, data, rng)`, `after_settle` once the objects have come to rest, per
control tick `on_control_tick(model, data)`, and
`object_state` / `success` whenever asked. Positions are in the world frame [m], quaternions
(w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hw_core.sim.robot_mjcf import ROBOT_BIT

# The rearranged scenes' versions (`sim replay --rearranged --rearrange-version`): 1 moves every
# object out of the motions' way (the data of models/tiny4r); 2 also leaves half of the boxes in
# view beside the push's path and opens half of the microwave doors (tasks' `rearrange`).
REARRANGE_VERSIONS = (1, 2)
REARRANGE_VERSION = 2


@dataclass(frozen=True)
class ToolUse:
    """How the play operator holds the tool in this task: the tool-frame `axis` (tcp frame) is
    kept along the world `direction` (the rotation about it is left to the IK), and
    `tip_offset` (tcp frame) is the point that touches things."""

    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)          # tcp frame
    direction: tuple[float, float, float] = (1.0, 0.0, -1.0)    # world: 45 deg forward-down
    tip_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)    # m, tcp frame
    gripper_closed_rad: float = 0.0               # the gripper command when closed
    gripper_start_rad: float | None = None        # where the gripper starts (None: closed)
    home_tip: tuple[float, float, float] = (0.22, -0.2, 0.47)   # m, the tip at reset


@dataclass
class Task:
    """Base of the task scenes; subclasses fill in the scene and the checks."""

    name: str = "task"
    tool: ToolUse = field(default_factory=ToolUse)
    # What a person (or a policy) is told to do, one per object that can be the target, in
    # object order (LeRobot's per-episode task string; a policy of a task with several is
    # conditioned on it, hw_core/policy/act.py).
    instructions: tuple[str, ...] = ("",)

    # ---- scene text (before compiling)
    def assets_xml(self) -> str:
        return ""

    def objects_xml(self) -> str:
        return ""

    def hand_tool_xml(self) -> str:
        """Extra bodies/geoms inside the hand body (a held tool)."""
        return ""

    def contact_pairs_xml(self) -> str:
        return ""

    # ---- after compiling
    def bind(self, model: mujoco.MjModel) -> None:
        # per geom id: is it part of the robot / of the task's objects?
        self._is_robot = np.array([bool(model.geom_contype[g] & ROBOT_BIT) and model.geom_bodyid[g] != 0
                                   for g in range(model.ngeom)])
        self._is_object = np.zeros(model.ngeom, dtype=bool)
        self._is_object[self.object_geom_ids(model)] = True

    def object_geom_ids(self, model: mujoco.MjModel) -> list[int]:
        """Geoms of the things the robot interacts with (for the contact flag)."""
        return []

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Randomise the objects for a new episode (data is fresh from mj_resetData)."""

    def rearrange(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator,
                  version: int = REARRANGE_VERSION) -> None:
        """Move the objects after `reset` so that motions made for where they lay meet something
        else: the same commands in another scene (`sim replay --rearranged`, replay.py).
        `version` (REARRANGE_VERSIONS) keeps the scenes of older replays reproducible."""
        raise NotImplementedError(f"task {self.name!r} has no rearranged scene")

    def after_settle(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Called once the objects have settled after a reset (record start positions here)."""

    def on_control_tick(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Called after each control tick's physics steps (e.g. the wipe task erases marks)."""

    def object_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict:
        """{'names': [...], 'poses': [7 floats per name], 'values': {name: float}}."""
        return {"names": [], "poses": [], "values": {}}

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        return False

    def object_successes(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """(objects,) bool: success() as it would be with each object the target (the success
        judge's labels, hw_core/policy/judge.py); one entry for a task with one target."""
        return np.array([self.success(model, data)])

    @property
    def target_object(self) -> int:
        """Which entry of object_successes() is this episode's success."""
        return 0

    @property
    def instruction(self) -> str:
        """This episode's instruction: the one of its target."""
        return self.instructions[self.target_object]

    def targets(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict:
        """Facts the play operator aims at (object positions, surfaces); see play.py."""
        return {}

    # ---- shared helpers
    def robot_touches_object(self, data: mujoco.MjData) -> bool:
        """Whether any robot geom touches any of the task's objects right now."""
        if data.ncon == 0:
            return False
        pairs = data.contact.geom[:data.ncon]  # (ncon, 2) geom ids
        a, b = pairs[:, 0], pairs[:, 1]
        touching = (self._is_robot[a] & self._is_object[b]) | (self._is_robot[b] & self._is_object[a])
        return bool(touching.any())


def free_joint_qpos_adr(model: mujoco.MjModel, body_name: str) -> int:
    """qpos address of the free joint of a body."""
    body = model.body(body_name)
    return int(model.jnt_qposadr[body.jntadr[0]])


def set_free_pose(model: mujoco.MjModel, data: mujoco.MjData, body_name: str, pos, quat) -> None:
    adr = free_joint_qpos_adr(model, body_name)
    data.qpos[adr:adr + 3] = pos
    data.qpos[adr + 3:adr + 7] = quat


def body_pose(data: mujoco.MjData, body_id: int) -> list[float]:
    """[x, y, z, qw, qx, qy, qz] of a body in the world."""
    return [float(v) for v in data.xpos[body_id]] + [float(v) for v in data.xquat[body_id]]


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def contact_normal_force(model: mujoco.MjModel, data: mujoco.MjData, geoms_a: set, geoms_b: set) -> float:
    """Sum of the normal forces [N] of the contacts between two sets of geoms."""
    total = 0.0
    wrench = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        a, b = int(c.geom1), int(c.geom2)
        if (a in geoms_a and b in geoms_b) or (a in geoms_b and b in geoms_a):
            mujoco.mj_contactForce(model, data, i, wrench)
            total += float(wrench[0])
    return total
