"""One Damiao motor on the bus: its configuration, what the host knows of it, its fault messages.

Pure bookkeeping: no I/O. Times are monotonic seconds passed in by the caller.
"""

from collections import deque
from dataclasses import dataclass, field

from hw_core.can.protocol import (
    Feedback,
    MotorState,
    MotorType,
    describe_state,
    motor_type,
    state_is_error,
)


@dataclass(frozen=True)
class MotorConfig:
    """Which motor answers where: name, type and CAN ids."""

    name: str  # e.g. "joint3"
    motor_type: str  # a key of protocol.MOTOR_TYPES, e.g. "DM4340"
    send_id: int  # id the host sends commands to (register ESC_ID)
    recv_id: int  # id the motor answers on (register MST_ID, the "master id")

    def __post_init__(self):
        motor_type(self.motor_type)  # raises on an unknown type
        for what, can_id in (("send", self.send_id), ("recv", self.recv_id)):
            if not 0 <= can_id < 0x7FF:  # 0x7FF is the system id
                raise ValueError(f"{self.name}: {what} id {can_id:#x} is outside 0x000..0x7FE")

    @property
    def limits(self) -> MotorType:
        return motor_type(self.motor_type)

    @property
    def label(self) -> str:
        """'joint3 (DM4340, id 0x03)': how every message names this motor."""
        return f"{self.name} ({self.motor_type}, id 0x{self.send_id:02X})"


# OpenArm v10, one arm (reference/openarm/damiao_mit_limits.yaml, from openarm_teleop's
# DEFAULT_MOTOR_CONFIG): joint1..7 and the gripper.
OPENARM_V10_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7", "gripper")
OPENARM_V10_TYPES = ("DM8009", "DM8009", "DM4340", "DM4340", "DM4310", "DM4310", "DM4310", "DM4310")
OPENARM_V10_SEND_IDS = (0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08)
OPENARM_V10_RECV_IDS = (0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18)


def openarm_v10_motors() -> tuple[MotorConfig, ...]:
    """The 8 motors of one OpenArm v10 arm."""
    return tuple(
        MotorConfig(name, mtype, send_id, recv_id)
        for name, mtype, send_id, recv_id in zip(
            OPENARM_V10_NAMES, OPENARM_V10_TYPES, OPENARM_V10_SEND_IDS, OPENARM_V10_RECV_IDS
        )
    )


def fault_message(config: MotorConfig, code: int) -> str:
    """'joint3 (DM4340, id 0x03): MOS over-temperature (0xB)'."""
    return f"{config.label}: {describe_state(code)}"


class MotorFault(RuntimeError):
    """A motor reported an error code, or stopped answering. The bus has been disabled.

    `motors` names the motors at fault, `codes` their state codes (None: no answer).
    """

    def __init__(self, message: str, motors: tuple[str, ...] = (), codes: tuple = ()):
        super().__init__(message)
        self.motors = tuple(motors)
        self.codes = tuple(codes)


class MotorsNotAnswering(MotorFault):
    """One or more motors did not answer (at enable, or for longer than the silence limit)."""


class MotorMismatch(MotorFault):
    """At enable, a motor's registers (control mode, PMAX/VMAX/TMAX) are not its configured type's."""


@dataclass
class Motor:
    """What the host knows of one motor: the newest feedback and the traffic counts."""

    config: MotorConfig
    # newest feedback (motor frame; rad, rad/s, N·m, °C)
    q: float = 0.0
    dq: float = 0.0
    tau: float = 0.0
    t_mos: int = 0
    t_rotor: int = 0
    state: int = MotorState.DISABLED
    last_feedback_time: "float | None" = None  # monotonic s
    # traffic: every frame that calls for one feedback (MIT, enable, disable, refresh) counts
    commands_sent: int = 0
    feedbacks_received: int = 0  # answers within the deadline of their command
    late_feedbacks: int = 0  # answers that arrived after their deadline
    missed_feedbacks: int = 0  # commands left unanswered at their deadline
    consecutive_missed: int = 0
    bad_frames: int = 0  # frames on our recv id that did not decode
    silent_since: "float | None" = field(default=None)  # start of the silence clock
    late_window: int = 100  # how many of the newest commands `recent_deadline_misses` looks at
    recent_deadline_misses: int = 0  # of the newest `late_window` commands, those not answered in time
    _deadlines: deque = field(default_factory=deque, repr=False)  # True: that command's deadline was missed

    def __post_init__(self):
        self._deadlines = deque(maxlen=self.late_window)

    @property
    def name(self) -> str:
        return self.config.name

    def record_command(self, now: float) -> None:
        self.commands_sent += 1
        if self.silent_since is None:
            self.silent_since = now

    def record_feedback(self, fb: Feedback, now: float, late: bool = False) -> None:
        self.q, self.dq, self.tau = fb.p, fb.v, fb.t
        self.t_mos, self.t_rotor = fb.t_mos, fb.t_rotor
        self.state = fb.state
        self.last_feedback_time = now
        self.silent_since = now
        if late:
            self.late_feedbacks += 1
        else:
            self.feedbacks_received += 1
            self.consecutive_missed = 0

    def record_missed(self) -> None:
        self.missed_feedbacks += 1
        self.consecutive_missed += 1

    def record_deadline(self, met: bool) -> None:
        """Whether the newest command was answered within its deadline. A motor that always
        answers late never looks silent (its answers restart the silence clock), so lateness
        is counted over its newest commands instead."""
        if len(self._deadlines) == self._deadlines.maxlen:
            self.recent_deadline_misses -= self._deadlines[0]  # about to drop out of the window
        self._deadlines.append(not met)
        self.recent_deadline_misses += not met

    def restart_silence_clock(self, now: float) -> None:
        """Silence and lateness count from now (after enable: earlier ones are not this run's)."""
        self.silent_since = now
        self.consecutive_missed = 0
        self._deadlines.clear()
        self.recent_deadline_misses = 0

    def silent_for(self, now: float) -> float:
        """Seconds since the last feedback (or since the first command, if none came yet),
        counted only while commands go unanswered: a host that was itself descheduled for a
        while, with every command answered, has not heard a silent motor."""
        if self.silent_since is None or self.consecutive_missed == 0:
            return 0.0
        return now - self.silent_since

    @property
    def has_error(self) -> bool:
        return state_is_error(self.state)

    def error_message(self) -> "str | None":
        """The fault message for the newest state, or None if the motor reports no error."""
        return fault_message(self.config, self.state) if self.has_error else None
