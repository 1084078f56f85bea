"""`microwave`: a microwave oven on the table whose hinged door the gripper opens by its handle.

The cabinet (26 x 34 x 20 cm) stands on the table facing the robot. Its door (22 x 18 cm,
0.6 kg) hangs on a vertical hinge at its left edge (+y, as the robot sees it) and opens toward
the robot. A vertical bar handle stands HANDLE_STANDOFF_M proud of the door near its free
edge: held with the tool pointing forward, the fingers open along ~world y and close on the
bar from either side (the bar is round, so it turns between the pads as the door swings).

The hinge has viscous damping and a closing spring whose rest angle lies HINGE_PRELOAD_RAD
behind the closed stop: a closed door is held shut, an opened one swings back once released.
So the torque the arm feels depends on the door angle (the spring: ~1.4 N*m at the hinge at
45 deg, ~7 N at the handle), on how fast the door moves (the damping), and on whether the
handle is held at all: a missed grasp pulls nothing.

The cabinet body's frame (`microwave`, a mocap body) has its origin on the table at the hinge
line, x pointing into the cabinet (away from the robot at yaw 0), z up. The door body's frame
turns about -z by the door angle (positive = open).

Randomised per episode: the cabinet's place (x, y of the hinge) and its yaw. The door starts
closed. Success: the door open >= SUCCESS_DEG.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks.base import REARRANGE_VERSION, Task, ToolUse, body_pose, yaw_quat

CABINET_HALF_M = (0.13, 0.17, 0.10)        # depth (x), width (y), height (z)
CABINET_CENTRE = (0.13, -0.16, 0.101)      # in the cabinet frame: the hinge sits 1 cm in from its left side
DOOR_WIDTH_M = 0.22
DOOR_HALF_M = (0.008, DOOR_WIDTH_M / 2, 0.09)
DOOR_CENTRE = (-0.009, -DOOR_WIDTH_M / 2, 0.102)   # in the door frame: 1 mm in front of the cabinet
DOOR_MASS_KG = 0.6
HANDLE_RADIUS_M = 0.009
HANDLE_HALF_LENGTH_M = 0.055
HANDLE_STANDOFF_M = 0.03                   # from the door's outer face to the bar's axis
HANDLE_INSET_M = 0.02                      # from the door's free edge to the bar's axis
HANDLE_IN_DOOR = (DOOR_CENTRE[0] - DOOR_HALF_M[0] - HANDLE_STANDOFF_M, -(DOOR_WIDTH_M - HANDLE_INSET_M),
                  DOOR_CENTRE[2])          # the bar's centre in the door frame [m]
HINGE_STIFFNESS_NM_RAD = 1.5
HINGE_PRELOAD_RAD = 0.15                   # the spring's rest angle lies this far behind closed
HINGE_DAMPING_NMS_RAD = 0.5
HINGE_FRICTION_NM = 0.02
DOOR_MAX_RAD = 1.75                        # the door's open stop (~100 deg)
SUCCESS_DEG = 45.0
HINGE_X = (0.39, 0.43)                     # m, where the hinge line stands (randomised inside these)
HINGE_Y = (-0.12, -0.06)
YAW = (-0.15, 0.15)                        # rad
BACK_M = (0.04, 0.06)                      # m, the cabinet moved back so the handle is missed (rearrange)
AJAR_DEG = (5.0, 35.0)                     # the door held open this far, the handle where it was (rearrange 2)


def door_rotation(yaw: float, angle: float) -> np.ndarray:
    """3x3 world rotation of the door frame: the cabinet's yaw, the door turned about -z."""
    c, s = np.cos(yaw - angle), np.sin(yaw - angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def handle_position(hinge, yaw: float, angle: float) -> np.ndarray:
    """Where the handle bar's centre is [m, world] with the door open by `angle` [rad]; `hinge`
    is the cabinet frame's origin (world) and `yaw` its yaw [rad]."""
    return np.asarray(hinge, float) + door_rotation(yaw, angle) @ np.array(HANDLE_IN_DOOR)


def door_outward_normal(yaw: float, angle: float) -> np.ndarray:
    """The door's outer face normal (world), pointing away from the cabinet."""
    return door_rotation(yaw, angle) @ np.array([-1.0, 0.0, 0.0])


@dataclass
class MicrowaveTask(Task):
    name: str = "microwave"
    instructions: tuple[str, ...] = ("open the microwave door",)
    # Tool pointing forward and a little down (fingers open along ~world y, across the vertical
    # bar); the tip is the grasp point between the pads, 2 cm in from the fingertips (the pads
    # meet at hand y = 0.006, robot_mjcf.py).
    tool: ToolUse = field(default_factory=lambda: ToolUse(
        direction=(1.0, 0.0, -0.5), tip_offset=(0.0, 0.006, -0.02), home_tip=(0.25, -0.2, 0.47)))
    success_deg: float = SUCCESS_DEG

    def assets_xml(self) -> str:
        return ('<material name="microwave" rgba="0.86 0.86 0.84 1" reflectance="0"/>'
                '<material name="microwave_door" rgba="0.22 0.23 0.25 1" reflectance="0"/>')

    def objects_xml(self) -> str:
        cx, cy, cz = CABINET_CENTRE
        hx, hy, hz = CABINET_HALF_M
        dx, dy, dz = DOOR_CENTRE
        bx, by, bz = HANDLE_IN_DOOR
        door_face_x = dx - DOOR_HALF_M[0]
        # the cavity (seen once the door opens) and the control panel right of the door
        cavity = (f'<geom class="visual" type="box" pos="-0.0004 {-DOOR_WIDTH_M / 2 + 0.005} {dz}" '
                  f'size="0.0003 {DOOR_WIDTH_M / 2 - 0.02} {DOOR_HALF_M[2] - 0.015}" rgba="0.08 0.07 0.06 1"/>')
        panel_from, panel_to = cy - hy, -DOOR_WIDTH_M - 0.005   # y: the cabinet's right side .. the door
        panel = (f'<geom class="visual" type="box" pos="-0.0006 {(panel_from + panel_to) / 2} {dz}" '
                 f'size="0.0005 {(panel_to - panel_from) / 2 - 0.01} {DOOR_HALF_M[2] - 0.01}" '
                 f'rgba="0.35 0.36 0.4 1"/>')
        window = (f'<geom class="visual" type="box" pos="{door_face_x - 0.0003} {dy + 0.01} {dz}" '
                  f'size="0.0003 {DOOR_HALF_M[1] - 0.045} {DOOR_HALF_M[2] - 0.025}" rgba="0.05 0.06 0.08 1"/>')
        posts = "".join(
            f'<geom name="handle_post_{i}" class="world" type="capsule" '
            f'fromto="{door_face_x} {by} {bz + s * (HANDLE_HALF_LENGTH_M - 0.006)} '
            f'{bx} {by} {bz + s * (HANDLE_HALF_LENGTH_M - 0.006)}" size="0.005" mass="0.01" '
            f'rgba="0.75 0.76 0.78 1"/>'
            for i, s in enumerate((-1, 1)))
        return (
            f'<body name="microwave" mocap="true" pos="0.41 -0.09 {TABLE_TOP_Z}">'
            f'<geom name="cabinet" class="world" type="box" pos="{cx} {cy} {cz}" size="{hx} {hy} {hz}" '
            f'material="microwave"/>{cavity}{panel}'
            f'<body name="door">'
            f'<joint name="door_hinge" type="hinge" axis="0 0 -1" range="0 {DOOR_MAX_RAD}" '
            f'stiffness="{HINGE_STIFFNESS_NM_RAD}" springref="{-HINGE_PRELOAD_RAD}" '
            f'damping="{HINGE_DAMPING_NMS_RAD}" frictionloss="{HINGE_FRICTION_NM}" armature="0.001"/>'
            f'<geom name="door_panel" class="world" type="box" pos="{dx} {dy} {dz}" '
            f'size="{" ".join(map(str, DOOR_HALF_M))}" mass="{DOOR_MASS_KG}" material="microwave_door"/>'
            f'{window}'
            f'<geom name="handle_bar" class="world" type="capsule" '
            f'fromto="{bx} {by} {bz - HANDLE_HALF_LENGTH_M} {bx} {by} {bz + HANDLE_HALF_LENGTH_M}" '
            f'size="{HANDLE_RADIUS_M}" mass="0.03" rgba="0.75 0.76 0.78 1"/>'
            f'{posts}</body></body>')

    def bind(self, model):
        self._cabinet = model.body("microwave").id
        self._cabinet_mocap = int(model.body_mocapid[self._cabinet])
        self._door = model.body("door").id
        self._door_qpos = int(model.jnt_qposadr[model.joint("door_hinge").id])
        self._door_dof = int(model.jnt_dofadr[model.joint("door_hinge").id])
        self._handle = model.geom("handle_bar").id
        self._pads = (model.geom("left_finger_pad").id, model.geom("right_finger_pad").id)
        self.hinge = np.array([0.41, -0.09, TABLE_TOP_Z])
        self.yaw = 0.0
        super().bind(model)

    def object_geom_ids(self, model):
        bodies = (self._cabinet, self._door)
        return [g for g in range(model.ngeom)
                if int(model.geom_bodyid[g]) in bodies and model.geom_contype[g] != 0]

    # The latch: while `latch_rad` is set the door is held at that angle (set again at every
    # control tick), as a hand holds it; with `latch_until_held` it lets go once the gripper
    # holds the handle. Probes set it and let go at a fixed step; rearranged scenes use it.
    latch_rad = None
    latch_until_held = False

    def reset(self, model, data, rng):
        self.latch_rad, self.latch_until_held = None, False
        self.yaw = float(rng.uniform(*YAW))
        self.hinge = np.array([rng.uniform(*HINGE_X), rng.uniform(*HINGE_Y), TABLE_TOP_Z])
        self.place(model, data, self.hinge, self.yaw)

    def rearrange(self, model, data, rng, version=REARRANGE_VERSION):
        """Version 1: the cabinet moved straight back (along its own depth): the fingers close
        short of the handle and the pulls made for it pull nothing. Its back then stands past
        the table's far edge by up to ~8 cm (it is fixed in place, and that edge is at the top
        of the frame). Version 2 does that for half of the draws; for the other half the door
        stands open by AJAR_DEG with the cabinet turned about the hinge by as much, so the door
        and its handle stand where the closed door stood: the same grasps and pulls meet a
        spring wound further, the door held (latched) until the gripper holds the handle."""
        if version >= 2 and rng.random() < 0.5:
            ajar = np.radians(rng.uniform(*AJAR_DEG))
            self.place(model, data, self.hinge, self.yaw + ajar, ajar)
            self.latch_rad, self.latch_until_held = ajar, True
            return
        back = rng.uniform(*BACK_M) * np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])
        self.place(model, data, self.hinge + back, self.yaw)

    def on_control_tick(self, model, data):
        if self.latch_rad is None:
            return
        if self.latch_until_held and self.handle_held(data):
            self.latch_rad = None
            return
        data.qpos[self._door_qpos] = self.latch_rad
        data.qvel[self._door_dof] = 0.0

    def place(self, model, data, hinge, yaw: float, door_angle_rad: float = 0.0) -> None:
        """Put the cabinet's hinge at `hinge` (world) turned by `yaw`, the door at an angle, at
        rest: for reset and for scripted tests."""
        self.hinge = np.array(hinge, dtype=float)
        self.yaw = float(yaw)
        data.mocap_pos[self._cabinet_mocap] = self.hinge
        data.mocap_quat[self._cabinet_mocap] = yaw_quat(self.yaw)
        data.qpos[self._door_qpos] = door_angle_rad
        data.qvel[self._door_dof] = 0.0
        mujoco.mj_kinematics(model, data)

    def door_angle_rad(self, data) -> float:
        return float(data.qpos[self._door_qpos])

    def door_angle_deg(self, data) -> float:
        return float(np.degrees(self.door_angle_rad(data)))

    def handle_held(self, data) -> bool:
        """Whether both finger pads touch the handle bar right now (it is in the grip)."""
        touching = set()
        for i in range(data.ncon):
            a, b = int(data.contact.geom1[i]), int(data.contact.geom2[i])
            if self._handle in (a, b):
                touching.add(b if a == self._handle else a)
        return all(p in touching for p in self._pads)

    def object_state(self, model, data):
        return {"names": ["microwave", "door"],
                "poses": body_pose(data, self._cabinet) + body_pose(data, self._door),
                "values": {"door_angle_deg": self.door_angle_deg(data),
                           "handle_held": float(self.handle_held(data))}}

    def success(self, model, data) -> bool:
        return self.door_angle_deg(data) >= self.success_deg

    def targets(self, model, data) -> dict:
        """The hinge (the cabinet frame's origin, world) and the cabinet's yaw, the door angle,
        where the handle bar's centre is now, the door's outer normal and the cabinet's front
        direction (into it), its half size."""
        angle = self.door_angle_rad(data)
        return {"hinge": self.hinge.copy(), "yaw": self.yaw, "door_angle_rad": angle,
                "handle_centre": handle_position(self.hinge, self.yaw, angle),
                "door_normal": door_outward_normal(self.yaw, angle),
                "into_cabinet": door_outward_normal(self.yaw, 0.0) * -1.0,
                "cabinet_half": np.array(CABINET_HALF_M)}
