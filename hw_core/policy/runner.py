"""PolicyRunner: a trained policy stepping at 10 Hz, as the policy process and `eval policy` run it.

    step(frame_bgr (H, W, 3) uint8, q (8,) rad, tau (8,) N·m) → the next command (8,) rad

Each step: the frame resized to the policy's size, one forward pass at z = 0 → a chunk of k
commands, temporal ensembling over the overlapping chunks (ensemble.py), then the safety
limits: a command that is not finite is refused (the previous one is held), each joint is
clipped to its limits and moves at most `max_step_rad` from the previous command (from q
before the first). `reset()` forgets the chunks (a new episode, a world that was not running).
A policy trained on instructions (PolicyConfig.instructions) is told one with `instruct(text)`
before it steps (the world's task instruction: which kettlebell).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from hw_core.policy.act import frames_to_input
from hw_core.policy.checkpoint import load_policy
from hw_core.policy.config import N_JOINTS
from hw_core.policy.ensemble import TemporalEnsembler


class PolicyRunner:
    def __init__(self, checkpoint: Path | str, device: str = "cpu", ensemble_m: float | None = None,
                 lower=None, upper=None, max_step_rad: float | None = None):
        self.device = torch.device(device)
        self.policy, blob = load_policy(checkpoint, self.device)
        self.cfg = self.policy.cfg
        self.step_count = int(blob.get("step", 0))
        self.checkpoint = str(checkpoint)
        m = self.cfg.ensemble_m if ensemble_m is None else float(ensemble_m)
        self.ensembler = TemporalEnsembler(self.cfg.chunk, m)
        self.lower = None if lower is None else np.asarray(lower, float)
        self.upper = None if upper is None else np.asarray(upper, float)
        self.max_step_rad = max_step_rad
        self.previous: np.ndarray | None = None
        self.last_chunk: np.ndarray | None = None
        self.instruction = ""
        self._instruction_index: int | None = None

    def instruct(self, instruction: str) -> None:
        """What the policy is told to do; ValueError naming its instructions if it does not know
        this one. A policy without instructions ignores it (and keeps "")."""
        self._instruction_index = self.policy.instruction_index(instruction)
        self.instruction = instruction if self.cfg.instructions else ""

    @property
    def name(self) -> str:
        return f"{Path(self.checkpoint).name}@{self.step_count}"

    def reset(self) -> None:
        self.ensembler.reset()
        self.previous = None

    def chunk(self, frame_bgr: np.ndarray, q, tau) -> np.ndarray:
        """The policy's raw chunk (k, 8) rad for this observation (no ensembling, no limits)."""
        s = self.cfg.image_size
        if frame_bgr.shape[:2] != (s, s):
            frame_bgr = cv2.resize(frame_bgr, (s, s), interpolation=cv2.INTER_AREA)
        image = frames_to_input(frame_bgr[None]).to(self.device)
        q_t = torch.as_tensor(np.asarray(q, np.float32)[None], device=self.device)
        tau_t = torch.as_tensor(np.asarray(tau, np.float32)[None], device=self.device)
        told = None
        if self.cfg.instructions:
            if self._instruction_index is None:
                self.instruct(self.instruction)           # raises: names what it can be told
            told = torch.tensor([self._instruction_index], device=self.device)
        return self.policy.predict(image, q_t, tau_t, told)[0].cpu().numpy().astype(np.float64)

    def step(self, frame_bgr: np.ndarray, q, tau) -> np.ndarray:
        q = np.asarray(q, float)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)) or not np.all(np.isfinite(tau)):
            raise ValueError("q and tau must be 8 finite numbers each")
        self.last_chunk = self.chunk(frame_bgr, q, tau)
        command = self.ensembler.add(self.last_chunk)
        reference = q if self.previous is None else self.previous
        if not np.all(np.isfinite(command)):
            command = reference.copy()
        if self.max_step_rad is not None:
            command = np.clip(command, reference - self.max_step_rad, reference + self.max_step_rad)
        if self.lower is not None:
            command = np.clip(command, self.lower, self.upper)
        self.previous = command
        return command
