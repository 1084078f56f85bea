"""The success judge: a small frame classifier that says whether a task is done, from a frame.

Inside the learned world model there is no object state, so success there is judged from the
predicted frame alone (issue 16, item 3). The judge is trained on frames of the physics world
labelled by the task's own `success()` (judge_data.py makes them, judge_train.py trains it).

    frames BGR uint8 (B, S, S, 3) → logits (B, objects)      p(success) = sigmoid(the target's logit)

Where success is a change rather than a look, one frame cannot show it: `kettlebell` succeeds
when the target has moved 5 cm from where it stood, and which of the three is the target is
the task's, not the frame's. Its judge (`reference = True`, `objects = 3`, TASK_INPUTS) reads
each frame beside the episode's first (6 channels) and gives one logit per kettlebell ("it has
moved 5 cm"); the verdict reads the target's. What a judge is told of an episode besides its
frames is a `JudgeScene` (the first frame and the target), made from the episode's start
(`scene_of_episode`: a context episode, as the world model's window starts from it).

The net: a full-resolution stem (the marks of `wipe` are one or two pixels wide at 64×64),
stride-2 conv blocks, then the global max and the global mean of the last features side by
side → one logit. The max suits "is any sign of not-done left anywhere"; the mean the overall
look of the scene. A frame of another size is resized to the judge's (INTER_AREA).

Checkpoint (`judge.pt`, written atomically, read with weights_only=True):
    {"format": "hapticworld-judge", "version": 1, "config": JudgeConfig as a dict,
     "model": state_dict, "step": int, "figures": {...}, "data": {...},
     optional "optimizer", "history", "rng" (for --resume; a shipped judge leaves them out)}
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn

FORMAT = "hapticworld-judge"
VERSION = 1


class JudgeFileError(RuntimeError):
    """A file that is not a readable judge checkpoint; says which and why."""


@dataclass
class JudgeConfig:
    name: str = "small"
    task: str = "wipe"
    image_size: int = 64                          # the world model's frame size
    stem: int = 16                                # channels of the full-resolution stem
    widths: tuple[int, ...] = (32, 48, 64)        # one stride-2 block each: 64 → 32 → 16 → 8
    threshold: float = 0.5                        # p(success) at or above it: success
    hold_frames: int = 1                          # an episode succeeds once this many frames in a row do
    reference: bool = False                       # each frame is read beside the episode's first
    objects: int = 1                              # one logit per object; the verdict reads the target's

    def __post_init__(self):
        if int(self.hold_frames) < 1:
            raise ValueError(f"hold_frames must be ≥ 1, not {self.hold_frames}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "JudgeConfig":
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        if "widths" in known:
            known["widths"] = tuple(int(w) for w in known["widths"])
        return cls(**known)


# What a task's judge reads besides the frame, where one frame does not show success.
TASK_INPUTS = {"kettlebell": {"reference": True, "objects": 3}}


def small(task: str = "wipe", image_size: int = 64) -> JudgeConfig:
    return JudgeConfig(name="small", task=task, image_size=image_size, **TASK_INPUTS.get(task, {}))


def tiny(task: str = "wipe", image_size: int = 32) -> JudgeConfig:
    """For tests: a few hundred parameters."""
    return JudgeConfig(name="tiny", task=task, image_size=image_size, stem=4, widths=(8,), **TASK_INPUTS.get(task, {}))


@dataclass(frozen=True)
class JudgeScene:
    """What a judge is told of an episode besides its frames: the episode's first frame (BGR
    uint8 (H, W, 3); for a judge with `reference`) and which object is the task's target (for
    a judge with several `objects`)."""

    reference: np.ndarray | None = None
    target: int = 0


def scene_of_episode(path: Path | str, task: str, size: int = 64) -> JudgeScene:
    """The JudgeScene of a simulated `task` episode (a context episode): its first head-camera
    frame as the world model sees it, and the target its first /sim/object_state names (0 for
    a task with one target). ValueError naming the file if it is another task's, holds neither,
    or names no target where the task has several."""
    from hw_core.data.scene_start import read_scene_start
    from hw_core.model.config import DataConfig
    from hw_core.model.dataset import DatasetError, load_episode

    start = read_scene_start(path, task)
    try:
        frames = load_episode(Path(path), DataConfig(), size)["frames"]
    except DatasetError as exc:
        raise ValueError(f"{path}: no frames the world model can read ({exc})") from None
    if not len(frames):
        raise ValueError(f"{path}: no frame")
    return JudgeScene(reference=frames[0], target=start.target)


CONFIGS = {"small": small, "tiny": tiny}


def frames_to_input(frames: np.ndarray) -> torch.Tensor:
    """BGR uint8 (B, S, S, 3) → float (B, 3, S, S) in [-1, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float()
    return x / 127.5 - 1.0


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(B, H, W, 3) uint8 → (B, size, size, 3), INTER_AREA where the size differs."""
    frames = np.asarray(frames, np.uint8)
    if frames.shape[1:3] == (size, size):
        return frames
    return np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])


class SuccessJudge(nn.Module):
    def __init__(self, cfg: JudgeConfig):
        super().__init__()
        self.cfg = cfg
        channels = 6 if cfg.reference else 3                                 # the frame (and the first)
        layers = [nn.Conv2d(channels, cfg.stem, 3, padding=1), nn.ReLU()]   # (B, stem, S, S)
        width = cfg.stem
        for w in cfg.widths:                                                 # (B, w, S/2^i, S/2^i)
            layers += [nn.Conv2d(width, w, 3, stride=2, padding=1), nn.ReLU(),
                       nn.Conv2d(w, w, 3, padding=1), nn.ReLU()]
            width = w
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(2 * width, cfg.objects)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, 3 or 6, S, S) in [-1, 1] → logits (B, objects)."""
        h = self.features(x)                                                 # (B, C, s, s)
        pooled = torch.cat([h.amax(dim=(2, 3)), h.mean(dim=(2, 3))], dim=1)  # (B, 2C)
        return self.head(pooled)

    @property
    def reads_scene(self) -> bool:
        """Does it need a JudgeScene (the episode's first frame, its target) beside the frames?"""
        return self.cfg.reference or self.cfg.objects > 1

    def inputs(self, frames: np.ndarray, references: np.ndarray | None = None) -> torch.Tensor:
        """BGR uint8 frames (B, H, W, 3), and for a judge with `reference` each one's episode's
        first frame (B, H', W', 3) → the input (B, 3 or 6, S, S). ValueError if a reference is
        missing."""
        x = frames_to_input(resize_frames(frames, self.cfg.image_size))
        if not self.cfg.reference:
            return x
        if references is None:
            raise ValueError(f"the {self.cfg.task} judge reads each frame beside the episode's first: "
                             f"give the episode's first frame (JudgeScene.reference; judge.scene_of_episode)")
        if len(references) != len(frames):
            raise ValueError(f"{len(frames)} frames but {len(references)} first frames")
        return torch.cat([x, frames_to_input(resize_frames(references, self.cfg.image_size))], dim=1)

    @torch.no_grad()
    def probabilities(self, frames: np.ndarray, references: np.ndarray | None = None,
                      targets: np.ndarray | None = None, batch: int = 256) -> np.ndarray:
        """p(success) (B,) of BGR uint8 frames (B, H, W, 3), each with its episode's first frame
        (B, H', W', 3; a judge with `reference`) and target (B,) (a judge of several objects)."""
        frames = np.asarray(frames)
        if self.cfg.objects > 1 and targets is None:
            raise ValueError(f"the {self.cfg.task} judge tells {self.cfg.objects} objects apart: pass the "
                             f"episode's target (JudgeScene.target)")
        targets = np.zeros(len(frames), int) if targets is None else np.asarray(targets, int)
        if len(targets) != len(frames):
            raise ValueError(f"{len(frames)} frames but {len(targets)} targets")
        bad = targets[(targets < 0) | (targets >= self.cfg.objects)]
        if len(bad):
            raise ValueError(f"target {int(bad[0])}: the {self.cfg.task} judge has objects 0 … {self.cfg.objects - 1}")
        device = next(self.parameters()).device
        was_training = self.training
        self.eval()
        out = []
        for i in range(0, len(frames), batch):
            refs = None if references is None else references[i:i + batch]
            p = torch.sigmoid(self(self.inputs(frames[i:i + batch], refs).to(device))).cpu().numpy()
            out.append(p[np.arange(len(p)), targets[i:i + batch]])
        self.train(was_training)
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    def probability(self, frames: np.ndarray, scene: JudgeScene | None = None, batch: int = 256):
        """BGR uint8 frames (B, H, W, 3) or one (H, W, 3) of one episode → p(success) (B,) or a
        float; `scene`: what the judge is told of the episode (needed where the judge reads the
        first frame or tells objects apart)."""
        one = np.asarray(frames).ndim == 3
        frames = np.asarray(frames)[None] if one else np.asarray(frames)
        if scene is None:
            if self.reads_scene:
                raise ValueError(f"the {self.cfg.task} judge reads the episode's start and target: pass the "
                                 f"episode's JudgeScene (judge.scene_of_episode)")
            scene = JudgeScene()
        references = None
        if scene.reference is not None and self.cfg.reference:
            references = np.repeat(np.asarray(scene.reference, np.uint8)[None], len(frames), axis=0)
        targets = np.full(len(frames), scene.target) if self.cfg.objects > 1 else None
        p = self.probabilities(frames, references, targets, batch)
        return float(p[0]) if one else p

    def verdict(self, frame: np.ndarray, scene: JudgeScene | None = None) -> bool:
        """Is the task done in this one frame (BGR uint8 (H, W, 3)) of the episode `scene` tells of?"""
        return self.probability(frame, scene) >= self.cfg.threshold


def first_held(probabilities, threshold: float, hold: int = 1) -> int | None:
    """The index of the frame that completes the first run of `hold` frames in a row judged
    done (p ≥ threshold), or None: where an episode's success is declared. A hold of a few
    frames keeps one stray frame from ending a trial; a task's success() lasts (a door stays
    open, a box stands) longer than a hold."""
    run = 0
    for i, p in enumerate(probabilities):
        run = run + 1 if p >= threshold else 0
        if run >= hold:
            return i
    return None


# ----------------------------------------------------------------------------- checkpoint
def save_judge(path: Path | str, judge: SuccessJudge, half: bool = False, **extra) -> Path:
    """half: the weights stored as float16 (a shipped judge: half the size; load_judge runs them
    in float32)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    weights = {k: v.detach().cpu() for k, v in judge.state_dict().items()}
    if half:
        weights = {k: v.half() if v.is_floating_point() else v for k, v in weights.items()}
    blob = {"format": FORMAT, "version": VERSION, "config": judge.cfg.to_dict(), "model": weights, **extra}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


def read_judge(path: Path | str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise JudgeFileError(f"{path}: no such judge checkpoint")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same error to the user
        raise JudgeFileError(f"{path}: not a readable judge checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise JudgeFileError(f"{path}: not a HapticWorld success judge")
    if blob.get("version") != VERSION:
        raise JudgeFileError(f"{path}: judge file version {blob.get('version')}, this code reads {VERSION}")
    return blob


def load_judge(path: Path | str, device: str | torch.device = "cpu") -> tuple[SuccessJudge, dict]:
    """The judge in eval mode on `device`, and the checkpoint's dict (figures, data …)."""
    blob = read_judge(path)
    try:
        judge = SuccessJudge(JudgeConfig.from_dict(blob["config"]))
        judge.load_state_dict(blob["model"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise JudgeFileError(f"{path}: {exc}") from None
    return judge.to(device).eval(), blob


@dataclass
class Figures:
    """A judge's verdicts against the truth: accuracy and each class's recall (the classes are
    unbalanced: success frames are the rarer)."""

    frames: int = 0
    positives: int = 0                 # frames whose truth is success
    true_pos: int = 0
    true_neg: int = 0
    extra: dict = field(default_factory=dict)

    @classmethod
    def of(cls, truth, predicted, **extra) -> "Figures":
        truth, predicted = np.asarray(truth, bool), np.asarray(predicted, bool)
        return cls(frames=len(truth), positives=int(truth.sum()), true_pos=int((truth & predicted).sum()),
                   true_neg=int((~truth & ~predicted).sum()), extra=extra)

    @property
    def negatives(self) -> int:
        return self.frames - self.positives

    def as_dict(self) -> dict:
        nan = float("nan")
        return {"frames": self.frames, "success_frames": self.positives, "not_success_frames": self.negatives,
                "accuracy": (self.true_pos + self.true_neg) / self.frames if self.frames else nan,
                "recall_success": self.true_pos / self.positives if self.positives else nan,
                "recall_not_success": self.true_neg / self.negatives if self.negatives else nan,
                "false_success": self.negatives - self.true_neg, "missed_success": self.positives - self.true_pos,
                **self.extra}


# ----------------------------------------------------------------------------- shipped judges
def shipped_judge_path(task: str, model: Path | str | None = None) -> Path:
    """Where the shipped judge of a task lives: models/judges/<task>/judge.pt (its card beside it).
    A judge trained on one world model's own frames (`train judge --model-rollouts`) reads that
    model's frames, not another's: for the world model `model` (models/<name>/model.pt) the
    task's `judge_<name>.pt` is the judge where it is shipped."""
    from hw_core.paths import MODELS

    folder = MODELS / "judges" / task
    if model is not None:
        matched = folder / f"judge_{Path(model).parent.name}.pt"
        if matched.is_file():
            return matched
    return folder / "judge.pt"


def train_command(task: str) -> str:
    return f"hapticworld train judge --task {task} --out runs/judge/{task}"


def missing_judge_message(task: str, path: Path | str) -> str:
    from hw_core.policy.judge_data import scenarios_for

    message = (f"no success judge for task {task!r} ({path} does not exist): train one with "
               f"`{train_command(task)}` and pass --judge runs/judge/{task}/judge.pt")
    if set(scenarios_for(task)) == {"play"}:
        message += (f" (for {task!r} the judge's frames are play alone so far, which may hold no success "
                    f"frame: a scripted solution in hw_core/policy/judge_data.py comes first)")
    return message
