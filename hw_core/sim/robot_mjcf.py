"""The OpenArm v10 right arm as MJCF, built from the project's description figures.

Everything physical comes from hw_core/robot/data/openarm_v10_right.json through
hw_core.robot.description: the joint origins, axes and limits, every link's mass, centre of mass
and inertia (the same figures as the generated URDF and RobotModel), the motor armature of
plant.json and the joints' friction (openarm_teleop's Coulomb Fc and viscous Fv terms; the tanh
shaping and the constant bias Fo are left out). The geometry is primitive: a capsule along each
link from its joint to the next joint, a box palm and two box fingers.

The gripper. The description turns the two fingers into one rigid body spinning about the hand
z axis, which is right for gravity but cannot grasp. Here the gripper is a hinge `gripper` in
motor radians (0 closed, -1.0472 open) on a light rotor, and each finger is a slide joint tied
to it by an equality constraint: opening [m] = gripper [rad] * FINGER_M_PER_RAD, the linear map
of the description (0.044 m at -1.0472 rad). The fingers keep the description's masses and
inertias; they move apart symmetrically, so their common centre of mass stays where the
description has it and the arm's gravity is unchanged. A squeeze of F [N] on each finger shows on
the gripper motor as 2 F |FINGER_M_PER_RAD| [N*m].

Frames: link0 sits on the mount (default: the OpenArm body mount, i.e. the world frame is the
body frame `body_link0`, gravity along -z). A site `tcp` marks hand_tcp.
"""

from __future__ import annotations

import math

from hw_core.robot.description import (
    ARM_JOINTS, Mount, fingers_as_one_body, load_data, load_plant_data, resolve_mount,
)

# Contact categories (MuJoCo contype / conaffinity bits): robot geoms touch the world, not each other.
ROBOT_BIT = 1
WORLD_BIT = 2

ROTOR_MASS_KG = 1e-4  # the gripper rotor body; its inertia is the motor armature on the hinge

# Capsule radius [m] per link, by motor size; the palm and finger boxes in the hand frame.
LINK_RADIUS_M = {"link0": 0.045, "link1": 0.042, "link2": 0.040, "link3": 0.036, "link4": 0.034,
                 "link5": 0.030, "link6": 0.028, "link7": 0.030}
PALM_HALF_M = (0.030, 0.045, 0.018)        # box half sizes, centred at hand z = 0.018
FINGER_HALF_M = (0.010, 0.006, 0.0225)     # box half sizes, centred at hand z = 0.0575 (tip at 0.08)
FINGER_CENTRE_Z_M = 0.0575


def _fmt(values) -> str:
    return " ".join(repr(round(float(v), 10)) for v in values)


def rpy_to_quat(rpy) -> tuple[float, float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) as a MuJoCo quaternion (w, x, y, z)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def finger_m_per_rad(data: dict | None = None) -> float:
    """Finger travel per gripper motor radian [m/rad] (negative: opening is negative rad)."""
    g = (data or load_data())["gripper"]
    return g["finger_open_m"] / g["motor_open_rad"]


def _inertial(link: dict) -> str:
    i = link["inertia"]
    full = (i["xx"], i["yy"], i["zz"], i["xy"], i["xz"], i["yz"])
    return (f'<inertial pos="{_fmt(link["com"])}" mass="{_fmt([link["mass"]])}" '
            f'fullinertia="{_fmt(full)}"/>')


def _capsule(name: str, to_xyz, radius: float, rgba: str) -> str:
    # A capsule from the link origin to the next joint; a very short one becomes a sphere.
    if math.dist((0, 0, 0), to_xyz) < 1e-4:
        return f'<geom name="{name}" type="sphere" size="{radius}" rgba="{rgba}" class="robot"/>'
    return (f'<geom name="{name}" type="capsule" fromto="0 0 0 {_fmt(to_xyz)}" size="{radius}" '
            f'rgba="{rgba}" class="robot"/>')


def robot_defaults_xml() -> str:
    """The <default> classes the arm uses (put inside the scene's <default>)."""
    return (f'<default class="robot"><geom contype="{ROBOT_BIT}" conaffinity="{WORLD_BIT}" '
            f'friction="0.6 0.01 0.001" solref="0.004 1" solimp="0.95 0.99 0.001"/></default>')


def robot_body_xml(mount: Mount | str | None = None, hand_children: str = "",
                   joint_friction: bool = True) -> str:
    """<body> of link0 and everything below it; `hand_children` is extra XML placed inside the
    hand body (e.g. a held tool)."""
    mount = resolve_mount(mount)
    data = load_data()
    armature = load_plant_data()["armature_kgm2"]
    links, joints, frames, gripper = data["links"], data["joints"], data["fixed_frames"], data["gripper"]
    friction = data["friction_tanh"]
    dark, light = "0.18 0.19 0.21 1", "0.80 0.81 0.83 1"

    # Where each link's capsule ends: its child joint's origin (link7: the hand origin).
    hand_in_link7 = [a + b for a, b in zip(frames["link8"]["xyz"], frames["hand"]["xyz"])]
    next_origin = {joints[j]["parent"]: joints[j]["xyz"] for j in ARM_JOINTS}
    next_origin["link7"] = hand_in_link7

    def joint_xml(index: int, name: str, j: dict) -> str:
        fric = (f' frictionloss="{friction["Fc"][index]}" damping="{friction["Fv"][index]}"'
                if joint_friction else "")
        return (f'<joint name="{name}" type="hinge" axis="{_fmt(j["axis"])}" '
                f'range="{_fmt([j["lower"], j["upper"]])}" armature="{armature[j["motor"]]}"{fric}/>')

    # The hand: palm, fingers on slides, the gripper rotor (at the fingers' common com, where
    # the URDF puts the gripper joint), the tcp site.
    travel = abs(gripper["finger_open_m"])
    f = data["fingers"]
    fingers = []
    for side, sign in (("left", 1), ("right", -1)):
        fd = f[f"{side}_finger"]
        # Pads: the right pad spans y -0.006..0.006 of the hand, the left 0.006..0.018: closed,
        # they touch at y = 0.006, the fingers' common centre of mass line.
        fingers.append(
            f'<body name="{side}_finger" pos="{_fmt(fd["origin"])}">'
            f'{_inertial(fd)}'
            f'<joint name="{side}_finger" type="slide" axis="0 {sign} 0" range="0 {travel}" '
            f'armature="0.0001"/>'
            f'<geom name="{side}_finger_pad" type="box" pos="0 0 {FINGER_CENTRE_Z_M - fd["origin"][2]}" '
            f'size="{_fmt(FINGER_HALF_M)}" rgba="{dark}" class="robot" friction="0.7 0.01 0.001"/>'
            f'</body>')
    _, fingers_com, _ = fingers_as_one_body(f)
    hand = (
        f'<body name="hand" pos="{_fmt(hand_in_link7)}">'
        f'{_inertial(links["hand"])}'
        f'<geom name="palm" type="box" pos="0 0 {PALM_HALF_M[2]}" size="{_fmt(PALM_HALF_M)}" '
        f'rgba="{dark}" class="robot"/>'
        f'<site name="tcp" pos="{_fmt(frames["hand_tcp"]["xyz"])}" size="0.004" rgba="1 0 0 0"/>'
        f'<body name="gripper_rotor" pos="{_fmt(fingers_com)}">'
        f'<inertial pos="0 0 0" mass="{ROTOR_MASS_KG}" diaginertia="1e-8 1e-8 1e-8"/>'
        f'<joint name="gripper" type="hinge" axis="{_fmt(gripper["axis"])}" '
        f'range="{_fmt([gripper["lower"], gripper["upper"]])}" armature="{armature[gripper["motor"]]}"'
        + (f' frictionloss="{friction["Fc"][7]}" damping="{friction["Fv"][7]}"' if joint_friction else "")
        + "/></body>"
        + "".join(fingers) + hand_children + "</body>"
    )

    # link0 .. link7, nested.
    body = hand
    for index in reversed(range(len(ARM_JOINTS))):
        name = ARM_JOINTS[index]
        j = joints[name]
        child = j["child"]
        colour = light if index % 2 == 0 else dark
        body = (f'<body name="{child}" pos="{_fmt(j["xyz"])}" quat="{_fmt(rpy_to_quat(j["rpy"]))}">'
                f'{_inertial(links[child])}{joint_xml(index, name, j)}'
                f'{_capsule(child + "_geom", next_origin[child], LINK_RADIUS_M[child], colour)}'
                f'{body}</body>')
    link0 = (f'<body name="link0" pos="{_fmt(mount.xyz)}" quat="{_fmt(rpy_to_quat(mount.rpy))}">'
             f'{_inertial(links["link0"])}'
             f'{_capsule("link0_geom", next_origin["link0"], LINK_RADIUS_M["link0"], dark)}'
             f'{body}</body>')
    return link0


def robot_equality_xml() -> str:
    """The equality constraints that tie both fingers to the gripper hinge."""
    c = finger_m_per_rad()
    return "".join(f'<joint joint1="{side}_finger" joint2="gripper" polycoef="0 {_fmt([c])} 0 0 0" '
                   f'solref="0.004 1"/>' for side in ("left", "right"))
