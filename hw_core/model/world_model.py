"""The whole world model (autoencoder + dynamics with torque head) and its checkpoint file.

A model file (`model.pt`) holds everything inference needs and nothing it does not: the
config, the weights, the normalisation of actions and torques, the data fingerprint and step
it was trained to, and an initial context (the first frames of a training episode, as
latents) so that a predictor can start without an episode at hand. Training checkpoints add
the optimiser state (train.py). Files load with `torch.load(weights_only=True)`: only
tensors, numbers, strings, lists and dicts inside.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from hw_core.model.autoencoder import Autoencoder
from hw_core.model.config import N_JOINTS, ModelConfig
from hw_core.model.dynamics import DynamicsModel
from hw_core.model.schedule import NoiseSchedule

MODEL_FORMAT = "hapticworld.world_model/1"


class ModelFileError(RuntimeError):
    """A model or checkpoint file is missing, unreadable, or of the wrong kind."""


class Normalisation(nn.Module):
    """Per-joint mean/std of commanded positions and of measured torques (buffers, so they
    live in the state dict and travel with the weights)."""

    def __init__(self):
        super().__init__()
        self.register_buffer("action_mean", torch.zeros(N_JOINTS))
        self.register_buffer("action_std", torch.ones(N_JOINTS))
        self.register_buffer("tau_mean", torch.zeros(N_JOINTS))
        self.register_buffer("tau_std", torch.ones(N_JOINTS))

    def set(self, stats: dict[str, np.ndarray]) -> None:
        for key in ("action_mean", "action_std", "tau_mean", "tau_std"):
            getattr(self, key).copy_(torch.as_tensor(np.asarray(stats[key]), dtype=torch.float32))

    def as_dict(self) -> dict[str, list[float]]:
        return {key: getattr(self, key).tolist() for key in ("action_mean", "action_std", "tau_mean", "tau_std")}

    def actions(self, q: torch.Tensor) -> torch.Tensor:      # N·m / rad in → normalised, (..., 8)
        return (q - self.action_mean) / self.action_std

    def torques(self, tau: torch.Tensor) -> torch.Tensor:
        return (tau - self.tau_mean) / self.tau_std


class WorldModel(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.schedule = NoiseSchedule(cfg.schedule)
        self.autoencoder = Autoencoder(cfg.autoencoder, self.schedule)
        self.dynamics = DynamicsModel(cfg.dynamics)
        self.norm = Normalisation()
        context = cfg.window - 1
        size, channels = cfg.dynamics.latent_size, cfg.dynamics.latent_channels
        # Where a predictor starts when it is given nothing else (set by training).
        self.register_buffer("initial_latents", torch.zeros(context, channels, size, size))
        self.register_buffer("initial_actions", torch.zeros(context, N_JOINTS))  # raw q, rad
        self.data_fingerprint = ""
        # episode_digest of every episode the model was trained on (its runs' training splits);
        # empty for a model file written before models recorded them.
        self.training_episodes: list[str] = []
        self.step = 0

    @property
    def has_torque_head(self) -> bool:
        return self.dynamics.torque_head is not None

    def parameter_counts(self) -> dict[str, int]:
        def count(module):
            return sum(p.numel() for p in module.parameters()) if module is not None else 0
        head = count(self.dynamics.torque_head)
        return {"total": count(self),
                "encoder": count(self.autoencoder.encoder),
                "decoder": count(self.autoencoder.decoder),
                "dynamics": count(self.dynamics) - head,
                "torque_head": head}


# ----------------------------------------------------------------------------- files
def model_payload(model: WorldModel) -> dict:
    """What a model file holds (training checkpoints add their own keys)."""
    return {"format": MODEL_FORMAT,
            "config": model.cfg.to_dict(),
            "state_dict": model.state_dict(),
            "normalisation": model.norm.as_dict(),
            "data_fingerprint": model.data_fingerprint,
            "training_episodes": list(model.training_episodes),
            "step": model.step}


def save_world_model(model: WorldModel, path: Path | str, **extra) -> Path:
    """Write a model file atomically (a crash never leaves half a model under the name)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({**model_payload(model), **extra}, tmp)
    tmp.replace(path)
    return path


def read_checkpoint(path: Path | str, hint: str = "") -> dict:
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"model file {path} does not exist" + (f" ({hint})" if hint else ""))
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a bad file: name the file
        raise ModelFileError(f"model file {path} cannot be read: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path} is not a HapticWorld world-model file")
    return payload


def model_weights(payload: dict) -> dict:
    """The weights of the model a file holds: a training checkpoint that keeps a weight average
    (`train dynamics --ema-decay`) holds the model as its average, as its model.pt does; its own
    `state_dict` is the weights to go on training from (--resume)."""
    average = payload.get("weight_average")
    return {**payload["state_dict"], **average["average"]} if average else payload["state_dict"]


def world_model_from_payload(payload: dict) -> WorldModel:
    model = WorldModel(ModelConfig.from_dict(payload["config"]))
    model.load_state_dict(model_weights(payload))
    model.data_fingerprint = payload.get("data_fingerprint", "")
    model.training_episodes = list(payload.get("training_episodes", []))
    model.step = int(payload.get("step", 0))
    return model.eval()


def load_world_model(path: Path | str, hint: str = "") -> WorldModel:
    """A model file (model.pt or a dynamics checkpoint) → WorldModel in eval mode, on CPU."""
    payload = read_checkpoint(path, hint)
    if payload.get("stage", "world_model") == "autoencoder":
        raise ModelFileError(f"{path} is a stage-1 (autoencoder) checkpoint; train the dynamics "
                             f"on it first: hapticworld train dynamics --autoencoder {path} …")
    return world_model_from_payload(payload)
