"""The probes' scenes and scripts: what each probe is (hw_core/sim/probes.py makes its episodes).

A Probe names its task, its variants in the order physics ranks their resistance (least →
most), the variant its commands are scripted in (`reference`), how each variant arranges the
objects after the reset (`arrange`), the scripted motion as (waypoint, phase) per step
(`script`, the play operator's motions), and the phases its resistance is measured over.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import mujoco
import numpy as np

from hw_core.sim.follower import SimWorld
from hw_core.sim.play import GRIPPER_OPEN_RAD, PlayOperator, Waypoint
from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks.base import set_free_pose, yaw_quat
from hw_core.sim.tasks.box_pivot import BOX_HALF_M, BoxPivotTask
from hw_core.sim.tasks.kettlebell import BASE_HALF_HEIGHT_M, MASSES_KG, KettlebellTask, ball_radius
from hw_core.sim.tasks.microwave import MicrowaveTask, handle_position
from hw_core.sim.tasks.wipe import BOARD_HALF_M, WipeTask

PROBE_VERSION = 1
PROBE_SEED = 0           # the reset every variant starts from (the arm's start pose)
SETTLE_STEPS = 3         # world steps at the start command after arranging, before step 0
LEAD_IN_STEPS = 10       # every probe starts holding still this long: a model's context (W−1 = 9
                         # frames) sees the scene at rest, and its first prediction comes before the motion


class ProbeError(RuntimeError):
    pass


@dataclass(frozen=True)
class Variant:
    name: str                 # file stem
    label: str                # for tables and plots
    contact: bool = True      # whether the motion meets the object in this variant


class Probe:
    """One probe: its variants (least → most resistance), its arrangement and its script."""

    task = ""
    name = ""
    question = ""
    variants: tuple[Variant, ...] = ()
    reference = ""            # the variant the commands are scripted in
    measure_phases = ("push",)

    def make_world(self, without_objects: bool = False, render: bool = True) -> SimWorld:
        return SimWorld(self.make_task(), image_sizes=(128, 64) if render else (),
                        without_objects=without_objects, render=render)

    def make_task(self):
        raise NotImplementedError

    def arrange(self, world: SimWorld, variant: Variant) -> None:
        """Put the objects where this variant has them (after the reset)."""
        raise NotImplementedError

    def script(self, world: SimWorld, op: PlayOperator) -> Iterable[tuple[Waypoint, str]]:
        """(waypoint, phase) per step, played in the reference variant (may read its state)."""
        raise NotImplementedError

    def before_step(self, world: SimWorld, k: int, events: dict) -> None:
        """Called before step k of every pass (e.g. a latch let go at a fixed step)."""

    def events_of(self, phases: list[str]) -> dict:
        """Step indices of the probe's events, from a scripted (list) motion's phases."""
        return {}

    def spec(self) -> dict:
        """What defines the probe (its cache key)."""
        return {"version": PROBE_VERSION, "task": self.task, "probe": self.name, "seed": PROBE_SEED,
                "settle_steps": SETTLE_STEPS, "lead_in_steps": LEAD_IN_STEPS, "variants": [v.__dict__ for v in self.variants],
                "reference": self.reference, "measure_phases": list(self.measure_phases), **self.parameters()}

    def parameters(self) -> dict:
        return {}

    def variant(self, name: str) -> Variant:
        return next(v for v in self.variants if v.name == name)


def staged(waypoints: Iterable[Waypoint], phase: str):
    return [(w, phase) for w in waypoints]


# ----------------------------------------------------------------------------- kettlebell
class KettlebellMasses(Probe):
    """The same push against each kettlebell, alone at the same place: each one's ball is placed
    so that its surface meets the push at the same point (the balls differ in size)."""

    task, name = "kettlebell", "masses"
    question = "the same push against each kettlebell (2.3 / 4.5 / 6.8 kg) at the same place"
    variants = tuple(Variant(f"mass_{m}kg", f"{m} kg") for m in MASSES_KG)
    reference = f"mass_{MASSES_KG[-1]}kg"
    contact_xy = (0.31, -0.16)
    direction = (0.0, -1.0, 0.0)
    push_height_m = BASE_HALF_HEIGHT_M + ball_radius(min(MASSES_KG))   # the lightest ball's centre
    push_m, speed = 0.08, 0.06

    def make_task(self):
        return KettlebellTask()

    def parameters(self):
        return {"contact_xy": self.contact_xy, "direction": self.direction, "push_height_m": self.push_height_m,
                "push_m": self.push_m, "speed": self.speed}

    def mass_of(self, variant: Variant) -> float:
        return MASSES_KG[self.variants.index(variant)]

    def arrange(self, world, variant):
        index = self.variants.index(variant)
        r = ball_radius(MASSES_KG[index])
        dz = BASE_HALF_HEIGHT_M + r - self.push_height_m
        reach = float(np.sqrt(r * r - dz * dz))            # the ball's surface at push height
        centre = np.array(self.contact_xy) + np.array(self.direction[:2]) * reach
        world.task.place(world.model, world.data, index, centre)

    def script(self, world, op):
        d = np.array(self.direction)
        contact = np.array([*self.contact_xy, TABLE_TOP_Z + self.push_height_m])
        behind, through = contact - d * 0.04, contact + d * self.push_m
        m = op.motions
        approach = m.path(op.tip, [behind + [0.0, 0.0, 0.08]], 0.2)
        approach += m.path(approach[-1].tip, [behind], 0.1)
        push = m.path(behind, [through], self.speed) + m.hold(through, 3)
        return staged(approach, "approach") + staged(push, "push")


# ----------------------------------------------------------------------------- microwave
class MicrowaveProbe(Probe):
    task = "microwave"
    measure_phases = ("pull", "hold")
    hinge = (0.41, -0.09)
    pull_speed = 0.08

    def make_task(self):
        return MicrowaveTask()

    def grasp_and_pull(self, op, hinge, yaw, from_rad, to_rad, wait_steps: int = 0):
        approach = np.asarray(op.task.tool.direction, float)
        approach = approach / np.linalg.norm(approach)
        m = op.motions
        grasp = m.grasp(op.tip, handle_position(hinge, yaw, from_rad), approach, close_rad=0.0,
                        open_rad=GRIPPER_OPEN_RAD)
        wait = m.hold(grasp[-1].tip, wait_steps, 0.0)
        pull = m.door_arc(hinge, yaw, from_rad, to_rad, self.pull_speed, 0.0)
        return (staged(grasp, "grasp") + staged(wait, "wait") + staged(pull, "pull")
                + staged(m.hold(pull[-1].tip, 5, 0.0), "hold"))


class MicrowaveGrasp(MicrowaveProbe):
    """The same grasp and pull: the handle grasped, or missed (the cabinet stands `miss_m`
    further back, so the fingers close short of the bar and the pull pulls nothing)."""

    name = "grasp"
    question = "the same pull with the handle grasped and with it missed"
    variants = (Variant("missed", "handle missed", contact=False), Variant("grasped", "handle grasped"))
    reference = "grasped"
    miss_m = 0.045
    pull_deg = 50.0

    def parameters(self):
        return {"hinge": self.hinge, "miss_m": self.miss_m, "pull_deg": self.pull_deg, "speed": self.pull_speed}

    def arrange(self, world, variant):
        hinge = np.array([*self.hinge, TABLE_TOP_Z])
        if variant.name == "missed":
            hinge = hinge + np.array([1.0, 0.0, 0.0]) * self.miss_m      # into the cabinet (yaw 0)
        world.task.place(world.model, world.data, hinge, 0.0)

    def script(self, world, op):
        hinge = np.array([*self.hinge, TABLE_TOP_Z])
        return self.grasp_and_pull(op, hinge, 0.0, 0.0, np.radians(self.pull_deg))


class MicrowaveDoorAngle(MicrowaveProbe):
    """The same grasp and pull from two door angles. The cabinet is turned about the hinge by
    the difference, so the door (and its handle) stands at the same place in both and the same
    commands grasp it and pull it along the same arc; only the spring, wound further in the
    more open door, pulls back harder. The task's latch holds the door at its angle until the
    gripper has closed; the probe lets go of it at a fixed step."""

    name = "door_angle"
    question = "the same pull from two door angles (8° and 30° open)"
    angles_deg = (8.0, 30.0)
    variants = tuple(Variant(f"door_{int(a)}deg", f"door {a:g}° open") for a in angles_deg)
    reference = variants[0].name
    door_heading_rad = -0.19 - np.radians(8.0)    # the door's yaw in the world (cabinet yaw − angle)
    pull_deg = 25.0
    wait_steps = 4                                 # after the latch lets go, before the pull

    def parameters(self):
        return {"hinge": self.hinge, "angles_deg": self.angles_deg, "door_heading_rad": self.door_heading_rad,
                "pull_deg": self.pull_deg, "speed": self.pull_speed, "wait_steps": self.wait_steps}

    def angle_of(self, variant):
        return np.radians(self.angles_deg[self.variants.index(variant)])

    def arrange(self, world, variant):
        angle = self.angle_of(variant)
        world.task.place(world.model, world.data, np.array([*self.hinge, TABLE_TOP_Z]),
                         self.door_heading_rad + angle, angle)
        world.task.latch_rad = angle

    def script(self, world, op):
        angle = self.angle_of(self.variant(self.reference))
        yaw = self.door_heading_rad + angle
        return self.grasp_and_pull(op, np.array([*self.hinge, TABLE_TOP_Z]), yaw, angle,
                                   angle + np.radians(self.pull_deg), self.wait_steps)

    def before_step(self, world, k, events):
        if k == events.get("latch_release"):
            world.task.latch_rad = None

    def events_of(self, phases):
        return {"latch_release": phases.index("wait")}


# ----------------------------------------------------------------------------- box_pivot
class BoxPresence(Probe):
    """The same pivoting push (scripted closed-loop on the box's tilt where the box is, then
    replayed as recorded): the box there, or moved out of the way (the fixture stays)."""

    task, name = "box_pivot", "presence"
    question = "the same push with the box present and with it moved out of the way"
    variants = (Variant("absent", "box moved away", contact=False), Variant("present", "box there"))
    reference = "present"
    pivot = (0.38, -0.2)
    away = (0.62, -0.52)
    stop_tilt_deg = 60.0

    def make_task(self):
        return BoxPivotTask()

    def parameters(self):
        return {"pivot": self.pivot, "away": self.away, "stop_tilt_deg": self.stop_tilt_deg}

    def arrange(self, world, variant):
        task = world.task
        task.pivot, task.yaw = np.array([*self.pivot, TABLE_TOP_Z]), 0.0
        task.arrange(world.model, world.data)
        if variant.name == "absent":
            set_free_pose(world.model, world.data, "box", [*self.away, TABLE_TOP_Z + BOX_HALF_M[2]], yaw_quat(0.0))
            mujoco.mj_kinematics(world.model, world.data)

    def script(self, world, op):
        targets = lambda: world.task.targets(world.model, world.data)  # noqa: E731
        return ((w, "push") for w in op.motions.pivot(op.tip, targets, self.stop_tilt_deg, lead_deg=12.0,
                                                      depth_m=0.015, max_steps=40))


# ----------------------------------------------------------------------------- wipe
class WipeBoard(Probe):
    """The same pressed stroke (commanded 1.5 cm into the board): the board under it, or moved
    aside (the eraser strokes through the air)."""

    task, name = "wipe", "board"
    question = "the same pressed stroke with the board under the eraser and with the board moved aside"
    variants = (Variant("no_board", "board moved aside", contact=False), Variant("board", "board under it"))
    reference = "board"
    measure_phases = ("stroke",)
    centre = (0.295, -0.2)
    aside = (0.40, 0.22)
    press_m = 0.015

    def make_task(self):
        return WipeTask()

    def parameters(self):
        return {"centre": self.centre, "aside": self.aside, "press_m": self.press_m}

    def arrange(self, world, variant):
        task = world.task
        xy = self.centre if variant.name == "board" else self.aside
        world.data.mocap_pos[task._board_mocap] = [*xy, TABLE_TOP_Z + BOARD_HALF_M[2]]
        mujoco.mj_kinematics(world.model, world.data)

    def script(self, world, op):
        surface = TABLE_TOP_Z + 2 * BOARD_HALF_M[2]
        start = np.array([self.centre[0] - 0.05, self.centre[1] + 0.04, surface - self.press_m])
        end = np.array([self.centre[0] + 0.05, self.centre[1] - 0.04, surface - self.press_m])
        m = op.motions
        down = m.path(op.tip, [start + [0.0, 0.0, 0.05]], 0.2)
        down += m.path(down[-1].tip, [start], 0.06) + m.hold(start, 2)
        stroke = m.path(start, [end], 0.08) + m.hold(end, 2)
        return staged(down, "approach") + staged(stroke, "stroke")


PROBES: dict[str, tuple[Probe, ...]] = {
    "kettlebell": (KettlebellMasses(),),
    "microwave": (MicrowaveGrasp(), MicrowaveDoorAngle()),
    "box_pivot": (BoxPresence(),),
    "wipe": (WipeBoard(),),
}


def probes_for(task: str) -> tuple[Probe, ...]:
    if task not in PROBES:
        raise ProbeError(f"no probes for task {task!r}; probes exist for {', '.join(PROBES)}")
    return PROBES[task]


__all__ = ["PROBES", "Probe", "ProbeError", "Variant", "probes_for"]
