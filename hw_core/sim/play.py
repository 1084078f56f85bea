"""A scripted play operator: task-free play at 10 Hz, as commanded joint positions.

Like a person playing with the scene, it strings together short motions chosen at random:
random pushes in random directions, pivots (full ones, partial ones released halfway, and
horizontal pushes that leave the friction cone), wipes in different directions, partial wipes
and wipes that miss the board, presses, door pulls (the handle grasped, the door pulled to a
random angle, pushed back or let go; grasps that miss the handle), pushes that pass beside the
box (play version 2), free motion without contact, and grasp/release. Each
motion yields tool-tip waypoints, one per 10 Hz step; each waypoint becomes joint positions by
damped-least-squares IK on the project's RobotModel (ik.py), warm-started from the previous
command, with the task's tool axis held along its direction (ToolUse). Motions that touch
things command the tip *into* the contact (below the board surface, through the object): the
gap between commanded and measured positions is what makes contact torque visible and learnable.

Positions are world-frame [m]; the "tip" is the task tool's contact point (ToolUse.tip_offset,
tcp frame).

Play versions (an episode records its own in its settings): 1, the play of the first four-task
model's data; 2 (the default) adds to `box_pivot` pushes that pass beside the box without touching
it. Without them every push-like command in its play met the box, so the commands alone told a
contact, and a model had no reason to look (issue 14's presence probe). The other tasks play
the same in both: `wipe` and `microwave` have their misses already, and `kettlebell`'s three
kettlebells, 8 cm apart at the edge of the reach, leave no room for a push of the hand (~10 cm
wide) to pass between them untouched.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain
from typing import Callable, Iterable, Iterator

import numpy as np

from hw_core.sim.ik import TcpIK
from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks import Task
from hw_core.sim.tasks.box_pivot import BOX_HALF_M, PUSH_HEIGHT_M, pivot_corner
from hw_core.sim.tasks.microwave import DOOR_CENTRE, DOOR_HALF_M, DOOR_WIDTH_M, door_rotation, handle_position

STEP_S = 0.1
REACH_X = (0.17, 0.43)     # m, where free motion sends the tip (reachable, see scene.py)
REACH_Y = (-0.42, 0.02)
FREE_Z = (TABLE_TOP_Z + 0.08, TABLE_TOP_Z + 0.22)  # height band of free motion
GRIPPER_OPEN_RAD = -0.9
IK_ITERATIONS = 20         # per 10 Hz step, warm-started
DOOR_CLEARANCE_M = 0.12    # free motion in the microwave scene keeps the tip this far in front of the door
MAX_JOINT_STEP_RAD = 0.25  # largest change of a joint command per 10 Hz step (2.5 rad/s)
MISS_CLEARANCE_M = (0.08, 0.14)  # how far the tip of a push beside the box passes from its outline
PLAY_VERSIONS = (1, 2)
PLAY_VERSION = 2


@dataclass
class Waypoint:
    tip: np.ndarray            # (3,) m, where the tool's contact point should be
    gripper: float             # rad, gripper command


def line(start, end, speed_m_s: float) -> list[np.ndarray]:
    """Points from start (excluded) to end (included), one per 10 Hz step at `speed_m_s`."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    n = max(1, int(np.ceil(np.linalg.norm(end - start) / (speed_m_s * STEP_S))))
    return [start + (end - start) * (k / n) for k in range(1, n + 1)]


class Motions:
    """The motion primitives: each returns (or yields) waypoints starting from the tip `at`."""

    def __init__(self, gripper_closed: float):
        self.gripper_closed = gripper_closed

    def path(self, at, points, speed: float, gripper: float | None = None) -> list[Waypoint]:
        """Straight lines through `points` at `speed` [m/s]."""
        g = self.gripper_closed if gripper is None else gripper
        out, here = [], np.asarray(at, float)
        for p in points:
            out += [Waypoint(x, g) for x in line(here, p, speed)]
            here = np.asarray(p, float)
        return out

    def hold(self, at, steps: int, gripper: float | None = None) -> list[Waypoint]:
        g = self.gripper_closed if gripper is None else gripper
        return [Waypoint(np.asarray(at, float), g) for _ in range(steps)]

    def push(self, at, contact_point, direction, push_m: float, clearance_m: float = 0.04,
             speed: float = 0.12, lift_m: float = 0.08) -> list[Waypoint]:
        """Come down behind `contact_point` (a point of the object's surface facing -direction),
        push along `direction` to push_m past it (into the object), back off, lift."""
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        behind = np.asarray(contact_point, float) - d * clearance_m
        through = np.asarray(contact_point, float) + d * push_m
        back = through - d * (push_m + clearance_m)
        out = self.path(at, [behind + [0.0, 0.0, lift_m]], 0.2)
        out += self.path(out[-1].tip, [behind], 0.1)
        out += self.path(behind, [through], speed)
        return out + self.path(through, [back, back + [0.0, 0.0, lift_m]], 0.12)

    def wipe(self, at, start, end, surface_z: float, press_m: float, speed: float = 0.1,
             lift_m: float = 0.05) -> list[Waypoint]:
        """Down onto the surface at `start` commanding `press_m` below it (negative: hover
        above), stroke to `end`, lift."""
        s = np.array([start[0], start[1], surface_z - press_m])
        e = np.array([end[0], end[1], surface_z - press_m])
        out = self.path(at, [s + [0.0, 0.0, lift_m]], 0.2)
        out += self.path(out[-1].tip, [s], 0.06) + self.hold(s, 2)
        return out + self.path(s, [e], speed) + self.path(e, [e + [0.0, 0.0, lift_m]], 0.1)

    def press(self, at, spot, surface_z: float, deepest_m: float, steps: int = 8) -> list[Waypoint]:
        """Down onto `spot`, then command deeper and deeper below the surface, hold, lift."""
        above = np.array([spot[0], spot[1], surface_z + 0.04])
        out = self.path(at, [above], 0.2)
        depths = np.linspace(-0.004, deepest_m, steps)
        out += [Waypoint(np.array([spot[0], spot[1], surface_z - d]), self.gripper_closed) for d in depths]
        return out + self.hold(out[-1].tip, 4) + self.path(out[-1].tip, [above], 0.1)

    def pivot(self, at, box_state: Callable[[], dict], stop_tilt_deg: float, lead_deg: float = 12.0,
              depth_m: float = 0.015, max_steps: int = 50,
              height_m: float = PUSH_HEIGHT_M) -> Iterator[Waypoint]:
        """Pivot the lying box, closed loop: each step push the point `height_m` up its near face
        where it will be once the box has turned `lead_deg` further, `depth_m` into the face
        along its inward normal (inside the friction cone). Once the box stands `stop_tilt_deg`
        above horizontal (or after max_steps), lift straight up and back off: past its balance
        (~69 deg) it falls onto its end and stays; below, it falls back.
        box_state() -> BoxPivotTask.targets, read as the push goes."""
        t = box_state()
        u = t["push_direction"]
        face0, normal0 = pivot_corner(t["far_bottom_edge"], u, 0.0, height_m)
        start = face0 - normal0 * 0.04
        approach = self.path(at, [start + [0.0, 0.0, 0.08], start], 0.15)
        yield from approach
        here = start
        for _ in range(max_steps):
            t = box_state()
            if t["tilt_deg"] >= stop_tilt_deg:
                break
            theta = np.radians(min(t["tilt_deg"] + lead_deg, 90.0))
            face, normal = pivot_corner(t["far_bottom_edge"], u, theta, height_m)
            here = face + normal * depth_m
            yield Waypoint(here, self.gripper_closed)
        up = here + [0.0, 0.0, 0.07]
        yield from self.path(here, [up, up - u * 0.05], 0.1)

    def slip_push(self, at, box_state: Callable[[], dict], push_m: float, steps: int,
                  height_m: float) -> list[Waypoint]:
        """A horizontal push on the lying box's near face, `height_m` up, to push_m past the
        face: as the box tilts the push leaves the friction cone, the finger slips over the
        edge (or jams) and the box falls back."""
        t = box_state()
        u = t["push_direction"]
        face0, normal0 = pivot_corner(t["far_bottom_edge"], u, 0.0, height_m)
        start = face0 - normal0 * 0.04
        out = self.path(at, [start + [0.0, 0.0, 0.08], start, face0], 0.12)
        out += [Waypoint(face0 + u * push_m * k / steps, self.gripper_closed) for k in range(1, steps + 1)]
        up = out[-1].tip + [0.0, 0.0, 0.07]
        return out + self.path(out[-1].tip, [up, up - u * 0.05], 0.1)

    def grasp(self, at, grasp_point, approach, close_rad: float, open_rad: float = GRIPPER_OPEN_RAD,
              standoff_m: float = 0.08) -> list[Waypoint]:
        """Come in along `approach` (the way the fingers point) onto `grasp_point` with the gripper
        open, close on it (commanding `close_rad`, past the object: the fingers stop on it), hold."""
        a = np.asarray(approach, float) / np.linalg.norm(approach)
        g = np.asarray(grasp_point, float)
        before = g - a * standoff_m
        out = self.path(at, [before], 0.2) + self.hold(before, 3, open_rad)
        out += self.path(before, [g], 0.08, open_rad)
        return out + [Waypoint(g, float(c)) for c in np.linspace(open_rad, close_rad, 5)] + self.hold(g, 3, close_rad)

    def release(self, at, approach, open_rad: float = GRIPPER_OPEN_RAD, back_m: float = 0.08) -> list[Waypoint]:
        """Open the gripper where it is, back off against `approach`, close it again."""
        a = np.asarray(approach, float) / np.linalg.norm(approach)
        back = np.asarray(at, float) - a * back_m
        return self.hold(at, 3, open_rad) + self.path(at, [back], 0.12, open_rad) + self.hold(back, 2)

    def door_arc(self, hinge, yaw: float, from_rad: float, to_rad: float, speed: float, gripper: float,
                 offset=(0.0, 0.0, 0.0)) -> list[Waypoint]:
        """The tip along the path the microwave's handle takes as the door turns from `from_rad`
        to `to_rad` (plus `offset`, world), the handle moving at `speed` [m/s]."""
        start, end = handle_position(hinge, yaw, from_rad), handle_position(hinge, yaw, to_rad)
        radius = np.linalg.norm((start - np.asarray(hinge, float))[:2])
        n = max(1, int(np.ceil(radius * abs(to_rad - from_rad) / (speed * STEP_S))))
        return [Waypoint(handle_position(hinge, yaw, a) + offset, gripper)
                for a in np.linspace(from_rad, to_rad, n + 1)[1:]]

    def grasp_release(self, at, grasp_point, close_rad: float, open_rad: float = GRIPPER_OPEN_RAD,
                      lift_m: float = 0.03) -> list[Waypoint]:
        """Open, come down over `grasp_point`, close on it (commanding `close_rad`, past the
        object: the fingers stop on it), lift a little, open again, go up."""
        g = np.asarray(grasp_point, float)
        above, lifted = g + [0.0, 0.0, 0.08], g + [0.0, 0.0, lift_m]
        out = self.path(at, [above], 0.2) + self.hold(above, 4, open_rad)
        out += self.path(above, [g], 0.08, open_rad)
        out += [Waypoint(g, float(c)) for c in np.linspace(open_rad, close_rad, 5)] + self.hold(g, 3, close_rad)
        out += self.path(g, [lifted], 0.05, close_rad) + self.hold(lifted, 3, close_rad)
        out += self.hold(lifted, 3, open_rad) + self.path(lifted, [above], 0.15, open_rad)
        return out + self.hold(above, 3)


class PlayOperator:
    """Random task-free play for one task; `next_command()` gives q_cmd (8,) every 10 Hz step.

    targets_fn() returns the task's current targets (Task.targets): where things are now.
    """

    def __init__(self, task: Task, ik: TcpIK, seed: int,
                 targets_fn: Callable[[], dict] | None = None, play_version: int = PLAY_VERSION):
        if play_version not in PLAY_VERSIONS:
            raise ValueError(f"play version {play_version}: one of {', '.join(map(str, PLAY_VERSIONS))}")
        self.play_version = play_version
        self.task = task
        self.ik = ik
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 104729]))
        self.targets_fn = targets_fn or (lambda: {})
        self.motions = Motions(task.tool.gripper_closed_rad)
        self.current: Iterator[Waypoint] = iter(())  # the motion being played
        self.q_cmd = np.zeros(8)
        self.tip = np.zeros(3)
        self.history: list[str] = []  # names of the motions played

    def tip_at(self, q) -> np.ndarray:
        """Where the tool's contact point is at joint positions q."""
        return self.ik.point(np.asarray(q, float), self.task.tool.tip_offset)

    # ---- driving
    def reset(self, q_start) -> None:
        self.q_cmd = np.array(q_start, dtype=float)
        self.q_cmd[7] = self.task.tool.gripper_closed_rad
        self.tip = self.tip_at(self.q_cmd)
        self.current = iter(())
        self.history = []

    def command_for(self, waypoint: Waypoint, iterations: int = IK_ITERATIONS) -> np.ndarray:
        """Joint positions for one waypoint, warm-started from the previous command."""
        tool = self.task.tool
        q = self.ik.solve(self.q_cmd, waypoint.tip, axis=tool.axis, direction=tool.direction,
                          point=tool.tip_offset, iterations=iterations).q
        # no jumps: an IK that swings to another branch is followed at a bounded speed
        q = self.q_cmd + np.clip(q - self.q_cmd, -MAX_JOINT_STEP_RAD, MAX_JOINT_STEP_RAD)
        q[7] = float(np.clip(waypoint.gripper, self.ik.lower[7], self.ik.upper[7]))
        self.q_cmd = q
        self.tip = np.asarray(waypoint.tip, float)
        return q.copy()

    def next_command(self) -> np.ndarray:
        waypoint = next(self.current, None)
        while waypoint is None:  # the motion is over: choose the next (never empty, see below)
            self.current = iter(self.choose_motion())
            waypoint = next(self.current, None)
        return self.command_for(waypoint)

    # ---- choosing what to do next
    def choose_motion(self) -> Iterable[Waypoint]:
        menu = self.menu()
        names = list(menu)
        weights = np.array([menu[n][0] for n in names], dtype=float)
        name = names[int(self.rng.choice(len(names), p=weights / weights.sum()))]
        self.history.append(name)
        motion = iter(menu[name][1]())
        first = next(motion, None)
        if first is None:
            return self.motions.hold(self.tip, 3)
        return chain([first], motion)

    def menu(self) -> dict[str, tuple[float, Callable[[], Iterable[Waypoint]]]]:
        """{motion name: (weight, maker)} for this task."""
        common = {"free_motion": (0.15, self.play_free_motion)}
        if self.task.name == "wipe":
            return {**common, "wipe": (0.4, self.play_wipe), "partial_wipe": (0.15, self.play_partial_wipe),
                    "miss": (0.15, self.play_miss), "press": (0.08, self.play_press),
                    "regrip": (0.07, self.play_regrip)}
        misses = self.play_version >= 2
        if self.task.name == "box_pivot":
            return {**common, "pivot": (0.25, lambda: self.play_pivot(full=True)),
                    "partial_pivot": (0.2, lambda: self.play_pivot(full=False)),
                    "slip_push": (0.15, self.play_slip_push), "push": (0.15, self.play_push_box),
                    "grasp_release": (0.1, self.play_grasp_box),
                    **({"miss": (0.15, self.play_miss_box)} if misses else {})}
        if self.task.name == "kettlebell":
            return {**common, "push": (0.6, self.play_push_kettlebell),
                    "grasp_release": (0.25, self.play_grasp_kettlebell)}
        if self.task.name == "microwave":
            return {"free_motion": (0.15, self.play_free_motion_clear_of_door),
                    "open_door": (0.4, self.play_open_door), "miss_handle": (0.15, self.play_miss_handle),
                    "grasp_release": (0.15, self.play_grasp_handle), "push_door": (0.1, self.play_push_door)}
        return common

    def _free_point(self) -> np.ndarray:
        return np.array([self.rng.uniform(*REACH_X), self.rng.uniform(*REACH_Y), self.rng.uniform(*FREE_Z)])

    def play_free_motion(self) -> list[Waypoint]:
        lift = np.array([self.tip[0], self.tip[1], max(self.tip[2], FREE_Z[0])])  # up first
        goals = [lift] + [self._free_point() for _ in range(int(self.rng.integers(1, 3)))]
        out = self.motions.path(self.tip, goals, float(self.rng.uniform(0.08, 0.25)))
        return out + self.motions.hold(goals[-1], int(self.rng.integers(0, 6)))

    # wipe
    def _stroke(self, length: float, centre_xy) -> tuple[np.ndarray, np.ndarray]:
        angle = self.rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(angle), np.sin(angle)]) * length / 2
        return np.asarray(centre_xy) - d, np.asarray(centre_xy) + d

    def play_wipe(self) -> list[Waypoint]:
        t = self.targets_fn()
        marks, erased = t["marks_xy"], t["erased"]
        left = marks[~erased] if (~erased).any() else marks
        aim = left[int(self.rng.integers(len(left)))] + self.rng.normal(0.0, 0.01, 2)
        start, end = self._stroke(float(self.rng.uniform(0.06, 0.16)), aim)
        return self.motions.wipe(self.tip, start, end, t["surface_z"], float(self.rng.uniform(0.006, 0.025)),
                                 float(self.rng.uniform(0.05, 0.15)))

    def play_partial_wipe(self) -> list[Waypoint]:
        """A short stroke, or a light one (below the erasing force)."""
        t = self.targets_fn()
        aim = t["marks_xy"][int(self.rng.integers(len(t["marks_xy"])))]
        start, end = self._stroke(float(self.rng.uniform(0.02, 0.06)), aim)
        light = self.rng.random() < 0.5
        press = float(self.rng.uniform(0.0, 0.003) if light else self.rng.uniform(0.006, 0.02))
        return self.motions.wipe(self.tip, start, end, t["surface_z"], press, 0.06)

    def play_miss(self) -> list[Waypoint]:
        """A wipe in the air above the board, or on the table beside it."""
        t = self.targets_fn()
        centre, half = t["board_centre"], t["board_half"]
        if self.rng.random() < 0.5:
            start, end = self._stroke(0.12, centre[:2] + self.rng.uniform(-0.04, 0.04, 2))
            return self.motions.wipe(self.tip, start, end, t["surface_z"], -float(self.rng.uniform(0.01, 0.03)))
        side = self.rng.choice([-1.0, 1.0])
        beside = centre[:2] + np.array([0.0, side * (half[1] + 0.07)])  # left or right of the board
        start, end = self._stroke(0.08, beside)
        return self.motions.wipe(self.tip, start, end, TABLE_TOP_Z, float(self.rng.uniform(0.004, 0.015)), 0.08)

    def play_press(self) -> list[Waypoint]:
        """Press down on one spot, deeper and deeper: the force grows, the view hardly changes."""
        t = self.targets_fn()
        spot = t["marks_xy"][int(self.rng.integers(len(t["marks_xy"])))]
        return self.motions.press(self.tip, spot, t["surface_z"], float(self.rng.uniform(0.01, 0.03)))

    def play_regrip(self) -> list[Waypoint]:
        """Squeeze the eraser harder, then loosen (it stays in the hand)."""
        closed = self.task.tool.gripper_closed_rad
        squeeze = list(np.linspace(closed, closed + 0.2, 4)) + [closed + 0.2] * 3
        squeeze += list(np.linspace(closed + 0.2, closed - 0.1, 4)) + [closed] * 2
        return [Waypoint(self.tip.copy(), float(g)) for g in squeeze]

    # box_pivot
    def play_pivot(self, full: bool) -> Iterable[Waypoint]:
        """A full pivot (stopped past balance), or a partial one released halfway."""
        if self.targets_fn()["tilt_deg"] > 30.0:  # not lying: poke it instead
            return self.play_push_box()
        stop = self.rng.uniform(72, 80) if full else self.rng.uniform(20, 50)
        return self.motions.pivot(self.tip, self.targets_fn, float(stop),
                                  lead_deg=float(self.rng.uniform(9, 15)),
                                  depth_m=float(self.rng.uniform(0.01, 0.025)))

    def play_slip_push(self) -> list[Waypoint]:
        if self.targets_fn()["tilt_deg"] > 30.0:
            return self.play_push_box()
        return self.motions.slip_push(self.tip, self.targets_fn, float(self.rng.uniform(0.03, 0.06)),
                                      int(self.rng.integers(6, 12)), 2 * BOX_HALF_M[2] - 0.006)

    def play_push_box(self) -> list[Waypoint]:
        t = self.targets_fn()
        centre = t["box_centre"]
        return self._random_push(centre, float(np.max(t["box_half"][:2])), height=float(centre[2]))

    def play_miss_box(self) -> list[Waypoint]:
        """A push like `play_push_box`'s, passing beside the box."""
        t = self.targets_fn()
        centre = t["box_centre"]
        outline = float(np.linalg.norm(t["box_half"][:2]))   # the box's footprint, whatever its yaw
        return self._push_beside([(centre[:2], outline)], height=float(centre[2]),
                                 top=float(centre[2] + t["box_half"][2]))

    def play_grasp_box(self) -> list[Waypoint]:
        t = self.targets_fn()
        top = t["box_centre"] + [0.0, 0.0, t["box_half"][2] - 0.015]
        return self.motions.grasp_release(self.tip, top, close_rad=0.0)

    # kettlebell
    def _kettlebell(self) -> dict:
        bells = self.targets_fn()["kettlebells"]
        return bells[int(self.rng.integers(len(bells)))]

    def play_push_kettlebell(self) -> list[Waypoint]:
        bell = self._kettlebell()
        return self._random_push(bell["centre"], bell["radius"], height=float(bell["centre"][2]))

    def play_grasp_kettlebell(self) -> list[Waypoint]:
        bell = self._kettlebell()
        handle = bell["centre"] + [0.0, 0.0, 1.35 * bell["radius"]]
        return self.motions.grasp_release(self.tip, handle, close_rad=0.0, lift_m=0.02)

    # microwave
    def _approach(self) -> np.ndarray:
        """The way the fingers point (the tool is held along it): onto the handle."""
        d = np.asarray(self.task.tool.direction, float)
        return d / np.linalg.norm(d)

    def _open_rad(self) -> float:
        return float(self.rng.uniform(GRIPPER_OPEN_RAD - 0.1, GRIPPER_OPEN_RAD + 0.2))

    def play_open_door(self) -> list[Waypoint]:
        """Grasp the closed door's handle, pull the door to a random angle (some below, most
        past the 45 deg of success), hold; then push it back shut and let go, or let go there
        (the spring swings it shut)."""
        t = self.targets_fn()
        approach, open_rad = self._approach(), self._open_rad()
        error = self.rng.normal(0.0, 0.003, 3)  # the grasp lands a little off the bar's centre
        handle = handle_position(t["hinge"], t["yaw"], 0.0) + error
        out = self.motions.grasp(self.tip, handle, approach, close_rad=0.0, open_rad=open_rad)
        goal, speed = np.radians(self.rng.uniform(15.0, 95.0)), float(self.rng.uniform(0.05, 0.15))
        out += self.motions.door_arc(t["hinge"], t["yaw"], 0.0, goal, speed, 0.0, error)
        out += self.motions.hold(out[-1].tip, int(self.rng.integers(0, 8)), 0.0)
        if self.rng.random() < 0.6:  # back shut, a little past closed: against the stop
            out += self.motions.door_arc(t["hinge"], t["yaw"], goal, -0.03, speed, 0.0, error)
        return out + self.motions.release(out[-1].tip, approach, open_rad)

    def play_miss_handle(self) -> list[Waypoint]:
        """The same grasp and pull, aimed beside the handle or short of it: the fingers close on
        nothing and the door stays shut."""
        t = self.targets_fn()
        approach, open_rad = self._approach(), self._open_rad()
        if self.rng.random() < 0.5:
            offset = -approach * float(self.rng.uniform(0.035, 0.06))            # short of the bar
        else:
            along_door = door_rotation(t["yaw"], 0.0) @ np.array([0.0, 1.0, 0.0])
            offset = along_door * float(self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.065, 0.09))
        handle = handle_position(t["hinge"], t["yaw"], 0.0)
        out = self.motions.grasp(self.tip, handle + offset, approach, close_rad=0.0, open_rad=open_rad)
        goal, speed = np.radians(self.rng.uniform(15.0, 95.0)), float(self.rng.uniform(0.05, 0.15))
        out += self.motions.door_arc(t["hinge"], t["yaw"], 0.0, goal, speed, 0.0, offset)
        return out + self.motions.release(out[-1].tip, approach, open_rad)

    def play_grasp_handle(self) -> list[Waypoint]:
        """Grasp the handle, squeeze harder and looser, let go without pulling."""
        t = self.targets_fn()
        approach, open_rad = self._approach(), self._open_rad()
        handle = handle_position(t["hinge"], t["yaw"], 0.0) + self.rng.normal(0.0, 0.003, 3)
        out = self.motions.grasp(self.tip, handle, approach, close_rad=0.0, open_rad=open_rad)
        loose = float(self.rng.uniform(-0.2, -0.1))  # still on the bar (~-0.21 rad), barely pressing
        squeeze = list(np.linspace(0.0, loose, 3)) + [loose] * int(self.rng.integers(1, 5)) + [0.0] * 3
        out += [Waypoint(handle, float(g)) for g in squeeze]
        return out + self.motions.release(handle, approach, open_rad)

    def play_push_door(self) -> list[Waypoint]:
        """Press the closed fingertips on the shut door somewhere beside the handle: it cannot
        go further in, so the torque rises while nothing moves."""
        t = self.targets_fn()
        approach = self._approach()
        spot = np.array([DOOR_CENTRE[0] - DOOR_HALF_M[0], -self.rng.uniform(0.04, DOOR_WIDTH_M - 0.06),
                         self.rng.uniform(0.05, 0.15)])  # door frame: on its outer face
        face = t["hinge"] + door_rotation(t["yaw"], 0.0) @ spot
        tip_at_contact = face - approach * 0.02  # the fingertips are 2 cm past the tip
        return self.motions.push(self.tip, tip_at_contact, approach, float(self.rng.uniform(0.005, 0.02)),
                                 speed=float(self.rng.uniform(0.04, 0.08)), lift_m=0.03)

    def play_free_motion_clear_of_door(self) -> Iterator[Waypoint]:
        """Free motion that touches nothing: back out to DOOR_CLEARANCE_M in front of the door,
        wait for it to be shut, then move among random points in front of it."""
        t = self.targets_fn()
        into, hinge = t["into_cabinet"], t["hinge"]

        def depth(p) -> float:  # how far p lies behind the clearance plane
            return float((np.asarray(p) - hinge) @ into + DOOR_CLEARANCE_M)

        here = self.tip.copy()
        if depth(here) > 0:
            out = self.motions.path(here, [here - into * depth(here)], 0.1)
            yield from out
            here = out[-1].tip
        for _ in range(15):
            if self.targets_fn()["door_angle_rad"] < np.radians(5.0):
                break
            yield Waypoint(here, self.motions.gripper_closed)
        goals = [p for p in (self._free_point() for _ in range(20)) if depth(p) < 0][:int(self.rng.integers(1, 3))]
        if goals:
            yield from self.motions.path(here, goals, float(self.rng.uniform(0.08, 0.25)))
            yield from self.motions.hold(goals[-1], int(self.rng.integers(0, 6)))
        else:
            yield from self.motions.hold(here, 3)

    def _push_beside(self, objects, height: float, top: float) -> list[Waypoint]:
        """A push at `height` along a line past one of `objects` [(centre xy, outline radius)],
        the whole stroke clear of every object's outline by MISS_CLEARANCE_M[0] at least (the hand
        around the tip is ~10 cm wide) and inside the free-motion reach, come to and left from
        10 cm above `top`, the objects' highest point; free motion when no such line is found."""
        for _ in range(30):
            centre, radius = objects[int(self.rng.integers(len(objects)))]
            angle = self.rng.uniform(-np.pi, np.pi)
            radial = np.array([np.cos(angle), np.sin(angle)])
            spot = np.asarray(centre, float) + radial * (radius + self.rng.uniform(*MISS_CLEARANCE_M))
            d = np.array([-radial[1], radial[0]]) * self.rng.choice([-1.0, 1.0])   # tangent: past it
            push_m = float(self.rng.uniform(0.04, 0.10))
            contact = spot - d * push_m / 2
            stroke = [contact - d * 0.04 + f * d * (push_m + 0.04) for f in np.linspace(0.0, 1.0, 12)]
            clear = all(np.linalg.norm(p - np.asarray(c, float)) >= r + MISS_CLEARANCE_M[0]
                        for p in stroke for c, r in objects)
            reachable = all(REACH_X[0] <= p[0] <= REACH_X[1] and REACH_Y[0] <= p[1] <= REACH_Y[1] for p in stroke)
            if clear and reachable:
                over = max(top + 0.10, float(self.tip[2]))
                behind = np.array([*stroke[0], over])
                out = self.motions.path(self.tip, [[self.tip[0], self.tip[1], over], behind], 0.2)
                return out + self.motions.push(out[-1].tip, [*contact, height], [*d, 0.0], push_m,
                                               speed=float(self.rng.uniform(0.05, 0.15)),
                                               lift_m=over - height)
        return self.play_free_motion()

    def _random_push(self, centre, radius: float, height: float) -> list[Waypoint]:
        """A push through an object of this radius from a random side."""
        angle = self.rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(angle), np.sin(angle), 0.0])
        contact = np.array([centre[0], centre[1], height]) - d * radius
        return self.motions.push(self.tip, contact, d, float(self.rng.uniform(0.02, 0.10)),
                                 speed=float(self.rng.uniform(0.05, 0.15)))


def operator_for(world, seed: int, play_version: int = PLAY_VERSION) -> PlayOperator:
    """A PlayOperator for a SimWorld, reading the world's current targets, reset to its pose."""
    op = PlayOperator(world.task, world.ik, seed, lambda: world.task.targets(world.model, world.data),
                      play_version)
    op.reset(world.joint_state()[0])
    return op


def run_waypoints(world, operator: PlayOperator, waypoints: Iterable[Waypoint]) -> list:
    """Step the world through waypoints (one 10 Hz step each); the StepResults."""
    return [world.step(operator.command_for(w)) for w in waypoints]
