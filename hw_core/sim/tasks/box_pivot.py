"""`box_pivot`: push a lying box against a fixture so that it pivots upright.

The box (16 x 7 x 6 cm, 0.3 kg) lies with its long axis along the push direction u, its far
end against the fixture: a low lip (4 mm) fixed to the table that stops the box's far bottom
edge from sliding. A push on the box's near face, toward the fixture, turns the box about that
edge: the near end lifts, and past ~69 deg (tan = length / height) the box falls the rest of
the way by itself and stands on its former far end face (~85 deg: it leans on the lip).

The friction cone: at tilt theta the near face's inward normal is (cos theta u - sin theta z).
A push that follows it (an arc about the pivot, play.py Motions.pivot, closed loop on the tilt)
turns the box upright (about 4 times in 5 from the scripted start; a contact-rich, sensitive
motion); a horizontal push at the top edge leaves the cone of the finger-box contact
(mu = 0.7, ~35 deg) once the box tilts: the finger slips over the edge and the box falls back.
Released halfway, it falls back too.

Randomised per episode: the pivot position (x, y) and the yaw of the whole setup.
Success: the box's long axis stands >= UPRIGHT_DEG above horizontal and the box is at rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks.base import REARRANGE_VERSION, Task, ToolUse, body_pose, set_free_pose, yaw_quat

BOX_HALF_M = (0.08, 0.035, 0.03)   # along u (long), across, up
BOX_MASS_KG = 0.3
BOX_FRICTION = 0.5                 # on the table; the finger pads' 0.7 wins at the finger contact
LIP_HALF_M = (0.004, 0.07, 0.002)  # the fixture: a lip 8 mm deep, 14 cm wide, 4 mm tall
PUSH_HEIGHT_M = 0.036              # where on the near face a pivoting push lands (0.6 of its height)
UPRIGHT_DEG = 75.0
AT_REST_M_S = 0.05
PIVOT_X = (0.36, 0.40)             # m, where the pivot edge lies (the box is nearer the robot)
PIVOT_Y = (-0.30, -0.12)
YAW = (-0.25, 0.25)                # rad
AWAY_X, AWAY_Y = (0.56, 0.62), (-0.56, -0.46)   # m, the box moved out of the way (rearrange)
BESIDE_M = (0.10, 0.15)            # m, the box moved sideways off the push's path (rearrange, version 2)


@dataclass
class BoxPivotTask(Task):
    name: str = "box_pivot"
    instructions: tuple[str, ...] = ("pivot the box upright",)
    tool: ToolUse = field(default_factory=lambda: ToolUse(home_tip=(0.18, -0.2, 0.47)))

    def assets_xml(self) -> str:
        return '<material name="box" rgba="0.93 0.62 0.18 1" reflectance="0"/>'

    def objects_xml(self) -> str:
        hx, hy, hz = BOX_HALF_M
        lx, ly, lz = LIP_HALF_M
        return (
            f'<body name="box" pos="0.3 -0.2 {TABLE_TOP_Z + hz}"><freejoint/>'
            f'<geom name="box_geom" class="world" type="box" size="{hx} {hy} {hz}" mass="{BOX_MASS_KG}" '
            f'material="box" friction="{BOX_FRICTION} 0.01 0.001"/>'
            # a stripe on the top face, so the box's orientation shows in the image
            f'<geom class="visual" type="box" pos="0 0 {hz}" size="{hx * 0.9} {hy * 0.25} 0.0008" '
            f'rgba="0.35 0.2 0.05 1"/></body>'
            f'<body name="fixture" mocap="true" pos="0.4 -0.2 {TABLE_TOP_Z + lz}">'
            f'<geom name="fixture_geom" class="world" type="box" size="{lx} {ly} {lz}" '
            f'rgba="0.3 0.3 0.35 1"/></body>'
        )

    def bind(self, model):
        self._box = model.body("box").id
        self._fixture = model.body("fixture").id
        self._fixture_mocap = int(model.body_mocapid[self._fixture])
        super().bind(model)
        self.pivot = np.array([0.38, -0.2, TABLE_TOP_Z])
        self.yaw = 0.0

    def object_geom_ids(self, model):
        return [model.geom("box_geom").id, model.geom("fixture_geom").id]

    @property
    def push_direction(self) -> np.ndarray:
        """u: the horizontal direction from the box toward the fixture."""
        return np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])

    def reset(self, model, data, rng):
        self.yaw = float(rng.uniform(*YAW))
        self.pivot = np.array([rng.uniform(*PIVOT_X), rng.uniform(*PIVOT_Y), TABLE_TOP_Z])
        self.arrange(model, data)

    def arrange(self, model, data) -> None:
        """Box lying against the fixture at the current pivot and yaw."""
        u = self.push_direction
        hx, _, hz = BOX_HALF_M
        gap = 0.0005
        box_centre = self.pivot - u * hx + np.array([0.0, 0.0, hz])
        set_free_pose(model, data, "box", box_centre, yaw_quat(self.yaw))
        data.mocap_pos[self._fixture_mocap] = self.pivot + u * (LIP_HALF_M[0] + gap) + [0, 0, LIP_HALF_M[2]]
        data.mocap_quat[self._fixture_mocap] = yaw_quat(self.yaw)
        mujoco.mj_kinematics(model, data)

    def rearrange(self, model, data, rng, version=REARRANGE_VERSION):
        """The box moved out of the way (the fixture stays): the pushes made for it meet
        nothing, or the fixture's lip. Version 1 puts it in the table's far corner; version 2
        does so for half of the draws and for the other half slides it sideways, off the push's
        path but still beside the fixture and in the middle of the frame (the probe's "away"
        spot is the corner). `pivot`, `yaw` and `targets()` stay the fixture's (what the play
        aimed at); a replay reads none of them."""
        if version >= 2 and rng.random() < 0.5:
            across = np.array([-np.sin(self.yaw), np.cos(self.yaw), 0.0])
            side = rng.choice((-1.0, 1.0)) * rng.uniform(*BESIDE_M)
            centre = self.pivot - self.push_direction * BOX_HALF_M[0] + across * side + [0.0, 0.0, BOX_HALF_M[2]]
            set_free_pose(model, data, "box", centre, yaw_quat(self.yaw))
        else:
            away = [rng.uniform(*AWAY_X), rng.uniform(*AWAY_Y), TABLE_TOP_Z + BOX_HALF_M[2]]
            set_free_pose(model, data, "box", away, yaw_quat(rng.uniform(*YAW)))
        mujoco.mj_kinematics(model, data)

    def tilt_deg(self, data) -> float:
        """Elevation of the box's long axis above the horizontal [deg]: 0 lying, 90 upright."""
        axis = data.xmat[self._box].reshape(3, 3)[:, 0]
        return float(np.degrees(np.arcsin(np.clip(abs(axis[2]), 0.0, 1.0))))

    def box_speed(self, model, data) -> float:
        """Largest point speed of the box [m/s] (linear + angular * half length)."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, self._box, vel, 0)
        return float(np.linalg.norm(vel[3:]) + np.linalg.norm(vel[:3]) * BOX_HALF_M[0])

    def object_state(self, model, data):
        return {"names": ["box", "fixture"],
                "poses": body_pose(data, self._box) + body_pose(data, self._fixture),
                "values": {"tilt_deg": self.tilt_deg(data), "box_speed_m_s": self.box_speed(model, data)}}

    def success(self, model, data) -> bool:
        return self.tilt_deg(data) >= UPRIGHT_DEG and self.box_speed(model, data) < AT_REST_M_S

    def targets(self, model, data) -> dict:
        """The box's near top edge and far bottom edge (centres, where they are now) [m], the
        push direction u, the pivot the box was set against, the tilt."""
        hx, _, hz = BOX_HALF_M
        frame = data.xmat[self._box].reshape(3, 3)
        near_top_edge = data.xpos[self._box] + frame @ np.array([-hx, 0.0, hz])
        far_bottom_edge = data.xpos[self._box] + frame @ np.array([hx, 0.0, -hz])
        return {"near_top_edge": near_top_edge, "far_bottom_edge": far_bottom_edge,
                "push_direction": self.push_direction,
                "pivot": self.pivot.copy(), "tilt_deg": self.tilt_deg(data),
                "box_centre": data.xpos[self._box].copy(), "box_half": np.array(BOX_HALF_M)}


def pivot_corner(pivot: np.ndarray, u: np.ndarray, theta: float,
                 height_m: float = PUSH_HEIGHT_M) -> tuple[np.ndarray, np.ndarray]:
    """Where the point `height_m` up the box's near face is when the box has turned by theta
    [rad] about the pivot, and the near face's inward normal there (the push inside the
    friction cone)."""
    length = 2 * BOX_HALF_M[0]
    z = np.array([0.0, 0.0, 1.0])
    point = pivot + u * (-length * np.cos(theta) + height_m * np.sin(theta)) \
        + z * (length * np.sin(theta) + height_m * np.cos(theta))
    normal = u * np.cos(theta) - z * np.sin(theta)
    return point, normal
