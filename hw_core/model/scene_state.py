"""The simulator's recorded state on the dataset's grid: what a perfect view of the world holds.

A simulated play episode records, once per step, every object's pose, the task's values (marks
left, tilt, door angle, whether the handle is held, …), whether the robot touched an object
(`/sim/object_state`), and the follower's measured joint positions and velocities
(`/follower/state`). `hapticworld baseline --scene-state F` reads them at the F steps before
each step beside the commands: everything a world model's frames could ever show it, and more
(forces and speeds no camera sees), exact and never drifting. Its torque error is what a 10 Hz
predictor of that size, trained that way, reaches on this data when it knows the scene exactly:
a reference for which part of a target a world model could close by reading the scene better.
Only the measured torques are left out: they are what is predicted.

Each state is a row of fixed columns (`SceneLayout`), the union over the training episodes of
every task's object poses (7 numbers: x, y, z, qw, qx, qy, qz) and values, then the contact
flag and the follower's q and dq; a column another task's object fills is 0. `parts` keeps
one of the two halves: "objects" (poses, values, contact: the scene without the arm) or "arm"
(the follower's q and dq: the arm's own motion, which the frames show too).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hw_core.data.episode_reader import EpisodeReadError, read_episode
from hw_core.model.dataset import PlayDataset, grid_indices
from hw_core.model.evaluate import EvaluationError

OBJECT_TOPIC = "/sim/object_state"   # hw_core.sim.episodes.OBJECT_TOPIC, read without importing MuJoCo
N_JOINTS = 8
SCENE_PARTS = ("objects", "arm")


@dataclass(frozen=True)
class SceneLayout:
    """The columns of a scene-state row: object poses and task values, each named task/kind/name."""
    poses: tuple[str, ...]    # "task/object", 7 columns each
    values: tuple[str, ...]   # "task/value", 1 column each
    parts: tuple[str, ...] = SCENE_PARTS

    def __post_init__(self):
        check_parts(self.parts)

    @property
    def object_width(self) -> int:   # poses, values and the contact flag
        return (7 * len(self.poses) + len(self.values) + 1) if "objects" in self.parts else 0

    @property
    def width(self) -> int:
        return self.object_width + (2 * N_JOINTS if "arm" in self.parts else 0)

    def as_dict(self) -> dict:
        return {"poses": list(self.poses), "values": list(self.values), "parts": list(self.parts)}

    @classmethod
    def from_dict(cls, d: dict) -> SceneLayout:
        return cls(tuple(d["poses"]), tuple(d["values"]), tuple(d.get("parts", SCENE_PARTS)))


def check_parts(parts: tuple[str, ...]) -> tuple[str, ...]:
    if not parts or set(parts) - set(SCENE_PARTS):
        raise EvaluationError(f"--scene-parts {','.join(parts) or '(none)'}: choose from "
                              f"{', '.join(SCENE_PARTS)}, or both (the default: objects,arm)")
    return tuple(parts)


def read_states(data_dir: Path | str, dataset: PlayDataset,
                parts: tuple[str, ...] = SCENE_PARTS) -> list[list[tuple[dict | None, dict]]]:
    """Per episode of `dataset` (read from `data_dir`), per grid row: the newest
    (/sim/object_state, /follower/state) bodies at or before the row's time, as the dataset
    holds its streams. Without the "objects" part the object state is not read (None): the arm
    alone needs no simulator."""
    data_dir, cfg = Path(data_dir), dataset.data_cfg
    period_ns = int(round(1e9 / cfg.rate_hz))
    out = []
    for name, length in zip(dataset.names, dataset.lengths):
        if not length:   # an episode whose streams never overlap has no rows
            out.append([])
            continue
        path = data_dir / name
        try:
            episode = read_episode(path)
            topics = episode.topics()
            if "objects" in parts and OBJECT_TOPIC not in topics:
                raise EvaluationError(f"{path}: no {OBJECT_TOPIC}: --scene-state reads the simulator's recorded "
                                      f"scene, which only simulated episodes (hapticworld sim play) carry "
                                      f"(--scene-parts arm reads the follower's state alone)")
            action_topic = cfg.action_topic if cfg.action_topic in topics else cfg.action_fallback_topic
            # The dataset's grid starts where all three of its streams have begun (dataset.load_episode).
            start = max(next(iter(episode.messages(topic)))[0]
                        for topic in (cfg.image_topic, action_topic, cfg.torque_topic))
            objects = list(episode.messages(OBJECT_TOPIC)) if "objects" in parts else []
            follower = list(episode.messages(cfg.torque_topic))
        except EpisodeReadError as exc:
            raise EvaluationError(str(exc)) from None
        grid = start + period_ns * np.arange(length, dtype=np.int64)
        follower_rows = grid_indices(np.array([t for t, _ in follower], np.int64), grid)
        if "objects" in parts:
            object_rows = grid_indices(np.array([t for t, _ in objects], np.int64), grid)
            if (object_rows < 0).any():
                raise EvaluationError(f"{path}: {OBJECT_TOPIC} starts after the episode's first step")
            out.append([(objects[i][1], follower[j][1]) for i, j in zip(object_rows, follower_rows)])
        else:
            out.append([(None, follower[j][1]) for j in follower_rows])
    return out


def layout_of(states: list[list[tuple[dict, dict]]], parts: tuple[str, ...] = SCENE_PARTS) -> SceneLayout:
    """The columns every task of these episodes fills (sorted, so the same set gives the same layout)."""
    parts = check_parts(parts)
    poses, values = set(), set()
    for episode in states if "objects" in parts else []:
        for body, _ in episode[:1]:
            poses |= {f"{body['task']}/{n}" for n in body["names"]}
            values |= {f"{body['task']}/{n}" for n in body["value_names"]}
    return SceneLayout(tuple(sorted(poses)), tuple(sorted(values)), tuple(parts))


def state_matrix(states: list[list[tuple[dict, dict]]], layout: SceneLayout) -> np.ndarray:
    """Every row's scene state (N, layout.width) float32, episodes concatenated as the dataset's
    rows. An object or value the layout lacks (a task it was not made on) is an error."""
    pose_col = {name: 7 * i for i, name in enumerate(layout.poses)}
    value_col = {name: 7 * len(layout.poses) + i for i, name in enumerate(layout.values)}
    contact_col = 7 * len(layout.poses) + len(layout.values)
    full = np.zeros((sum(len(e) for e in states), contact_col + 1 + 2 * N_JOINTS), np.float32)
    objects = "objects" in layout.parts
    rows = (pair for episode in states for pair in episode)
    for row, (body, follower) in enumerate(rows):
        full[row, contact_col + 1:contact_col + 1 + N_JOINTS] = follower["q"]
        full[row, contact_col + 1 + N_JOINTS:] = follower["dq"]
        if not objects:
            continue
        task = body["task"]
        poses = np.asarray(body["poses"], np.float32).reshape(-1, 7)
        for name, pose in zip(body["names"], poses):
            key = f"{task}/{name}"
            if key not in pose_col:
                raise EvaluationError(f"{task}'s object {name!r} is not one this baseline was trained on "
                                      f"(its scene columns: {', '.join(layout.poses)})")
            full[row, pose_col[key]:pose_col[key] + 7] = pose
        for name, value in zip(body["value_names"], body["values"]):
            key = f"{task}/{name}"
            if key not in value_col:
                raise EvaluationError(f"{task}'s value {name!r} is not one this baseline was trained on")
            full[row, value_col[key]] = value
        full[row, contact_col] = float(body["contact"])
    keep = ([slice(0, contact_col + 1)] if objects else []) + \
           ([slice(contact_col + 1, None)] if "arm" in layout.parts else [])
    return np.concatenate([full[:, k] for k in keep], axis=1)


def state_stack(states: torch.Tensor, rows: torch.Tensor, episode_starts: torch.Tensor, steps: int) -> torch.Tensor:
    """The `steps` states before each row, newest first, never before its episode's first (held
    there, as frame_stack holds frames): states (N, D) → (len(rows), steps·D)."""
    return torch.cat([states[torch.maximum(rows - k, episode_starts)] for k in range(1, steps + 1)], dim=1)


__all__ = ["SCENE_PARTS", "SceneLayout", "check_parts", "read_states", "layout_of", "state_matrix", "state_stack"]
