"""The commands-only torque baseline: what the leader's commands alone tell about the torque.

    hapticworld baseline --data TRAIN_DIR --eval HELDOUT_DIR [--history 8] [--steps 6000] [--json]

An MLP from a step's command features — the world model's own (dynamics.command_features:
the command and its rates over the history−1 steps before it) — to the follower's 8 torques,
trained on the training split of TRAIN_DIR and scored with `eval`'s torque figures on the
steps of HELDOUT_DIR that `eval` predicts (all but each episode's first W−1). The world model
also sees the frames, and so whether a contact is happening; the gap between its figures and
these is what the frames add. A control to read any torque figure against, and the quickest
way to see how much command history a task's torque needs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from hw_core.model.blocks import mlp
from hw_core.model.config import ModelConfig, TrainConfig, get_config
from hw_core.model.dataset import PlayDataset
from hw_core.model.evaluate import EvaluationError, torque_figures
from hw_core.model.progress import ProgressBar
from hw_core.model.train import episode_command_features, learning_rate_factor


def command_features_of(dataset: PlayDataset, norm, history: int) -> torch.Tensor:
    """Every row's command features (N, 8·history), normalised as the training set's."""
    actions = torch.from_numpy((dataset.actions - norm.action_mean) / norm.action_std).float()
    return episode_command_features(actions, dataset, history)


def command_baseline(train_dir: Path | str, eval_dir: Path | str, *, history: int = 8, steps: int = 6000,
                     hidden: int = 256, batch_size: int = 256, lr: float = 1e-3,
                     final_lr_fraction: float = 0.02, episodes: str = "all",
                     cfg: ModelConfig | None = None, cache_dir: Path | str | None = None, seed: int = 0,
                     show_progress: bool = True) -> dict:
    """Fit the baseline on TRAIN_DIR's training split, score it on EVAL_DIR; the figures as a dict."""
    if history < 1 or steps < 1:
        raise EvaluationError(f"--history {history} and --steps {steps} must both be ≥ 1")
    if episodes not in ("val", "all"):
        raise EvaluationError(f"--episodes {episodes!r}: use val or all")
    cfg = cfg or get_config("tiny")  # only its data layout: topics, rate, window
    train = PlayDataset.from_directory(train_dir, cfg.data, cfg.image_size, cache_dir)
    held = PlayDataset.from_directory(eval_dir, cfg.data, cfg.image_size, cache_dir)
    names = held.val_names if episodes == "val" else held.names
    if not names:
        raise EvaluationError(f"{eval_dir}: no held-out episodes; use --episodes all")
    norm = train.normalisation()
    rows = torch.from_numpy(train.rows("train"))
    x = command_features_of(train, norm, history)
    y = torch.from_numpy((train.torques - norm.tau_mean) / norm.tau_std).float()

    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = mlp([x.shape[1], hidden, hidden, 8])
    optimizer = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    # Annealed as the world model's final runs are, so that the control is as well trained.
    schedule = TrainConfig(lr=lr, warmup_steps=1, final_lr_fraction=final_lr_fraction)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, learning_rate_factor(schedule, 0, steps))
    progress = ProgressBar(steps) if show_progress else None
    running, count = 0.0, 0
    for step in range(1, steps + 1):
        batch = rows[torch.randint(0, len(rows), (batch_size,), generator=generator)]
        loss = nn.functional.mse_loss(net(x[batch]), y[batch])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        running, count = running + float(loss.detach()), count + 1
        if progress and (step % 100 == 0 or step == steps):
            progress.update(step, {"tau": running / count}, force=step == steps)
            running, count = 0.0, 0
    if progress:
        progress.close()

    context = cfg.window - 1
    x_held = command_features_of(held, norm, history)
    with torch.no_grad():
        predicted = net(x_held).numpy() * norm.tau_std + norm.tau_mean
    series = []
    for name in names:
        k = held.episode_index(name)
        rows_k = slice(held.starts[k], held.starts[k] + held.lengths[k])
        tau_hat = predicted[rows_k].astype(np.float64)
        tau_hat[:context] = np.nan  # the steps `eval` does not predict either
        series.append((held.torques[rows_k], tau_hat))
    figures = torque_figures(series)
    if not figures:
        raise EvaluationError(f"{eval_dir}: every held-out episode is shorter than {cfg.window} steps")
    return {"baseline": "commands", "history": history, "steps": steps, "train_data": str(train_dir),
            "train_episodes": len(train.train_names), "data": str(eval_dir), "episodes": len(names),
            "episode_split": episodes, **figures}


def format_baseline(result: dict) -> str:
    lines = [f"commands-only MLP (history {result['history']}, {result['steps']} steps, "
             f"{result['train_episodes']} training episodes of {result['train_data']})",
             f"  held-out episodes      {result['episodes']} ({result['episode_split']}) of {result['data']}",
             f"  torque RMSE            {result['torque_rmse_nm']:.3f} N·m",
             f"  normalised RMSE (mean) {result['torque_nrmse_mean_pct']:.2f} %",
             "  RMSE/peak per joint [%] " + " ".join("n/a" if v is None else f"{v:.2f}"
                                                   for v in result["torque_nrmse_per_joint_pct"])]
    return "\n".join(lines)


__all__ = ["command_baseline", "command_features_of", "format_baseline"]
