"""Play-data episodes from the simulated world, in the MCAP format of a real phase-1 recording.

One episode = `duration_s` of scripted play at 10 Hz, written with the project's EpisodeWriter.
Step k (k = 0 .. n-1) is logged at t_k = start_ns + k * 100 ms (a synthetic clock: generation
runs faster than real time), on these topics, one message each per step:

    /camera/head/image      foxglove.CompressedImage  128 x 128 JPEG of the head camera at t_k
    /camera/head_64/image   foxglove.CompressedImage  64 x 64 JPEG of the same view
    /follower/state         hw.JointState  role follower: q, dq, tau (measured), tau_cmd, at t_k
    /follower/cmd           hw.JointCommand  q: the command issued at t_k (reached by t_k+1)
    /sim/object_state       hw.ObjectState  object poses, task values, contact, success at t_k
    /follower/transforms    foxglove.FrameTransforms  the follower's links at t_k (Pinocchio FK of q)

and once, at start_ns, /robot_description (std_msgs/String: the URDF), so that Foxglove's 3D
panel shows the arm move (hw_core/data/arm_scene.py; a world on a custom mount gets neither).

The metadata record "hapticworld" holds task, episode, seed, software_version, started_ns,
source = "sim" and the simulation settings (JSON).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import cv2
import numpy as np

from hw_core.camera import encode_jpeg
from hw_core.data.arm_scene import ArmScene
from hw_core.data.episode_writer import EpisodeWriter
from hw_core.robot.description import MOUNT_NAMES
from hw_core.sim.follower import CONTROL_HZ, STEP_S, SimWorld, StepResult
from hw_core.sim.play import PLAY_VERSION, PlayOperator
from hw_core.sim.scene import PHYSICS_DT_S
from hw_core.version import software_version
from schemas import CompressedImage, Header, JointCommand, JointState
from schemas.logform import log_records
from schemas.messages import ObjectState

IMAGE_TOPICS = {128: ("/camera/head/image", "head"), 64: ("/camera/head_64/image", "head_64")}
STATE_TOPIC = "/follower/state"
COMMAND_TOPIC = "/follower/cmd"
OBJECT_TOPIC = "/sim/object_state"
JPEG_QUALITY = 85  # as the camera process ([camera] jpeg_quality)
DEFAULT_DURATION_S = 20.0
STEP_NS = int(round(STEP_S * 1e9))


def episode_seed(seed: int, index: int) -> int:
    """The seed of episode `index` of a run started with `seed` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def episode_name(task: str, seed: int, index: int) -> str:
    return f"{task}_s{seed}_e{index:04d}"


@dataclass
class EpisodeSummary:
    path: Path
    task: str
    seed: int
    steps: int
    success: bool
    contact_fraction: float
    motions: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def object_state_message(state: dict, header: Header) -> ObjectState:
    values = state.get("values", {})
    return ObjectState(task=state["task"], names=list(state["names"]), poses=[float(v) for v in state["poses"]],
                       value_names=list(values), values=[float(v) for v in values.values()],
                       contact=bool(state["contact"]), success=bool(state["success"]), header=header)


def step_records(k: int, t_ns: int, obs: StepResult, q_cmd: np.ndarray, jpeg_quality: int = JPEG_QUALITY,
                 scene: ArmScene | None = None):
    """The MCAP records of one world step (with `scene`, the follower's frame transforms too)."""
    out = []
    for size, frame in sorted(obs.frames.items(), reverse=True):
        topic, camera = IMAGE_TOPICS.get(size, (f"/camera/head_{size}/image", f"head_{size}"))
        bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
        image = CompressedImage(camera=camera, format="jpeg", width=size, height=size, frame_index=k,
                                data=encode_jpeg(bgr, size, size, jpeg_quality),
                                header=Header(seq=k, source="camera", stamp_ns=t_ns))
        out += log_records(topic, image)
    state = JointState(role="follower", q=obs.q, dq=obs.dq, tau=obs.tau, tau_cmd=obs.tau_cmd,
                       motor_state=[1] * 8, enabled=True,
                       header=Header(seq=k, source="follower", stamp_ns=t_ns))
    out += log_records(STATE_TOPIC, state)
    out += scene.records_for(state) if scene is not None else []
    out += log_records(COMMAND_TOPIC, JointCommand(q=q_cmd, header=Header(seq=k, source="sim_operator",
                                                                          stamp_ns=t_ns)))
    out += log_records(OBJECT_TOPIC, object_state_message(obs.object_state,
                                                          Header(seq=k, source="sim", stamp_ns=t_ns)))
    return out


class RecordedSteps(NamedTuple):
    """What `record_steps` wrote, per step: the command, the measured torque, the contact flag."""

    commands: np.ndarray   # (n, 8) rad
    torques: np.ndarray    # (n, 8) N·m
    contact: np.ndarray    # (n,) bool


def sim_settings(world: SimWorld, obs: StepResult, steps: int, jpeg_quality: int) -> dict:
    """The simulation settings an episode's metadata records (its "config" → "sim"); a
    rearranged scene's also say its version (one recorded before versions were is version 1)."""
    settings = {"physics_hz": round(1.0 / PHYSICS_DT_S), "control_hz": CONTROL_HZ, "rate_hz": 1.0 / STEP_S,
                "image_sizes": sorted(obs.frames, reverse=True), "gravity_feedforward": world.gravity_feedforward,
                "command_interp": world.command_interp, "duration_s": steps * STEP_S, "jpeg_quality": jpeg_quality}
    if world.rearranged:
        settings["rearrange_version"] = world.rearrange_version
    return settings


def episode_metadata(world: SimWorld, seed: int, episode: str, start_ns: int, settings: dict, **extra) -> dict:
    """The "hapticworld" metadata record of a simulated episode (extra: more string fields)."""
    return {"task": world.task.name, "instruction": world.task.instruction, "episode": episode, "seed": str(seed),
            "software_version": software_version(), "started_ns": str(start_ns), "source": "sim",
            "predictor": "", "model_id": "", "config": json.dumps({"sim": settings}),
            **{k: str(v) for k, v in extra.items()}}


def default_start_ns() -> int:
    return (time.time_ns() // 1_000_000) * 1_000_000


def arm_scene(world: SimWorld) -> ArmScene | None:
    """The 3D records' source for the world's mount (None for a custom mount: no URDF for it)."""
    mount = world.robot.mount_name
    return ArmScene(mount) if mount in MOUNT_NAMES else None


def record_steps(world: SimWorld, obs: StepResult, next_command: Callable[[int], np.ndarray], path: Path,
                 metadata: dict, steps: int, start_ns: int, jpeg_quality: int = JPEG_QUALITY) -> RecordedSteps:
    """Write `steps` world steps to a new episode file: at step k the observation `obs`, the
    command next_command(k), then the world steps on it."""
    contact, torques, commands = np.zeros(steps, bool), np.zeros((steps, 8)), np.zeros((steps, 8))
    scene = arm_scene(world)
    with EpisodeWriter(path, metadata) as writer:
        if scene is not None:
            writer.write(scene.description_record(), log_time_ns=start_ns, publish_time_ns=start_ns)
        for k in range(steps):
            t_ns = start_ns + k * STEP_NS
            q_cmd = np.asarray(next_command(k), dtype=float)
            for record in step_records(k, t_ns, obs, q_cmd, jpeg_quality, scene):
                writer.write(record, log_time_ns=t_ns, publish_time_ns=t_ns)
            contact[k], torques[k], commands[k] = bool(obs.object_state["contact"]), obs.tau, q_cmd
            obs = world.step(q_cmd)
    return RecordedSteps(commands, torques, contact)


def generate_episode(world: SimWorld, seed: int, path: Path | str, *, duration_s: float = DEFAULT_DURATION_S,
                     start_ns: int | None = None, episode: str = "", jpeg_quality: int = JPEG_QUALITY,
                     operator_seed: int | None = None, play_version: int = PLAY_VERSION) -> EpisodeSummary:
    """Play one episode in `world` from `seed` and write it to `path` (a new file).

    start_ns: the synthetic clock's start (default: now, rounded to the ms)."""
    began = time.perf_counter()
    path = Path(path)
    steps = max(1, int(round(duration_s / STEP_S)))
    start_ns = default_start_ns() if start_ns is None else int(start_ns)
    obs = world.reset(seed)
    operator = PlayOperator(world.task, world.ik, seed if operator_seed is None else operator_seed,
                            lambda: world.task.targets(world.model, world.data), play_version)
    operator.reset(obs.q)
    settings = {**sim_settings(world, obs, steps, jpeg_quality), "play_version": play_version}
    metadata = episode_metadata(world, seed, episode or path.stem, start_ns, settings)
    written = record_steps(world, obs, lambda k: operator.next_command(), path, metadata, steps, start_ns,
                           jpeg_quality)
    return EpisodeSummary(path=path, task=world.task.name, seed=seed, steps=steps, success=world.success(),
                          contact_fraction=float(written.contact.mean()), motions=list(operator.history),
                          wall_s=time.perf_counter() - began)


def generate_context_episode(world: SimWorld, seed: int, path: Path | str, *, duration_s: float = 2.0,
                             start_ns: int | None = None, episode: str = "",
                             jpeg_quality: int = JPEG_QUALITY) -> EpisodeSummary:
    """A context episode for the learned predictor: the scene reset from `seed` itself (not
    episode_seed(seed, index) as play does), so the arm starts exactly where
    PhysicsPredictor(task, seed).start_q is, and held there (every command = that pose, the
    gripper closed as the play operator closes it). A task config's pose hand starts at the
    same pose, so the model's world does not jump when the first leader command arrives."""
    began = time.perf_counter()
    path = Path(path)
    steps = max(1, int(round(duration_s / STEP_S)))
    start_ns = default_start_ns() if start_ns is None else int(start_ns)
    obs = world.reset(seed)
    hold = obs.q.copy()
    hold[7] = world.task.tool.gripper_closed_rad
    settings = sim_settings(world, obs, steps, jpeg_quality)
    metadata = episode_metadata(world, seed, episode or path.stem, start_ns, settings, context="hold_start_pose")
    written = record_steps(world, obs, lambda k: hold, path, metadata, steps, start_ns, jpeg_quality)
    return EpisodeSummary(path=path, task=world.task.name, seed=seed, steps=steps, success=world.success(),
                          contact_fraction=float(written.contact.mean()), motions=["hold"],
                          wall_s=time.perf_counter() - began)
