"""Replay a simulated episode's commands: in its own scene, without the task's objects, or
with them rearranged.

    hapticworld sim replay EPISODE.mcap... --out DIR [--without-objects | --rearranged]

The replay rebuilds the episode's world from its metadata (task, seed, the simulation settings
of "config" → "sim"), starts it from the same seed — so the arm starts in the same state, and
with the objects, they lie where they lay — and steps it with the episode's recorded commands
(`/follower/cmd` field `q`, one per 10 Hz world step, in order). It writes an episode in the
format of `generate_episode` (episodes.py), on the original's clock (the same `started_ns`
and step times), so `load_episode` puts it on exactly the original's grid: step k of the
replay is step k of the original.

- With the objects, the replay reproduces the original (the same physics from the same state
  and commands; the commands are stored as JSON, exactly): a check that it is faithful.
- `--without-objects` (free motion) replays the commands in the scene without the task's
  objects (the arm keeps its held tool, e.g. the wipe's eraser). Its torque is what the arm
  would need for the same commands touching nothing: measured minus free-motion torque is the
  **contact torque**, the part of the torque that only the scene explains.
- `--rearranged` replays the commands among the same objects moved after the seed's reset
  (`Task.rearrange`: the board or the box out of the way, the kettlebells swapped round, the
  microwave moved back past the fingers' reach). Play always meets the objects it aims at, so
  in play the same commands never meet another scene; these replays are that counterfactual,
  with frames that show where the objects are: training data for a model whose torque must
  come from what it sees (the probes of `hapticworld eval probe` ask exactly that).

The replay's metadata says what it is: `replay` ("free_motion", "rearranged" or "with_objects"),
`replay_of` (the original episode's name) and `replay_source` (its file). A replay keeps the
original's seed and commands, so replaying a replay is replaying its original, and says so
(`replay_of` and `replay_source` name the original). Only simulated episodes (metadata `source`
= "sim", with a `seed`) can be replayed: a real recording has no seed to rebuild its world
from, and a probe's episode (`eval probe`) has a scene its seed does not make.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw_core.data.episode_reader import EpisodeReadError, read_episode
from hw_core.sim.episodes import (
    COMMAND_TOPIC, JPEG_QUALITY, STATE_TOPIC, STEP_NS, RecordedSteps, episode_metadata, record_steps,
    sim_settings,
)
from hw_core.sim.follower import SimWorld
from hw_core.sim.tasks import TASK_NAMES
from hw_core.sim.tasks.base import REARRANGE_VERSION

FREE_MOTION = "free_motion"
WITH_OBJECTS = "with_objects"
REARRANGED = "rearranged"
MODES = (WITH_OBJECTS, FREE_MOTION, REARRANGED)


class ReplayError(RuntimeError):
    """An episode that cannot be replayed (not simulated, unreadable, no commands)."""


@dataclass
class RecordedEpisode:
    """What a replay needs from an episode file."""

    path: Path
    name: str
    task: str
    seed: int
    start_ns: int
    settings: dict              # the "sim" settings of its metadata
    commands: np.ndarray        # (n, 8) rad, one per world step
    torques: np.ndarray         # (n, 8) N·m, /follower/state tau at each step
    contact: np.ndarray         # (n,) bool, /sim/object_state contact at each step (False if absent)
    replay: str = ""            # what replay it is ("" for an original; one of MODES)
    original: str = ""          # the original episode's name (its own for an original)
    original_file: str = ""     # the original episode's file name


def check_replayable(path: Path | str, episode=None) -> dict:
    """The metadata of an episode that can be replayed (a simulated one, not a probe's, with
    messages on the topics a replay reads); ReplayError naming the file and why otherwise.
    Reads only the file's summary (`episode`: the file read already)."""
    path = Path(path)
    if episode is None:
        try:
            episode = read_episode(path)
        except EpisodeReadError as exc:
            raise ReplayError(str(exc)) from None
    meta = episode.metadata
    if meta.get("probe"):
        raise ReplayError(f"{path}: a probe episode ({meta['probe']}, variant {meta.get('probe_variant')}); its "
                          f"scene is arranged by the probe, not made by its seed (`hapticworld eval probe` "
                          f"makes its own)")
    if meta.get("source") != "sim" or not meta.get("seed") or not meta.get("task"):
        raise ReplayError(f"{path}: not a simulated episode (its metadata has source "
                          f"{meta.get('source')!r}, task {meta.get('task')!r}, seed {meta.get('seed')!r}); "
                          f"only `hapticworld sim play` episodes can be replayed")
    topics = episode.topics()
    missing = [t for t in (COMMAND_TOPIC, STATE_TOPIC) if t not in topics or not topics[t].count]
    if missing:
        raise ReplayError(f"{path}: no {missing[0]} messages to replay")
    return meta


def read_recorded(path: Path | str) -> RecordedEpisode:
    """The metadata, commands and torques of a simulated episode; ReplayError naming the file
    and what is missing otherwise."""
    path = Path(path)
    try:
        episode = read_episode(path)
        meta = check_replayable(path, episode)
        topics = episode.topics()
        commands = np.array([body["q"] for _, body in episode.messages(COMMAND_TOPIC)], dtype=float)
        torques = np.array([body["tau"] for _, body in episode.messages(STATE_TOPIC)], dtype=float)
        contact = (np.array([bool(body["contact"]) for _, body in episode.messages("/sim/object_state")])
                   if "/sim/object_state" in topics else np.zeros(len(commands), bool))
    except EpisodeReadError as exc:
        raise ReplayError(str(exc)) from None
    if not len(commands):
        raise ReplayError(f"{path}: {COMMAND_TOPIC} holds no commands")
    if meta["task"] not in TASK_NAMES:
        raise ReplayError(f"{path}: task {meta['task']!r} has no simulated scene (scenes: {', '.join(TASK_NAMES)})")
    try:
        settings = json.loads(meta.get("config") or "{}").get("sim", {})
    except json.JSONDecodeError:
        settings = {}
    return RecordedEpisode(path=path, name=meta.get("episode") or path.stem, task=meta["task"],
                           seed=int(meta["seed"]), start_ns=int(meta.get("started_ns") or episode.start_ns),
                           settings=settings, commands=commands, torques=torques, contact=contact,
                           replay=str(meta.get("replay") or ""),
                           original=str(meta.get("replay_of") or meta.get("episode") or path.stem),
                           original_file=str(meta.get("replay_source") or path.name))


def world_for(recorded: RecordedEpisode, mode: str, rearrange_version: int = REARRANGE_VERSION) -> SimWorld:
    """A SimWorld with the episode's task and simulation settings, for a replay of `mode`
    (`rearrange_version`: which rearranged scenes, for REARRANGED)."""
    if mode not in MODES:
        raise ReplayError(f"replay mode {mode!r}: one of {', '.join(MODES)}")
    s = recorded.settings
    return SimWorld(recorded.task, image_sizes=tuple(s.get("image_sizes", (128, 64))),
                    gravity_feedforward=bool(s.get("gravity_feedforward", True)),
                    command_interp=str(s.get("command_interp", "ramp")), without_objects=mode == FREE_MOTION,
                    rearranged=mode == REARRANGED, rearrange_version=rearrange_version)


def world_mode(world: SimWorld) -> str:
    """The replay mode a SimWorld's scene is."""
    return FREE_MOTION if world.without_objects else REARRANGED if world.rearranged else WITH_OBJECTS


@dataclass
class ReplaySummary:
    path: Path                  # the replay written
    source: Path                # the episode replayed
    mode: str                   # one of MODES
    steps: int
    torque_difference_rms_nm: float    # replay − original, over every step and joint
    torque_difference_max_nm: float
    wall_s: float


def commands_succeed(world: SimWorld, seed: int, commands) -> bool:
    """Whether these 10 Hz commands reach the task's success() at any step, in `world` reset
    from `seed` (no frames rendered, nothing written): the ground truth of what commands made
    elsewhere — inside the world model — would have done in physics."""
    world.reset(seed)
    succeeded = world.success()
    for q in commands:
        world.step(np.asarray(q, np.float64), render=False)
        succeeded = succeeded or world.success()
    return bool(succeeded)


def replay_commands(world: SimWorld, seed: int, commands: np.ndarray, path: Path, metadata_extra: dict,
                    *, start_ns: int, jpeg_quality: int = JPEG_QUALITY, episode: str = "") -> RecordedSteps:
    """Reset `world` from `seed`, step it with `commands` (n, 8) and write the episode to
    `path`; what was written (commands, measured torques, contact flags per step)."""
    obs = world.reset(seed)
    steps = len(commands)
    metadata = episode_metadata(world, seed, episode or path.stem, start_ns,
                                sim_settings(world, obs, steps, jpeg_quality), **metadata_extra)
    return record_steps(world, obs, lambda k: commands[k], path, metadata, steps, start_ns, jpeg_quality)


def replay_episode(episode: Path | str | RecordedEpisode, out_path: Path | str, mode: str = FREE_MOTION, *,
                   world: SimWorld | None = None, rearrange_version: int | None = None) -> ReplaySummary:
    """Replay one episode (a file, or one read_recorded has read already) in the scene of `mode`
    (one of MODES; rearranged as `rearrange_version`: by default the given world's, or
    REARRANGE_VERSION) into `out_path` (a new file). `world`: a SimWorld of the episode's task
    and mode to reuse (one is built otherwise)."""
    if mode not in MODES:
        raise ReplayError(f"replay mode {mode!r}: one of {', '.join(MODES)}")
    began = time.perf_counter()
    recorded = episode if isinstance(episode, RecordedEpisode) else read_recorded(episode)
    out_path = Path(out_path)
    if out_path.exists():
        raise ReplayError(f"{out_path} exists (episodes are never overwritten; choose another --out)")
    own = world is None
    if rearrange_version is None:
        rearrange_version = world.rearrange_version if world is not None else REARRANGE_VERSION
    world = world or world_for(recorded, mode, rearrange_version)
    if world.task.name != recorded.task or world_mode(world) != mode:
        raise ReplayError(f"the world given is a {world.task.name} scene ({world_mode(world)}), the replay a "
                          f"{recorded.task} one ({mode})")
    if mode == REARRANGED and world.rearrange_version != rearrange_version:
        raise ReplayError(f"the world given is rearranged as version {world.rearrange_version}, the replay asks "
                          f"for version {rearrange_version}")
    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        written = replay_commands(
            world, recorded.seed, recorded.commands, out_path,
            {"replay": mode, "replay_of": recorded.original, "replay_source": recorded.original_file},
            start_ns=recorded.start_ns, jpeg_quality=int(recorded.settings.get("jpeg_quality", JPEG_QUALITY)),
            episode=f"{recorded.original}_{mode}")
    finally:
        if own:
            world.close()
    torques = written.torques
    n = min(len(torques), len(recorded.torques))
    diff = torques[:n] - recorded.torques[:n]
    return ReplaySummary(path=out_path, source=recorded.path, mode=mode, steps=len(torques),
                         torque_difference_rms_nm=float(np.sqrt(np.mean(diff ** 2))) if n else 0.0,
                         torque_difference_max_nm=float(np.abs(diff).max()) if n else 0.0,
                         wall_s=time.perf_counter() - began)


__all__ = ["FREE_MOTION", "MODES", "REARRANGED", "WITH_OBJECTS", "RecordedEpisode", "ReplayError", "ReplaySummary", "read_recorded",
           "replay_commands", "replay_episode", "world_for", "world_mode", "STEP_NS"]
