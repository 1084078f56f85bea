"""Every message of the pipeline, once. Topics and rates are in DESIGN.md and hw_core/topics.py.

Units: joint positions in rad, velocities in rad/s, torques in N·m, times in ns (wall clock,
`header.stamp_ns`) unless a field name says otherwise. Joint order: joint1..joint7, gripper.
"""

from __future__ import annotations

import re

from schemas.base import (
    Annotated, Bool, Bytes, Float, Floats, Int, ListOf, MAX_U63, Message, SchemaError, Str, message,
)

N_JOINTS = 8  # 7 arm joints + gripper
JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7", "gripper")

# Physical plausibility bounds: far beyond any OpenArm motor range (DM8009: 54 N·m,
# 45 rad/s), so they never clip real data but do reject absurd values at the door.
Q = Floats(N_JOINTS, -100.0, 100.0)
DQ = Floats(N_JOINTS, -1000.0, 1000.0)
TAU = Floats(N_JOINTS, -1000.0, 1000.0)
NAME = Str(64)
IMAGE_FORMATS = ("jpeg", "png")
EPISODE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")
MODES = ("STARTING", "RUN", "DEGRADED", "SAFE", "ESTOP")
OPERATOR_ACTIONS = ("estop", "release_estop", "feedback_on", "feedback_off", "fault_clear")
# A heartbeat's state: "fault" is an error that latches (a motor fault) until the operator clears it.
HEALTH_STATES = ("ok", "warn", "error", "fault")


@message("hw.JointState", 1)
class JointState(Message):
    """An arm's measured state. `tau` is what the motors report; `tau_cmd` what was last
    sent on the wire (for the leader: gravity compensation + rendered feedback). Its header
    stamp is its CAN cycle's instant: when the cycle's law computed `tau_cmd` (the frames go
    out right after; q, dq and tau are the motors' answers to them)."""

    role: Annotated[str, Str(16, ("leader", "follower"))]
    q: Annotated[tuple[float, ...], Q]
    dq: Annotated[tuple[float, ...], DQ]
    tau: Annotated[tuple[float, ...], TAU]
    tau_cmd: Annotated[tuple[float, ...], TAU]
    motor_state: Annotated[tuple[int, ...], ListOf(Int(0, 15), length=N_JOINTS, max_len=N_JOINTS)]
    enabled: Annotated[bool, Bool()]
    # Leader: the world step of the TorqueCommand rendered in tau_cmd (-1: none), so the
    # latency from a command to the torque on the wire can be measured end to end.
    feedback_step: Annotated[int, Int(-1, MAX_U63)] = -1


@message("hw.JointCommand", 1)
class JointCommand(Message):
    """Commanded joint positions for the follower (from the leader in phase 1, or a policy)."""

    q: Annotated[tuple[float, ...], Q]


@message("hw.TorqueCommand", 1)
class TorqueCommand(Message):
    """Feedback torque for the leader's motors, on top of the leader's own gravity
    compensation. `step` is the world step whose prediction it renders."""

    tau: Annotated[tuple[float, ...], TAU]
    step: Annotated[int, Int(-1, MAX_U63)]
    feedback_on: Annotated[bool, Bool()]


@message("hw.CompressedImage", 1)
class CompressedImage(Message):
    camera: Annotated[str, NAME]
    format: Annotated[str, Str(8, IMAGE_FORMATS)]
    width: Annotated[int, Int(1, 8192)]
    height: Annotated[int, Int(1, 8192)]
    frame_index: Annotated[int, Int(0, MAX_U63)]
    data: Annotated[bytes, Bytes()]

    def validate(self):
        if not self.data:
            raise SchemaError("data: an image needs at least one byte")


@message("hw.Tick", 1)
class Tick(Message):
    """World step k begins; its Prediction must arrive before `deadline_ns` (wall clock)."""

    step: Annotated[int, Int(0, MAX_U63)]
    deadline_ns: Annotated[int, Int(0, MAX_U63)]
    period_ns: Annotated[int, Int(1, 10**10)]


@message("hw.Prediction", 3)
class Prediction(Message):
    """One world-model step: the next frame and the 8 joint torques, from one forward pass.

    `torque_predicted` is false where the predictor predicts no torque (a vision-only world
    model): `tau_hat` is then zeros that stand for nothing, and no consumer may read it as a
    torque (haptics renders nothing, a demonstration records NaN)."""

    step: Annotated[int, Int(0, MAX_U63)]
    frame_format: Annotated[str, Str(8, IMAGE_FORMATS)]
    width: Annotated[int, Int(1, 8192)]
    height: Annotated[int, Int(1, 8192)]
    frame: Annotated[bytes, Bytes()]
    tau_hat: Annotated[tuple[float, ...], TAU]
    action: Annotated[tuple[float, ...], Q]
    action_stamp_ns: Annotated[int, Int(0, MAX_U63)] = 0   # header stamp of the command used (0: none)
    latency_ms: Annotated[float, Float(0.0, 1e6)]
    predictor: Annotated[str, NAME]
    model_id: Annotated[str, Str(128)]
    # Header stamp of the EpisodeEvent (start / reset) that last reset the predictor, or when
    # the predictor was made if none has since (0: unknown): a prediction made before the latest
    # reset of the episode it is logged in is stale, in flight from before (demos drop it).
    reset_stamp_ns: Annotated[int, Int(0, MAX_U63)] = 0
    torque_predicted: Annotated[bool, Bool()] = True


@message("hw.SystemStatus", 2)
class SystemStatus(Message):
    """The supervisor's view: mode, deadline bookkeeping and process health."""

    mode: Annotated[str, Str(16, MODES)]
    reason: Annotated[str, Str(1024)]
    step: Annotated[int, Int(0, MAX_U63)]
    tick_rate_hz: Annotated[float, Float(0.0, 1e6)]
    deadline_misses: Annotated[int, Int(0, MAX_U63)]
    consecutive_misses: Annotated[int, Int(0, MAX_U63)]
    latency_p50_ms: Annotated[float, Float(0.0, 1e6)]
    latency_p99_ms: Annotated[float, Float(0.0, 1e6)]
    feedback_enabled: Annotated[bool, Bool()]
    process_names: Annotated[tuple[str, ...], ListOf(NAME, max_len=32)]
    process_alive: Annotated[tuple[bool, ...], ListOf(Bool(), max_len=32)]
    process_restarts: Annotated[tuple[int, ...], ListOf(Int(0, 10**9), max_len=32)]
    # A latched motor fault ("" none): the arms stay disabled until the operator clears it.
    fault: Annotated[str, Str(1024)] = ""
    # Whether the arms may be enabled: every other process is up and no fault is latched.
    arms_enable: Annotated[bool, Bool()] = False

    def validate(self):
        n = len(self.process_names)
        if len(self.process_alive) != n or len(self.process_restarts) != n:
            raise SchemaError("process_*: names, alive and restarts must have equal lengths")

    @property
    def feedback_allowed(self) -> bool:
        """Whether haptic feedback may be rendered in this mode (RUN only)."""
        return self.mode == "RUN" and self.feedback_enabled


@message("hw.EpisodeEvent", 1)
class EpisodeEvent(Message):
    kind: Annotated[str, Str(16, ("start", "stop", "success", "fail", "reset"))]
    # The episode's name ("" = the logger names it): it becomes a file name, so only letters,
    # digits, '.', '_' and '-', not starting with '.' (no path can be smuggled in).
    episode: Annotated[str, Str(128)]
    note: Annotated[str, Str(1024)]

    def validate(self):
        if self.episode and not EPISODE_NAME.fullmatch(self.episode):
            raise SchemaError(f"episode: {self.episode[:40]!r} is not a file name of letters, digits, "
                              f"'.', '_' and '-' (not starting with '.')")


@message("hw.OperatorCommand", 2)
class OperatorCommand(Message):
    """An operator's order to the supervisor (viewer, CLI, or a hardware e-stop button)."""

    action: Annotated[str, Str(16, OPERATOR_ACTIONS)]


@message("hw.Heartbeat", 2)
class Heartbeat(Message):
    """Sent by every process's main loop; a late heartbeat means a hung process."""

    process: Annotated[str, NAME]
    pid: Annotated[int, Int(0, 2**31)]
    state: Annotated[str, Str(8, HEALTH_STATES)]
    message: Annotated[str, Str(512)]
    loop_hz: Annotated[float, Float(0.0, 1e6)]
    overruns: Annotated[int, Int(0, MAX_U63)]
    dropped_messages: Annotated[int, Int(0, MAX_U63)]
    uptime_s: Annotated[float, Float(0.0, 1e9)]


@message("hw.ObjectState", 1)
class ObjectState(Message):
    """The simulated world's objects (hw_core/sim), once per world step: each object's pose in
    the world frame as 7 numbers (x, y, z [m], qw, qx, qy, qz), flat, in the order of `names`;
    named task values (e.g. marks_left, tilt_deg, target_moved_m) in the order of
    `value_names`; whether the robot touched a task object during the step; the task's
    state-based success check."""

    task: Annotated[str, Str(32)]
    names: Annotated[tuple[str, ...], ListOf(NAME, max_len=64)]
    poses: Annotated[tuple[float, ...], ListOf(Float(-1e3, 1e3), max_len=7 * 64)]
    value_names: Annotated[tuple[str, ...], ListOf(NAME, max_len=32)]
    values: Annotated[tuple[float, ...], ListOf(Float(-1e9, 1e9), max_len=32)]
    contact: Annotated[bool, Bool()]
    success: Annotated[bool, Bool()]

    def validate(self):
        if len(self.poses) != 7 * len(self.names):
            raise SchemaError(f"poses: expected 7 per name ({7 * len(self.names)}), got {len(self.poses)}")
        if len(self.values) != len(self.value_names):
            raise SchemaError("values: value_names and values must have equal lengths")
