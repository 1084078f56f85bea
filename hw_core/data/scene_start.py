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


def seeded_instruction(task: str, seed: int) -> str:
    """The instruction of the simulated scene `task` reset from `seed` (the physics predictor's
    or the sim follower's world): a scene is built only where the task has several."""
    from hw_core.sim.tasks import make_task

    instructions = make_task(task).instructions
    if len(instructions) == 1:
        return instructions[0]
    from hw_core.sim.follower import SimWorld

    with SimWorld(task, render=False) as world:
        world.reset(seed)
        return world.task.instruction


def scene_instructions(cfg) -> list[tuple[str, str]]:
    """(where, instruction) of every simulated scene a rig's world starts from: the learned
    model's context episode and the hand's scene episode (when simulated ones), the physics
    predictor's seeded scene, the sim follower's."""
    found = []
    if cfg.inference.predictor == "learned":
        sources = [("[inference.learned] context_episode", cfg.inference.learned.context_episode)]
    else:
        sources = []
    sources.append(("[leader.hand] scene_episode", cfg.leader.hand.scene_episode))
    for where, path in sources:
        if not path or not cfg.resolve(path).is_file():
            continue
        try:
            found.append((f"{where} {path}", read_scene_start(cfg.resolve(path)).instruction))
        except ValueError:
            continue                                # not a simulated scene (a recorded play episode)
    if cfg.inference.predictor == "physics":
        physics = cfg.inference.physics
        found.append((f"the physics predictor's scene ([inference.physics] task {physics.task!r}, seed {physics.seed})",
                      seeded_instruction(physics.task, physics.seed)))
    if "sim_follower" in cfg.rig.processes:
        found.append((f"the sim follower's scene ([sim] task {cfg.sim.task!r}, seed {cfg.sim.seed})",
                      seeded_instruction(cfg.sim.task, cfg.sim.seed)))
    return found


def rig_instruction(cfg) -> str:
    """What a rig's operator or policy is told: `[task] instruction`, else the instruction of
    the scene its world starts from (scene_instructions), else "". ValueError naming both when
    they disagree: a rig told to push the red kettlebell in a scene whose target is the green
    one, or two scenes of one rig with different targets."""
    told = cfg.task.instruction
    scenes = scene_instructions(cfg)
    for where, asked in scenes:
        if told and told != asked:
            raise ValueError(f"[task] instruction is {told!r}, but {where} asks {asked!r} (its target): "
                             f"set the one the scene asks, or leave it unset")
        if asked != scenes[0][1]:
            raise ValueError(f"{scenes[0][0]} asks {scenes[0][1]!r} but {where} asks {asked!r}: "
                             f"start both from the same scene (the same task and seed, or an episode "
                             f"of that seed: `hapticworld sim context`)")
    return told or (scenes[0][1] if scenes else "")
