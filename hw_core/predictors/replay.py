"""Replay predictor: a recorded episode's frames and measured torques, step by step.

A real use: feeling recorded play data on the leader, to tune the haptic filter. The
recording is resampled on the world-step grid: step k shows the newest frame and the newest
measured torque logged at or before t0 + k·period. The live command is ignored (the
recording does not react, which is what replay means): each step reports the recorded
command as its action, so haptics subtracts gravity at the pose the torque was measured in.
"""

from __future__ import annotations

import bisect
from pathlib import Path

import numpy as np

from hw_core.camera import CameraError, decode_image
from hw_core.data.episode_reader import read_episode
from hw_core.predictors.base import Predictor, PredictorError, StepOutput
from schemas import N_JOINTS


class ReplayPredictor(Predictor):
    name = "replay"

    def __init__(self, episode: Path, camera_topic: str, torque_topic: str,
                 rate_hz: float = 10.0, loop: bool = True):
        episode = Path(episode)
        if not episode.exists():
            raise PredictorError(f"replay episode {episode} does not exist "
                                 f"(set [inference.replay] episode)")
        try:
            ep = read_episode(episode)
            images = list(ep.images(camera_topic))
            states = list(ep.messages(torque_topic))
        except Exception as exc:  # a corrupt file is the user's to fix: say which
            raise PredictorError(f"replay episode {episode}: cannot read it ({exc})") from None
        if not images:
            raise PredictorError(f"replay episode {episode} has no images on {camera_topic} "
                                 f"(topics: {', '.join(ep.topics())})")
        if not states:
            raise PredictorError(f"replay episode {episode} has no torques on {torque_topic} "
                                 f"(topics: {', '.join(ep.topics())})")
        self.model_id = f"replay:{episode.name}"
        self.loop = loop
        image_times = [t for t, _, _ in images]
        state_times = [t for t, _ in states]
        t0 = max(image_times[0], state_times[0])
        t1 = min(image_times[-1], state_times[-1])
        period_ns = int(1e9 / rate_hz)
        self.steps: list[tuple[int, int]] = []  # (image index, state index) per world step
        for t in range(t0, t1 + 1, period_ns):
            self.steps.append((bisect.bisect_right(image_times, t) - 1,
                               bisect.bisect_right(state_times, t) - 1))
        if not self.steps:
            raise PredictorError(f"replay episode {episode}: images and torques do not overlap in time")
        self._images = images
        self._tau = np.array([body["tau"] for _, body in states], dtype=np.float64).reshape(-1, N_JOINTS)
        # The measured follower pose stands in for the command where none was recorded.
        self._q = np.array([body["q"] for _, body in states], dtype=np.float64).reshape(-1, N_JOINTS)
        try:
            h, w = decode_image(images[0][2]).shape[:2]
        except CameraError as exc:
            raise PredictorError(f"replay episode {episode}: first frame: {exc}") from None
        self.width, self.height = w, h
        self.k = 0

    def __len__(self) -> int:
        return len(self.steps)

    def reset(self) -> None:
        self.k = 0

    def step(self, action_q: np.ndarray) -> StepOutput:
        if self.k >= len(self.steps):
            self.k = 0 if self.loop else len(self.steps) - 1
        image_index, state_index = self.steps[self.k]
        self.k += 1
        _, fmt, data = self._images[image_index]
        return StepOutput(frame=data, frame_format=fmt, width=self.width, height=self.height,
                          tau=self._tau[state_index].copy(), action=self._q[state_index].copy())
