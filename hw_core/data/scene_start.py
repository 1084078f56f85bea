"""The scene at the start of a simulated episode (a context episode, `hapticworld sim context`):
what a person sees before the first move, and what they are told to do.

Its first /sim/object_state gives the objects' poses and the task's values (kettlebell's
`target_index`), its first /follower/cmd the pose the arm is held at. The feeling operators
read the poses, the success judge and the demonstration driver the target and its
instruction (the sim task's `instructions`), the driver the home pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class SceneStart:
    task: str
    poses: dict[str, np.ndarray]     # object name → (7,) x y z qw qx qy qz, world frame
    home: np.ndarray                 # (8,) the first commanded pose, rad
    values: dict[str, float]         # the task's values (e.g. target_index)
    target: int                      # which object is the target (0 for a task with one)
    instruction: str                 # what the operator is told: the task's instruction of the target


def read_scene_start(path: Path | str, task: str | None = None) -> SceneStart:
    """The start of a simulated episode of `task` (None: whichever task it is of); ValueError
    naming the file if it cannot be read, is not one, is another task's, or names no target
    where the task has several."""
    from hw_core.data.episode_reader import EpisodeReadError, read_episode
    from hw_core.sim.tasks import TASK_NAMES, make_task

    try:
        ep = read_episode(path)
        _, state = next(ep.messages("/sim/object_state"))
        _, command = next(ep.messages("/follower/cmd"))
    except EpisodeReadError as exc:
        raise ValueError(f"{path}: cannot be read ({exc})") from None
    except (KeyError, StopIteration):
        raise ValueError(f"{path}: not a simulated episode with /sim/object_state and /follower/cmd "
                         f"(make one with `hapticworld sim context --task {task or 'TASK'}`)") from None
    task = task or state.get("task")
    if state.get("task") != task or task not in TASK_NAMES:
        raise ValueError(f"{path}: a {state.get('task')!r} episode, not {task}")
    poses = np.asarray(state["poses"], float).reshape(len(state["names"]), 7)
    values = dict(zip(state.get("value_names", ()), state.get("values", ())))
    instructions = make_task(task).instructions
    if len(instructions) > 1 and "target_index" not in values:
        raise ValueError(f"{path}: its /sim/object_state names no target_index")
    target = int(values.get("target_index", 0))
    if not 0 <= target < len(instructions):
        raise ValueError(f"{path}: target_index {target}, but {task} has objects 0 … {len(instructions) - 1}")
    return SceneStart(task=task, poses=dict(zip(state["names"], poses)), home=np.asarray(command["q"], float),
                      values=values, target=target, instruction=instructions[target])


def rig_instruction(cfg) -> str:
    """What a rig's operator or policy is told: `[task] instruction`, else the instruction of
    the scene its world starts from (the learned model's context episode, or the hand's scene
    episode, when that is a simulated one), else "". ValueError naming both when the two
    disagree: a rig told to push the red kettlebell in a scene whose target is the green one."""
    told = cfg.task.instruction
    for path in (cfg.inference.learned.context_episode, cfg.leader.hand.scene_episode):
        if not path or not cfg.resolve(path).is_file():
            continue
        try:
            scene = read_scene_start(cfg.resolve(path))
        except ValueError:
            continue                                # not a simulated scene (a recorded play episode)
        if told and told != scene.instruction:
            raise ValueError(f"[task] instruction is {told!r}, but the scene of {path} asks "
                             f"{scene.instruction!r} (its target): set the one the scene asks, or leave it unset")
        return scene.instruction
    return told
