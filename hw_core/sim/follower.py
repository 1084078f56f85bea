"""SimWorld: one task scene with the follower arm under joint position control, stepped at 10 Hz.

The follower is the project's follower control law (hw_core/arm/follower.py) run on simulated
motors: each motor in MIT mode with OpenArm's follower gains, p_ref = the commanded position
moved at most `max_speed` per control tick (the velocity guard), v_ref = 0, t_ff = g(q) from
the project's RobotModel (Pinocchio) when gravity feed-forward is on (the follower's default).
The control loop runs at CONTROL_HZ (500 Hz, as arm_can's CAN loop); the MIT law itself and its
clamp to the motor limits are evaluated by MuJoCo at every 1 kHz physics step (motors.py).

Commands arrive at 10 Hz, as from a leader: each `step(q_cmd)` runs 100 ms. With
`command_interp="ramp"` (default) the position target moves linearly from the previous command
to the new one over the step, as a leader streaming at >= 100 Hz would move it; with "hold" it
jumps to the new command at once.

The measured torque is the motor's actuator torque at the end of the step (what a motor
reports: everything it fights, gravity + contact + inertia + joint friction).

`without_objects=True` builds the scene without the task's objects (the arm, its held tool,
the table stay): the free-motion world of a replay (replay.py). Its `reset(seed)` still draws
the task's randomisation, in a copy of the full scene the arm never sees, so that the arm
starts exactly where the same seed starts it among the objects; its object state is empty
and never in contact.

`rearranged=True` keeps the objects but moves them after the seed's reset (`Task.rearrange`,
from a draw of its own, so the arm's start is the seed's): the board or the box moved aside,
the kettlebells swapped round, the microwave moved back past the fingers' reach or (version 2
of `rearrange_version`) its door held open where the closed door stood. Replayed there,
commands made for the original scene meet another one (replay.py).
"""

from __future__ import annotations

from typing import NamedTuple

import hw_core.sim  # noqa: F401  (chooses the GL backend before mujoco loads)
import mujoco
import numpy as np

from hw_core.robot.description import JOINT_NAMES, Mount
from hw_core.robot.model import RobotModel
from hw_core.sim.ik import TcpIK
from hw_core.sim.motors import FOLLOWER_KP
from hw_core.sim.render import SceneRenderer
from hw_core.sim.robot_mjcf import finger_m_per_rad
from hw_core.sim.scene import load_model
from hw_core.sim.tasks import Task, make_task
from hw_core.sim.tasks.base import REARRANGE_VERSION, REARRANGE_VERSIONS

N_JOINTS = len(JOINT_NAMES)  # 8
STEP_S = 0.1                 # one world step (10 Hz)
CONTROL_HZ = 500.0           # the follower's control loop
MAX_SPEED_RAD_S = 3.0        # the follower's velocity guard (as [arm] max_speed_rad_s)
SETTLE_S = 0.3               # physics run at reset so that objects come to rest
HOME_JITTER_M = (0.03, 0.03, 0.02)  # random offset of the tool tip's start position per episode


class StepResult(NamedTuple):
    frames: dict[int, np.ndarray]   # image size -> (size, size, 3) uint8 RGB from the head camera
    tau: np.ndarray                 # (8,) N*m, measured motor torque (joint1..7, gripper)
    q: np.ndarray                   # (8,) rad
    dq: np.ndarray                  # (8,) rad/s
    object_state: dict              # task, names, poses, values, contact, success
    tau_cmd: np.ndarray             # (8,) N*m, the feed-forward torque t_ff of the last MIT command


class SimWorld:
    """A task scene with a position-controlled follower; see the module docstring."""

    def __init__(self, task: str | Task = "wipe", image_sizes=(128, 64), *,
                 gravity_feedforward: bool = True, command_interp: str = "ramp",
                 joint_friction: bool = True, mount: Mount | str | None = None,
                 render: bool = True, without_objects: bool = False, rearranged: bool = False,
                 rearrange_version: int = REARRANGE_VERSION):
        """task: a task name or Task; image_sizes: the square frames each step returns [px];
        mount: the arm's mount (the table and camera are laid out for the default body mount);
        without_objects: leave the task's objects out; rearranged: move them after each reset
        (see the module docstring), as `rearrange_version` (one of REARRANGE_VERSIONS) does."""
        if command_interp not in ("ramp", "hold"):
            raise ValueError(f"command_interp must be 'ramp' or 'hold', got {command_interp!r}")
        self.task = make_task(task) if isinstance(task, str) else task
        self.without_objects = bool(without_objects)
        self.rearranged = bool(rearranged)
        if rearrange_version not in REARRANGE_VERSIONS:
            raise ValueError(f"rearrange version {rearrange_version}: one of "
                             f"{', '.join(map(str, REARRANGE_VERSIONS))}")
        self.rearrange_version = int(rearrange_version)
        if self.without_objects and self.rearranged:
            raise ValueError("a scene is either without its objects or rearranged, not both")
        self.model = load_model(self.task, mount, joint_friction, with_objects=not self.without_objects)
        self.data = mujoco.MjData(self.model)
        if self.without_objects:  # the task lives in a full scene of its own (its randomisation)
            self._task_model = load_model(self.task, mount, joint_friction)
            self._task_data = mujoco.MjData(self._task_model)
        else:
            self._task_model, self._task_data = self.model, self.data
        self.task.bind(self._task_model)
        self.robot = RobotModel.load(mount)
        self.ik = TcpIK(self.robot)
        self.gravity_feedforward = gravity_feedforward
        self.command_interp = command_interp
        self.image_sizes = tuple(int(s) for s in image_sizes) if render else ()
        self.renderer = SceneRenderer(self.model, self.image_sizes) if self.image_sizes else None

        m = self.model
        joint_ids = [m.joint(name).id for name in JOINT_NAMES]
        self.qpos_adr = np.array([m.jnt_qposadr[j] for j in joint_ids])  # (8,) into qpos
        self.qvel_adr = np.array([m.jnt_dofadr[j] for j in joint_ids])   # (8,) into qvel
        self.finger_qpos_adr = [m.jnt_qposadr[m.joint(f"{s}_finger").id] for s in ("left", "right")]
        self.lower, self.upper = self.robot.limits.lower, self.robot.limits.upper
        self.kp = FOLLOWER_KP.copy()  # (the actuators hold kp and kd; ctrl carries t_ff / kp)
        self.physics_steps_per_tick = max(1, round(1.0 / (CONTROL_HZ * m.opt.timestep)))
        self.tick_s = self.physics_steps_per_tick * m.opt.timestep  # one control tick [s]
        self.ticks_per_step = round(STEP_S / self.tick_s)
        self.max_step_rad = MAX_SPEED_RAD_S * self.tick_s

        tool = self.task.tool
        start = np.array([0.0, 0.3, 0.0, 1.6, 0.0, 0.0, 0.0, tool.gripper_closed_rad])
        self.home_q = self._solve_tool(start, tool.home_tip, iterations=200)
        self.steps = 0
        self.q_cmd = self.home_q.copy()
        self.p_ref = self.home_q.copy()
        self.t_ff = np.zeros(N_JOINTS)
        self.contact_in_step = False
        self.seed = None

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int = 0) -> StepResult:
        """New episode: randomised objects and start pose from `seed`; returns the first
        observation (no command applied yet)."""
        self.seed = int(seed)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7919]))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        if self.without_objects:  # the same draws as among the objects, the arm never sees them
            mujoco.mj_resetData(self._task_model, self._task_data)
        self.task.reset(self._task_model, self._task_data, rng)
        if self.rearranged:  # its own draw: the arm's start below stays the seed's
            self.task.rearrange(m, d, np.random.default_rng(np.random.SeedSequence([self.seed, 7919, 1])),
                                self.rearrange_version)
        tool = self.task.tool
        jitter = np.array([rng.uniform(-j, j) for j in HOME_JITTER_M])
        q0 = self._solve_tool(self.home_q, np.add(tool.home_tip, jitter), iterations=100)
        q0[7] = tool.gripper_closed_rad if tool.gripper_start_rad is None else tool.gripper_start_rad
        self._set_arm(q0)
        self.q_cmd = q0.copy()
        self.q_cmd[7] = tool.gripper_closed_rad
        self.p_ref = q0.copy()
        mujoco.mj_forward(m, d)
        for _ in range(round(SETTLE_S / STEP_S)):
            self._run_step(self.q_cmd)
        if not self.without_objects:
            self.task.after_settle(m, d)
        self.steps = 0
        return self._observe()

    def step(self, q_cmd, duration_s: float = STEP_S, render: bool = True) -> StepResult:
        """Run `duration_s` (default 100 ms: one world step) toward the commanded joint
        positions q_cmd (8,) [rad]; a non-finite or wrongly shaped command holds the previous
        one. A live follower fed at a higher rate can call it with shorter durations and
        render=False (then `frames` is empty)."""
        q_cmd = np.asarray(q_cmd, dtype=float)
        if q_cmd.shape != (N_JOINTS,) or not np.all(np.isfinite(q_cmd)):
            q_cmd = self.q_cmd
        ticks = max(1, round(duration_s / self.tick_s))
        self._run_step(np.clip(q_cmd, self.lower, self.upper), ticks)
        self.steps += 1
        return self._observe(render)

    def success(self) -> bool:
        return False if self.without_objects else bool(self.task.success(self.model, self.data))

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    # ------------------------------------------------------------------ state
    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [rad], dq [rad/s], measured motor torque [N*m], each (8,)."""
        d = self.data
        return d.qpos[self.qpos_adr].copy(), d.qvel[self.qvel_adr].copy(), d.actuator_force.copy()

    def object_state(self) -> dict:
        if self.without_objects:
            state = {"names": [], "poses": [], "values": {}}
        else:
            state = self.task.object_state(self.model, self.data)
        state.update(task=self.task.name, contact=bool(self.contact_in_step), success=self.success())
        return state

    def render(self, size: int | None = None) -> np.ndarray:
        """The head camera's current view, (size, size, 3) uint8 RGB."""
        if self.renderer is None:
            raise RuntimeError("this SimWorld was made with render=False")
        return self.renderer.render(self.data, size or self.image_sizes[0])

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self.model.site("tcp").id].copy()

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ internals
    def _solve_tool(self, q_start, tip, iterations: int) -> np.ndarray:
        """IK for the tool tip at `tip` [m], the tool held as the task holds it."""
        tool = self.task.tool
        return self.ik.solve(q_start, tip, axis=tool.axis, direction=tool.direction,
                             point=tool.tip_offset, iterations=iterations).q

    def _set_arm(self, q: np.ndarray) -> None:
        d = self.data
        d.qpos[self.qpos_adr] = q
        for adr in self.finger_qpos_adr:
            d.qpos[adr] = finger_m_per_rad() * q[7]
        d.qvel[self.qvel_adr] = 0.0

    def _run_step(self, q_cmd: np.ndarray, ticks: int | None = None) -> None:
        """`ticks` control ticks (default: 100 ms) toward q_cmd."""
        m, d = self.model, self.data
        ticks = self.ticks_per_step if ticks is None else ticks
        q_from = self.q_cmd
        contact = False
        for tick in range(ticks):
            if self.command_interp == "ramp":
                target = q_from + (q_cmd - q_from) * ((tick + 1) / ticks)
            else:
                target = q_cmd
            self.p_ref = self.p_ref + np.clip(target - self.p_ref, -self.max_step_rad, self.max_step_rad)
            q = d.qpos[self.qpos_adr]
            self.t_ff = self.robot.gravity(q) if self.gravity_feedforward else np.zeros(N_JOINTS)
            # MIT law in the actuator: force = kp * ctrl - kp q - kd dq, ctrl = p_ref + t_ff / kp.
            d.ctrl[:] = self.p_ref + self.t_ff / self.kp
            mujoco.mj_step(m, d, nstep=self.physics_steps_per_tick)
            if not self.without_objects:
                self.task.on_control_tick(m, d)
                contact = contact or self.task.robot_touches_object(d)
        self.q_cmd = q_cmd.copy()
        self.contact_in_step = contact

    def _observe(self, render: bool = True) -> StepResult:
        q, dq, tau = self.joint_state()
        frames = self.renderer.render_all(self.data) if self.renderer and render else {}
        return StepResult(frames, tau, q, dq, self.object_state(), self.t_ff.copy())
