"""`hapticworld eval policy`: trials of a policy in a world, judged by the task's success.

The physics world (hw_core/sim SimWorld, no processes): for trial i the scene is reset from
`trial_seed(seed, i)` — the task's objects and the arm's start pose are randomised from it
(SimWorld.reset), so the same --seed gives the same starts, here and in any other world that
starts from the same seeds. Each 100 ms step the policy gets what the world shows: the head
camera's rendered frame (BGR, at the policy's size), the commanded configuration in force
(the arm's pose the world stepped toward, as in training, hw_core/policy/data.py) and the
measured motor torques; its command steps the world. A trial succeeds at the first step
where the task's `success()` holds (it then ends); it fails at the cap, 200 steps (20 s).

The learned world (learned_world.py): the task's world model (its shipped model, or
`model`) stepped in-process from the same seeded starts, the policy seeing the predicted frame,
the command the step was made for and τ̂; success is the success judge's verdict on the
predicted frame (judge.py: the task's shipped judge, or `judge`). A missing model or judge is
an error that names the command that makes one.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hw_core.policy.judge_data import camera_view

WORLDS = ("physics", "learned")
MAX_STEPS = 200                      # 20 s at 10 Hz


class PolicyEvalError(RuntimeError):
    pass


def trial_seed(seed: int, trial: int) -> int:
    """The scene seed of trial `trial` (0-based) under `--seed seed`: the same for any number of
    trials (trial i's start does not depend on --trials) and in every world."""
    return int(np.random.SeedSequence([int(seed), int(trial), 16]).generate_state(1)[0] & 0x7FFFFFFF)


@dataclass
class TrialResult:
    trial: int
    seed: int
    task: str
    world: str
    success: bool
    steps: int                       # world steps run (≤ max_steps)
    success_step: int | None         # the first step whose success() held
    sim_s: float                     # simulated time of the rollout
    wall_s: float
    policy: str
    # Inside the model: the commands the policy sent there, replayed in the trial's physics
    # scene, judged by the task's success() — what those commands would have done in physics,
    # free of the judge's error (None for a physics trial).
    replay_success: bool | None = None
    max_steps: int | None = None     # the rollout's cap
    # Inside the model: whether the rollout ran on to the cap past the judge's first success
    # (--full-rollouts); replay_success is then about the whole rollout, not its start.
    full_rollout: bool | None = None
    instruction: str = ""            # what the policy was told (a policy trained on instructions)
    # Inside the model: the judge's p(success) of every frame from the start (the verdict's
    # inputs, so that another threshold or hold can be read off the trial afterwards).
    judge_p: list | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def run_trial(world, runner, seed: int, trial: int = 0, max_steps: int = MAX_STEPS) -> TrialResult:
    """One rollout of `runner` (a PolicyRunner) in `world` (a SimWorld) from `seed`."""
    size = runner.cfg.image_size
    started = time.monotonic()
    obs = world.reset(seed)
    runner.reset()
    runner.instruct(world.task.instruction)
    success_step = 0 if world.success() else None
    steps = 0
    while success_step is None and steps < max_steps:
        # Through the camera's JPEG, as the frames of the policy's demonstrations came.
        frame = camera_view(obs.frames[size], size)
        command = runner.step(frame, world.q_cmd.copy(), obs.tau)
        obs = world.step(command)
        steps += 1
        if world.success():
            success_step = steps
    return TrialResult(trial=trial, seed=seed, task=world.task.name, world="physics",
                       success=success_step is not None, steps=steps, success_step=success_step,
                       sim_s=steps * 0.1, wall_s=time.monotonic() - started, policy=runner.name,
                       max_steps=max_steps, instruction=runner.instruction)


def evaluate_policy(checkpoint, task: str, world: str = "physics", trials: int = 20, seed: int = 0,
                    max_steps: int = MAX_STEPS, device: str = "cpu",
                    max_step_rad: float | None = 0.3, threads: int = 1,
                    model=None, judge=None, full_rollouts: bool = False) -> Iterator[TrialResult]:
    """The trials, one at a time as each ends. `threads`: torch's for the policy's step (one by
    default: at batch 1 a second thread gains little and, on a loaded machine, costs ~20×).
    `model`, `judge` (learned world only): the world model and the success judge, by default
    the task's shipped ones; `full_rollouts`: run every trial inside the model to the cap (the
    judge's first success is still the verdict) so that its replay in physics covers it all."""
    if world not in WORLDS:
        raise PolicyEvalError(f"unknown world {world!r} (physics or learned)")
    if trials < 1 or not 1 <= max_steps <= MAX_STEPS:
        raise PolicyEvalError(f"--trials must be ≥ 1 and the rollout at most {MAX_STEPS} steps (20 s)")
    from hw_core.policy.runner import PolicyRunner
    from hw_core.sim.tasks import TASK_NAMES

    if task not in TASK_NAMES:
        raise PolicyEvalError(f"unknown task {task!r} (known: {', '.join(TASK_NAMES)})")
    if world == "learned":
        model, judge = learned_world_files(task, model, judge)
    import torch

    if threads >= 1:
        torch.set_num_threads(threads)
    runner = PolicyRunner(checkpoint, device=device, max_step_rad=max_step_rad)
    from hw_core.sim.tasks import make_task

    told = runner.cfg.instructions
    unknown = [i for i in make_task(task).instructions if told and i not in told]
    if unknown:
        raise PolicyEvalError(f"{checkpoint} was trained only on {', '.join(map(repr, told))}; {task}'s trials "
                              f"also tell {', '.join(map(repr, unknown))} (a policy of another task, or trained "
                              f"on demonstrations that never asked for those?)")
    if world == "learned":
        from hw_core.policy.learned_world import LearnedWorld, run_learned_trial

        with LearnedWorld(task, model, judge, device=device) as inside:
            if not (inside.predicts_torque or runner.cfg.image_only):
                raise PolicyEvalError(f"{model} is a vision-only world model (it predicts no torque) and "
                                      f"{checkpoint} reads torques: evaluate an image-only policy inside it, "
                                      f"or this one inside a model with a torque head")
            runner.lower, runner.upper = inside.lower, inside.upper
            for i in range(trials):
                yield run_learned_trial(inside, runner, trial_seed(seed, i), trial=i, max_steps=max_steps,
                                        full=full_rollouts)
        return
    from hw_core.sim.follower import SimWorld

    with SimWorld(task, image_sizes=(runner.cfg.image_size,)) as sim:
        runner.lower, runner.upper = sim.lower, sim.upper          # the arm's joint limits
        for i in range(trials):
            yield run_trial(sim, runner, trial_seed(seed, i), trial=i, max_steps=max_steps)


def learned_world_files(task: str, model=None, judge=None) -> tuple[Path, Path]:
    """The world model and the judge of the learned world: those named, else the task's
    shipped ones; PolicyEvalError naming what makes a missing one."""
    from hw_core.model.shipped import NoShippedModel, shipped_model_for
    from hw_core.policy.judge import missing_judge_message, shipped_judge_path

    if model is None:
        try:
            model = shipped_model_for({task}).path
        except NoShippedModel as exc:
            raise PolicyEvalError(f"--world learned needs the task's world model: {exc}") from None
    model = Path(model)
    if not model.is_file():
        raise PolicyEvalError(f"world model {model} does not exist (train one: hapticworld train "
                              f"autoencoder|dynamics, docs/world_model.md)")
    judge = shipped_judge_path(task, model) if judge is None else Path(judge)
    if not judge.is_file():
        raise PolicyEvalError(missing_judge_message(task, judge))
    return model, judge
