"""The learned world of `hapticworld eval policy --world learned`: the task's world model
stepped in-process at 10 Hz, its success judged from the predicted frames.

A trial starts where the physics trial of the same seed starts: a SimWorld is reset from the
trial's seed (the task's objects and the arm's start pose) and the arm is held at its start
pose for the model's W-1 context steps, whose head-camera frames (as the model sees physics:
judge_data.camera_view) and commands become the model's window — what `hapticworld sim
context` writes for a task config's learned predictor, made here for every trial's seed.
Then, as inference does until a first command arrives, the model steps once with that pose:
its frame and torque are the policy's first observation. Each step after that the policy
gets what a policy process gets from `world/prediction` (docs/policies.md): the predicted
frame, `Prediction.action` (the command the step was made for) as q, and τ̂ (zeros for a
vision-only model); its command steps the model. Success is the judge's verdict on the
predicted frame (judge.py; a judge that compares with the start reads each predicted frame
beside the window's first, physics, frame, and is told the trial's target); the trial ends at the first success (or, with `full`, runs on to
the cap), or fails at the cap. Then the commands the policy sent are replayed in the trial's
physics scene (`replay_success`: what they would have done there, free of the judge's error).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from hw_core.policy.judge import JudgeScene, first_held, load_judge
from hw_core.policy.judge_data import RENDER_SIZE, camera_view


class Observation(NamedTuple):
    frame: np.ndarray      # (S, S, 3) uint8 BGR, the predicted frame
    q: np.ndarray          # (8,) rad, the command the step was made for
    tau: np.ndarray        # (8,) N·m, the predicted torque


class LearnedWorld:
    def __init__(self, task: str, model_path: Path | str, judge_path: Path | str, device: str = "cpu"):
        from hw_core.model.rollout import WorldModelRunner
        from hw_core.model.world_model import load_world_model
        from hw_core.sim.follower import SimWorld

        model = load_world_model(model_path).to(device)
        self.runner = WorldModelRunner(model)
        self.predicts_torque = model.has_torque_head    # a vision-only model's observations carry zeros
        self.size = model.cfg.image_size
        self.judge, _ = load_judge(judge_path, device)
        if self.judge.cfg.task != task:
            raise ValueError(f"{judge_path} judges {self.judge.cfg.task!r}, not {task!r}")
        self.sim = SimWorld(task, image_sizes=(RENDER_SIZE,))     # the seeded starts and the context
        self.task = self.sim.task
        self.lower, self.upper = self.sim.lower, self.sim.upper
        self.model_id = f"{Path(model_path).parent.name}/{Path(model_path).name}@{model.step}"
        self.obs: Observation | None = None
        self.judge_scene = JudgeScene()
        self.probabilities: list[float] = []         # the judge's p(success) of this trial's frames so far

    def reset(self, seed: int) -> Observation:
        sim_obs = self.sim.reset(seed)
        hold = sim_obs.q.copy()
        hold[7] = self.task.tool.gripper_closed_rad            # as `sim context` holds it
        context = self.runner.context_frames
        frames = []
        for _ in range(context):                                 # (W-1, S, S, 3)
            frames.append(camera_view(sim_obs.frames[RENDER_SIZE], self.size))
            sim_obs = self.sim.step(hold)
        self.runner.set_context(np.stack(frames), np.tile(hold.astype(np.float32), (context, 1)))
        self.judge_scene = JudgeScene(reference=frames[0], target=self.task.target_object)
        self.probabilities = []
        return self.step(hold)

    def step(self, command) -> Observation:
        command = np.asarray(command, np.float64)
        if command.shape != (8,) or not np.all(np.isfinite(command)):
            command = self.obs.q                                  # as the predictor: keep the last good one
        frame, tau = self.runner.step_frame(command)
        self.obs = Observation(frame, command.copy(), np.zeros(8) if tau is None else np.asarray(tau, np.float64))
        return self.obs

    def replay_in_physics(self, seed: int, commands) -> bool:
        """Whether these 10 Hz commands reach the task's success() in the seed's physics scene."""
        from hw_core.sim.replay import commands_succeed

        return commands_succeed(self.sim, seed, commands)

    def success_probability(self) -> float:
        return self.judge.probability(self.obs.frame, self.judge_scene)

    def success(self) -> bool:
        """Whether the newest frame completes a run of `hold_frames` frames judged done
        (judge.first_held's rule over the newest frames); called once per frame."""
        self.probabilities.append(self.success_probability())
        hold = self.judge.cfg.hold_frames
        return len(self.probabilities) >= hold and first_held(self.probabilities[-hold:],
                                                              self.judge.cfg.threshold, hold) is not None

    def close(self) -> None:
        self.sim.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run_learned_trial(world: LearnedWorld, runner, seed: int, trial: int = 0, max_steps: int = 200,
                      full: bool = False):
    """One rollout of `runner` (a PolicyRunner) inside `world` from `seed` → TrialResult."""
    from hw_core.policy.evaluate import TrialResult

    started = time.monotonic()
    obs = world.reset(seed)
    runner.reset()
    runner.instruct(world.task.instruction)
    success_step = 0 if world.success() else None
    steps, commands = 0, []
    with torch.inference_mode():
        while (full or success_step is None) and steps < max_steps:
            commands.append(runner.step(obs.frame, obs.q, obs.tau))
            obs = world.step(commands[-1])
            steps += 1
            if world.success() and success_step is None:       # judged every frame: judge_p keeps them all
                success_step = steps
    replayed = world.replay_in_physics(seed, commands)
    return TrialResult(trial=trial, seed=seed, task=world.task.name, world="learned",
                       success=success_step is not None, steps=steps, success_step=success_step,
                       sim_s=steps * 0.1, wall_s=time.monotonic() - started, policy=runner.name,
                       replay_success=replayed, max_steps=max_steps, full_rollout=full,
                       instruction=runner.instruction,
                       judge_p=[round(float(p), 5) for p in world.probabilities])
