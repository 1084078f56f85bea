"""The predictor interface of the inference process.

One `step(action)` is one world step: the newest commanded joint positions a_{k-1} in, the
next frame and the 8 joint torques out, from one call (for the learned model: one forward
pass). Backends: `replay` (a recorded episode), `virtual_wall` (the haptic test world), and
`physics` / `learned` as they land.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


class PredictorError(RuntimeError):
    pass


@dataclass(frozen=True)
class StepOutput:
    frame: bytes          # encoded image
    frame_format: str     # "jpeg" or "png"
    width: int
    height: int
    tau: np.ndarray       # (8,) N·m, joint order joint1..7, gripper
    # The commanded positions the prediction is for, when the predictor does not use the live
    # command (replay: the recorded command, so that haptics subtracts the right gravity).
    action: np.ndarray | None = None


class Predictor(ABC):
    name: str = "predictor"
    model_id: str = ""

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial context (an episode start)."""

    @abstractmethod
    def step(self, action_q: np.ndarray) -> StepOutput:
        """One world step from the newest commanded joint positions (8,)."""


def make_predictor(cfg) -> Predictor:
    """The backend a task config names ([inference] predictor)."""
    name = cfg.inference.predictor
    if name == "replay":
        from hw_core.predictors.replay import ReplayPredictor

        r = cfg.inference.replay
        return ReplayPredictor(cfg.resolve(r.episode), r.camera_topic, r.torque_topic,
                               rate_hz=cfg.rig.rate_hz, loop=r.loop)
    if name == "virtual_wall":
        from hw_core.predictors.virtual_wall import VirtualWallPredictor

        w = cfg.inference.virtual_wall
        return VirtualWallPredictor(w.joint, w.position_rad, w.stiffness_nm_per_rad, w.side,
                                    mount=cfg.robot.mount)
    if name == "physics":
        from hw_core.predictors.physics import PhysicsPredictor

        p = cfg.inference.physics
        return PhysicsPredictor(p.task, p.seed, image_size=p.image_size,
                                jpeg_quality=cfg.camera.jpeg_quality)
    if name == "learned":
        from hw_core.predictors.learned import LearnedPredictor

        lc = cfg.inference.learned
        return LearnedPredictor(cfg.resolve(lc.model),
                                cfg.resolve(lc.context_episode) if lc.context_episode else None,
                                threads=lc.threads or None)
    raise PredictorError(f"unknown predictor {name!r} (set [inference] predictor)")
