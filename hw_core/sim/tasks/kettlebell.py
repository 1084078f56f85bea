"""`kettlebell`: three visually distinct kettlebells of 2.3, 4.5 and 6.8 kg on the table.

Each is a cast-iron ball (radius from its mass at 7200 kg/m^3, the handle taking ~15 %), a flat
base that is its only contact with the table, and a handle; colour and size tell them apart.
Pushing one slides it against Coulomb friction mu m g (mu = 0.35: ~7.9, 15.5 and 23.3 N), so
each gives a clearly different resistance. The base is wide enough that a push at ball height
slides rather than tips it (tipping needs a push above ~1.7 ball radii).

Randomised per episode: the order, positions (>= 0.17 m apart) and yaws of the three, and which
one is the target. Success: the target moved >= SUCCESS_DISTANCE_M horizontally from its start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks.base import REARRANGE_VERSION, Task, ToolUse, body_pose, set_free_pose, yaw_quat

MASSES_KG = (2.3, 4.5, 6.8)
COLOURS = ("0.30 0.75 0.25 1", "0.20 0.35 0.85 1", "0.85 0.15 0.12 1")
COLOUR_NAMES = ("green", "blue", "red")
IRON_DENSITY = 7200.0     # kg/m^3
BALL_MASS_SHARE = 0.85    # the rest is the handle
FRICTION = 0.35           # base on the table
BASE_HALF_HEIGHT_M = 0.004
SUCCESS_DISTANCE_M = 0.05
REGION_X = (0.25, 0.38)   # m, where the kettlebells are placed (reachable, see scene.py)
REGION_Y = (-0.40, -0.02)
MIN_SEPARATION_M = 0.17


def ball_radius(mass_kg: float) -> float:
    """Radius [m] of the iron ball of a kettlebell of `mass_kg`."""
    return float((BALL_MASS_SHARE * mass_kg / (IRON_DENSITY * 4.0 / 3.0 * np.pi)) ** (1.0 / 3.0))


def body_name(index: int) -> str:
    return f"kettlebell_{index}"


@dataclass
class KettlebellTask(Task):
    name: str = "kettlebell"
    instructions: tuple[str, ...] = tuple(f"push the {c} kettlebell" for c in COLOUR_NAMES)
    tool: ToolUse = field(default_factory=lambda: ToolUse(home_tip=(0.22, -0.2, 0.47)))
    success_distance_m: float = SUCCESS_DISTANCE_M

    def objects_xml(self) -> str:
        out = []
        for i, (mass, rgba) in enumerate(zip(MASSES_KG, COLOURS)):
            r = ball_radius(mass)
            zc = BASE_HALF_HEIGHT_M + r  # ball centre above the body origin (origin = base bottom)
            hx, top = 0.68 * r, zc + 1.35 * r
            out.append(
                f'<body name="{body_name(i)}" pos="{0.3 + 0.2 * i} 0.3 {TABLE_TOP_Z}">'
                f'<freejoint/>'
                f'<inertial pos="0 0 {zc:.5f}" mass="{mass}" diaginertia="{0.4 * mass * r * r:.6g} '
                f'{0.4 * mass * r * r:.6g} {0.4 * mass * r * r:.6g}"/>'
                f'<geom name="{body_name(i)}_base" class="world" type="cylinder" '
                f'pos="0 0 {BASE_HALF_HEIGHT_M}" size="{0.62 * r:.5f} {BASE_HALF_HEIGHT_M}" '
                f'friction="{FRICTION} 0.01 0.001" rgba="{rgba}"/>'
                f'<geom name="{body_name(i)}_ball" class="world" type="sphere" pos="0 0 {zc + 0.001:.5f}" '
                f'size="{r:.5f}" rgba="{rgba}"/>'
                f'<geom name="{body_name(i)}_handle" class="world" type="capsule" '
                f'fromto="{-hx:.5f} 0 {top:.5f} {hx:.5f} 0 {top:.5f}" size="{0.14 * r:.5f}" rgba="0.15 0.15 0.15 1"/>'
                + "".join(
                    f'<geom class="world" type="capsule" fromto="{s * hx:.5f} 0 {zc + 0.55 * r:.5f} '
                    f'{s * hx:.5f} 0 {top:.5f}" size="{0.14 * r:.5f}" rgba="0.15 0.15 0.15 1"/>'
                    for s in (-1, 1))
                + "</body>")
        return "".join(out)

    def bind(self, model: mujoco.MjModel) -> None:
        self._bodies = [model.body(body_name(i)).id for i in range(len(MASSES_KG))]
        super().bind(model)
        self.target_index = 0
        self.start_xy = np.zeros((len(MASSES_KG), 2))

    def object_geom_ids(self, model: mujoco.MjModel) -> list[int]:
        return [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in self._bodies]

    def reset(self, model, data, rng):
        spots = sample_spots(rng, len(MASSES_KG))
        order = rng.permutation(len(MASSES_KG))
        for spot, index in zip(spots, order):
            set_free_pose(model, data, body_name(int(index)), [spot[0], spot[1], TABLE_TOP_Z],
                          yaw_quat(rng.uniform(-np.pi, np.pi)))
        self.target_index = int(rng.integers(len(MASSES_KG)))
        mujoco.mj_kinematics(model, data)
        self.after_settle(model, data)

    def rearrange(self, model, data, rng, version=REARRANGE_VERSION):
        """Every kettlebell moved to another's spot (a cyclic shift, either way): each push made
        for one kettlebell meets another mass (every version)."""
        shift = int(rng.integers(1, len(MASSES_KG)))
        poses = [(data.xpos[b].copy(), data.xquat[b].copy()) for b in self._bodies]
        for i in range(len(MASSES_KG)):
            pos, quat = poses[(i + shift) % len(MASSES_KG)]
            set_free_pose(model, data, body_name(i), [pos[0], pos[1], TABLE_TOP_Z], quat)
        mujoco.mj_kinematics(model, data)
        self.after_settle(model, data)

    def after_settle(self, model, data):
        self.start_xy = np.array([data.xpos[b][:2] for b in self._bodies])

    def moved_m(self, data) -> np.ndarray:
        """(3,) horizontal distance [m] each kettlebell moved since the reset."""
        return np.linalg.norm(np.array([data.xpos[b][:2] for b in self._bodies]) - self.start_xy, axis=1)

    def object_state(self, model, data):
        moved = self.moved_m(data)
        values = {"target_index": float(self.target_index), "target_moved_m": float(moved[self.target_index])}
        values.update({f"moved_{i}_m": float(m) for i, m in enumerate(moved)})
        return {"names": [body_name(i) for i in range(len(MASSES_KG))],
                "poses": [v for b in self._bodies for v in body_pose(data, b)], "values": values}

    def success(self, model, data) -> bool:
        return bool(self.moved_m(data)[self.target_index] >= self.success_distance_m)

    def object_successes(self, model, data) -> np.ndarray:
        return self.moved_m(data) >= self.success_distance_m

    @property
    def target_object(self) -> int:
        return int(self.target_index)

    def targets(self, model, data) -> dict:
        """Each kettlebell: its ball centre [m], ball radius [m] and mass [kg]."""
        return {"kettlebells": [
            {"centre": data.xpos[b].copy() + np.array([0.0, 0.0, BASE_HALF_HEIGHT_M + ball_radius(m)]),
             "radius": ball_radius(m), "mass_kg": m}
            for b, m in zip(self._bodies, MASSES_KG)], "target_index": self.target_index}

    def place(self, model, data, index: int, xy, others_away: bool = True) -> None:
        """Put kettlebell `index` at xy (the others out of the way, at the table's far side if
        `others_away`): for scripted tests."""
        for i in range(len(MASSES_KG)):
            if i == index:
                pos = [xy[0], xy[1], TABLE_TOP_Z]
            elif others_away:
                pos = [0.62, 0.25 - 0.2 * i, TABLE_TOP_Z]
            else:
                continue
            set_free_pose(model, data, body_name(i), pos, [1.0, 0.0, 0.0, 0.0])
        data.qvel[:] = 0.0
        mujoco.mj_kinematics(model, data)
        self.start_xy = np.array([data.xpos[b][:2] for b in self._bodies])
        self.target_index = index


def sample_spots(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """`count` positions in the region, MIN_SEPARATION_M apart (bounded rejection sampling; a
    fixed row if it fails)."""
    for _ in range(200):
        spots = [np.array([rng.uniform(*REGION_X), rng.uniform(*REGION_Y)]) for _ in range(count)]
        if all(np.linalg.norm(a - b) >= MIN_SEPARATION_M for i, a in enumerate(spots) for b in spots[i + 1:]):
            return spots
    ys = np.linspace(REGION_Y[0], REGION_Y[1], count)
    return [np.array([np.mean(REGION_X), y]) for y in ys]
