"""`hapticworld train policy`: the ACT policy trained on a folder of episodes (data.py).

Random batches of samples of the training episodes (the split by name of
hw_core.model.dataset.split_names: validation episodes never train), AdamW, ACT's loss (act.py).
A progress bar on stderr; every `checkpoint_every` steps and at the end `<out>/policy.pt`
(checkpoint.py) with the validation L1 at z = 0 (what inference runs), and a learning-curve
plot `<out>/policy_curves.png`. `--resume CKPT` continues from its step, optimiser and random
state to `--steps` in all (the model's config comes from the checkpoint).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from hw_core.policy.act import ACTPolicy, frames_to_input
from hw_core.policy.checkpoint import load_policy, read_checkpoint, save_checkpoint
from hw_core.policy.config import PolicyConfig, TrainConfig
from hw_core.policy.data import (ChunkSamples, PolicyDataError, PolicyEpisode, instruction_vocabulary, load_episodes,
                                 trim_idle_start)


class PolicyTrainingError(RuntimeError):
    pass


def _batch(samples: ChunkSamples, idx: np.ndarray, device) -> tuple[torch.Tensor, ...]:
    return (frames_to_input(samples.frames[idx]).to(device),
            torch.from_numpy(samples.q[idx]).to(device), torch.from_numpy(samples.tau[idx]).to(device),
            torch.from_numpy(samples.chunks[idx]).to(device), torch.from_numpy(samples.pad[idx]).to(device),
            torch.from_numpy(samples.instruction[idx]).to(device))


def shift_frames(image: torch.Tensor, shift_px: int, gen: torch.Generator) -> torch.Tensor:
    """(B, 3, S, S) → the same frames, each moved by its own random (dx, dy) in [-shift_px,
    shift_px], the edges repeated into the uncovered border."""
    if shift_px <= 0:
        return image
    b, _, s, _ = image.shape
    padded = torch.nn.functional.pad(image, (shift_px,) * 4, mode="replicate")
    offsets = torch.randint(0, 2 * shift_px + 1, (b, 2), generator=gen)
    return torch.stack([padded[i, :, y:y + s, x:x + s] for i, (x, y) in enumerate(offsets.tolist())])


def split_episodes(episodes: list[PolicyEpisode], val_fraction: float) -> tuple[list, list]:
    from hw_core.model.dataset import split_names

    train_names, val_names = split_names([e.name for e in episodes], val_fraction)
    by_name = {e.name: e for e in episodes}
    return [by_name[n] for n in train_names], [by_name[n] for n in val_names]


def data_fingerprint(episodes: list[PolicyEpisode]) -> str:
    digest = hashlib.sha256()
    for e in episodes:
        digest.update(e.name.encode() + b"\0" + str(len(e.frames)).encode())
        digest.update(np.ascontiguousarray(e.actions).tobytes())
    return digest.hexdigest()[:16]


@torch.no_grad()
def validation_l1(policy: ACTPolicy, samples: ChunkSamples, batches: int, batch_size: int, device) -> float:
    """Mean L1 of the normalised chunk at z = 0 (inference) over the first batches of samples."""
    if not len(samples):
        return float("nan")
    policy.eval()
    total, count = 0.0, 0
    for b in range(batches):
        idx = np.arange(b * batch_size, min((b + 1) * batch_size, len(samples)))
        if not len(idx):
            break
        image, q, tau, chunks, pad, told = _batch(samples, idx, device)
        pred, _, _ = policy(image, q, tau, instruction=told if policy.cfg.instructions else None)
        real = (~pad).unsqueeze(-1).float()
        total += float(((pred - policy.target_n(q, chunks)).abs() * real).sum())
        count += float(real.sum()) * chunks.shape[-1]
    policy.train()
    return total / max(count, 1.0)


def train_policy(data_dir: Path | str, out_dir: Path | str, cfg: PolicyConfig | None = None,
                 train_cfg: TrainConfig | None = None, resume: Path | str | None = None,
                 device: str = "cpu", label: str = "any", episodes: list[PolicyEpisode] | None = None,
                 log=print, progress=True) -> Path:
    """Train (or resume) and return the checkpoint's path. `episodes` may be given directly
    (tests); otherwise they are read from `data_dir`."""
    from hw_core.model.device import resolve_device
    from hw_core.model.progress import ProgressBar, plot_learning_curves

    dev = resolve_device(device)
    out_dir = Path(out_dir)
    train_cfg = train_cfg or TrainConfig()
    blob = None
    if resume is not None:
        policy, blob = load_policy(resume, dev)
        if "optimizer" not in blob:
            raise PolicyTrainingError(f"{resume} holds no optimiser state (a shipped policy): resume from "
                                      f"its training run's policy.pt, or train afresh")
        cfg = policy.cfg
        # A checkpoint from before idle starts were left out was trained on them: it goes on so.
        saved = TrainConfig(**{"idle_start_rad": 0.0, **blob.get("train", {})})
        saved.steps = train_cfg.steps  # only the total may change on a resume
        train_cfg = saved
    else:
        cfg = cfg or PolicyConfig()
    if episodes is None:
        episodes = load_episodes(data_dir, cfg.image_size, label=label, log=log)
    if blob is not None and not cfg.instructions and len({e.instruction for e in episodes if e.instruction}) > 1:
        log("note: these episodes were told different things, but the checkpoint has no instruction input; "
            "it goes on without one (train afresh for a policy that is told)")
    if blob is None:
        try:
            cfg = replace(cfg, instructions=instruction_vocabulary(episodes))
        except PolicyDataError as exc:
            raise PolicyTrainingError(str(exc)) from None
        if cfg.instruction_film and not cfg.instructions:
            log("note: instruction FiLM asked for, but these episodes were told one thing or nothing: "
                "the policy has no instruction input")
        policy = ACTPolicy(cfg).to(dev)
    before = sum(len(e.actions) for e in episodes)
    episodes = [trim_idle_start(e, train_cfg.idle_start_rad) for e in episodes]
    if sum(len(e.actions) for e in episodes) < before:
        log(f"idle starts left out: {before - sum(len(e.actions) for e in episodes)} of {before} steps "
            f"(before each episode first moves {train_cfg.idle_start_rad:g} rad)")
    train_eps, val_eps = split_episodes(episodes, train_cfg.val_fraction)
    try:
        train_set = ChunkSamples(train_eps, cfg.chunk, cfg.instructions, reads_torque=not cfg.image_only)
        val_set = ChunkSamples(val_eps, cfg.chunk, cfg.instructions, reads_torque=not cfg.image_only)
    except PolicyDataError as exc:
        raise PolicyTrainingError(str(exc)) from None
    if not len(train_set):
        raise PolicyTrainingError("no training samples (every training episode is shorter than 2 steps)")
    fingerprint = data_fingerprint(episodes)
    if blob is None:
        policy.set_normalisation(**{k: torch.from_numpy(v) for k, v in train_set.normalisation().items()})
    elif blob.get("data", {}).get("fingerprint") not in (None, fingerprint):
        log(f"note: resuming on other data than the checkpoint's (fingerprint {fingerprint} "
            f"vs {blob['data']['fingerprint']}); the normalisation stays the checkpoint's")
    log(f"policy {cfg.name}{' (image only)' if cfg.image_only else ''}: {policy.parameter_count:,} parameters, "
        f"{len(train_eps)} training episodes ({len(train_set)} samples), {len(val_eps)} validation "
        f"({len(val_set)}), chunk {cfg.chunk}, on {dev}"
        + (f"; told {', '.join(map(repr, cfg.instructions))}" if cfg.instructions else ""))

    optimiser = torch.optim.AdamW(policy.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    gen = torch.Generator()
    gen.manual_seed(train_cfg.seed)
    if blob is None:
        torch.manual_seed(train_cfg.seed)
    step, history = 0, {"step": [], "loss": [], "l1": [], "kl": [], "val_step": [], "val_l1": []}
    if blob is not None:
        optimiser.load_state_dict(blob["optimizer"])
        step, history = int(blob["step"]), blob.get("history", history)
        if "rng" in blob:
            gen.set_state(blob["rng"])
        log(f"resumed from {resume} at step {step}")
    if step >= train_cfg.steps:
        raise PolicyTrainingError(f"the checkpoint is at step {step}, already ≥ --steps {train_cfg.steps}")

    path = out_dir / "policy.pt"

    def checkpoint():
        val = validation_l1(policy, val_set, train_cfg.val_batches, train_cfg.batch_size, dev)
        history["val_step"].append(step)
        history["val_l1"].append(val)
        save_checkpoint(path, policy, train=train_cfg.to_dict(), optimizer=optimiser.state_dict(), step=step,
                        history=history, rng=gen.get_state(),
                        data={"source": str(data_dir), "episodes": [e.name for e in episodes],
                              "train_episodes": [e.name for e in train_eps], "samples": len(train_set),
                              "fingerprint": fingerprint, "kinds": sorted({e.kind for e in episodes})})
        return val

    bar = ProgressBar(train_cfg.steps, start=step) if progress else None
    policy.train()
    started = time.monotonic()
    running = {}
    while step < train_cfg.steps:
        idx = torch.randint(len(train_set), (min(train_cfg.batch_size, len(train_set)),), generator=gen).numpy()
        image, q, tau, chunks, pad, told = _batch(train_set, idx, dev)
        loss, parts = policy.loss(shift_frames(image, train_cfg.shift_px, gen), q, tau, chunks, pad,
                                  told if cfg.instructions else None)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), train_cfg.grad_clip)
        optimiser.step()
        step += 1
        running = {k: 0.9 * running.get(k, v) + 0.1 * v for k, v in parts.items()} if running else dict(parts)
        if step % 10 == 0 or step == train_cfg.steps:
            history["step"].append(step)
            for k in ("loss", "l1", "kl"):
                history[k].append(parts[k])
        if bar:
            bar.update(step, running, force=step == train_cfg.steps)
        if step % train_cfg.checkpoint_every == 0 and step < train_cfg.steps:
            checkpoint()
    if bar:
        bar.close()
    val = checkpoint()
    log(f"step {step}: train loss {running.get('loss', float('nan')):.4f} (l1 {running.get('l1', float('nan')):.4f}, "
        f"kl {running.get('kl', float('nan')):.4f}), validation l1 at z=0 {val:.4f}; "
        f"{time.monotonic() - started:.0f} s; saved {path}")
    try:
        plot_learning_curves({k: v for k, v in history.items() if k != "kl"}, out_dir / "policy_curves.png",
                             f"policy {cfg.name}: {step} steps")
    except Exception as exc:  # noqa: BLE001 - a plot is not worth a failed training
        log(f"note: no learning-curve plot ({exc})")
    (out_dir / "policy.json").write_text(json.dumps(
        {"step": step, "config": cfg.to_dict(), "train": train_cfg.to_dict(), "validation_l1": val,
         "episodes": len(episodes), "samples": len(train_set), "fingerprint": fingerprint}, indent=2))
    return path


__all__ = ["PolicyTrainingError", "read_checkpoint", "train_policy"]
