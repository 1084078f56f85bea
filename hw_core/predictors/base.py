"""The predictor interface of the inference process.

One `step(action)` is one world step: the newest commanded joint positions a_{k-1} in, the
next frame and the 8 joint torques out, from one call (for the learned model: one forward
pass). The interface only: it imports none of its implementations (the factory that picks
one is the package's `make_predictor`, hw_core/predictors/__init__.py).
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
    tau: np.ndarray | None  # (8,) N·m, joint order joint1..7, gripper; None: no torque predicted (vision-only)
    # The commanded positions the prediction is for, when the predictor does not use the live
    # command (replay: the recorded command, so that haptics subtracts the right gravity).
    action: np.ndarray | None = None


class Predictor(ABC):
    name: str = "predictor"
    model_id: str = ""
    predicts_torque: bool = True    # False: its StepOutput.tau is None (a vision-only world model)

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial context (an episode start)."""

    @abstractmethod
    def step(self, action_q: np.ndarray) -> StepOutput:
        """One world step from the newest commanded joint positions (8,)."""
