"""The torque head fitted to the features of the model's own rollouts.

    hapticworld train head --init M --data TRAIN_DIR --out DIR [--episodes 240] [--segment 50] [--steps 3000]

A head trained beside the dynamics reads features of recorded context frames. At run time,
and in `eval`'s 50-step and whole-episode rollouts, the context is the model's own output, and
the features drift with it: on the development set `tiny4`'s one-step torque error (segments of
one step) is 13–15 % where its 50-step error is 14–22 %. This runs the model open-loop over
training episodes exactly as `eval` does (segments of `segment` steps from recorded context),
records at every step what the head reads (pooled mid-stack features, the embeddings, the
command features) beside the measured torque, and fits the head to those records, from its
trained weights: the trunk stays as it is, bit for bit.

The records are kept in DIR/rollout_records.pt (with the model file's digest, the episodes and
the segment), so a second run with other fitting settings skips the rollouts. 10 % of the
episodes are held out of the fit, and the loss on them is reported before and after.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable

import torch
import torch.nn.functional as F

from hw_core.model.dataset import PlayDataset, file_digest
from hw_core.model.evaluate import roll_out
from hw_core.model.progress import ProgressBar
from hw_core.model.rollout import WorldModelRunner
from hw_core.model.seeds import held_out_names
from hw_core.model.world_model import WorldModel, load_world_model, save_world_model

RECORDS_FORMAT = "hapticworld.rollout_records/1"


class HeadFitError(RuntimeError):
    """A head fit that cannot be done as asked; the message says what to change."""


def spread(names: list[str], count: int) -> list[str]:
    """`count` names spread evenly over the sorted list (every task and seed gets its share)."""
    names = sorted(names)
    if count >= len(names):
        return names
    return [names[int(i * len(names) / count)] for i in range(count)]


def record_rollouts(model: WorldModel, dataset: PlayDataset, names: list[str], segment: int,
                    log: Callable[[str], None] | None = None) -> dict[str, torch.Tensor]:
    """Open-loop rollouts over these episodes; per step what the head read and the measured
    torque (normalised): {"pooled" (N, C), "embedding" (N, E), "commands" (N, A), "torque" (N, 8),
    "episode" (N,) index into names}."""
    runner = WorldModelRunner(model)
    if not runner.reads_torque_per_step:
        raise HeadFitError("the head is fitted on the features a step reads: it needs a model with a torque "
                           "head whose steps keep the context features (the tiny config), not this one")
    dynamics = model.dynamics
    reads_commands = model.cfg.dynamics.torque_reads_command_features
    rows: list[tuple] = []

    def on_read(features, noise_emb, action_emb, commands):
        rows.append((features.mean(dim=(2, 3))[0].float().cpu(),
                     dynamics.head_embedding(noise_emb, action_emb)[0].float().cpu(),
                     commands.float().cpu() if reads_commands else torch.zeros(0)))

    runner.on_torque_read = on_read
    pooled, embedding, commands, torque, episode = [], [], [], [], []
    progress = ProgressBar(len(names)) if log else None
    for index, name in enumerate(names):
        ep = dataset.episode(name)
        n = len(ep["frames"])
        if n <= runner.context_frames:
            continue
        rows.clear()
        roll_out(runner, runner.encode_frames(ep["frames"]), ep["frames"], ep["actions"], segment)
        steps = n - runner.context_frames
        if len(rows) != steps:  # one read per predicted step, in order
            raise HeadFitError(f"{name}: {len(rows)} torque reads for {steps} steps")
        p, e, c = (torch.stack([r[i] for r in rows]) for i in range(3))
        pooled.append(p), embedding.append(e), commands.append(c)
        torque.append(model.norm.torques(torch.as_tensor(ep["torques"][runner.context_frames:], dtype=torch.float32)))
        episode.append(torch.full((steps,), index, dtype=torch.long))
        if progress:
            progress.update(index + 1, {"steps": float(sum(len(t) for t in torque))})
    if progress:
        progress.close()
    if not torque:
        raise HeadFitError(f"no episode is longer than the model's window ({runner.context_frames + 1} steps)")
    return {"pooled": torch.cat(pooled), "embedding": torch.cat(embedding), "commands": torch.cat(commands),
            "torque": torch.cat(torque), "episode": torch.cat(episode)}


def head_loss(head, records: dict[str, torch.Tensor], rows: torch.Tensor) -> torch.Tensor:
    features = records["pooled"][rows][:, :, None, None]                  # (N, C, 1, 1): pooled already
    commands = records["commands"][rows] if head.command_dim else None
    return F.mse_loss(head(features, records["embedding"][rows], commands), records["torque"][rows])


def fit_head_on_rollouts(init: Path | str, data_dir: Path | str, out_dir: Path | str, *, episodes: int = 240,
                         segment: int = 50, steps: int = 3000, batch_size: int = 256, lr: float = 3e-4,
                         cache_dir: Path | str | None = None, log: Callable[[str], None] | None = print) -> dict:
    """Everything `hapticworld train head` does; returns its summary (also DIR/head_on_rollouts.json)."""
    init, out_dir = Path(init), Path(out_dir)
    if segment < 1 or steps < 1 or episodes < 2 or batch_size < 1 or not lr > 0:
        raise HeadFitError(f"--segment {segment}, --steps {steps}, --batch-size {batch_size} must be ≥ 1, "
                           f"--episodes {episodes} ≥ 2 and --lr {lr} > 0")
    model = load_world_model(init).eval()
    if not model.has_torque_head:
        raise HeadFitError(f"{init} is a vision-only model: it has no torque head to fit")
    torch.manual_seed(model.cfg.seed)
    dataset = PlayDataset.from_directory(data_dir, model.cfg.data, model.cfg.image_size, cache_dir, log=log)
    held_out = held_out_names(dataset.names)
    if held_out:
        raise HeadFitError(f"{data_dir}: {len(held_out)} episode(s) of development or test seeds, e.g. "
                           f"{held_out[0]}: the head must not be fitted on them (seed roles: hw_core/model/seeds.py)")
    names = spread(dataset.train_names, episodes)
    out_dir.mkdir(parents=True, exist_ok=True)
    records_path = out_dir / "rollout_records.pt"
    key = {"format": RECORDS_FORMAT, "model": file_digest(init), "names": names, "segment": segment,
           "data": dataset.fingerprint}
    records = None
    if records_path.exists():
        saved = torch.load(records_path, weights_only=True)
        if {k: saved.get(k) for k in key} == key:
            records = saved["records"]
            if log:
                log(f"rollout records of {len(names)} episodes from {records_path} (same model, episodes, segment)")
    if records is None:
        if log:
            log(f"rolling {init} out over {len(names)} training episodes of {data_dir}, {segment}-step segments")
        with torch.inference_mode():
            records = record_rollouts(model, dataset, names, segment, log)
        records = {k: v.clone() for k, v in records.items()}   # out of inference mode: trainable on
        tmp = records_path.with_name(records_path.name + ".tmp")
        torch.save({**key, "records": records}, tmp)
        tmp.replace(records_path)

    # The fit: every tenth episode held out (counted from the last, so two or more episodes hold
    # one out); the head from its trained weights.
    held = records["episode"] % 10 == (len(names) - 1) % 10
    fit_rows, val_rows = torch.nonzero(~held)[:, 0], torch.nonzero(held)[:, 0]
    head = model.dynamics.torque_head
    with torch.no_grad():
        before = float(head_loss(head.eval(), records, val_rows))
    optimizer = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-4)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, steps) / steps)))
    generator = torch.Generator().manual_seed(model.cfg.seed)
    progress = ProgressBar(steps) if log else None
    head.train()
    running = 0.0
    with torch.enable_grad():
        for step in range(1, steps + 1):
            batch = fit_rows[torch.randint(0, len(fit_rows), (batch_size,), generator=generator)]
            loss = head_loss(head, records, batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            running += float(loss.detach())
            if progress and (step % 100 == 0 or step == steps):
                progress.update(step, {"tau": running / (100 if step % 100 == 0 else step % 100)}, force=step == steps)
                running = 0.0
    if progress:
        progress.close()
    head.eval()
    with torch.no_grad():
        after = float(head_loss(head, records, val_rows))
    path = save_world_model(model, out_dir / "model.pt", stage="world_model")
    summary = {"model": str(path), "init": str(init), "data": str(data_dir), "episodes": len(names),
               "segment": segment, "records": int(len(records["torque"])), "held_out_steps": int(len(val_rows)),
               "fit_steps": steps, "batch_size": batch_size, "lr": lr,
               "held_out_loss_before": before, "held_out_loss_after": after}
    (out_dir / "head_on_rollouts.json").write_text(json.dumps(summary, indent=2) + "\n")
    if log:
        log(f"held-out rollout torque loss (normalised MSE): {before:.4f} before, {after:.4f} after → {path}")
    return summary


__all__ = ["HeadFitError", "fit_head_on_rollouts", "record_rollouts", "spread"]
