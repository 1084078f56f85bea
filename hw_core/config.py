"""Task configs: `configs/tasks/<task>.toml` → typed, validated dataclasses. The one loader.

Every error names the file and the key to fix, e.g.
  configs/tasks/demo.toml: [safety] torque_clamp_nm: expected 8 numbers, got 7
Unknown keys are errors too (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from hw_core.config_ranges import check_ranges
from hw_core.paths import REPO_ROOT, TASKS
from hw_core.transport_config import TlsConfig, TransportConfig  # plain data: no zenoh here
from schemas import JOINT_NAMES, N_JOINTS

PROCESS_NAMES = ("camera", "inference", "logger", "leader", "follower", "haptics", "viewer", "sim_follower", "policy")
DEVICES = ("emulated", "real")
EMULATORS = ("in_process", "process")
HAND_SCRIPTS = ("sine", "press", "pose", "none", "feel_wipe", "feel_microwave", "feel_box_pivot",
                "feel_kettlebell")  # the emulated operator's hand
# Fault drills an emulator in another process can run (the others reach into the emulator).
PROCESS_EMULATOR_FAULTS = ("none", "wrong_type")
PREDICTORS = ("replay", "virtual_wall", "physics", "learned")
SIM_TASKS = ("wipe", "box_pivot", "kettlebell", "microwave")
FAULT_KINDS = ("none", "over_temperature", "over_current", "silence", "corrupt", "late", "wrong_type", "slow_loop")


MIN_VIEWER_TOKEN_CHARS = 16


class ConfigError(ValueError):
    pass


def is_loopback(host: str) -> bool:
    """Whether binding `host` keeps a server on this machine ("" and 0.0.0.0 are every interface)."""
    return host in ("localhost", "::1") or host.startswith("127.")


# ----------------------------------------------------------------------------- sections
@dataclass
class TaskInfo:
    name: str = "unnamed"
    description: str = ""
    # What the operator or the policy is told to do this episode, e.g. "push the red
    # kettlebell" (the sim task's `instructions`): logged with each episode (LeRobot's task
    # string on export) and given to a policy that is conditioned on it. "": none.
    instruction: str = ""


@dataclass
class RigConfig:
    rate_hz: float = 10.0                  # the world step
    processes: list[str] = field(default_factory=lambda: ["camera", "inference", "logger"])
    status_rate_hz: float = 10.0
    # SCHED_FIFO priority of the supervisor's loop (0: off): its Tick then goes out on time
    # whatever else the cores run (tick jitter p99 0.2 ms against 3.9 ms on a loaded 2-core
    # machine, bench pipeline). Needs CAP_SYS_NICE or an rtprio limit; without, it says so
    # and runs as before. Linux throttles real-time threads to 95 % of a core by default.
    realtime_priority: int = 20


@dataclass
class SafetyConfig:
    # OpenArm 1 defaults: well under the motors' peaks (DM8009 54, DM4340 28, DM4310 10 N·m).
    torque_clamp_nm: list[float] = field(default_factory=lambda: [6.0, 6.0, 4.0, 4.0, 1.5, 1.5, 1.5, 1.0])
    staleness_ms: float = 50.0             # a TorqueCommand older than this fades out
    degraded_after_misses: int = 2         # 1 miss holds the last target; this many → DEGRADED
    recover_after_ok: int = 3              # on-time predictions in a row to return to RUN
    safe_after_degraded_s: float = 1.0     # this long in DEGRADED (misses go on) → SAFE
    heartbeat_timeout_ms: float = 500.0    # a later heartbeat means a hung process → SAFE
    startup_grace_s: float = 15.0          # time allowed for processes to come up
    # The total torque a leader motor may get on the wire (gravity compensation + feedback).
    wire_clamp_nm: list[float] = field(default_factory=lambda: [15.0, 15.0, 8.0, 8.0, 3.0, 3.0, 3.0, 2.0])
    status_timeout_ms: float = 500.0       # arm_can without a fresh SystemStatus renders no feedback


@dataclass
class FeedbackConfig:
    enabled: bool = True


@dataclass
class CameraConfig:
    name: str = "head"
    source: str = "pattern"                # "pattern", a device index "0", a file path or a URL
    width: int = 128
    height: int = 128
    fps: float = 10.0
    jpeg_quality: int = 85
    reopen_after_s: float = 2.0            # no frame for this long: report and reopen


@dataclass
class HandConfig:
    """The emulated operator's hand on an emulated leader (ignored for a real arm)."""

    # sine (sway around home), press (into a joint), pose (to a target), none, feel_wipe
    # (hw_core/robot/operators.py: wipes the marks of `scene_episode` by the felt torque) or
    # feel_microwave (opens the door of `scene_episode`'s microwave, grasping and pulling by feel)
    # or feel_box_pivot (turns `scene_episode`'s box up about its pivot, keeping contact by feel)
    # or feel_kettlebell (pushes `scene_episode`'s target kettlebell on from where it feels it)
    script: str = "sine"
    press_joint: str = "joint4"
    press_offset_rad: float = 0.4          # how far past home the hand pushes
    press_start_s: float = 1.0            # after the arm is enabled
    press_ramp_s: float = 1.0
    press_hold_s: float = 3.0
    press_repeat_s: float = 0.0            # > 0: press (or pose) again every this many seconds
    # script "pose": from home to target (8 joints each, rad) and back, timed by press_*.
    home: list[float] = field(default_factory=list)    # [] = plant.json's home; also the start pose
    target: list[float] = field(default_factory=list)
    # The hand's grip per joint (8 each, N·m/rad and N·m·s/rad); [] = plant.json's. A firmer
    # gripper grip holds the trigger where the operator closed it against the rendered torque.
    stiffness: list[float] = field(default_factory=list)
    damping: list[float] = field(default_factory=list)
    # script "feel_wipe": the episode whose starting scene it plans from (the model's context
    # episode, `hapticworld sim context --task wipe`; relative to the repository root), the felt
    # push-back [N] it comes down to, the band it strokes in, the depth below the board [m] it
    # presses to when it feels nothing, the passes per lane; it leaves home press_start_s after
    # the arm comes alive. Script "feel_box_pivot" reads scene_episode, press_start_s, the felt
    # push-back and band (on the box's near face) and planned_depth_m (into it) the same way.
    scene_episode: str = ""
    feel_target_n: float = 4.0
    feel_band_n: list[float] = field(default_factory=lambda: [3.0, 7.0])
    planned_depth_m: float = 0.015
    wipe_passes: int = 2
    # script "feel_microwave" (and scene_episode, press_start_s as above): the felt squeeze on
    # the trigger [N·m] that says the fingers are on the handle, the felt resistance [N] above
    # which it waits for the door to give, how far it opens the door [deg].
    grip_felt_nm: float = 0.45
    pull_max_n: float = 12.0
    open_deg: float = 70.0
    # script "feel_kettlebell" (and scene_episode, press_start_s as above): the felt push-back
    # [N] that says the finger is on the ball is feel_target_n; it pushes the ball on push_m [m]
    # from there (blind: push_m past the surface it saw).
    push_m: float = 0.10
    # What the person at the leader is told of [feedback] enabled (with it off, a squeeze not
    # felt is no sign of a miss). Filled in from [feedback] when the config loads: leave it out.
    feedback_on: bool | None = None


@dataclass
class WallConfig:
    """A joint-space contact for an emulated follower (ignored for a real arm)."""

    enabled: bool = False
    joint: str = "joint4"
    position_rad: float = 1.35
    stiffness_nm_per_rad: float = 1000.0   # stiff, like a table: far above the follower kp
    side: str = "above"                    # the wall blocks q above position_rad (or "below")


@dataclass
class FaultConfig:
    """A fault injected into an emulated arm `after_s` seconds after enabling (fault drills);
    `wrong_type` is there from the start: the motor's ranges are another type's, so enabling
    is refused; `slow_loop` is the host's, not a motor's: every CAN cycle takes `stall_ms`
    longer, so the loop cannot hold its rate."""

    kind: str = "none"                     # none, over_temperature, over_current, silence, corrupt, late, wrong_type, slow_loop
    motor: str = "joint3"
    after_s: float = 2.0
    stall_ms: float = 20.0                 # slow_loop: added to every cycle (20 ms: the loop runs < 50 Hz)


@dataclass
class ArmSection:
    """One arm on its CAN bus: real hardware or the emulated arm, by `device`."""

    device: str = "emulated"
    # An emulated arm's motors and plant: "in_process" (in the arm's own process, on its core),
    # or "process" (a child process, over a loopback UDP CAN bus: the loop then runs the
    # python-can path of a real arm; hw_core/arm/device.py).
    emulator: str = "in_process"
    interface: str = "virtual"             # python-can interface: socketcan, pcan, slcan, kvaser, …
    channel: str = ""                      # "" with an emulated arm: a private virtual channel
    bitrate: int = 1_000_000               # bit/s, nominal
    fd: bool = True                        # CAN-FD with BRS, as OpenArm runs (false: classic CAN)
    data_bitrate: int = 5_000_000          # bit/s, CAN-FD data phase
    loop_hz: float = 500.0
    # Enabled, a loop slower than this over 1 s is a fault: SAFE (no feedback) until cleared;
    # below 90 % of loop_hz it warns. 0: automatic, 100 Hz for a real arm (slower, its state
    # falls under the design's ≥ 100 Hz; force feedback is known to work ≥ 200 Hz), none for an
    # emulated one, whose loop also computes the simulated arm: its rate measures this
    # machine's load, not the bus (hw_core/arm/device.py min_loop_hz).
    min_loop_hz: float = 0.0
    # SCHED_FIFO priority of the CAN loop (0: off). For a real arm: beside the demo's rig on 2
    # cores a 1 kHz loop's jitter p99 fell from 4.6 to 0.22 ms (bench can-loop
    # --realtime-priority). Off by default: the loop takes 40-70 % of a core when it also
    # emulates the arm. Needs CAP_SYS_NICE or an rtprio limit (hapticworld doctor).
    realtime_priority: int = 0
    publish_hz: float = 100.0
    motor_command_timeout_ms: float = 300.0  # motors drop out of enable without commands (0xD)
    motor_late_limit: int = 50             # a motor late on this many of its last 100 commands is a fault
    ramp_s: float = 0.5
    velocity_limit_rad_s: list[float] = field(default_factory=lambda: [6.0] * 8)
    gravity_compensation: bool = True      # leader: its own g(q); follower: g(q) feed-forward
    follow: str = "leader"                 # follower: track leader/state or follower/cmd
    kp: list[float] = field(default_factory=lambda: [240.0, 240.0, 240.0, 240.0, 24.0, 31.0, 25.0, 16.0])
    kd: list[float] = field(default_factory=lambda: [3.0, 3.0, 3.0, 3.0, 0.2, 0.2, 0.2, 0.2])
    max_speed_rad_s: list[float] = field(default_factory=lambda: [3.0] * 8)
    command_timeout_ms: float = 200.0      # follower: hold position when commands stop
    # Emulated arm only: every frame on the emulated bus (commands and answers), as a candump log
    # (`(seconds) <channel> <id>#<data>`), relative to the run directory; "" = none.
    wire_log: str = ""
    hand: HandConfig = field(default_factory=HandConfig)
    wall: WallConfig = field(default_factory=WallConfig)
    fault: FaultConfig = field(default_factory=FaultConfig)


@dataclass
class HapticsConfig:
    rate_hz: float = 200.0
    filter: str = "kalman"                 # kalman or lowpass
    gain: list[float] = field(default_factory=lambda: [1.0] * 8)
    rate_limit_nm_per_s: float = 60.0
    fade_s: float = 0.2
    lowpass_cutoff_hz: float = 6.0
    kalman_process_var: float = 1000.0
    kalman_measurement_var: float = 0.01
    # What is rendered: world/prediction's τ̂ (phase 2), or follower/state's measured τ (phase 1).
    source: str = "prediction"
    # SCHED_FIFO priority of the haptics loop and its zenoh threads (0: normal scheduling), as
    # [leader] realtime_priority for the CAN loop: predictions reach it without waiting behind
    # the machine's other work (`bench haptics --realtime-priority`).
    realtime_priority: int = 0


@dataclass
class ViewerConfig:
    """The operator view (processes/viewer.py): a local web page, and optionally the same
    channels live to Foxglove over the foxglove-sdk WebSocket server."""

    host: str = "127.0.0.1"                # bind address; anything else is a LAN exposure
    port: int = 8765
    # Required off loopback: every command must carry it (a LAN host must not release an
    # e-stop or switch feedback on). At least 16 characters, e.g. from `openssl rand -hex 16`.
    token: str = ""
    foxglove: bool = False
    foxglove_port: int = 8766


@dataclass
class RobotConfig:
    mount: str = "body"                    # body (OpenArm's own mount) or table


@dataclass
class VirtualWallConfig:
    """The classic haptic test world: one joint meets a spring wall at `position_rad`."""

    joint: str = "joint4"
    position_rad: float = 1.35
    stiffness_nm_per_rad: float = 20.0
    side: str = "above"                    # blocks q above position_rad (or "below")


@dataclass
class PhysicsConfig:
    """The MuJoCo world as the predictor (hw_core/sim): the reference for the learned model."""

    task: str = "wipe"                     # wipe, box_pivot, kettlebell, microwave
    seed: int = 0
    image_size: int = 128


@dataclass
class LearnedConfig:
    """The learned world model (hw_core/model): a checkpoint and where its first context comes from."""

    model: str = "models/tiny/model.pt"
    context_episode: str = ""              # an episode whose first frames start the window ("" = the model's own)
    threads: int = 0                       # torch threads for the model (0: one core less than this process may use)
    device: str = "cpu"                    # cpu, cuda, cuda:N or auto (the GPU if there is one)
    bf16: bool = False                     # bf16 autocast (on a GPU; slow on a CPU)


@dataclass
class ReplayConfig:
    episode: str = "data/episodes/replay_demo.mcap"
    camera_topic: str = "/camera/head/image"
    torque_topic: str = "/follower/state"
    loop: bool = True


@dataclass
class InferenceConfig:
    remote: bool = False                   # inference runs on another machine (`hapticworld serve inference`)
    predictor: str = "replay"              # replay, virtual_wall
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    virtual_wall: VirtualWallConfig = field(default_factory=VirtualWallConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    learned: LearnedConfig = field(default_factory=LearnedConfig)


@dataclass
class SimConfig:
    """The simulated follower (processes/sim_follower.py): which MuJoCo task scene, which seed."""

    task: str = "wipe"                     # wipe, box_pivot, kettlebell, microwave
    seed: int = 0


@dataclass
class PolicySection:
    """A trained policy drives instead of the operator (processes/policy.py): "policy" in
    [rig] processes in place of "leader" (docs/policies.md)."""

    checkpoint: str = ""                   # a policy.pt (hapticworld train policy)
    # What the policy sees: "prediction" (world/prediction: inside the learned model, or the
    # physics predictor), "follower" (the sim follower's camera and follower/state), or "auto":
    # prediction when inference runs, else follower.
    source: str = "auto"
    device: str = "cpu"
    threads: int = 1                       # torch threads for the policy's step
    max_step_rad: float = 0.3              # a command moves each joint at most this far per world step


@dataclass
class LoggerConfig:
    out: str = "runs"                      # run directories go to <out>/<task>_<time>/
    episodes_dir: str = ""                 # "" = episodes in the run directory
    autostart: bool = True                 # start an episode at launch
    flush_interval_s: float = 0.5


@dataclass
class TaskConfig:
    task: TaskInfo = field(default_factory=TaskInfo)
    rig: RigConfig = field(default_factory=RigConfig)
    transport: TransportConfig = field(default_factory=TransportConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    leader: ArmSection = field(default_factory=ArmSection)
    follower: ArmSection = field(default_factory=ArmSection)
    haptics: HapticsConfig = field(default_factory=HapticsConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    viewer: ViewerConfig = field(default_factory=ViewerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    policy: PolicySection = field(default_factory=PolicySection)
    source_path: str = ""                  # where it was loaded from (not a TOML key)

    def validate(self, where: str) -> None:
        def bad(key, why):
            raise ConfigError(f"{where}: {key}: {why}")

        clamps = self.safety.torque_clamp_nm
        if len(clamps) != N_JOINTS:
            bad("[safety] torque_clamp_nm", f"expected {N_JOINTS} numbers, got {len(clamps)}")
        if any(not math.isfinite(c) or c < 0 for c in clamps):
            bad("[safety] torque_clamp_nm", "every clamp must be a finite number ≥ 0")
        if not 0.1 <= self.rig.rate_hz <= 1000:
            bad("[rig] rate_hz", f"{self.rig.rate_hz} outside [0.1, 1000]")
        for name in self.rig.processes:
            if name not in PROCESS_NAMES:
                bad("[rig] processes", f"unknown process {name!r} (known: {', '.join(PROCESS_NAMES)})")
        if self.safety.degraded_after_misses < 1:
            bad("[safety] degraded_after_misses", "must be ≥ 1")
        if not 1 <= self.camera.jpeg_quality <= 100:
            bad("[camera] jpeg_quality", "must be in [1, 100]")
        if self.camera.width < 8 or self.camera.height < 8:
            bad("[camera] width/height", "must be ≥ 8 pixels")
        if self.camera.fps <= 0:
            bad("[camera] fps", "must be > 0")
        if self.inference.predictor not in PREDICTORS:
            bad("[inference] predictor", f"unknown predictor {self.inference.predictor!r} "
                                         f"(known: {', '.join(PREDICTORS)})")
        t = self.transport
        if t.mode not in ("peer", "client"):
            bad("[transport] mode", "must be peer (on the rig) or client (another LAN machine)")
        if (t.lan_listen or t.mode == "client") and t.tls is None:
            bad("[transport.tls]", "LAN endpoints need TLS: set root_ca_certificate, certificate "
                                    "and private_key (see `hapticworld certs`)")
        if t.mode == "client" and not t.connect:
            bad("[transport] connect", "a LAN client needs the rig's endpoint, e.g. [\"tls/10.0.0.1:7448\"]")
        if t.lan_listen and not t.inference_hosts:
            bad("[transport] inference_hosts", "name the certificate(s) allowed to publish predictions")
        for endpoint in t.lan_listen:
            if not endpoint.startswith("tls/"):
                bad("[transport] lan_listen", f"{endpoint!r}: LAN endpoints must be tls/<address>:<port>")
        if self.inference.remote and "inference" in self.rig.processes:
            bad("[inference] remote", "remote inference runs elsewhere: remove inference from [rig] processes")
        if self.inference.physics.task not in SIM_TASKS:
            bad("[inference.physics] task", f"{self.inference.physics.task!r}: one of {', '.join(SIM_TASKS)}")
        for name in ("wire_clamp_nm",):
            values = getattr(self.safety, name)
            if len(values) != N_JOINTS or any(not math.isfinite(v) or v < 0 for v in values):
                bad(f"[safety] {name}", f"expected {N_JOINTS} finite numbers ≥ 0")
        for role in ("leader", "follower"):
            arm = getattr(self, role)
            if arm.device not in DEVICES:
                bad(f"[{role}] device", f"{arm.device!r} is not one of {', '.join(DEVICES)}")
            if arm.device == "real" and not arm.channel:
                bad(f"[{role}] channel", "a real arm needs its CAN channel (e.g. can0)")
            if arm.emulator not in EMULATORS:
                bad(f"[{role}] emulator", f"{arm.emulator!r} is not one of {', '.join(EMULATORS)}")
            if arm.emulator == "process" and arm.device != "emulated":
                bad(f"[{role}] emulator", f"\"process\" runs an emulated arm in another process; "
                                         f"device is {arm.device!r}: set device = \"emulated\" or drop the key")
            if arm.emulator == "process" and arm.fault.kind not in PROCESS_EMULATOR_FAULTS:
                bad(f"[{role}.fault] kind", f"the {arm.fault.kind!r} drill needs the emulator in the arm's "
                                            f"own process: set [{role}] emulator = \"in_process\"")
            for key in ("velocity_limit_rad_s", "kp", "kd", "max_speed_rad_s"):
                if len(getattr(arm, key)) != N_JOINTS:
                    bad(f"[{role}] {key}", f"expected {N_JOINTS} numbers, got {len(getattr(arm, key))}")
            if arm.follow not in ("leader", "command"):
                bad(f"[{role}] follow", "must be leader or command")
            if arm.hand.script not in HAND_SCRIPTS:
                bad(f"[{role}.hand] script", f"{arm.hand.script!r}: must be one of {', '.join(HAND_SCRIPTS)}")
            if arm.hand.script.startswith("feel_") and role == "leader" and arm.device == "emulated":
                self._check_feeling_hand(arm.hand, bad)
            if arm.hand.feedback_on not in (None, self.feedback.enabled):
                bad(f"[{role}.hand] feedback_on", "filled in from [feedback] enabled: leave it out")
            arm.hand.feedback_on = self.feedback.enabled
            for key, pose in (("home", arm.hand.home), ("target", arm.hand.target),
                              ("stiffness", arm.hand.stiffness), ("damping", arm.hand.damping)):
                if len(pose) not in (0, N_JOINTS):
                    bad(f"[{role}.hand] {key}", f"expected {N_JOINTS} numbers (or none), got {len(pose)}")
            for key in ("stiffness", "damping"):
                if any(v < 0 for v in getattr(arm.hand, key)):
                    bad(f"[{role}.hand] {key}", "must not be negative")
            if arm.hand.script == "pose" and not arm.hand.target:
                bad(f"[{role}.hand] target", f"script pose needs a target pose ({N_JOINTS} numbers)")
            one_press = 2 * arm.hand.press_ramp_s + arm.hand.press_hold_s
            if arm.hand.press_repeat_s and arm.hand.press_repeat_s < one_press:
                bad(f"[{role}.hand] press_repeat_s", f"must be 0 (once) or ≥ one press, 2·press_ramp_s + "
                                                     f"press_hold_s = {one_press:g} s")
            if arm.fault.kind not in FAULT_KINDS:
                bad(f"[{role}.fault] kind", f"must be one of {', '.join(FAULT_KINDS)}")
            if arm.fault.motor not in JOINT_NAMES:
                bad(f"[{role}.fault] motor", f"{arm.fault.motor!r} is not one of {', '.join(JOINT_NAMES)}")
        h = self.haptics
        if h.source not in ("prediction", "follower"):
            bad("[haptics] source", f"{h.source!r}: must be prediction or follower")
        if self.sim.task not in SIM_TASKS:
            bad("[sim] task", f"{self.sim.task!r}: one of {', '.join(SIM_TASKS)}")
        if h.filter not in ("kalman", "lowpass"):
            bad("[haptics] filter", f"{h.filter!r}: must be kalman or lowpass")
        if len(h.gain) != N_JOINTS:
            bad("[haptics] gain", f"expected {N_JOINTS} numbers, got {len(h.gain)}")
        if self.robot.mount not in ("body", "table"):
            bad("[robot] mount", "must be body or table")
        if not 0 <= self.inference.learned.threads <= 64:
            bad("[inference.learned] threads", "must be 0 (automatic) or 1…64")
        v = self.viewer
        if v.token and len(v.token) < MIN_VIEWER_TOKEN_CHARS:
            bad("[viewer] token", f"{len(v.token)} characters; at least {MIN_VIEWER_TOKEN_CHARS} "
                                  f"(e.g. `openssl rand -hex 16`)")
        if not is_loopback(v.host) and not v.token:
            bad("[viewer] host", f"{v.host!r} is not a loopback address: the operator view's commands "
                                 f"(release e-stop, feedback on) would be open to the network; set "
                                 f"[viewer] token (at least {MIN_VIEWER_TOKEN_CHARS} characters) or bind 127.0.0.1")
        self._validate_policy(bad)
        check_ranges(self, bad)  # every numeric safety key within its allowed range

    def _validate_policy(self, bad) -> None:
        p, procs = self.policy, self.rig.processes
        if p.source not in ("auto", "prediction", "follower"):
            bad("[policy] source", f"{p.source!r}: must be auto, prediction or follower")
        if "policy" not in procs:
            return
        if "leader" in procs:
            bad("[rig] processes", "either the operator (leader) or a policy drives, not both: "
                                   "inference takes the leader's command first")
        if not p.checkpoint:
            bad("[policy] checkpoint", "the policy process needs a trained policy (hapticworld train policy)")
        world = "inference" in procs or self.inference.remote
        source = p.source if p.source != "auto" else ("prediction" if world else "follower")
        if source == "prediction" and not world:
            bad("[policy] source", "prediction needs inference (in [rig] processes, or [inference] remote)")
        if source == "follower":
            if "sim_follower" not in procs:
                bad("[policy] source", "follower needs sim_follower in [rig] processes (its camera and state)")
            if self.follower.follow != "command":
                bad("[follower] follow", "a policy publishes follower/cmd: set follow = \"command\"")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rig.rate_hz

    def _check_feeling_hand(self, hand: HandConfig, bad) -> None:
        task = hand.script.removeprefix("feel_")
        if not hand.scene_episode:
            bad("[leader.hand] scene_episode", f"script {hand.script} needs the episode whose scene it acts in "
                                              f"(e.g. data/episodes/{task}_context.mcap)")
        if not self.resolve(hand.scene_episode).is_file():
            bad("[leader.hand] scene_episode", f"{hand.scene_episode}: no such file (make one with "
                                              f"`hapticworld sim context --task {task} --seed S --out FILE.mcap`)")
        if hand.script == "feel_microwave":
            if not (hand.grip_felt_nm > 0 and hand.pull_max_n > 0):
                bad("[leader.hand] grip_felt_nm / pull_max_n", "both must be > 0")
            gripper_clamp = self.safety.torque_clamp_nm[-1]
            if hand.grip_felt_nm >= gripper_clamp:
                bad("[leader.hand] grip_felt_nm", f"{hand.grip_felt_nm} N·m: the felt gripper torque is clamped at "
                                                  f"{gripper_clamp:g} ([safety] torque_clamp_nm): it could never be felt")
            if not 45.0 < hand.open_deg <= 95.0:
                bad("[leader.hand] open_deg", f"{hand.open_deg}: allowed (45, 95] deg (success is 45)")
            return
        if hand.script == "feel_kettlebell":
            if not hand.feel_target_n > 0.5:
                bad("[leader.hand] feel_target_n", f"{hand.feel_target_n}: the felt push-back that says the finger "
                                                   f"is on the ball must be > 0.5 N (where it reads the ball as lost)")
            if not 0.05 <= hand.push_m <= 0.15:
                bad("[leader.hand] push_m", f"{hand.push_m}: allowed [0.05, 0.15] m (success is 5 cm)")
            return
        band = hand.feel_band_n
        if len(band) != 2 or not 0 <= band[0] <= hand.feel_target_n <= band[1]:
            bad("[leader.hand] feel_band_n", f"{band}: [low, high] with 0 ≤ low ≤ feel_target_n "
                                            f"({hand.feel_target_n:g}) ≤ high")
        deepest = 0.03 if hand.script == "feel_box_pivot" else 0.025     # PressFeel.max_depth_m of each
        if not -0.005 <= hand.planned_depth_m <= deepest:
            bad("[leader.hand] planned_depth_m", f"{hand.planned_depth_m}: allowed [-0.005, {deepest:g}] m")
        if hand.script == "feel_wipe" and not 1 <= hand.wipe_passes <= 6:
            bad("[leader.hand] wipe_passes", f"{hand.wipe_passes}: allowed 1 … 6")

    def resolve(self, path: str) -> Path:
        """A path from the config: absolute, or relative to the repository root."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else REPO_ROOT / p

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------- loading
def _convert(tp, value, key: str):
    """Check `value` against the annotation `tp`, converting ints to floats where asked."""
    origin = typing.get_origin(tp)
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__}")
        return [_convert(item, v, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {type(value).__name__}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, (str, int)) or isinstance(value, bool):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return str(value)
    raise ConfigError(f"{key}: unsupported type {tp}")


def _key(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


def _unwrap_optional(tp):
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _walk_keys(cls, data, section=""):
    """Build dataclass `cls` from a TOML table; nested tables are named [a.b] in errors."""
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls) if f.name != "source_path"}
    kwargs = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(f"{_key(section, key)}: unknown key (known: {', '.join(sorted(known))})")
        tp = _unwrap_optional(hints[key])
        sub = f"{section}.{key}" if section else key
        if value is None and tp is not hints[key]:  # an optional table left out (JSON null)
            kwargs[key] = None
            continue
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                raise ConfigError(f"{_key(section, key)}: expected a table, got {type(value).__name__}")
            kwargs[key] = _walk_keys(tp, value, sub)
        else:
            kwargs[key] = _convert(tp, value, _key(section, key))
    return cls(**kwargs)


def task_path(task: str) -> Path:
    """A task name (configs/tasks/<task>.toml) or a path to a .toml/.json file."""
    p = Path(task)
    if p.suffix in (".toml", ".json"):
        return p
    return TASKS / f"{task}.toml"


def load_task(task: str, overrides: dict | None = None) -> TaskConfig:
    path = task_path(task)
    where = str(path)
    if not path.exists():
        known = sorted(p.stem for p in TASKS.glob("*.toml"))
        raise ConfigError(f"{where}: no such task config (tasks here: {', '.join(known) or 'none'})")
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read: {exc}") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{where}: not valid {path.suffix[1:].upper()}: {exc}") from None
    data.pop("source_path", None)
    for dotted, value in (overrides or {}).items():
        *parents, leaf = dotted.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    try:
        cfg = _walk_keys(TaskConfig, data)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    cfg.validate(where)
    cfg.source_path = str(path)
    return cfg


def save_resolved(cfg: TaskConfig, path: Path) -> None:
    """Write the resolved config as JSON (what children of the supervisor load)."""
    data = cfg.to_dict()
    data.pop("source_path", None)
    path.write_text(json.dumps(data, indent=2))


__all__ = [
    "ArmSection", "HapticsConfig", "HandConfig", "RobotConfig", "VirtualWallConfig", "WallConfig",
    "CameraConfig", "ConfigError", "InferenceConfig", "LoggerConfig", "PROCESS_NAMES",
    "PolicySection", "ReplayConfig", "RigConfig", "SafetyConfig", "TaskConfig", "TlsConfig", "TransportConfig",
    "load_task", "save_resolved", "task_path",
]
