"""Learned predictor: the world model, one autoregressive step per world step.

Each `step(action_q)` runs one forward pass of the dynamics over the sliding window (the
newest frame from pure noise, the context frames at the stabilisation level) that yields both
the newest latent and its 8 torques; the latent is decoded to a frame and JPEG-encoded.
The window starts from the first W-1 frames of a recorded episode, from a live camera frame
(`set_context_frame`), or from the initial context stored in the model file.

Inference runs on `[inference.learned] device` (default the CPU; `cuda` on a GPU machine, with
`bf16 = true` for bf16 autocast) under `torch.inference_mode`, with torch's thread count set for
the machine: one core less than this process may use (at least 1, at most 4). At batch 1 the
ops are small, and torch's worker threads wait for each other at every op: when another
process holds one of their cores (the CAN loop at 500 Hz, haptics, the camera), a step
stalls. Measured on a 2-core machine with one core busy (with the earlier, 42 ms tiny):
2 threads, step p99 ≈ 1.9 s; 1 thread, p99 ≈ 66 ms. So a 2-core rig runs the model on 1
thread and leaves the other core to the rig; `[inference.learned] threads` overrides it.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch

from hw_core.model.dataset import DatasetError, decode_frame, load_episode, resize_frame
from hw_core.model.device import DeviceError, resolve_device
from hw_core.model.rollout import WorldModelRunner
from hw_core.model.world_model import ModelFileError, WorldModel, load_world_model
from hw_core.predictors.base import Predictor, PredictorError, StepOutput

N_JOINTS = 8
MAX_THREADS = 4


def default_threads() -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(MAX_THREADS, cores - 1))


def set_threads(threads: int | None) -> int:
    threads = threads or default_threads()
    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)  # batch 1: no inter-op parallelism to be had
    except RuntimeError:
        pass  # can only be set once per process, before any parallel work
    return threads


class LearnedPredictor(Predictor):
    name = "learned"

    def __init__(self, model_path: Path | str, context_episode: Path | str | None = None,
                 threads: int | None = None, jpeg_quality: int = 90, device: str = "cpu", bf16: bool = False):
        model_path = Path(model_path)
        try:
            model = load_world_model(model_path, hint="set [inference.learned] model, or train one with "
                                                      "hapticworld train autoencoder|dynamics")
        except ModelFileError as exc:
            raise PredictorError(str(exc)) from None
        self._setup(model, f"learned:{model_path.parent.name}/{model_path.name}@{model.step}",
                    context_episode, threads, jpeg_quality, device, bf16)

    @classmethod
    def from_model(cls, model: WorldModel, context_episode: Path | str | None = None,
                   threads: int | None = None, jpeg_quality: int = 90, model_id: str = "learned:in-memory",
                   device: str = "cpu", bf16: bool = False):
        """The same predictor around a model already in memory (benchmarks, tests)."""
        predictor = cls.__new__(cls)
        predictor._setup(model, model_id, context_episode, threads, jpeg_quality, device, bf16)
        return predictor

    def _setup(self, model: WorldModel, model_id: str, context_episode, threads, jpeg_quality,
               device: str, bf16: bool) -> None:
        try:
            where = resolve_device(device)
        except DeviceError as exc:
            raise PredictorError(f"[inference.learned] device: {exc}") from None
        self.threads = set_threads(threads)
        self.model = model.to(where).eval()
        self.model_id = model_id[:128]
        self.jpeg_quality = int(jpeg_quality)
        self.width = self.height = model.cfg.image_size
        self.predicts_torque = model.has_torque_head
        self.runner = WorldModelRunner(self.model, bf16=bf16)
        self.rejected_actions = 0  # commands of the wrong shape or not finite (the last good one is kept)
        self._last_action = self.model.initial_actions[-1].cpu().numpy().astype(np.float64)
        if context_episode is not None:
            self.set_context_episode(context_episode)

    # ------------------------------------------------------------------ context
    def set_context_episode(self, path: Path | str) -> None:
        """Start from the first W-1 steps of a recorded episode (MCAP)."""
        cfg = self.model.cfg
        path = Path(path)
        if not path.exists():
            raise PredictorError(f"context episode {path} does not exist (set [inference.learned] context_episode)")
        try:
            ep = load_episode(path, cfg.data, cfg.image_size)
        except DatasetError as exc:
            raise PredictorError(f"context episode {path}: {exc}") from None
        if not len(ep["frames"]):
            raise PredictorError(f"context episode {path}: no steps where frames, commands and torques overlap")
        context = cfg.window - 1
        self.runner.set_context(ep["frames"][:context], ep["actions"][:context])
        self._last_action = ep["actions"][min(context, len(ep["actions"])) - 1].astype(np.float64)

    def set_context_frame(self, frame: np.ndarray | bytes, action_q: np.ndarray | None = None) -> None:
        """Start from one live camera frame (BGR array or JPEG/PNG bytes), held for the
        whole context, with the joint positions commanded at that moment (default: the
        model's initial context's)."""
        size = self.model.cfg.image_size
        try:
            image = decode_frame(frame, size) if isinstance(frame, (bytes, bytearray)) else resize_frame(np.asarray(frame, np.uint8), size)
        except (DatasetError, cv2.error) as exc:
            raise PredictorError(f"context frame: {exc}") from None
        q = self._last_action if action_q is None else np.asarray(action_q, np.float64)
        self.runner.set_context(image[None], q[None].astype(np.float32))
        self._last_action = q

    @property
    def start_q(self) -> np.ndarray:
        """Where the context leaves the arm (8,) rad: what inference steps with until the
        first command arrives, so the model's world does not jump to another pose."""
        return self._last_action.copy()

    # ------------------------------------------------------------------ the interface
    def reset(self) -> None:
        self.runner.reset()

    def step(self, action_q: np.ndarray) -> StepOutput:
        action = np.asarray(action_q, np.float64).reshape(-1)
        if action.shape != (N_JOINTS,) or not np.all(np.isfinite(action)):
            self.rejected_actions += 1
            action = self._last_action
        self._last_action = action
        frame, tau = self.runner.step_frame(action)
        ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise PredictorError("JPEG encoding of a predicted frame failed")
        return StepOutput(frame=jpeg.tobytes(), frame_format="jpeg", width=self.width, height=self.height,
                          tau=tau, action=action.copy())
