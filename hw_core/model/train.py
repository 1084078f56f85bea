"""Training: stage 1 (autoencoder), stage 2 (dynamics + torque head, autoencoder frozen).

    hapticworld train autoencoder --config tiny --data DIR [--out DIR] [--steps N] [--resume CKPT]
    hapticworld train dynamics    --config tiny --data DIR [--autoencoder CKPT] [--no-torque-head] …

Runs on a CPU, one GPU, or several processes under torchrun (DDP: NCCL on GPUs, gloo on
CPUs): every rank draws its own batches, DDP averages the gradients, rank 0 writes the files.

Files in --out (default runs/model/<config>):
  autoencoder.pt       stage-1 checkpoint (weights, optimiser, step, history, config, data fingerprint)
  dynamics.pt          stage-2 checkpoint (the same, for the dynamics)
  model.pt             the world model for inference: weights, config, normalisation,
                       fingerprint, step — no optimiser (what eval and the predictor load)
  <stage>_curves.png   learning curves

Optimiser as in the facts file: AdamW (betas 0.9/0.999, weight decay 1e-4), linear warm-up,
gradient clip 1.0, fp32. Stage 2 encodes every frame once with the frozen encoder and trains
on the cached latents.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel

from hw_core.model.config import PRESETS, DynamicsConfig, ModelConfig, ModelConfigError, TrainConfig
from hw_core.model.dataset import VALIDATION_SPLIT, PlayDataset, episode_digests, frames_to_tensor_layout
from hw_core.model.dynamics import command_features
from hw_core.model.progress import ProgressBar, plot_learning_curves
from hw_core.model.rollout import newest_frame_of_window
from hw_core.model.schedule import NoiseSchedule
from hw_core.model.seeds import held_out_names
from hw_core.model.weight_average import WeightAverage
from hw_core.model.world_model import (
    ModelFileError, WorldModel, model_payload, model_weights, read_checkpoint, save_world_model,
)

STAGES = ("autoencoder", "dynamics")


class TrainingError(RuntimeError):
    """Something the user must fix before training can run (named in the message)."""


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- objectives
class AutoencoderObjective(nn.Module):
    """Stage-1 loss as a module, so DDP can wrap it: consistency MSE of the decoder."""

    def __init__(self, autoencoder: nn.Module):
        super().__init__()
        self.autoencoder = autoencoder

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:  # images (B, 3, H, W)
        return {"loss": self.autoencoder.loss(images)}


class DynamicsObjective(nn.Module):
    """Stage-2 loss L = L_dyn + λ·L_τ on a window (B, T, …).

    Context frames 0…T-2 are noised at t = s drawn per frame from [1, train_context_noise_max);
    the newest frame gets a (t, s) pair of the dynamics' step grid (one step: T-1 → 0).
    L_dyn: MSE of G(x_t, t, s) against x_s (same ε) on the newest frame.
    L_τ: MSE of the normalised torques at every frame of the window.

    With own_context_frames = K > 0 the training batches hold T + K frames (validation's hold
    T, scored on recorded context as without it): for a fraction of the windows the model first
    rolls out K frames from the recorded ones before them (no gradient, as a run-time step
    does), and the window trained on is the last T frames, whose newest K context frames are
    then the model's own (`own_context`).
    """

    def __init__(self, dynamics: nn.Module, schedule: NoiseSchedule, cfg: DynamicsConfig, torque_weight: float = 1.0,
                 window: int = 10, own_context_frames: int = 0, own_context_fraction: float = 0.5):
        super().__init__()
        self.dynamics = dynamics
        self.schedule = schedule
        self.cfg = cfg
        self.torque_weight = torque_weight
        self.window = window
        self.own_context_frames = own_context_frames
        self.own_context_fraction = own_context_fraction

    @torch.no_grad()
    def own_context(self, latents: torch.Tensor, actions: torch.Tensor,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """latents (B, T+K, C, h, w) recorded → the same with frames T-1 … T+K-2 replaced by
        the model's rollout from frames 0 … T-2: each made from pure noise by the sampling
        grid, its context labelled context_noise_level without noise, and re-normalised, as
        `WorldModelRunner.step` makes a frame. Frame T+K-1 (the newest of the last window)
        stays recorded: it is the target."""
        training = self.dynamics.training
        self.dynamics.eval()                 # as a run-time step (dropout, where a config has it)
        try:
            return self._rolled_out(latents, actions, generator)
        finally:
            self.dynamics.train(training)

    def _rolled_out(self, latents, actions, generator) -> torch.Tensor:
        frames = latents.shape[1] - self.own_context_frames
        levels = self.schedule.grid(self.cfg.sample_steps)
        out = latents.clone()
        for k in range(self.own_context_frames):
            noise = self.schedule.noise_like(torch.empty(latents[:, 0].shape), generator).to(latents.device)
            out[:, k + frames - 1], _ = newest_frame_of_window(
                self.dynamics, self.schedule, out[:, k:k + frames - 1], noise, actions[:, k:k + frames],
                levels, self.cfg.context_noise_level)
        return out

    def forward(self, latents: torch.Tensor, actions: torch.Tensor, torques: torch.Tensor) -> dict[str, torch.Tensor]:
        # latents (B, T[+K], C, h, w) clean; actions (B, T[+K], 8·history), torques (B, T[+K], 8) normalised
        k = self.own_context_frames
        if k and latents.shape[1] not in (self.window, self.window + k):
            raise ValueError(f"own context: batches of {self.window} (validation) or {self.window + k} "
                             f"(training) frames, not {latents.shape[1]}")
        if k and latents.shape[1] == self.window + k:
            b = latents.shape[0]
            own = (torch.rand(b, device=latents.device) < self.own_context_fraction
                   if 0.0 < self.own_context_fraction < 1.0
                   else torch.full((b,), self.own_context_fraction >= 1.0, device=latents.device))
            if own.any():
                latents = latents.clone()
                latents[own] = self.own_context(latents[own], actions[own])
            latents, actions, torques = latents[:, k:], actions[:, k:], torques[:, k:]
        b, frames = latents.shape[:2]
        device = latents.device
        t = torch.randint(1, self.cfg.train_context_noise_max, (b, frames), device=device)
        s = t.clone()
        t_new, s_new = self.schedule.sample_pairs(self.cfg.train_steps, b, device)
        t[:, -1], s[:, -1] = t_new, s_new
        eps = self.schedule.noise_like(latents)
        x_t = self.schedule.q_sample(latents, t, eps)
        v, tau = self.dynamics(x_t, t, s, actions)
        prediction = self.schedule.consistency(x_t[:, -1], t_new, s_new, v[:, -1])
        target = self.schedule.q_sample(latents[:, -1], s_new, eps[:, -1])
        losses = {"dyn": F.mse_loss(prediction, target)}
        if tau is not None:
            losses["tau"] = F.mse_loss(tau, torques)
            losses["loss"] = losses["dyn"] + self.torque_weight * losses["tau"]
        else:
            losses["loss"] = losses["dyn"]
        return losses


# ----------------------------------------------------------------------------- batches
class FrameBatches:
    """Stage 1: random single frames of the training rows; fixed validation batches."""

    def __init__(self, frames: np.ndarray, train_rows: np.ndarray, val_rows: np.ndarray,
                 batch_size: int, device: torch.device, seed: int):
        if not len(train_rows):
            raise TrainingError("no training frames (every episode is empty or held out)")
        self.frames, self.train_rows, self.val_rows = frames, train_rows, val_rows
        self.batch_size, self.device = batch_size, device
        self.rng = np.random.default_rng(seed)

    def _batch(self, rows) -> tuple[torch.Tensor]:
        images = frames_to_tensor_layout(self.frames[np.sort(rows)])
        return (torch.from_numpy(images).to(self.device),)

    def train_batch(self):
        return self._batch(self.rng.choice(self.train_rows, self.batch_size))

    def val_batches(self, count: int) -> list:
        if not len(self.val_rows):
            return []
        rng = np.random.default_rng(12345)
        return [self._batch(rng.choice(self.val_rows, self.batch_size)) for _ in range(count)]


class WindowBatches:
    """Stage 2: random windows of cached latents with their normalised actions and torques.

    latents (N, C, h, w); actions, torques (N, 8) normalised; *_starts: first rows of windows.
    Training windows are `train_window` long (default `window`; longer where part of the
    context is rolled out first, see DynamicsObjective), validation windows `window`.
    """

    def __init__(self, latents: torch.Tensor, actions: torch.Tensor, torques: torch.Tensor,
                 train_starts: np.ndarray, val_starts: np.ndarray, window: int,
                 batch_size: int, device: torch.device, seed: int, train_window: int | None = None):
        self.train_window = train_window or window
        if not len(train_starts):
            raise TrainingError(f"no training windows: every training episode is shorter than "
                                f"{self.train_window} steps at the model's rate")
        self.latents, self.actions, self.torques = latents.to(device), actions.to(device), torques.to(device)
        self.train_starts, self.val_starts = train_starts, val_starts
        self.window, self.batch_size, self.device = window, batch_size, device
        self.rng = np.random.default_rng(seed)

    def _batch(self, starts, length: int):
        rows = torch.as_tensor(starts, device=self.device)[:, None] + torch.arange(length, device=self.device)  # (B, T)
        return self.latents[rows], self.actions[rows], self.torques[rows]

    def train_batch(self):
        return self._batch(self.rng.choice(self.train_starts, self.batch_size), self.train_window)

    def val_batches(self, count: int) -> list:
        if not len(self.val_starts):
            return []
        rng = np.random.default_rng(12345)
        return [self._batch(rng.choice(self.val_starts, self.batch_size), self.window) for _ in range(count)]


# ----------------------------------------------------------------------------- processes
@dataclass
class DistributedContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def mean(self, values: dict[str, float]) -> dict[str, float]:
        """The mean over ranks of each value (identical on every rank)."""
        if self.world_size == 1 or not values:
            return values
        keys = sorted(values)
        tensor = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=self.device)
        dist.all_reduce(tensor)
        return {k: float(v) / self.world_size for k, v in zip(keys, tensor.tolist())}

    def barrier(self) -> None:
        if self.world_size > 1:
            dist.barrier()


def setup_distributed(device: str | None = None) -> DistributedContext:
    """One process (no env), or a torchrun rank (RANK, WORLD_SIZE, LOCAL_RANK set)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() and device != "cpu"
    if device is not None and device != "cpu" and not torch.cuda.is_available():
        raise TrainingError(f"--device {device}: no CUDA device on this machine (use --device cpu)")
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo")
    if use_cuda:
        chosen = torch.device(device) if device not in (None, "cuda") else torch.device("cuda", local_rank)
        torch.cuda.set_device(chosen)
    else:
        chosen = torch.device("cpu")
        if world_size > 1:
            # CPU ranks share the machine: split its cores between them.
            torch.set_num_threads(max(1, (os.cpu_count() or 1) // world_size))
    return DistributedContext(rank, world_size, local_rank, chosen)


# ----------------------------------------------------------------------------- the loop
def make_objective(model: WorldModel, stage: str, train_cfg: TrainConfig | None = None) -> nn.Module:
    if stage == "autoencoder":
        return AutoencoderObjective(model.autoencoder)
    train_cfg = train_cfg or model.cfg.train_dynamics
    return DynamicsObjective(model.dynamics, model.schedule, model.cfg.dynamics,
                             window=model.cfg.window, own_context_frames=train_cfg.own_context_frames,
                             own_context_fraction=train_cfg.own_context_fraction)


def train_stage(model: WorldModel, stage: str, batches, train_cfg: TrainConfig, steps: int,
                out_dir: Path | None, ctx: DistributedContext, resume_payload: dict | None = None,
                show_progress: bool = True, keep_checkpoints: int | None = None) -> dict:
    """Train `stage` of `model` in place up to `steps` optimiser steps; returns the history.
    Writes checkpoints (and model.pt for the dynamics) to `out_dir` on rank 0 (none if None)."""
    objective = make_objective(model, stage, train_cfg).to(ctx.device)
    if stage == "dynamics" and train_cfg.head_only:
        objective.requires_grad_(False)
        model.dynamics.torque_head.requires_grad_(True)
    trainable = [p for p in objective.parameters() if p.requires_grad]
    average = None
    if stage == "dynamics" and train_cfg.ema_decay > 0:
        average = WeightAverage(((n, p) for n, p in model.named_parameters() if p.requires_grad), train_cfg.ema_decay)
    wrapped = objective
    if ctx.world_size > 1:
        device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
        wrapped = DistributedDataParallel(objective, device_ids=device_ids)
    optimizer = torch.optim.AdamW(trainable, lr=train_cfg.lr, betas=tuple(train_cfg.betas),
                                  weight_decay=train_cfg.weight_decay)
    step, history = 0, {"step": [], "val_step": []}
    if resume_payload is not None:
        step = int(resume_payload["step"])
        history = resume_payload.get("history", history)
    lr_factor = learning_rate_factor(train_cfg, start=step, end=steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor)
    if resume_payload is not None:
        optimizer.load_state_dict(resume_payload["optimizer"])
        scheduler.load_state_dict(resume_payload["scheduler"])
        # The learning rate is this run's (a resumed run may be given another with --lr).
        scheduler.base_lrs = [train_cfg.lr] * len(optimizer.param_groups)
        for group in optimizer.param_groups:
            group["initial_lr"] = train_cfg.lr
            group["lr"] = train_cfg.lr * lr_factor(scheduler.last_epoch)
        if average is not None:
            if "weight_average" in resume_payload:
                try:
                    average.load_state_dict(resume_payload["weight_average"])
                except ValueError as exc:
                    raise TrainingError(f"--resume: {exc}; resume with --ema-decay 0 to go on without it") from None
            elif ctx.is_main:
                log("note: the resumed checkpoint keeps no weight average; it starts from its weights")
    val_batches = batches.val_batches(train_cfg.val_batches) if train_cfg.val_every else []
    progress = ProgressBar(steps, step) if ctx.is_main and show_progress else None
    running: dict[str, float] = {}
    running_count = 0
    model.train()
    if stage == "dynamics":
        model.autoencoder.eval()
    while step < steps:
        losses = wrapped(*batches.train_batch())
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(trainable, train_cfg.grad_clip)
        optimizer.step()
        scheduler.step()
        if average is not None:
            average.update()
        step += 1
        for key, value in losses.items():
            running[key] = running.get(key, 0.0) + float(value.detach())
        running_count += 1
        last = step == steps
        if step % train_cfg.log_every == 0 or last:
            means = ctx.mean({k: v / running_count for k, v in running.items()})
            history["step"].append(step)
            for key, value in means.items():
                history.setdefault(key, []).append(value)
            if progress:
                progress.update(step, means, force=last)
            running, running_count = {}, 0
        if val_batches and (step % train_cfg.val_every == 0 or last):
            history["val_step"].append(step)
            with average.applied() if average is not None else contextlib.nullcontext():
                # the weights model.pt holds (the average where the run keeps one)
                val_losses = {f"val_{k}": v for k, v in validate(objective, val_batches, model, stage).items()}
            for key, value in val_losses.items():
                history.setdefault(key, []).append(value)
            if progress:
                progress.update(step, val_losses, force=True)
        if out_dir is not None and (step % train_cfg.checkpoint_every == 0 or last):
            if ctx.is_main:
                save_checkpoint(model, stage, optimizer, scheduler, step, history, train_cfg, out_dir, average,
                                keep_checkpoints)
            ctx.barrier()
    if progress:
        progress.close()
    if average is not None:   # the model trained is the average, as its model.pt
        average.copy_to_parameters()
    model.eval()
    return history


def learning_rate_factor(train_cfg: TrainConfig, start: int, end: int):
    """The multiplier of `lr` at scheduler step i: linear warm-up over warmup_steps, then
    constant, or — with final_lr_fraction < 1 — a half cosine from 1 at `start` (the step this
    run begins at) to final_lr_fraction at `end`."""
    warmup = max(1, train_cfg.warmup_steps)
    final = train_cfg.final_lr_fraction
    span = max(1, end - start)

    def factor(i: int) -> float:
        decay = 1.0
        if final < 1.0:
            done = min(1.0, max(0.0, (i - start) / span))
            decay = final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * done))
        return min(1.0, (i + 1) / warmup) * decay
    return factor


@torch.no_grad()
def validate(objective: nn.Module, val_batches: list, model: WorldModel, stage: str) -> dict[str, float]:
    model.eval()
    device = val_batches[0][0].device
    totals: dict[str, float] = {}
    # Fixed noise too, so the validation curve measures the model and not the draw.
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(2024)
        for batch in val_batches:
            for key, value in objective(*batch).items():
                totals[key] = totals.get(key, 0.0) + float(value)
    model.train()
    if stage == "dynamics":
        model.autoencoder.eval()
    return {k: v / len(val_batches) for k, v in totals.items()}


def save_checkpoint(model: WorldModel, stage: str, optimizer, scheduler, step: int, history: dict,
                    train_cfg: TrainConfig, out_dir: Path, average: WeightAverage | None = None,
                    keep_checkpoints: int | None = None) -> Path:
    """stage.pt: the weights as trained, with what resuming needs (the weight average too);
    for the dynamics also model.pt and model_<step>.pt: the model to use (the average, if kept),
    the newest `keep_checkpoints` of the model_<step>.pt files kept (all of them without it)."""
    model.step = step
    extra = {"validation_split": VALIDATION_SPLIT}
    if average is not None:
        extra["weight_average"] = average.state_dict()
    path = save_world_model(model, out_dir / f"{stage}.pt", stage=stage,
                            optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                            history=history, train_config=dataclasses.asdict(train_cfg), **extra)
    if stage == "dynamics":
        # the newest, and every checkpoint's kept beside it: a model's probes can change from one
        # checkpoint to the next (models/tiny4/README.md), so each can be scored afterwards
        with average.applied() if average is not None else contextlib.nullcontext():
            save_world_model(model, out_dir / "model.pt", stage="world_model")
        kept = out_dir / f"model_{step}.pt"
        shutil.copyfile(out_dir / "model.pt", kept.with_suffix(".part"))
        os.replace(kept.with_suffix(".part"), kept)   # never half a file, even if the run dies here
        if keep_checkpoints is not None:
            for old in kept_checkpoints(out_dir)[:-keep_checkpoints]:
                old.unlink(missing_ok=True)
    try:
        plot_learning_curves(history, out_dir / f"{stage}_curves.png", f"{model.cfg.name}: {stage}")
    except Exception as exc:  # a plotting problem must never cost a checkpoint
        log(f"warning: learning curves not written: {exc}")
    return path


def kept_checkpoints(out_dir: Path) -> list[Path]:
    """The run folder's model_<step>.pt files, oldest step first."""
    steps = {}
    for path in out_dir.glob("model_*.pt"):
        step = path.stem.removeprefix("model_")
        if step.isdigit():
            steps[int(step)] = path
    return [steps[k] for k in sorted(steps)]


# ----------------------------------------------------------------------------- entry point
@torch.no_grad()
def encode_all(model: WorldModel, frames: np.ndarray, device: torch.device, batch: int = 256) -> torch.Tensor:
    """Every frame (N, H, W, 3) uint8 → latents (N, C, h, w) with the frozen encoder."""
    model.autoencoder.eval()
    out = []
    for i in range(0, len(frames), batch):
        images = torch.from_numpy(frames_to_tensor_layout(frames[i:i + batch])).to(device)
        out.append(model.autoencoder.encode(images))
    return torch.cat(out) if out else torch.zeros(0)


def _autoencoder_state(payload: dict) -> dict:
    prefix = "autoencoder."
    return {k[len(prefix):]: v for k, v in payload["state_dict"].items() if k.startswith(prefix)}


def run_training(stage: str, cfg: ModelConfig, data_dir: Path | str, out_dir: Path | str | None = None,
                 steps: int | None = None, resume: Path | str | None = None,
                 autoencoder: Path | str | None = None, init: Path | str | None = None,
                 batch_size: int | None = None, lr: float | None = None,
                 final_lr_fraction: float | None = None, torque_head: bool = True,
                 head_reads_command: bool | None = None, head_reads_command_features: bool | None = None,
                 torque_hidden: int | None = None,
                 head_only: bool = False, own_context_frames: int | None = None,
                 own_context_fraction: float | None = None, ema_decay: float | None = None,
                 cache_dir: Path | str | None = None, device: str | None = None, show_progress: bool = True,
                 keep_checkpoints: int | None = None) -> Path:
    """Everything `hapticworld train` does; returns the checkpoint written."""
    if keep_checkpoints is not None and (stage != "dynamics" or keep_checkpoints < 1):
        raise TrainingError(f"--keep-checkpoints {keep_checkpoints}: how many of a `train dynamics` run's newest "
                            f"model_<step>.pt files to keep, ≥ 1 (without it, every one is kept)")
    if stage not in STAGES:
        raise TrainingError(f"unknown stage {stage!r} (stages: {', '.join(STAGES)})")
    out_dir = Path(out_dir) if out_dir is not None else Path("runs") / "model" / cfg.name
    if final_lr_fraction is not None and not 0.0 < final_lr_fraction <= 1.0:
        raise TrainingError(f"--final-lr-fraction {final_lr_fraction}: must lie in (0, 1] "
                            f"(1 keeps the learning rate constant)")
    if init is not None and (stage != "dynamics" or resume is not None or autoencoder is not None):
        raise TrainingError("--init starts a new stage-2 run from a model file's weights: it is for "
                            "`train dynamics`, without --resume or --autoencoder (the model file has both parts)")
    ctx = setup_distributed(device)
    resume_payload = init_payload = None
    if init is not None:
        init_payload = read_checkpoint(init)
        if init_payload.get("stage", "world_model") == "autoencoder":
            raise TrainingError(f"--init {init}: a stage-1 (autoencoder) checkpoint; give it as --autoencoder")
        cfg = ModelConfig.from_dict(init_payload["config"])  # fine-tuning keeps the model's shapes
        # … but not how that model was trained: whether this run trains the head alone is its own,
        # and its schedule is the preset's unless its flags say otherwise (the file records the
        # schedule of the run that made it).
        schedule = {}
        if cfg.name in PRESETS:
            preset = PRESETS[cfg.name]().train_dynamics
            schedule = {k: getattr(preset, k) for k in ("lr", "batch_size", "steps", "warmup_steps", "final_lr_fraction")}
        cfg = dataclasses.replace(cfg, train_dynamics=dataclasses.replace(
            cfg.train_dynamics, head_only=False, own_context_frames=TrainConfig.own_context_frames,
            own_context_fraction=TrainConfig.own_context_fraction, ema_decay=TrainConfig.ema_decay, **schedule))
        if not torque_head:
            # The vision-only variant from a trained model: its trunk and frames, the head dropped
            # (the trunk keeps what the torque loss taught it; a new run has none of that).
            if head_only:
                raise TrainingError("--head-only trains the torque head, --no-torque-head drops it: choose one")
            cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, torque_head=False))
    if resume is not None:
        resume_payload = read_checkpoint(resume)
        if resume_payload.get("stage") != stage:
            raise TrainingError(f"--resume {resume}: a {resume_payload.get('stage', 'world_model')} file, "
                                f"not a {stage} checkpoint (use {out_dir / (stage + '.pt')})")
        cfg = ModelConfig.from_dict(resume_payload["config"])  # a resumed run keeps its shapes
    elif stage == "dynamics" and not torque_head:
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, torque_head=False))
    if head_reads_command is not None and head_reads_command != cfg.dynamics.torque_reads_action:
        # Issue 14's variant (b): the head also reads the command embedding. The embedding it reads
        # has the same width either way (noise + command), so a model file's head loads for both.
        if stage != "dynamics" or resume_payload is not None:
            raise TrainingError("--head-reads-command chooses a dynamics run's torque head: give it to a new "
                                "or --init run (a resumed run keeps its head)")
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, torque_reads_action=head_reads_command))
    new_head = False
    if torque_hidden is not None and torque_hidden != cfg.dynamics.torque_hidden:
        # A torque head of another width: new weights for it, the rest as they are (from --init).
        if stage != "dynamics" or resume_payload is not None or torque_hidden < 1 or not cfg.dynamics.torque_head:
            raise TrainingError(f"--torque-hidden {torque_hidden}: the width (≥ 1) of a new or --init dynamics "
                                f"run's torque head (a resumed run keeps its head)")
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, torque_hidden=torque_hidden))
        new_head = init_payload is not None
    if (head_reads_command_features is not None
            and head_reads_command_features != cfg.dynamics.torque_reads_command_features):
        # The head's input changes width: new weights for it, the rest as they are (from --init).
        if stage != "dynamics" or resume_payload is not None or not cfg.dynamics.torque_head:
            raise TrainingError("--head-reads-command-features chooses a new or --init dynamics run's torque "
                                "head (a resumed run keeps its head)")
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(
            cfg.dynamics, torque_reads_command_features=head_reads_command_features))
        new_head = init_payload is not None
    if head_only:
        if stage != "dynamics" or init_payload is None or not cfg.dynamics.torque_head:
            raise TrainingError("--head-only trains the torque head of a trained model on its frozen trunk: "
                                "give the model with --init (a resumed run keeps its setting)")
        cfg = dataclasses.replace(cfg, train_dynamics=dataclasses.replace(cfg.train_dynamics, head_only=True))
    if own_context_frames is not None or own_context_fraction is not None:
        # How the context is made in training, not a shape: any dynamics run may set it, a resumed one too.
        if stage != "dynamics":
            raise TrainingError("--own-context and --own-context-fraction are for `train dynamics`")
        own = cfg.train_dynamics
        cfg = dataclasses.replace(cfg, train_dynamics=dataclasses.replace(
            own, own_context_frames=own.own_context_frames if own_context_frames is None else own_context_frames,
            own_context_fraction=own.own_context_fraction if own_context_fraction is None else own_context_fraction))
        try:
            cfg.validate()
        except ModelConfigError as exc:
            raise TrainingError(f"--own-context / --own-context-fraction: {exc}") from None
    if ema_decay is not None:
        # How the run's model is made, not a shape: any dynamics run may set it, a resumed one too.
        if stage != "dynamics" or not 0.0 <= ema_decay < 1.0:
            raise TrainingError(f"--ema-decay {ema_decay}: the decay in [0, 1) of a `train dynamics` run's weight "
                                f"average (0: none; e.g. 0.999, reached after ~9 000 steps of its ramp)")
        cfg = dataclasses.replace(cfg, train_dynamics=dataclasses.replace(cfg.train_dynamics, ema_decay=ema_decay))
    ae_payload = ae_path = None
    if stage == "dynamics" and resume_payload is None and init_payload is None:
        ae_path = Path(autoencoder) if autoencoder is not None else out_dir / "autoencoder.pt"
        ae_payload = read_checkpoint(ae_path, hint=f"train stage 1 first: hapticworld train autoencoder "
                                                   f"--config {cfg.name} --data {data_dir} --out {out_dir}")
        cfg = with_autoencoder_of(cfg, ModelConfig.from_dict(ae_payload["config"]), ae_path)
    train_cfg = cfg.train_autoencoder if stage == "autoencoder" else cfg.train_dynamics
    if batch_size:
        train_cfg = dataclasses.replace(train_cfg, batch_size=batch_size)
    if lr:
        train_cfg = dataclasses.replace(train_cfg, lr=lr)
    if final_lr_fraction is not None:
        train_cfg = dataclasses.replace(train_cfg, final_lr_fraction=final_lr_fraction)
    steps = steps or train_cfg.steps
    # The model file records how this stage's run trained (its flags, not the preset's defaults).
    train_cfg = dataclasses.replace(train_cfg, steps=steps)
    cfg = dataclasses.replace(cfg, **{"train_autoencoder" if stage == "autoencoder" else "train_dynamics": train_cfg})

    # Rank 0 builds the cache first so that ranks never write it at once.
    dataset = None
    if ctx.is_main:
        dataset = PlayDataset.from_directory(data_dir, cfg.data, cfg.image_size, cache_dir,
                                             log=log if show_progress else None)
    ctx.barrier()
    if dataset is None:
        dataset = PlayDataset.from_directory(data_dir, cfg.data, cfg.image_size, cache_dir)
    held_out = held_out_names(dataset.names)
    if held_out:
        raise TrainingError(f"{data_dir}: {len(held_out)} episode(s) of development or test seeds, e.g. "
                            f"{held_out[0]}: training must not see them (seed roles: hw_core/model/seeds.py); "
                            f"train on a folder of training seeds only")
    if ctx.is_main:
        log(f"{cfg.name} {stage}: {dataset}")

    torch.manual_seed(cfg.seed)  # the same initial weights on every rank (DDP broadcasts anyway)
    model = WorldModel(cfg)
    if resume_payload is not None:
        model.load_state_dict(resume_payload["state_dict"])
        if resume_payload.get("validation_split", "by path") != VALIDATION_SPLIT and ctx.is_main:
            log(f"warning: {resume} split its validation episodes {resume_payload.get('validation_split', 'by path')}; "
                f"this run splits them {VALIDATION_SPLIT}, so some of its former validation episodes train "
                f"from here on and its validation curve may jump")
        if resume_payload.get("data_fingerprint") != dataset.fingerprint and ctx.is_main:
            log(f"warning: {resume} was trained on other data (fingerprint "
                f"{resume_payload.get('data_fingerprint', '?')[:12]}, this data {dataset.fingerprint[:12]})")
    elif init_payload is not None:
        # Weights and normalisation of the model; a fresh optimiser, warm-up and step count.
        state = model_weights(init_payload)   # the model's weights (a checkpoint's average, if it keeps one)
        if new_head or not cfg.dynamics.torque_head:
            state = {k: v for k, v in state.items() if not k.startswith("dynamics.torque_head.")}
        missing, unexpected = model.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith("dynamics.torque_head.") or not new_head for k in missing):
            raise TrainingError(f"--init {init}: its weights do not fit the model it describes "
                                f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
        if new_head and ctx.is_main:
            was = init_payload["config"]["dynamics"]
            log(f"a new torque head, {cfg.dynamics.torque_hidden} wide"
                f"{', reading the command features' if cfg.dynamics.torque_reads_command_features else ''} "
                f"(the model's: {was['torque_hidden']} wide"
                f"{', reading the command features' if was.get('torque_reads_command_features') else ''})")
        if ctx.is_main:
            log(f"fine-tuning {init} (step {init_payload.get('step', 0)}, data "
                f"{init_payload.get('data_fingerprint', '?')[:12]}) on {dataset.fingerprint[:12]}")
    else:
        model.norm.set(dataset.normalisation().as_dict())
    model.data_fingerprint = dataset.fingerprint
    earlier = [payload.get("training_episodes", []) for payload in (resume_payload, init_payload) if payload]
    model.training_episodes = sorted(set().union(*earlier,
                                                 episode_digests(data_dir, dataset.train_names).values()))
    model.to(ctx.device)
    seed = cfg.seed + 1000 * ctx.rank + 7919 * (int(resume_payload["step"]) if resume_payload else 0)
    torch.manual_seed(seed)  # per-rank noise; the weights are already built

    if stage == "autoencoder":
        batches = FrameBatches(dataset.frames, dataset.rows("train"), dataset.rows("val"),
                               train_cfg.batch_size, ctx.device, seed)
    else:
        if ae_payload is not None:
            model.autoencoder.load_state_dict(_autoencoder_state(ae_payload))
            if ae_payload.get("data_fingerprint") != dataset.fingerprint and ctx.is_main:
                log(f"note: the autoencoder {ae_path} was trained on other data than this run's")
        model.autoencoder.requires_grad_(False)
        latents = encode_all(model, dataset.frames, ctx.device)
        set_initial_context(model, dataset, latents)
        norm = model.norm
        actions = episode_command_features(norm.actions(torch.from_numpy(dataset.actions).to(ctx.device)),
                                           dataset, cfg.dynamics.action_history)
        torques = norm.torques(torch.from_numpy(dataset.torques).to(ctx.device))
        # Training windows reach K frames further back where the context is partly the model's own.
        train_window = cfg.window + train_cfg.own_context_frames
        batches = WindowBatches(latents, actions, torques, dataset.window_starts("train", train_window),
                                dataset.window_starts("val", cfg.window), cfg.window,
                                train_cfg.batch_size, ctx.device, seed, train_window=train_window)

    started = time.monotonic()
    train_stage(model, stage, batches, train_cfg, steps, out_dir, ctx, resume_payload, show_progress, keep_checkpoints)
    if ctx.is_main and show_progress:
        log(f"{stage}: {steps} steps in {time.monotonic() - started:.0f} s → {out_dir / (stage + '.pt')}"
            + (f" and {out_dir / 'model.pt'}" if stage == "dynamics" else ""))
    ctx.barrier()
    return out_dir / f"{stage}.pt"


def episode_command_features(actions: torch.Tensor, dataset: PlayDataset, history: int) -> torch.Tensor:
    """Normalised commands of every row (N, 8) → each row's conditioning (N, 8·history),
    episode by episode: a frame's history never reaches into the episode before it."""
    if history == 1:
        return actions
    return torch.cat([command_features(actions[start:start + length], history, dataset.data_cfg.rate_hz)
                      for start, length in zip(dataset.starts, dataset.lengths)])


def with_autoencoder_of(cfg: ModelConfig, ae_cfg: ModelConfig, ae_path: Path) -> ModelConfig:
    """The stage-2 config: the dynamics and training of `cfg`, the autoencoder (and noise
    schedule) the stage-1 checkpoint was trained with — its shapes come with its weights."""
    if ae_cfg.autoencoder == cfg.autoencoder and ae_cfg.schedule == cfg.schedule:
        return cfg
    merged = dataclasses.replace(cfg, autoencoder=ae_cfg.autoencoder, schedule=ae_cfg.schedule)
    try:
        merged.validate()
    except ValueError as exc:
        raise TrainingError(f"{ae_path} holds an autoencoder (config {ae_cfg.name!r}) that does not fit the "
                            f"dynamics of --config {cfg.name!r}: {exc}") from None
    log(f"note: using the autoencoder shapes stored in {ae_path} (they differ from the {cfg.name!r} preset's)")
    return merged


def set_initial_context(model: WorldModel, dataset: PlayDataset, latents: torch.Tensor) -> None:
    """The first W-1 steps of the first training episode long enough: where a predictor
    starts when it is given no episode."""
    context = model.cfg.window - 1
    names = dataset.train_names or dataset.names
    for name in names:
        k = dataset.episode_index(name)
        if dataset.lengths[k] >= context:
            rows = slice(int(dataset.starts[k]), int(dataset.starts[k]) + context)
            model.initial_latents.copy_(latents[rows])
            model.initial_actions.copy_(torch.from_numpy(dataset.actions[rows]))
            return


__all__ = ["AutoencoderObjective", "DistributedContext", "DynamicsObjective", "FrameBatches",
           "ModelFileError", "STAGES", "TrainingError", "WindowBatches", "encode_all",
           "model_payload", "run_training", "setup_distributed", "train_stage"]
