"""A policy checkpoint: one torch file with everything to rebuild, run and resume the policy.

    {"format": "hapticworld-policy", "version": 1,
     "config": PolicyConfig as a dict, "train": TrainConfig as a dict,
     "model": state_dict (normalisation buffers included), "optimizer": its state_dict,
     "step": optimiser steps done, "history": learning curves, "data": {source, episodes, samples},
     "rng": torch's CPU generator state}
Written atomically (a temporary file, then a rename): a killed training leaves the previous one.
Loaded with torch.load(weights_only=True): plain tensors, numbers, strings, lists, dicts.

A shipped policy (`ship_policy`, `models/policies/<task>/policy.pt`) leaves out what only a
resume needs (optimiser, random state) and stores its weights as float16 (the normalisation
buffers stay float32); `load_policy` runs it in float32.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

from hw_core.policy.act import ACTPolicy
from hw_core.policy.config import PolicyConfig, PolicyConfigError

FORMAT = "hapticworld-policy"
VERSION = 1


class PolicyFileError(RuntimeError):
    """A file that is not a readable policy checkpoint; says which and why."""


def save_checkpoint(path: Path | str, policy: ACTPolicy, **extra) -> Path:
    path = Path(path)
    blob = {"format": FORMAT, "version": VERSION, "config": policy.cfg.to_dict(),
            "model": policy.state_dict(), **extra}
    return _write(blob, path)


def _write(blob: dict, path: Path) -> Path:
    """Atomically: a temporary file of this writer's own beside it, on disk, then a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, prefix=path.name + ".", suffix=".tmp", delete=False) as f:
        tmp = Path(f.name)
        try:
            torch.save(blob, f)
            f.flush()
            os.fsync(f.fileno())
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, path)
    return path


def read_checkpoint(path: Path | str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy checkpoint")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same error to the user
        raise PolicyFileError(f"{path}: not a readable policy checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise PolicyFileError(f"{path}: not a HapticWorld policy (a world model is loaded with "
                              f"[inference.learned] model, not as a policy)")
    if blob.get("version") != VERSION:
        raise PolicyFileError(f"{path}: policy file version {blob.get('version')}, this code reads {VERSION}")
    return blob


def ship_policy(checkpoint: Path | str, out: Path | str) -> Path:
    """A copy of a policy checkpoint to ship (see the module's docstring)."""
    if Path(out).resolve() == Path(checkpoint).resolve():
        raise PolicyFileError(f"{out}: shipping a policy over its own training checkpoint would drop the "
                              f"optimiser a --resume needs: ship it to another file")
    blob = read_checkpoint(checkpoint)
    buffers = {"q_mean", "q_std", "tau_mean", "tau_std", "delta_mean", "delta_std"}
    blob["model"] = {k: v.half() if v.is_floating_point() and k not in buffers else v
                     for k, v in blob["model"].items()}
    for key in ("optimizer", "rng"):
        blob.pop(key, None)
    return _write(blob, Path(out))


def shipped_policy_path(task: str) -> Path:
    """Where the shipped policy of a task lives: models/policies/<task>/policy.pt (its card beside it)."""
    from hw_core.paths import MODELS

    return MODELS / "policies" / task / "policy.pt"


def load_policy(path: Path | str, device: str | torch.device = "cpu") -> tuple[ACTPolicy, dict]:
    """The policy in eval mode on `device`, and the checkpoint's dict (step, data, history …)."""
    blob = read_checkpoint(path)
    try:
        policy = ACTPolicy(PolicyConfig.from_dict(blob["config"]))
        policy.load_state_dict(blob["model"])
    except (PolicyConfigError, KeyError, RuntimeError) as exc:
        raise PolicyFileError(f"{path}: {exc}") from None
    return policy.to(device).eval(), blob
