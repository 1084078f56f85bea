"""Physics predictor: the simulated world in place of the learned model.

Each `step(action_q)` runs the task's MuJoCo scene 100 ms toward the newest commanded joint
positions (the follower tracks them with OpenArm's gains, hw_core/sim/follower.py) and returns
the head camera's frame (JPEG) and the follower's measured motor torques: the same outputs as
one forward pass of the world model, so the whole phase-2 loop runs before a model exists, and
later serves as the reference a learned model is compared against.

`reset()` starts the episode again from the predictor's seed (the same scene every time).
The scene renders through an OpenGL context: construct, reset and step from one thread.
"""

from __future__ import annotations

import cv2
import numpy as np

from hw_core.camera import encode_jpeg
from hw_core.predictors.base import Predictor, PredictorError, StepOutput


class PhysicsPredictor(Predictor):
    name = "physics"

    def __init__(self, task: str = "wipe", seed: int = 0, image_size: int = 128, jpeg_quality: int = 85,
                 gravity_feedforward: bool = True):
        from hw_core.sim.follower import SimWorld
        from hw_core.sim.tasks import TASK_NAMES

        if task not in TASK_NAMES:
            raise PredictorError(f"physics predictor: unknown task {task!r} (known: {', '.join(TASK_NAMES)})")
        if not 8 <= int(image_size) <= 256:
            raise PredictorError(f"physics predictor: image_size {image_size} outside [8, 256]")
        self.task = task
        self.seed = int(seed)
        self.image_size = int(image_size)
        self.jpeg_quality = int(jpeg_quality)
        self.model_id = f"physics:{task}:seed{self.seed}"
        self.world = SimWorld(task, image_sizes=(self.image_size,), gravity_feedforward=gravity_feedforward)
        self.reset()

    def reset(self) -> None:
        self.last = self.world.reset(self.seed)  # the newest StepResult (frames, tau, q, dq, objects)
        self.start_q = self.last.q.copy()        # (8,) rad: where the arm starts (a leader should too)

    def step(self, action_q: np.ndarray) -> StepOutput:
        self.last = self.world.step(np.asarray(action_q, dtype=float))
        frame = cv2.cvtColor(self.last.frames[self.image_size], cv2.COLOR_RGB2BGR)
        return StepOutput(frame=encode_jpeg(frame, self.image_size, self.image_size, self.jpeg_quality),
                          frame_format="jpeg", width=self.image_size, height=self.image_size,
                          tau=self.last.tau.copy())

    def success(self) -> bool:
        return self.world.success()

    def close(self) -> None:
        self.world.close()
