"""`wipe`: a whiteboard with marker marks and an eraser held in the gripper.

The board (20 x 28 cm) lies on the table; NUM_MARKS short strokes sit on it. The eraser is held
between the fingers: its handle is squeezed by the finger pads (explicit contact pairs, so the
gripper motor feels the squeeze), its block is fixed to the hand, turned -45 deg about the tcp
y axis: the arm reaches the whole board with the tool 45 deg down and the felt pad flat
(the natural wrist pose there; the IK keeps the pad normal pointing down).

A mark disappears where the pad passes with enough normal force: after each control tick, if
the pad presses the board with >= ERASE_FORCE_N, every mark whose centre lies under the pad's
footprint is erased (moved into the board, out of sight). So success needs sustained contact
force, and as the press deepens the view barely changes (the board stops the pad) while the
joint torques grow.

Randomised per episode: the board position, the region of the marks and each mark's place,
yaw and colour. Success: every mark erased.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hw_core.sim.robot_mjcf import finger_m_per_rad
from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks.base import REARRANGE_VERSION, Task, ToolUse, body_pose, contact_normal_force

NUM_MARKS = 10
ERASE_FORCE_N = 4.0
BOARD_HALF_M = (0.10, 0.14, 0.006)
BOARD_X = (0.28, 0.31)              # m, board centre (randomised inside these)
BOARD_Y = (-0.23, -0.17)
ASIDE_X, ASIDE_Y = (0.57, 0.61), (-0.30, -0.10)  # m, the board moved aside, to the far edge (rearrange)
MARK_HALF_M = (0.018, 0.004, 0.0006)
MARK_REGION_HALF_M = (0.05, 0.08)   # marks are scattered in a region this big ...
MARK_REGION_SLACK_M = (0.02, 0.03)  # ... whose centre wanders this far from the board centre
MARK_COLOURS = ("0.1 0.2 0.8 1", "0.8 0.1 0.1 1", "0.1 0.1 0.1 1")
HIDE_DEPTH_M = 0.004                # an erased mark sinks this far into the board

# The eraser in the hand frame: handle between the fingers, block beyond the fingertips.
HANDLE_HALF_M = (0.012, 0.015, 0.02)     # the fingers close on its +-y faces
HANDLE_CENTRE = (0.0, 0.006, 0.06)
BLOCK_HALF_M = (0.025, 0.055, 0.012)     # block local frame: +z is the pad's outward normal
PAD_HALF_M = (0.025, 0.055, 0.003)
BLOCK_CENTRE = (0.0, 0.006, 0.105)
BLOCK_TILT_RAD = -np.pi / 4              # about the hand y axis
ERASER_MASS_KG = 0.06
GRIPPER_ON_HANDLE_RAD = HANDLE_HALF_M[1] / finger_m_per_rad()  # rad: each finger opened by the handle half width


def pad_contact_point_in_tcp() -> tuple[float, float, float]:
    """The centre of the pad's face [m] in the tcp frame (tcp = hand + 0.08 z)."""
    d = BLOCK_HALF_M[2] + 2 * PAD_HALF_M[2]
    s, c = np.sin(BLOCK_TILT_RAD), np.cos(BLOCK_TILT_RAD)
    return (BLOCK_CENTRE[0] + d * s, BLOCK_CENTRE[1], BLOCK_CENTRE[2] + d * c - 0.08)


def pad_normal_in_tcp() -> tuple[float, float, float]:
    """The pad's outward normal in the tcp frame: kept pointing down onto the board."""
    return (float(np.sin(BLOCK_TILT_RAD)), 0.0, float(np.cos(BLOCK_TILT_RAD)))


@dataclass
class WipeTask(Task):
    name: str = "wipe"
    instructions: tuple[str, ...] = ("wipe the marks off the whiteboard",)
    tool: ToolUse = field(default_factory=lambda: ToolUse(
        axis=pad_normal_in_tcp(), direction=(0.0, 0.0, -1.0), tip_offset=pad_contact_point_in_tcp(),
        gripper_closed_rad=GRIPPER_ON_HANDLE_RAD + 0.08, gripper_start_rad=GRIPPER_ON_HANDLE_RAD,
        home_tip=(0.24, -0.2, 0.40)))
    erase_force_n: float = ERASE_FORCE_N

    def assets_xml(self) -> str:
        return ('<material name="board" rgba="0.97 0.97 0.97 1" reflectance="0"/>'
                '<material name="felt" rgba="0.55 0.55 0.58 1"/>')

    def hand_tool_xml(self) -> str:
        s, c = np.sin(BLOCK_TILT_RAD / 2), np.cos(BLOCK_TILT_RAD / 2)
        hx, hy, hz = BLOCK_HALF_M
        return (
            f'<body name="eraser" pos="{HANDLE_CENTRE[0]} {HANDLE_CENTRE[1]} {HANDLE_CENTRE[2]}">'
            f'<geom name="eraser_handle" class="robot" type="box" size="{" ".join(map(str, HANDLE_HALF_M))}" '
            f'mass="0.01" rgba="0.15 0.3 0.6 1"/>'
            f'<body name="eraser_block" pos="{BLOCK_CENTRE[0] - HANDLE_CENTRE[0]} 0 '
            f'{BLOCK_CENTRE[2] - HANDLE_CENTRE[2]}" quat="{c} 0 {s} 0">'
            f'<geom name="eraser_body" class="robot" type="box" size="{hx} {hy} {hz}" '
            f'mass="{ERASER_MASS_KG - 0.01}" rgba="0.15 0.3 0.6 1" contype="0" conaffinity="0"/>'
            f'<geom name="eraser_pad" class="robot" type="box" pos="0 0 {hz + PAD_HALF_M[2]}" '
            f'size="{" ".join(map(str, PAD_HALF_M))}" mass="0.0001" material="felt" friction="0.3 0.01 0.001"/>'
            f'</body></body>')

    def contact_pairs_xml(self) -> str:
        return "".join(f'<pair geom1="eraser_handle" geom2="{side}_finger_pad" condim="3" '
                       f'friction="0.8 0.8 0.005 0.0001 0.0001" solref="0.004 1"/>'
                       for side in ("left", "right"))

    def objects_xml(self) -> str:
        bx, by, bz = BOARD_HALF_M
        marks = "".join(
            f'<geom name="mark_{i}" class="visual" type="box" pos="0 0 {bz + MARK_HALF_M[2]}" '
            f'size="{" ".join(map(str, MARK_HALF_M))}" rgba="{MARK_COLOURS[i % 3]}"/>'
            for i in range(NUM_MARKS))
        return (f'<body name="board" mocap="true" pos="0.3 -0.2 {TABLE_TOP_Z + bz}">'
                f'<geom name="board_geom" class="world" type="box" size="{bx} {by} {bz}" material="board"/>'
                f'{marks}</body>')

    def bind(self, model):
        self._board = model.body("board").id
        self._board_mocap = int(model.body_mocapid[self._board])
        self._marks = [model.geom(f"mark_{i}").id for i in range(NUM_MARKS)]
        self._pad = model.geom("eraser_pad").id
        self._pad_set = {self._pad}
        self._board_set = {model.geom("board_geom").id}
        self.erased = np.zeros(NUM_MARKS, dtype=bool)
        self.mark_xy = np.zeros((NUM_MARKS, 2))   # in the board frame [m]
        self.pad_force_n = 0.0
        super().bind(model)

    def object_geom_ids(self, model):
        return [model.geom("board_geom").id]

    def reset(self, model, data, rng):
        centre = np.array([rng.uniform(*BOARD_X), rng.uniform(*BOARD_Y), TABLE_TOP_Z + BOARD_HALF_M[2]])
        data.mocap_pos[self._board_mocap] = centre
        data.mocap_quat[self._board_mocap] = [1.0, 0.0, 0.0, 0.0]
        region = np.array([rng.uniform(-s, s) for s in MARK_REGION_SLACK_M])
        for i, g in enumerate(self._marks):
            xy = region + [rng.uniform(-h, h) for h in MARK_REGION_HALF_M]
            self.mark_xy[i] = xy
            yaw = rng.uniform(-np.pi, np.pi)
            model.geom_pos[g] = [xy[0], xy[1], BOARD_HALF_M[2] + MARK_HALF_M[2]]
            model.geom_quat[g] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            model.geom_rgba[g] = [float(v) for v in MARK_COLOURS[int(rng.integers(3))].split()]
        self.erased[:] = False
        self.pad_force_n = 0.0
        mujoco.mj_kinematics(model, data)

    def rearrange(self, model, data, rng, version=REARRANGE_VERSION):
        """The board moved aside, to the table's far edge (in view, past the strokes' reach): the
        strokes made for it go through the air (every version)."""
        aside = [rng.uniform(*ASIDE_X), rng.uniform(*ASIDE_Y), TABLE_TOP_Z + BOARD_HALF_M[2]]
        data.mocap_pos[self._board_mocap] = aside
        mujoco.mj_kinematics(model, data)

    def on_control_tick(self, model, data):
        self.pad_force_n = contact_normal_force(model, data, self._pad_set, self._board_set)
        if self.pad_force_n < self.erase_force_n:
            return
        pad_frame = data.geom_xmat[self._pad].reshape(3, 3)
        pad_pos = data.geom_xpos[self._pad]
        for i, g in enumerate(self._marks):
            if self.erased[i]:
                continue
            local = pad_frame.T @ (data.geom_xpos[g] - pad_pos)
            if abs(local[0]) <= PAD_HALF_M[0] and abs(local[1]) <= PAD_HALF_M[1]:
                self.erased[i] = True
                model.geom_pos[g][2] = BOARD_HALF_M[2] - HIDE_DEPTH_M

    def marks_left(self) -> int:
        return int(NUM_MARKS - self.erased.sum())

    def object_state(self, model, data):
        names = ["board"] + [f"mark_{i}" for i in range(NUM_MARKS)]
        poses = body_pose(data, self._board)
        for g in self._marks:
            poses += [float(v) for v in data.geom_xpos[g]]
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
            poses += [float(v) for v in quat]
        return {"names": names, "poses": poses,
                "values": {"marks_left": float(self.marks_left()), "pad_force_n": self.pad_force_n}}

    def success(self, model, data) -> bool:
        return self.marks_left() == 0

    def targets(self, model, data) -> dict:
        """The board centre and half size, the board surface height, the marks (world xy) left."""
        centre = data.xpos[self._board].copy()
        marks = np.array([centre[:2] + xy for xy in self.mark_xy])
        return {"board_centre": centre, "board_half": np.array(BOARD_HALF_M),
                "surface_z": float(centre[2] + BOARD_HALF_M[2]),
                "marks_xy": marks, "erased": self.erased.copy()}
