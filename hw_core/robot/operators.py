"""Scripted operators that feel: emulated hands that react to the torque felt on the leader.

A person holding the leader arm feels its motors' torque beyond gravity compensation: the
rendered feedback (PinocchioArmPlant.felt_torque). The scripts here are hand scripts
(OperatorHand) with `feels = True`: called (t [s], q [rad], felt torque [N*m]) -> (q_target,
dq_target). They may know the scene as it was when the episode started (the objects' starting
poses in the episode the world model's context comes from, `WipeScene.from_episode`); during
the episode they have only the felt torque and their own arm's pose, never the simulator's state.

`FeelingWipe` (`[leader.hand] script = "feel_wipe"`): from the marks it saw it plans lanes of
strokes that pass the pad's centre over every mark; it waits until the arm comes alive (its
weight taken off the hand by the motors' gravity compensation), settles, brings the pad down
over the first lane until the felt push-back reaches a target, strokes through the lanes
keeping the felt push-back in a band (deeper when it fades, easing off when it grows), lifts
after its planned strokes and goes home. With feedback off it feels nothing: it comes down to
the depth it planned from the scene and holds it.

`FeelingMicrowave` (`script = "feel_microwave"`): from the cabinet it saw it reaches for the
handle, closes on it until it feels the squeeze on the trigger (closed on nothing, it reaches
a little further in and tries once more), pulls the door open along the handle's arc (waiting
when the door resists too much), lets go and goes home. With feedback off it closes, waits to
be sure and pulls.

The felt push-back is the felt torque's generalized force along the pressing direction: with v
= dq/d(depth) along the planned path (rad/m), pressing deeper by δ does work -τ_felt·v δ, so
F = -τ_felt · v [N] is the force the hand feels opposing the press (virtual work; no Jacobian
inverse needed). Only the arm joints count (the gripper holds the eraser).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw_core.data.scene_start import read_scene_start

N_JOINTS = 8
N_ARM = 7


# ----------------------------------------------------------------------------- feeling a press
@dataclass(frozen=True)
class PressFeel:
    """How the operator presses by feel. Depths are below the board's surface [m] (negative:
    above it); forces are the felt push-back [N]."""

    target_n: float = 4.0          # coming down: contact is found when the push-back reaches this
    low_n: float = 3.0             # stroking: below this the press has faded: go deeper
    high_n: float = 7.0            # stroking: above this it pushes too hard: ease off
    planned_depth_m: float = 0.015  # how deep it presses when it feels nothing (from the scene it saw)
    min_depth_m: float = -0.005
    max_depth_m: float = 0.025
    press_m_s: float = 0.01        # how fast it goes deeper when the push-back has faded
    ease_m_s: float = 0.02         # how fast it eases off when the push-back is too strong
                                   # (faster: too much force is the one to get out of)

    def __post_init__(self):
        if not (0 <= self.low_n <= self.target_n <= self.high_n):
            raise ValueError(f"felt forces must satisfy 0 ≤ low ≤ target ≤ high, got low {self.low_n}, "
                             f"target {self.target_n}, high {self.high_n}")
        if not self.min_depth_m <= self.planned_depth_m <= self.max_depth_m:
            raise ValueError(f"planned depth {self.planned_depth_m} m must lie in [{self.min_depth_m}, "
                             f"{self.max_depth_m}] m")


def adjust_depth(depth_m: float, felt_n: float, feel: PressFeel, felt_contact: bool, dt: float) -> float:
    """The stroke's depth after dt seconds of feeling `felt_n`: deeper when the push-back has
    faded below the band (only once contact has been felt: a press that never felt anything
    stays at the planned depth, as seen), shallower when it is above the band, else unchanged."""
    if felt_n > feel.high_n:
        depth_m -= feel.ease_m_s * dt
    elif not felt_contact:
        step = feel.press_m_s * dt
        depth_m += float(np.clip(feel.planned_depth_m - depth_m, -step, step))
    elif felt_n < feel.low_n:
        depth_m += feel.press_m_s * dt
    return float(np.clip(depth_m, feel.min_depth_m, feel.max_depth_m))


def pushback_n(felt_torque: np.ndarray, press_direction: np.ndarray) -> float:
    """The felt force opposing the press [N]: -τ_felt · dq/d(depth), arm joints only."""
    return -float(np.dot(np.asarray(felt_torque)[:N_ARM], np.asarray(press_direction)[:N_ARM]))


def arm_is_live(felt_torque: np.ndarray, gravity: np.ndarray, ratio: float = 0.3) -> bool:
    """Has the arm's weight come off the hand? Before the motors are enabled the hand holds the
    whole weight (felt = -g(q)); enabled, gravity compensation takes it."""
    weight = float(np.linalg.norm(np.asarray(gravity)[:N_ARM]))
    return float(np.linalg.norm(np.asarray(felt_torque)[:N_ARM])) <= ratio * weight


def waited_for_live_arm(op, t: float, since: float, felt, q) -> bool:
    """The first two phases of every feeling operator: "wait" until the arm comes alive (its
    weight off the hand, held 0.3 s: not a passing swing), then "settle" `op.settle_s` at home;
    then it enters "approach". True while it is still in them (the hand holds home)."""
    if op.phase == "wait":
        if arm_is_live(felt, op.gravity(q)):
            op.live_since = t if op.live_since is None else op.live_since
            if t - op.live_since >= 0.3:
                op._enter("settle", t)
        else:
            op.live_since = None
        return True
    if op.phase == "settle":
        if since >= op.settle_s:
            op._enter("approach", t)
        return True
    return False


# ----------------------------------------------------------------------------- the wipe scene
@dataclass(frozen=True)
class WipeScene:
    """What the operator saw before the first move: where the arm starts (the context's
    commanded pose), the board's surface height and the marks' centres (world, m)."""

    home: np.ndarray           # (8,) rad
    surface_z: float           # m
    marks_xy: np.ndarray       # (n, 2) m

    @classmethod
    def from_episode(cls, path: Path | str) -> "WipeScene":
        """The scene at the start of a simulated `wipe` episode (a context episode): its first
        /sim/object_state and /follower/cmd. ValueError naming the file if it has none."""
        from hw_core.sim.tasks.wipe import BOARD_HALF_M

        start = read_scene_start(path, "wipe")
        by_name, home = start.poses, start.home
        marks = np.array([p[:2] for name, p in by_name.items() if name.startswith("mark_")])
        return cls(home=home, surface_z=float(by_name["board"][2] + BOARD_HALF_M[2]), marks_xy=marks)


def plan_lanes(marks_xy: np.ndarray, pad_long_axis_xy, start_xy, passes: int = 2,
               reach_m: float = 0.045, end_margin_m: float = 0.01) -> list[np.ndarray]:
    """The tip's path over the board (xy points, m): lanes across the pad's long axis, so that
    each mark's centre passes under the pad (within `reach_m` of a lane's centre line across it,
    and the stroke running past its centre along it), each lane `passes` times back and forth,
    boustrophedon, starting at the lane end nearest `start_xy`."""
    along_pad = np.asarray(pad_long_axis_xy, float)
    along_pad = along_pad / np.linalg.norm(along_pad)
    stroke = np.array([-along_pad[1], along_pad[0]])          # strokes run across the pad
    marks = np.asarray(marks_xy, float)
    u, w = marks @ stroke, marks @ along_pad
    u_ends = (u.min() - end_margin_m, u.max() + end_margin_m)
    span = float(w.max() - w.min())
    lanes = max(1, math.ceil(span / (2 * reach_m)))
    lane_w = [float(w.min()) + span * (i + 0.5) / lanes for i in range(lanes)]
    start = np.asarray(start_xy, float)
    if abs(start @ along_pad - lane_w[-1]) < abs(start @ along_pad - lane_w[0]):
        lane_w.reverse()
    end = int(abs(start @ stroke - u_ends[1]) < abs(start @ stroke - u_ends[0]))  # 0 or 1
    points = []
    for lane in lane_w:
        points.append(u_ends[end] * stroke + lane * along_pad)  # the first lane's start, or across
        for _ in range(passes):
            end = 1 - end
            points.append(u_ends[end] * stroke + lane * along_pad)
    return points


class PathGrid:
    """Joint positions along a tip path on the board, at two depths, for linear interpolation:
    q(s, depth) with s the arc length [m] along the path. Precomputed by IK (the pad kept flat),
    so that the hand script, called at the plant's 1 kHz, does only arithmetic."""

    DEPTHS_M = (-0.04, 0.04)   # interpolated between (and a little past): joint space is nearly
                               # linear over a few centimetres of the tip

    def __init__(self, ik, points_xy, surface_z: float, q_start, tool, spacing_m: float = 0.005):
        points = [np.asarray(p, float) for p in points_xy]
        seg = [np.linalg.norm(b - a) for a, b in zip(points, points[1:])]
        self.length_m = float(sum(seg))
        n = max(2, int(math.ceil(self.length_m / spacing_m)) + 1)
        self.s = np.linspace(0.0, self.length_m, n)
        cum = np.concatenate([[0.0], np.cumsum(seg)]) if seg else np.zeros(1)
        xy = np.stack([np.interp(self.s, cum, [p[i] for p in points]) for i in (0, 1)], axis=1)
        self.q = np.zeros((len(self.DEPTHS_M), n, N_JOINTS))
        for d, depth in enumerate(self.DEPTHS_M):
            q = np.array(q_start, float)
            for k in range(n):
                tip = np.array([xy[k, 0], xy[k, 1], surface_z - depth])
                q = ik.solve(q, tip, axis=tool.axis, direction=tool.direction, point=tool.tip_offset,
                             iterations=60 if k == 0 else 20).q
                self.q[d, k] = q
        self.q[:, :, N_ARM] = q_start[N_ARM]  # the gripper keeps its hold on the eraser

    def at(self, s: float, depth_m: float) -> np.ndarray:
        """q (8,) with the tip at arc length s, depth_m below the surface."""
        i = float(np.interp(s, self.s, np.arange(len(self.s))))
        k = min(int(i), len(self.s) - 2)
        f = i - k
        q0 = self.q[0, k] + f * (self.q[0, k + 1] - self.q[0, k])
        q1 = self.q[1, k] + f * (self.q[1, k + 1] - self.q[1, k])
        d0, d1 = self.DEPTHS_M
        return q0 + (depth_m - d0) / (d1 - d0) * (q1 - q0)

    def press_direction(self, s: float) -> np.ndarray:
        """dq/d(depth) at s (8,) [rad/m]."""
        d0, d1 = self.DEPTHS_M
        return (self.at(s, d1) - self.at(s, d0)) / (d1 - d0)


def _blend(q_from: np.ndarray, q_to: np.ndarray, elapsed_s: float, span_s: float) -> np.ndarray:
    """A cosine ramp from q_from to q_to over span_s (as PoseScript moves)."""
    f = min(1.0, max(0.0, elapsed_s / span_s))
    return q_from + (0.5 - 0.5 * math.cos(math.pi * f)) * (q_to - q_from)


class FeelingHand:
    """What every feeling operator does on each call (t, q, felt torque): it updates what it
    feels (`_feel`: its task's felt forces, low-passed), takes its next target pose
    (`_step`), keeps a 10 Hz trace if asked (`_trace_row`), and returns the target with its
    rate. Subclasses set q_target, trace, _last_t = None and _next_trace = 0 in __init__."""

    feels = True

    def __call__(self, t: float, q: np.ndarray, felt_torque: np.ndarray):
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        felt = np.asarray(felt_torque, float)
        self._feel(dt, felt)
        previous = self.q_target
        self.q_target = self._step(t, dt, q, felt)
        if self.trace is not None and t >= self._next_trace:
            self._next_trace = t + 0.1
            self.trace.append(self._trace_row(t))
        dq_target = (self.q_target - previous) / dt if dt > 0 else np.zeros(N_JOINTS)
        return self.q_target.copy(), dq_target

    def _feel(self, dt: float, felt: np.ndarray) -> None:
        raise NotImplementedError

    def _step(self, t: float, dt: float, q: np.ndarray, felt: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _trace_row(self, t: float) -> tuple:
        raise NotImplementedError


class FeelingWipe(FeelingHand):
    """The feeling wipe operator: a hand script called (t, q, felt torque). Its phases:
    wait (until the arm is live) → settle → approach (above the first lane) → descend (until
    the push-back reaches the target, or the planned depth when nothing is felt) → stroke
    (the lanes, depth by feel) → lift → home → done. `phase` says where it is; `trace`, when
    given a list, gets (t, phase, s, depth, felt push-back) every 0.1 s."""

    PHASES = ("wait", "settle", "approach", "descend", "stroke", "lift", "home", "done")

    def __init__(self, scene: WipeScene, feel: PressFeel = PressFeel(), *, passes: int = 2,
                 settle_s: float = 5.0, approach_s: float = 2.0, hover_m: float = 0.03,
                 descend_m_s: float = 0.02, touch_m_s: float = 0.01, touch_from_m: float = -0.005,
                 stroke_m_s: float = 0.08, lift_s: float = 1.0,
                 home_s: float = 2.0, feel_time_constant_s: float = 0.15, gravity=None, ik=None,
                 trace: list | None = None):
        from hw_core.sim.ik import TcpIK
        from hw_core.sim.tasks.wipe import WipeTask

        self.scene, self.feel = scene, feel
        self.ik = ik or TcpIK()
        self.gravity = gravity or self.ik.model.gravity
        tool = WipeTask().tool
        home = np.asarray(scene.home, float)
        tcp = self.ik.tcp(home)
        pad_long_axis = tcp[:3, 1][:2]  # the pad's long side runs along the tcp's y axis
        start_tip = self.ik.point(home, tool.tip_offset)[:2]
        self.points = plan_lanes(scene.marks_xy, pad_long_axis, start_tip, passes=passes)
        self.path = PathGrid(self.ik, self.points, scene.surface_z, home, tool)
        self.home = home
        self.settle_s, self.approach_s, self.hover_m = settle_s, approach_s, hover_m
        self.descend_m_s, self.stroke_m_s, self.lift_s, self.home_s = descend_m_s, stroke_m_s, lift_s, home_s
        # the last centimetre above the board it saw is taken slowly: the push-back arrives a
        # world step or two after the pose, and a fast press into a stiff board bounces
        self.touch_m_s, self.touch_from_m = touch_m_s, touch_from_m
        self.tau_s = feel_time_constant_s
        self.trace = trace
        self.phase = "wait"
        self.phase_since = 0.0          # s, when the phase began
        self.live_since: float | None = None
        self.s = 0.0                    # m along the path
        self.depth = -hover_m           # m below the surface
        self.felt_n = 0.0               # the felt push-back, as perceived (low-passed) [N]
        self.felt_contact = False       # has the press been felt since coming down?
        self.lift_from = self.depth
        self.q_target = home.copy()
        self._last_t: float | None = None
        self._next_trace = 0.0

    @property
    def duration_s(self) -> float:
        """Time from leaving home to being back, were every phase as planned (no waiting)."""
        descend = ((self.hover_m + self.touch_from_m) / self.descend_m_s
                   + (self.feel.planned_depth_m - self.touch_from_m) / self.touch_m_s)
        return self.approach_s + descend + self.path.length_m / self.stroke_m_s + self.lift_s + self.home_s

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self.phase_since = phase, t

    def _feel(self, dt: float, felt: np.ndarray) -> None:
        if self.phase in ("descend", "stroke"):  # the push-back only means something at the board
            pushed = pushback_n(felt, self.path.press_direction(self.s))
            self.felt_n += (1.0 - math.exp(-dt / self.tau_s)) * (pushed - self.felt_n)

    def _trace_row(self, t: float) -> tuple:
        return (round(t, 3), self.phase, round(self.s, 4), round(self.depth, 4), round(self.felt_n, 3))

    def _step(self, t: float, dt: float, q: np.ndarray, felt_torque: np.ndarray) -> np.ndarray:
        since = t - self.phase_since
        if waited_for_live_arm(self, t, since, felt_torque, q):
            return self.home
        if self.phase == "approach":
            if since >= self.approach_s:
                self._enter("descend", t)
            return _blend(self.home, self.path.at(0.0, -self.hover_m), since, self.approach_s)
        if self.phase == "descend":
            rate = self.descend_m_s if self.depth < self.touch_from_m else self.touch_m_s
            self.depth = min(self.depth + rate * dt, self.feel.max_depth_m)
            if self.felt_n >= self.feel.target_n:
                self.felt_contact = True
                self._enter("stroke", t)
            elif self.depth >= self.feel.planned_depth_m:
                self._enter("stroke", t)  # nothing felt: it trusts what it saw
            return self.path.at(0.0, self.depth)
        if self.phase == "stroke":
            self.felt_contact = self.felt_contact or self.felt_n >= self.feel.low_n
            self.depth = adjust_depth(self.depth, self.felt_n, self.feel, self.felt_contact, dt)
            self.s = min(self.s + self.stroke_m_s * dt, self.path.length_m)
            if self.s >= self.path.length_m:
                self.lift_from = self.depth
                self._enter("lift", t)
            return self.path.at(self.s, self.depth)
        if self.phase == "lift":
            f = min(1.0, since / self.lift_s)
            self.depth = self.lift_from + f * (-self.hover_m - self.lift_from)
            if f >= 1.0:
                self.lifted = self.path.at(self.s, self.depth)
                self._enter("home", t)
            return self.path.at(self.s, self.depth)
        if self.phase == "home":
            if since >= self.home_s:
                self._enter("done", t)
            return _blend(self.lifted, self.home, since, self.home_s)
        return self.home


# ----------------------------------------------------------------------------- the microwave scene
@dataclass(frozen=True)
class MicrowaveScene:
    """What the operator saw before the first move: where the arm starts (the context's
    commanded pose), the cabinet's hinge line (world, m, on the table) and its yaw [rad]. The
    door starts shut."""

    home: np.ndarray           # (8,) rad
    hinge: np.ndarray          # (3,) m
    yaw: float                 # rad

    @classmethod
    def from_episode(cls, path: Path | str) -> "MicrowaveScene":
        """The scene at the start of a simulated `microwave` episode (a context episode): its
        first /sim/object_state and /follower/cmd. ValueError naming the file if it has none."""
        start = read_scene_start(path, "microwave")
        by_name, home = start.poses, start.home
        cabinet = by_name["microwave"]
        return cls(home=home, hinge=cabinet[:3].copy(), yaw=float(2.0 * math.atan2(cabinet[6], cabinet[3])))


@dataclass(frozen=True)
class PullFeel:
    """How the operator grasps and pulls by feel: the felt squeeze on the trigger [N*m] that
    says the fingers are on the bar, and the felt resistance to the pull [N, at the handle]
    above which it waits for the door to give before pulling on."""

    grip_felt_nm: float = 0.45
    pull_max_n: float = 12.0
    open_deg: float = 70.0         # how far it opens the door (success is 45 deg)

    def __post_init__(self):
        if not self.grip_felt_nm > 0 or not self.pull_max_n > 0:
            raise ValueError(f"felt thresholds must be > 0, got grip {self.grip_felt_nm} N*m, "
                             f"pull {self.pull_max_n} N")
        if not 45.0 < self.open_deg <= 95.0:
            raise ValueError(f"open_deg {self.open_deg}: allowed (45, 95] deg")


class DoorPath:
    """Joint positions of the grasp and the pull, precomputed by IK (the tool held pointing as
    the play operator holds it), so that the hand script, called at the plant's 1 kHz, does
    only arithmetic: `before(k)` the standoff in front of grasp point k, `grasp(k)` the grasp
    point k (k = 0 aimed at the bar, k = 1 the second try, `reach_m` further in), and `at(a, k)`
    the tip on the arc grasp point k takes with the door open by a [rad]."""

    def __init__(self, ik, scene: MicrowaveScene, tool, *, standoff_m: float = 0.08, reach_m: float = 0.015,
                 max_rad: float = 1.7, spacing_rad: float = 0.02):
        from hw_core.sim.tasks.microwave import door_rotation, handle_position

        self.ik, self.tool = ik, tool
        self.approach = np.asarray(tool.direction, float) / np.linalg.norm(tool.direction)
        solve = lambda q, tip, n=60: ik.solve(q, tip, axis=tool.axis, direction=tool.direction,  # noqa: E731
                                             point=tool.tip_offset, iterations=n).q
        home = np.asarray(scene.home, float)
        handle = handle_position(scene.hinge, scene.yaw, 0.0)
        self._grasp, self._before = [], []
        for k in range(2):
            tip = handle + self.approach * reach_m * k
            self._before.append(solve(home, tip - self.approach * standoff_m))
            self._grasp.append(solve(self._before[-1], tip))
        self.angles = np.arange(0.0, max_rad + 1e-9, spacing_rad)
        self.q = np.zeros((2, len(self.angles), N_JOINTS))
        for k in range(2):           # the grasp point turns with the door: its offset turns too
            q = self._grasp[k]
            for i, a in enumerate(self.angles):
                turn = door_rotation(scene.yaw, float(a)) @ door_rotation(scene.yaw, 0.0).T
                offset = turn @ (self.approach * reach_m * k)
                q = solve(q, handle_position(scene.hinge, scene.yaw, float(a)) + offset, 60 if i == 0 else 20)
                self.q[k, i] = q
        self.hinge, self.yaw = scene.hinge, scene.yaw

    def before(self, k: int) -> np.ndarray:
        return self._before[k].copy()

    def grasp(self, k: int) -> np.ndarray:
        return self._grasp[k].copy()

    def at(self, angle_rad: float, aim: int = 0) -> np.ndarray:
        """q (8,) on grasp point `aim`'s arc at this door angle (the gripper column is the IK's: set it)."""
        i = float(np.interp(angle_rad, self.angles, np.arange(len(self.angles))))
        k = min(int(i), len(self.angles) - 2)
        f = i - k
        return self.q[aim, k] + f * (self.q[aim, k + 1] - self.q[aim, k])

    def pull_direction(self, angle_rad: float, radius_m: float, aim: int = 0) -> np.ndarray:
        """dq/d(handle travel) at this angle (8,) [rad/m]: the arc's dq/da over the handle's radius."""
        lo, hi = max(0.0, angle_rad - 0.01), angle_rad + 0.01
        return (self.at(hi, aim) - self.at(lo, aim)) / ((hi - lo) * radius_m)

    def back_from(self, q: np.ndarray, back_m: float = 0.08) -> np.ndarray:
        """q with the tip backed off `back_m` against the approach (one IK solve: once per episode)."""
        tip = self.ik.point(q, self.tool.tip_offset) - self.approach * back_m
        return self.ik.solve(q, tip, axis=self.tool.axis, direction=self.tool.direction,
                             point=self.tool.tip_offset, iterations=60).q


class FeelingMicrowave(FeelingHand):
    """The feeling microwave operator: a hand script called (t, q, felt torque). From the
    cabinet it saw it reaches for the handle with the gripper open, closes on it, pulls the door
    open along the handle's arc to `feel.open_deg`, lets go, backs off and goes home.

    With feedback it feels the squeeze on the trigger when the fingers meet the bar, and pulls at
    once. When the trigger closes fully without a squeeze it has missed short: it opens,
    reaches further in (DoorPath's `reach_m`) and closes again; when the squeeze goes while it
    pulls (the bar slipped out) it opens and takes the handle again where it aimed (either
    once). While pulling, a resistance above
    `feel.pull_max_n` makes it wait for the door to give (at most `max_hold_s`, then it pulls on). With feedback off (`feedback_on`
    False: it is told, as a person is) it feels nothing: it closes fully, waits `blind_wait_s`
    to be sure of the grip, and pulls at the same speed. Phases: wait → settle → approach → reach → close → (regrasp → reach →
    close) → pull → hold → release → back → home → done."""

    PHASES = ("wait", "settle", "approach", "reach", "close", "regrasp", "pull", "hold", "release", "back",
              "home", "done")

    def __init__(self, scene: MicrowaveScene, feel: PullFeel = PullFeel(), *, settle_s: float = 3.0,
                 approach_s: float = 2.5, reach_s: float = 1.0, close_s: float = 1.0, blind_wait_s: float = 1.0,
                 pull_deg_s: float = 30.0, hold_s: float = 0.5, release_s: float = 0.5, back_s: float = 1.0,
                 home_s: float = 2.0, open_rad: float = -0.8, closed_rad: float = 0.0,
                 feel_time_constant_s: float = 0.1, feedback_on: bool = True, max_hold_s: float = 2.0,
                 gravity=None, ik=None,
                 path: DoorPath | None = None, trace: list | None = None):
        from hw_core.sim.ik import TcpIK
        from hw_core.sim.tasks.microwave import HANDLE_IN_DOOR, MicrowaveTask

        self.scene, self.feel = scene, feel
        self.ik = ik or TcpIK()
        self.gravity = gravity or self.ik.model.gravity
        self.path = path or DoorPath(self.ik, scene, MicrowaveTask().tool)
        self.radius_m = float(np.hypot(HANDLE_IN_DOOR[0], HANDLE_IN_DOOR[1]))
        self.home = np.asarray(scene.home, float)
        self.settle_s, self.approach_s, self.reach_s, self.close_s = settle_s, approach_s, reach_s, close_s
        self.blind_wait_s, self.hold_s, self.release_s, self.back_s, self.home_s = (
            blind_wait_s, hold_s, release_s, back_s, home_s)
        self.pull_rad_s = math.radians(pull_deg_s)
        self.open_rad, self.closed_rad = open_rad, closed_rad
        self.tau_s = feel_time_constant_s
        self.feedback_on = bool(feedback_on)
        self.trace = trace
        self.phase, self.phase_since = "wait", 0.0
        self.live_since: float | None = None
        self.attempt = 0                # grasps taken again so far (at most one)
        self.aim = 0                    # 0: at the bar as seen; 1: further in (after closing on nothing)
        self.grip_felt = False
        self.lost_for_s = 0.0           # how long the felt squeeze has been gone while pulling
        self.held_for_s = 0.0           # how long the pull has waited on the resistance
        self.max_hold_s = max_hold_s
        self.angle = 0.0                # rad, how far it has pulled the door along the arc
        self.squeeze_nm = 0.0           # the felt squeeze on the trigger, as perceived (low-passed)
        self.resist_n = 0.0             # the felt resistance to the pull, as perceived
        self.q_target = self.home.copy()
        self._from = self.home.copy()   # where the current blend starts
        self._last_t: float | None = None
        self._next_trace = 0.0

    def _enter(self, phase: str, t: float, q_from=None) -> None:
        self.phase, self.phase_since = phase, t
        self._from = (self.q_target if q_from is None else q_from).copy()

    def _with_gripper(self, q: np.ndarray, gripper: float) -> np.ndarray:
        q = q.copy()
        q[N_ARM] = gripper
        return q

    def _feel(self, dt: float, felt: np.ndarray) -> None:
        k = 1.0 - math.exp(-dt / self.tau_s)
        # squeezing the trigger against the bar: the world pushes it back open (toward -q)
        self.squeeze_nm += k * (-felt[N_ARM] - self.squeeze_nm)
        if self.phase == "pull":
            resist = pushback_n(felt, self.path.pull_direction(self.angle, self.radius_m, self.aim))
            self.resist_n += k * (resist - self.resist_n)

    def _trace_row(self, t: float) -> tuple:
        return (round(t, 3), self.phase, round(math.degrees(self.angle), 2), round(self.squeeze_nm, 3),
                round(self.resist_n, 3))

    def _step(self, t: float, dt: float, q: np.ndarray, felt: np.ndarray) -> np.ndarray:
        since = t - self.phase_since
        feels = self.feedback_on   # with feedback off it knows a squeeze not felt says nothing
        if waited_for_live_arm(self, t, since, felt, self.q_target):
            return self.home
        if self.phase == "approach":
            goal = self._with_gripper(self.path.before(self.aim), self.open_rad)
            if since >= self.approach_s:
                self._enter("reach", t, goal)
            return _blend(self._from, goal, since, self.approach_s)
        if self.phase == "reach":
            goal = self._with_gripper(self.path.grasp(self.aim), self.open_rad)
            if since >= self.reach_s:
                self._enter("close", t, goal)
            return _blend(self._from, goal, since, self.reach_s)
        if self.phase == "close":
            f = min(1.0, since / self.close_s)
            out = self._with_gripper(self._from, self.open_rad + f * (self.closed_rad - self.open_rad))
            if feels and self.squeeze_nm >= self.feel.grip_felt_nm:
                self.grip_felt = True
                self._enter("pull", t, self._with_gripper(out, self.closed_rad))
            elif feels and since >= self.close_s + 0.3 and self.attempt == 0:
                self.attempt, self.aim = 1, 1   # closed on nothing: open and reach further in
                self._enter("regrasp", t, out)
            elif since >= self.close_s + (0.3 if feels else self.blind_wait_s):
                self._enter("pull", t, self._with_gripper(out, self.closed_rad))
            return out
        if self.phase == "regrasp":
            goal = self._with_gripper(self.path.before(self.aim), self.open_rad)
            span = self.reach_s
            if since >= span:
                self._enter("reach", t, goal)
            return _blend(self._from, goal, since, span)
        if self.phase == "pull":
            if feels and self.grip_felt and self.squeeze_nm < self.feel.grip_felt_nm / 3:
                self.lost_for_s += dt     # the squeeze is gone: the bar slipped out of the fingers
                if self.lost_for_s >= 0.2 and self.attempt == 0:
                    self.attempt, self.grip_felt, self.angle = 1, False, 0.0   # again, at the same aim
                    self.resist_n, self.lost_for_s = 0.0, 0.0
                    self._enter("regrasp", t)
                    return self._from
            else:
                self.lost_for_s = 0.0
            holding = feels and self.resist_n > self.feel.pull_max_n
            self.held_for_s = self.held_for_s + dt if holding else 0.0
            if not holding or self.held_for_s > self.max_hold_s:   # the door does not give: pull on
                self.angle = min(self.angle + self.pull_rad_s * dt, math.radians(self.feel.open_deg))
            out = self._with_gripper(self.path.at(self.angle, self.aim), self.closed_rad)
            if self.angle >= math.radians(self.feel.open_deg):
                self._enter("hold", t, out)
            return out
        if self.phase == "hold":
            if since >= self.hold_s:
                self._enter("release", t)
            return self._from
        if self.phase == "release":
            goal = self._with_gripper(self._from, self.open_rad)
            if since >= self.release_s:
                self._enter("back", t, goal)
                self._back = self._with_gripper(self.path.back_from(goal), self.open_rad)
            return _blend(self._from, goal, since, self.release_s)
        if self.phase == "back":
            if since >= self.back_s:
                self._enter("home", t, self._back)
            return _blend(self._from, self._back, since, self.back_s)
        if self.phase == "home":
            if since >= self.home_s:
                self._enter("done", t, self.home)
            return _blend(self._from, self.home, since, self.home_s)
        return self.home


# ----------------------------------------------------------------------------- the box_pivot scene
@dataclass(frozen=True)
class BoxScene:
    """What the operator saw before the first move: where the arm starts (the context's
    commanded pose), the edge the lying box will pivot about (the centre of its far bottom
    edge, against the fixture's lip; world, m) and the push direction u (horizontal, toward the
    fixture)."""

    home: np.ndarray           # (8,) rad
    pivot: np.ndarray          # (3,) m
    push_direction: np.ndarray  # (3,) unit

    @classmethod
    def from_episode(cls, path: Path | str) -> "BoxScene":
        """The scene at the start of a simulated `box_pivot` episode (a context episode): its
        first /sim/object_state and /follower/cmd. ValueError naming the file if it has none."""
        from hw_core.sim.tasks.box_pivot import BOX_HALF_M

        start = read_scene_start(path, "box_pivot")
        by_name, home = start.poses, start.home
        box = by_name["box"]
        yaw = 2.0 * math.atan2(box[6], box[3])
        u = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        pivot = box[:3] + u * BOX_HALF_M[0] - np.array([0.0, 0.0, BOX_HALF_M[2]])
        return cls(home=home, pivot=pivot, push_direction=u)


class PivotPath:
    """Joint positions of the fingertip on the lying box's near face as the box turns about its
    pivot: `at(theta, depth)` puts the tip `depth` [m] into the face (along its inward normal)
    at the point PUSH_HEIGHT_M up it, with the box turned by theta [rad]. Precomputed by IK at
    two depths (the hand script runs at the plant's 1 kHz and only interpolates)."""

    DEPTHS_M = (-0.04, 0.04)

    def __init__(self, ik, scene: BoxScene, tool, max_rad: float = math.radians(90.0), spacing_rad: float = 0.02):
        from hw_core.sim.tasks.box_pivot import pivot_corner

        self.scene = scene
        self.thetas = np.arange(0.0, max_rad + 1e-9, spacing_rad)
        self.q = np.zeros((len(self.DEPTHS_M), len(self.thetas), N_JOINTS))
        for d, depth in enumerate(self.DEPTHS_M):
            q = np.asarray(scene.home, float)
            for i, theta in enumerate(self.thetas):
                face, normal = pivot_corner(scene.pivot, scene.push_direction, float(theta))
                q = ik.solve(q, face + normal * depth, axis=tool.axis, direction=tool.direction,
                             point=tool.tip_offset, iterations=60 if i == 0 else 20).q
                self.q[d, i] = q
        self.q[:, :, N_ARM] = scene.home[N_ARM]

    def at(self, theta: float, depth_m: float) -> np.ndarray:
        i = float(np.interp(theta, self.thetas, np.arange(len(self.thetas))))
        k = min(int(i), len(self.thetas) - 2)
        f = i - k
        q0 = self.q[0, k] + f * (self.q[0, k + 1] - self.q[0, k])
        q1 = self.q[1, k] + f * (self.q[1, k + 1] - self.q[1, k])
        d0, d1 = self.DEPTHS_M
        return q0 + (depth_m - d0) / (d1 - d0) * (q1 - q0)

    def press_direction(self, theta: float) -> np.ndarray:
        """dq/d(depth) at theta (8,) [rad/m]."""
        d0, d1 = self.DEPTHS_M
        return (self.at(theta, d1) - self.at(theta, d0)) / (d1 - d0)


class FeelingPivot(FeelingHand):
    """The feeling box_pivot operator: a hand script called (t, q, felt torque). From the box
    it saw it comes down behind the near face, moves in until it feels the face push back, and
    turns the box up about its pivot: the tip follows the face's arc at `turn_deg_s`, keeping
    the felt push-back in a band (deeper when it fades, the turn held while it is too strong),
    past `stop_deg` until the box gives (the push-back goes: it has fallen onto its end), then
    lifts off and goes home. A press that has felt nothing (feedback off) keeps the depth it planned and turns at
    its planned rate. Phases: wait → settle → approach → touch → pivot → lift → home → done."""

    PHASES = ("wait", "settle", "approach", "touch", "pivot", "lift", "home", "done")

    def __init__(self, scene: BoxScene, feel: PressFeel = PressFeel(target_n=2.0, low_n=1.0, high_n=6.0,
                                                                     planned_depth_m=0.015, min_depth_m=-0.005,
                                                                     max_depth_m=0.03),
                 *, settle_s: float = 3.0, approach_s: float = 2.5, standoff_m: float = 0.04,
                 touch_m_s: float = 0.02, turn_deg_s: float = 20.0, stop_deg: float = 78.0,
                 lift_s: float = 1.0, home_s: float = 2.0, feel_time_constant_s: float = 0.1,
                 max_hold_s: float = 2.0, gravity=None, ik=None, path: PivotPath | None = None,
                 trace: list | None = None):
        from hw_core.sim.ik import TcpIK
        from hw_core.sim.tasks.box_pivot import BoxPivotTask

        self.scene, self.feel = scene, feel
        self.ik = ik or TcpIK()
        self.gravity = gravity or self.ik.model.gravity
        self.tool = BoxPivotTask().tool
        self.path = path or PivotPath(self.ik, scene, self.tool)
        self.home = np.asarray(scene.home, float)
        self.settle_s, self.approach_s, self.standoff_m = settle_s, approach_s, standoff_m
        self.touch_m_s, self.turn_rad_s = touch_m_s, math.radians(turn_deg_s)
        self.stop_rad, self.lift_s, self.home_s = math.radians(stop_deg), lift_s, home_s
        self.tau_s = feel_time_constant_s
        self.trace = trace
        self.phase, self.phase_since = "wait", 0.0
        self.live_since: float | None = None
        self.theta = 0.0                # rad, how far along the arc it has turned the box
        self.depth = -standoff_m        # m into the near face
        self.felt_n = 0.0
        self.felt_contact = False
        self.gone_for_s = 0.0           # how long the push-back has been gone past stop_deg
        self.held_for_s = 0.0           # how long the turn has waited on too strong a push-back
        self.max_hold_s = max_hold_s
        self.at_limit_for_s = 0.0
        self.q_target = self.home.copy()
        self._from = self.home.copy()
        self._last_t: float | None = None
        self._next_trace = 0.0
        # above the start and behind the face, where it comes down first
        above = self.ik.point(self.path.at(0.0, -standoff_m), self.tool.tip_offset) + np.array([0.0, 0.0, 0.08])
        self._above = self.ik.solve(self.path.at(0.0, -standoff_m), above, axis=self.tool.axis,
                                    direction=self.tool.direction, point=self.tool.tip_offset, iterations=60).q
        self._above[N_ARM] = self.home[N_ARM]

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self.phase_since = phase, t
        self._from = self.q_target.copy()

    def _feel(self, dt: float, felt: np.ndarray) -> None:
        if self.phase in ("touch", "pivot"):
            pushed = pushback_n(felt, self.path.press_direction(self.theta))
            self.felt_n += (1.0 - math.exp(-dt / self.tau_s)) * (pushed - self.felt_n)

    def _trace_row(self, t: float) -> tuple:
        return (round(t, 3), self.phase, round(math.degrees(self.theta), 2), round(self.depth, 4),
                round(self.felt_n, 3))

    def _step(self, t: float, dt: float, q: np.ndarray, felt: np.ndarray) -> np.ndarray:
        since = t - self.phase_since
        if waited_for_live_arm(self, t, since, felt, self.q_target):
            return self.home
        if self.phase == "approach":       # above the start, then down behind the face
            half = self.approach_s / 2
            if since < half:
                return _blend(self._from, self._above, since, half)
            if since >= self.approach_s:
                self._enter("touch", t)
            return _blend(self._above, self.path.at(0.0, -self.standoff_m), since - half, half)
        if self.phase == "touch":
            self.depth = min(self.depth + self.touch_m_s * dt, self.feel.max_depth_m)
            if self.felt_n >= self.feel.target_n:
                self.felt_contact = True
                self._enter("pivot", t)
            elif self.depth >= self.feel.planned_depth_m:
                self._enter("pivot", t)     # nothing felt: it trusts what it saw
            return self.path.at(0.0, self.depth)
        if self.phase == "pivot":
            self.felt_contact = self.felt_contact or self.felt_n >= self.feel.low_n
            self.depth = adjust_depth(self.depth, self.felt_n, self.feel, self.felt_contact, dt)
            # felt: it turns on until the box gives (it falls onto its end past the balance and
            # the push-back goes); blind: to stop_deg, where the box it saw would have fallen
            limit = math.pi / 2 if self.felt_contact else self.stop_rad
            holding = self.felt_contact and self.felt_n > self.feel.high_n
            self.held_for_s = self.held_for_s + dt if holding else 0.0
            if not holding or self.held_for_s > self.max_hold_s:   # the box does not give: turn on
                self.theta = min(self.theta + self.turn_rad_s * dt, limit)
            gone = self.felt_contact and self.theta >= self.stop_rad and self.felt_n < self.feel.low_n / 2
            self.gone_for_s = self.gone_for_s + dt if gone else 0.0
            self.at_limit_for_s = self.at_limit_for_s + dt if self.theta >= limit else 0.0
            if (self.felt_contact and (self.gone_for_s >= 0.3 or self.at_limit_for_s >= 1.0)) or \
                    (not self.felt_contact and self.theta >= self.stop_rad):
                self._enter("lift", t)
                tip = self.ik.point(self.q_target, self.tool.tip_offset)
                up = tip + np.array([0.0, 0.0, 0.07]) - self.scene.push_direction * 0.05
                self._lifted = self.ik.solve(self.q_target, up, axis=self.tool.axis, direction=self.tool.direction,
                                             point=self.tool.tip_offset, iterations=60).q
                self._lifted[N_ARM] = self.home[N_ARM]
            return self.path.at(self.theta, self.depth)
        if self.phase == "lift":
            if since >= self.lift_s:
                self._enter("home", t)
            return _blend(self._from, self._lifted, since, self.lift_s)
        if self.phase == "home":
            if since >= self.home_s:
                self._enter("done", t)
            return _blend(self._from, self.home, since, self.home_s)
        return self.home


# ----------------------------------------------------------------------------- the kettlebell scene
@dataclass(frozen=True)
class KettlebellScene:
    """What the operator saw before the first move: where the arm starts (the context's
    commanded pose), each kettlebell's ball centre and radius (world, m; a person sees where
    each is and how big), and which one it is to push (the task it was given)."""

    home: np.ndarray           # (8,) rad
    centres: np.ndarray        # (3, 3) m, the balls' centres
    radii: np.ndarray          # (3,) m
    target_index: int

    @classmethod
    def from_episode(cls, path: Path | str) -> "KettlebellScene":
        """The scene at the start of a simulated `kettlebell` episode (a context episode): its
        first /sim/object_state and /follower/cmd. ValueError naming the file if it has none."""
        from hw_core.sim.tasks.kettlebell import BASE_HALF_HEIGHT_M, MASSES_KG, ball_radius, body_name

        start = read_scene_start(path, "kettlebell")
        by_name, home = start.poses, start.home
        radii = np.array([ball_radius(m) for m in MASSES_KG])
        centres = np.array([by_name[body_name(i)][:3] + [0.0, 0.0, BASE_HALF_HEIGHT_M + r]
                            for i, r in enumerate(radii)])
        return cls(home=home, centres=centres, radii=radii, target_index=start.target)

    @property
    def target(self) -> tuple[np.ndarray, float]:
        """The ball to push: its centre (3,) [m] and radius [m]."""
        return self.centres[self.target_index], float(self.radii[self.target_index])


def clear_headings(scene: KettlebellScene, start_xy, push_m: float, standoff_m: float,
                   clearance_m: float = 0.03, headings: int = 16):
    """The horizontal unit directions (3,) to push the target along, of `headings` evenly
    spread, nearest first to the direction from `start_xy` (where the hand is) to the target,
    that keep the target's push_m path, and the hand behind it, `clearance_m` clear of the
    other kettlebells."""
    centre, radius = scene.target
    forward = np.asarray(centre[:2], float) - np.asarray(start_xy, float)[:2]
    forward_angle = math.atan2(forward[1], forward[0])
    angles = sorted((forward_angle + 2 * math.pi * k / headings for k in range(headings)),
                    key=lambda a: abs(math.remainder(a - forward_angle, 2 * math.pi)))
    others = [i for i in range(len(scene.radii)) if i != scene.target_index]
    for angle in angles:
        u = np.array([math.cos(angle), math.sin(angle)])
        hand = centre[:2] - u * (radius + standoff_m)
        clear = True
        for i in others:
            c, r = scene.centres[i][:2], float(scene.radii[i])
            along = float(np.clip((c - centre[:2]) @ u, 0.0, push_m))    # the target's path: centre + [0, push_m] u
            if np.linalg.norm(c - (centre[:2] + along * u)) < radius + r + clearance_m or \
                    np.linalg.norm(c - hand) < r + clearance_m:
                clear = False
                break
        if clear:
            yield np.array([u[0], u[1], 0.0])


def push_heading(scene: KettlebellScene, start_xy, push_m: float, standoff_m: float, **kw) -> np.ndarray:
    """The first of clear_headings; ValueError if there is none."""
    for u in clear_headings(scene, start_xy, push_m, standoff_m, **kw):
        return u
    raise ValueError("no push direction keeps the target clear of the other kettlebells")


class PushPath:
    """Joint positions of the fingertip on the push line through the target ball's centre, at
    its height: `at(s)` puts the tip s [m] past the ball's near surface as the scene shows it
    (s < 0: short of it), along the push direction u. Precomputed by IK (the hand script runs at
    the plant's 1 kHz and only interpolates); `direction(s)` is dq/ds [rad/m]."""

    def __init__(self, ik, scene: KettlebellScene, tool, u: np.ndarray, s_from: float, s_to: float,
                 spacing_m: float = 0.005):
        centre, radius = scene.target
        self.u = np.asarray(u, float)
        self.s = np.linspace(s_from, s_to, max(2, int(math.ceil((s_to - s_from) / spacing_m)) + 1))
        self.q = np.zeros((len(self.s), N_JOINTS))
        self.errors_m = np.zeros(len(self.s))     # how far each IK solution is from the line
        q = np.asarray(scene.home, float)
        for k, s in enumerate(self.s):
            result = ik.solve(q, centre + self.u * (s - radius), axis=tool.axis, direction=tool.direction,
                              point=tool.tip_offset, iterations=60 if k == 0 else 20)
            q = result.q
            self.q[k] = q
            self.errors_m[k] = result.position_error_m
        self.q[:, N_ARM] = scene.home[N_ARM]

    def reaches(self, s_to: float, tolerance_m: float = 0.005) -> bool:
        """Does the arm reach the line (within tolerance_m) up to s_to?"""
        return bool(self.errors_m[self.s <= s_to + 1e-9].max() <= tolerance_m)

    def at(self, s: float) -> np.ndarray:
        i = float(np.interp(s, self.s, np.arange(len(self.s))))
        k = min(int(i), len(self.s) - 2)
        return self.q[k] + (i - k) * (self.q[k + 1] - self.q[k])

    def direction(self, s: float) -> np.ndarray:
        """dq/ds at s (8,) [rad/m]."""
        k = min(int(float(np.interp(s, self.s, np.arange(len(self.s))))), len(self.s) - 2)
        return (self.q[k + 1] - self.q[k]) / (self.s[k + 1] - self.s[k])


@dataclass(frozen=True)
class PushFeel:
    """How the operator pushes a kettlebell by feel. Forces are the felt push-back [N]."""

    contact_n: float = 3.0         # moving in: the ball is felt when the push-back reaches this
    lost_n: float = 0.5            # pushing: below this (held `lost_s`) the ball has got away
    lost_s: float = 0.3
    push_m: float = 0.10           # how far it pushes the ball on from where it felt it (the arm
                                   # gives a little under the load: 5 cm is success)
    planned_m: float = 0.10        # blind: how far past the surface it saw it pushes

    def __post_init__(self):
        if not 0 <= self.lost_n < self.contact_n:
            raise ValueError(f"felt forces must satisfy 0 ≤ lost_n < contact_n, got {self.lost_n}, {self.contact_n}")
        if not (0.0 < self.push_m <= 0.15 and 0.0 < self.planned_m <= 0.15):
            raise ValueError(f"push_m {self.push_m} and planned_m {self.planned_m} must lie in (0, 0.15] m")


class FeelingPush(FeelingHand):
    """The feeling kettlebell operator: a hand script called (t, q, felt torque). From the
    kettlebells it saw it picks a push direction clear of the other two (`push_heading`), comes
    down behind the target ball at its centre's height and moves in until it feels the ball
    (the push-back reaches `contact_n`) or reaches the surface it saw, then pushes on: to
    `push_m` past where it felt the ball, or, while it has felt nothing (feedback off), to
    `planned_m` past the surface it saw. Should the push-back go while it pushes (the ball got
    away from the finger), it closes in faster until it feels it again. Then it backs off,
    lifts and goes home. Phases: wait → settle → approach → touch → push → back → home → done."""

    PHASES = ("wait", "settle", "approach", "touch", "push", "back", "home", "done")

    def __init__(self, scene: KettlebellScene, feel: PushFeel = PushFeel(), *, settle_s: float = 3.0,
                 approach_s: float = 2.5, standoff_m: float = 0.04, touch_m_s: float = 0.03,
                 push_m_s: float = 0.05, catch_up_m_s: float = 0.08, back_s: float = 1.0, home_s: float = 2.0,
                 feel_time_constant_s: float = 0.05, gravity=None, ik=None, trace: list | None = None):
        from hw_core.sim.ik import TcpIK
        from hw_core.sim.tasks.kettlebell import KettlebellTask

        self.scene, self.feel = scene, feel
        self.ik = ik or TcpIK()
        self.gravity = gravity or self.ik.model.gravity
        self.tool = KettlebellTask().tool
        self.home = np.asarray(scene.home, float)
        home_tip = self.ik.point(self.home, self.tool.tip_offset)
        # The first direction clear of the other kettlebells whose push the arm reaches; the
        # path runs on past the plan (the ball may be felt up to 3 cm late).
        planned = max(feel.planned_m, feel.push_m)
        for u in clear_headings(scene, home_tip[:2], planned, standoff_m):
            path = PushPath(self.ik, scene, self.tool, u, -standoff_m, max(feel.planned_m, feel.push_m + 0.03) + 0.01)
            if path.reaches(planned):
                self.u, self.path = u, path
                break
        else:
            raise ValueError("no push direction clear of the other kettlebells is within the arm's reach")
        self.settle_s, self.approach_s, self.standoff_m = settle_s, approach_s, standoff_m
        self.touch_m_s, self.push_m_s, self.catch_up_m_s = touch_m_s, push_m_s, catch_up_m_s
        self.back_s, self.home_s, self.tau_s = back_s, home_s, feel_time_constant_s
        self.trace = trace
        self.phase, self.phase_since = "wait", 0.0
        self.live_since: float | None = None
        self.s = -standoff_m
        self.felt_n = 0.0
        self.felt_contact = False
        self.contact_s: float | None = None     # where it felt the ball first
        self.lost_for_s = 0.0
        self.q_target = self.home.copy()
        self._from = self.home.copy()
        self._last_t: float | None = None
        self._next_trace = 0.0
        above = self.ik.point(self.path.at(-standoff_m), self.tool.tip_offset) + np.array([0.0, 0.0, 0.08])
        self._above = self._solve(self.path.at(-standoff_m), above)

    def _solve(self, q_from: np.ndarray, tip: np.ndarray) -> np.ndarray:
        q = self.ik.solve(q_from, tip, axis=self.tool.axis, direction=self.tool.direction,
                          point=self.tool.tip_offset, iterations=60).q
        q[N_ARM] = self.home[N_ARM]
        return q

    @property
    def end_s(self) -> float:
        """Where the push ends: push_m past where the ball was felt, or (blind) planned_m past
        the surface seen."""
        return self.feel.planned_m if self.contact_s is None else min(self.contact_s + self.feel.push_m,
                                                                     float(self.path.s[-1]))

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self.phase_since = phase, t
        self._from = self.q_target.copy()
        if phase == "back":
            tip = self.ik.point(self.q_target, self.tool.tip_offset) - self.u * self.standoff_m
            self._backed = self._solve(self.q_target, tip + np.array([0.0, 0.0, 0.06]))

    def _feel(self, dt: float, felt: np.ndarray) -> None:
        if self.phase in ("touch", "push"):
            pushed = pushback_n(felt, self.path.direction(self.s))
            self.felt_n += (1.0 - math.exp(-dt / self.tau_s)) * (pushed - self.felt_n)

    def _trace_row(self, t: float) -> tuple:
        return (round(t, 3), self.phase, round(self.s, 4), round(self.felt_n, 3))

    def _step(self, t: float, dt: float, q: np.ndarray, felt: np.ndarray) -> np.ndarray:
        since = t - self.phase_since
        if waited_for_live_arm(self, t, since, felt, self.q_target):
            return self.home
        if self.phase == "approach":       # above the start of the push line, then down onto it
            half = self.approach_s / 2
            if since < half:
                return _blend(self._from, self._above, since, half)
            if since >= self.approach_s:
                self._enter("touch", t)
            return _blend(self._above, self.path.at(-self.standoff_m), since - half, half)
        if self.phase in ("touch", "push"):
            if not self.felt_contact and self.felt_n >= self.feel.contact_n:
                self.felt_contact, self.contact_s = True, self.s    # the push ends push_m from here
            if self.phase == "touch":      # in until it feels the ball, or reaches the surface it saw
                self.s += self.touch_m_s * dt
                if self.felt_contact or self.s >= 0.0:
                    self._enter("push", t)
                return self.path.at(self.s)
            lost = self.felt_contact and self.felt_n < self.feel.lost_n
            self.lost_for_s = self.lost_for_s + dt if lost else 0.0
            speed = self.catch_up_m_s if self.lost_for_s >= self.feel.lost_s else self.push_m_s
            self.s = min(self.s + speed * dt, self.end_s)
            if self.s >= self.end_s:
                self._enter("back", t)
            return self.path.at(self.s)
        if self.phase == "back":           # off the ball along the line, and up
            if since >= self.back_s:
                self._enter("home", t)
            return _blend(self._from, self._backed, since, self.back_s)
        if self.phase == "home":
            if since >= self.home_s:
                self._enter("done", t)
            return _blend(self._from, self.home, since, self.home_s)
        return self.home
