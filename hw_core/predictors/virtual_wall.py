"""Virtual wall: the classic haptic test world, as a predictor.

One joint meets a spring wall at `position_rad`. The predicted follower torque is what a
position-controlled follower would apply there: gravity, plus the effort of pushing into
the wall, k·(q_cmd − q_wall) past it. After the haptic law (τ̂ − g, negated) the operator
feels a spring pushing back out of the wall — the standard check that rendering, signs,
filtering and clamps work end to end, and a way to tune them. The frame shows the joints
as bars with the wall marked.
"""

from __future__ import annotations

import cv2
import numpy as np

from hw_core.camera import encode_jpeg
from hw_core.predictors.base import Predictor, StepOutput
from hw_core.robot.model import RobotModel
from hw_core.robot.plant import joint_index


class VirtualWallPredictor(Predictor):
    name = "virtual_wall"

    def __init__(self, joint: str, position_rad: float, stiffness_nm_per_rad: float,
                 side: str = "above", mount: str = "body", size: int = 128):
        self.model = RobotModel.load(mount)
        self.joint = joint_index(joint)
        self.position = float(position_rad)
        self.stiffness = float(stiffness_nm_per_rad)
        self.sign = 1.0 if side == "above" else -1.0
        self.size = size
        self.model_id = f"virtual_wall:{joint}@{position_rad:.3f}rad,k={stiffness_nm_per_rad:g}"

    def reset(self) -> None:
        pass

    def penetration(self, q: np.ndarray) -> float:
        return max(0.0, self.sign * (float(q[self.joint]) - self.position))

    def step(self, action_q: np.ndarray) -> StepOutput:
        q = np.asarray(action_q, dtype=float)
        tau = self.model.gravity(q)
        tau[self.joint] += self.sign * self.stiffness * self.penetration(q)
        return StepOutput(frame=self.render(q), frame_format="jpeg", width=self.size,
                          height=self.size, tau=tau)

    def render(self, q: np.ndarray) -> bytes:
        n, s = 8, self.size
        img = np.full((s, s, 3), 40, np.uint8)
        lim = self.model.limits
        span = np.maximum(lim.upper - lim.lower, 1e-6)
        bar_w = s // n
        for j in range(n):
            frac = float(np.clip((q[j] - lim.lower[j]) / span[j], 0, 1))
            color = (60, 60, 230) if j == self.joint and self.penetration(q) > 0 else (200, 200, 200)
            cv2.rectangle(img, (j * bar_w + 2, s - 1), (j * bar_w + bar_w - 3, int(s - 1 - frac * (s - 12))),
                          color, -1)
        wall = float(np.clip((self.position - lim.lower[self.joint]) / span[self.joint], 0, 1))
        y = int(s - 1 - wall * (s - 12))
        x0 = self.joint * bar_w
        cv2.line(img, (x0, y), (x0 + bar_w - 1, y), (0, 200, 255), 2)
        return encode_jpeg(img, s, s, 90)
