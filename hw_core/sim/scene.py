"""The MuJoCo scene of one task: the OpenArm body, the right arm, a table, a head camera, the task.

World frame = the OpenArm body frame `body_link0` of the robot model's default mount ('body'):
z up (gravity along -z), x forward, y to the robot's left. The right arm's base link0 sits at
(0, -0.031, 0.698) m; the arm hangs down at q = 0. The table's top is TABLE_TOP_Z below the
shoulder by ~0.38 m, where the tool reaches x ~0.16..0.45 m, y ~-0.45..0.05 m, held 45 deg
down (checked with RobotModel FK/IK in tests/test_sim_scene.py).

Rendering: shadows and reflections off (DEPENDENCY_NOTES.md: ~2 ms per small frame on a CPU),
coarse tessellation, no multisampling (render.py supersamples instead).
Physics: 1 kHz, implicitfast integration (the motors' damping is integrated implicitly),
elliptic friction cones.
"""

from __future__ import annotations

import numpy as np

from hw_core.robot.description import Mount
from hw_core.sim.motors import actuators_xml
from hw_core.sim.robot_mjcf import (
    ROBOT_BIT, WORLD_BIT, robot_body_xml, robot_defaults_xml, robot_equality_xml,
)

PHYSICS_DT_S = 0.001          # 1 kHz physics
TABLE_TOP_Z = 0.32            # m, world z of the table's top surface
TABLE_X = (0.08, 0.72)        # m, the table's extent along x (front edge near the robot)
TABLE_Y = (-0.62, 0.38)       # m
HEAD_CAMERA = "head"
HEAD_CAMERA_POS = (0.04, -0.09, 1.12)    # m, on the body's head, looking down at the table
HEAD_CAMERA_TARGET = (0.34, -0.2, TABLE_TOP_Z)
HEAD_CAMERA_FOVY_DEG = 50.0


def _fmt(values) -> str:
    return " ".join(repr(round(float(v), 10)) for v in values)


def camera_xml(pos=HEAD_CAMERA_POS, target=HEAD_CAMERA_TARGET, fovy=HEAD_CAMERA_FOVY_DEG) -> str:
    """A fixed camera at `pos` looking at `target`, image up ~ world up."""
    forward = np.subtract(target, pos)
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    # MuJoCo cameras look along their -z; xyaxes = the camera's x (right) and y (up) axes.
    return (f'<camera name="{HEAD_CAMERA}" mode="fixed" pos="{_fmt(pos)}" '
            f'xyaxes="{_fmt(right)} {_fmt(up)}" fovy="{fovy}"/>')


def world_defaults_xml() -> str:
    return (f'<default class="world"><geom contype="{WORLD_BIT}" conaffinity="{WORLD_BIT | ROBOT_BIT}" '
            f'friction="0.3 0.01 0.001" solref="0.004 1" solimp="0.95 0.99 0.001"/></default>'
            f'<default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>')


def floor_catcher_xml() -> str:
    """The floor's collision, for the task's objects only (the arm never reaches it): one pushed
    off the table fell without end, until its pose left the schema's range 14 s later. A body
    of its own, last in the world and not drawn (the drawn floor is body_and_table_xml's): a
    collision geom among the world body's own changes the order in which MuJoCo finds the
    contacts, and box_pivot's and wipe's episodes then drifted (chaotically, up to 2 rad) from
    the ones recorded before, the data of the shipped models. So placed, it changes nothing
    until an object reaches it."""
    return (f'<body name="floor_catcher"><geom name="floor_collision" class="world" type="plane" '
            f'size="3 3 0.1" group="3" rgba="0 0 0 0" contype="{WORLD_BIT}" conaffinity="{WORLD_BIT}"/></body>')


def body_and_table_xml() -> str:
    """The OpenArm body (visual only: the arm's shoulder sits against it), the table, the floor
    as it is drawn (floor_catcher_xml makes it solid)."""
    x0, x1 = TABLE_X
    y0, y1 = TABLE_Y
    top = TABLE_TOP_Z
    legs = "".join(
        f'<geom class="visual" type="box" pos="{_fmt([x, y, (top - 0.03) / 2])}" '
        f'size="0.02 0.02 {_fmt([(top - 0.03) / 2])}" rgba="0.45 0.33 0.22 1"/>'
        for x in (x0 + 0.04, x1 - 0.04) for y in (y0 + 0.04, y1 - 0.04))
    return (
        '<geom name="floor" class="visual" type="plane" size="3 3 0.1" material="floor"/>'
        # The body: a column with the two shoulders at z ~0.7, and a head on top.
        '<geom name="body_column" class="visual" type="box" pos="-0.04 0 0.38" size="0.06 0.028 0.38" '
        'rgba="0.25 0.26 0.28 1"/>'
        '<geom name="body_head" class="visual" type="box" pos="-0.02 -0.03 0.98" size="0.05 0.09 0.14" '
        'rgba="0.2 0.2 0.22 1"/>'
        f'<geom name="table" class="world" type="box" pos="{_fmt([(x0 + x1) / 2, (y0 + y1) / 2, top - 0.015])}" '
        f'size="{_fmt([(x1 - x0) / 2, (y1 - y0) / 2, 0.015])}" material="table"/>'
        + legs
    )


def assets_xml() -> str:
    return ('<texture name="floor" type="2d" builtin="checker" rgb1="0.55 0.55 0.55" rgb2="0.5 0.5 0.5" '
            'width="64" height="64"/>'
            '<material name="floor" texture="floor" texrepeat="8 8" reflectance="0"/>'
            '<material name="table" rgba="0.62 0.5 0.38 1" reflectance="0"/>')


def build_scene_xml(task, mount: Mount | str | None = None, joint_friction: bool = True,
                    with_objects: bool = True) -> str:
    """The MJCF text of `task`'s scene (a hw_core.sim.tasks Task). with_objects=False leaves
    the task's objects out (the arm, its held tool, the table and the camera stay): the scene
    of a free-motion replay."""
    return f"""<mujoco model="hapticworld_{task.name}">
  <compiler angle="radian" autolimits="true" balanceinertia="true"/>
  <option timestep="{PHYSICS_DT_S}" integrator="implicitfast" cone="elliptic" impratio="1"/>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="6" numquads="1"/>
    <global offwidth="512" offheight="512"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
  </visual>
  <default>{robot_defaults_xml()}{world_defaults_xml()}</default>
  <asset>{assets_xml()}{task.assets_xml()}</asset>
  <worldbody>
    <light name="top" pos="0.3 -0.2 1.6" dir="0 0 -1" directional="true" castshadow="false"
           diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
    {camera_xml()}
    {body_and_table_xml()}
    {robot_body_xml(mount, task.hand_tool_xml(), joint_friction)}
    {task.objects_xml() if with_objects else ''}
    {floor_catcher_xml()}
  </worldbody>
  <contact>{task.contact_pairs_xml()}</contact>
  <equality>{robot_equality_xml()}</equality>
  <actuator>{actuators_xml()}</actuator>
</mujoco>
"""


def load_model(task, mount: Mount | str | None = None, joint_friction: bool = True, with_objects: bool = True):
    """Compile the scene: a mujoco.MjModel."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_scene_xml(task, mount, joint_friction, with_objects))
