"""World-model configs: plain dataclasses, two named presets (`tiny`, `iws`).

A config travels inside every checkpoint (`to_dict` / `from_dict`), so a saved model always
rebuilds with the shapes it was trained with. Figures for `iws` follow
`reference/iws_world_model_facts.md`; `tiny` is sized to step at ≥ 10 Hz on two CPU cores.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

N_JOINTS = 8  # 7 arm joints + gripper (schemas.N_JOINTS; kept here so the model stays pure)


class ModelConfigError(ValueError):
    pass


@dataclass
class DataConfig:
    """Which topics of an episode make the training set, and on which time grid."""

    image_topic: str = "/camera/head/image"
    action_topic: str = "/follower/cmd"        # field `q`: the commanded joint positions
    action_fallback_topic: str = "/leader/state"  # field `q`, when an episode has no follower/cmd
    torque_topic: str = "/follower/state"      # field `tau`: measured follower torques
    rate_hz: float = 10.0                      # the world step
    window: int = 10                           # frames per training window (context + newest)
    val_fraction: float = 0.1                  # episodes held out, chosen from their names
    # Floors of the normalisation stds, so that a joint that never moves (an idle gripper)
    # does not turn a hundredth of a N·m into a huge normalised error.
    min_action_std: float = 0.01               # rad
    min_torque_std: float = 0.05               # N·m


@dataclass
class ScheduleConfig:
    """The discrete noise schedule shared by decoder and dynamics (see schedule.py)."""

    timesteps: int = 1000                      # T: noise levels 0 (clean) … T-1 (pure noise)
    sigmoid_start: float = -3.0                # the sigmoid schedule's range and temperature
    sigmoid_end: float = 3.0
    sigmoid_tau: float = 1.0
    noise_clip: float = 6.0                    # ε is clipped to ±noise_clip


@dataclass
class AutoencoderConfig:
    image_size: int = 64                       # square RGB frames (stored BGR, as cv2 reads them)
    latent_channels: int = 4
    # Encoder: 5 conv layers (3×3 + SiLU), two of them stride 2 → 1/4 resolution.
    encoder_width: int = 16
    # Decoder: a consistency-model UNet over images, conditioned on the upsampled latent.
    decoder_channels: int = 32                 # model channels
    decoder_mult: tuple[int, ...] = (1, 2)     # width multipliers per resolution level
    decoder_res_blocks: int = 1                # residual blocks per level
    decoder_attention_ds: tuple[int, ...] = ()  # downsample factors that get self-attention
    decoder_head_channels: int = 32            # channels per attention head
    decoder_dropout: float = 0.0
    # How the latent enters the UNet besides input concatenation: "light" (one small conv per
    # level, zero-initialised) or "controlnet" (a trainable copy of the down path + middle whose
    # outputs are added to the skips through zero-initialised 1×1 convs).
    decoder_injection: str = "light"
    decoder_patch_size: int = 1                # >1: the UNet runs on p×p pixel blocks (pixel unshuffle)
    decoder_train_steps: int = 3               # the step grid it is trained on (T-1 → … → 0)
    decoder_sample_steps: int = 1              # steps at inference (1 … decoder_train_steps)


@dataclass
class DynamicsConfig:
    latent_channels: int = 4
    latent_size: int = 16                      # = image_size / 4
    dim: int = 32                              # width of level 1; level i has dim·mult[i]
    mult: tuple[int, ...] = (1, 2)
    res_blocks: int = 1                        # residual blocks per level (down and up)
    heads: int = 2
    head_dim: int = 32
    linear_attention_levels: tuple[int, ...] = (0,)  # levels (0-based) using linear spatial attention
    middle_linear_attention: bool = False      # the middle block's spatial attention linear too
    spatial_attention_levels: tuple[int, ...] = (0, 1)  # levels with a spatial attention block
    temporal_attention_levels: tuple[int, ...] = (0, 1)  # levels with a temporal attention block
    # False: the up path has no temporal attention, so it mixes no frames and runs on the
    # newest frame alone (the only frame whose output is used) — ~10× less up-path work.
    up_temporal_attention: bool = True
    emb_dim: int = 128                         # noise-level and action embedding width
    action_hidden: tuple[int, ...] = (64, 128, 128)  # action MLP: N_JOINTS·action_history → … → emb_dim
    # Commands each frame is conditioned on: its own and, for > 1, the rates of change over
    # the action_history-1 steps before it. The follower's torque follows its tracking error,
    # i.e. how fast the command moves, which one command alone does not tell.
    action_history: int = 1
    dropout: float = 0.0
    torque_head: bool = True                   # False builds the vision-only variant
    torque_hidden: int = 64                    # hidden width of the torque MLP
    # False (the paper's head): the head reads the pooled mid-stack features and the noise-level
    # embedding alone, so every bit of torque it predicts has come through the trunk, which sees
    # the scene. True adds the command embedding (noise levels + command, summed as the FiLM
    # layers see them): a direct path from the command to the torque, which has to earn its
    # place against the paper's head (docs/world_model.md; the first `wipe` model used it).
    torque_reads_action: bool = False
    # True: the head also reads the frame's command features themselves (the normalised command
    # and its rates, N_JOINTS·action_history numbers: what the commands-only baseline reads),
    # beside the pooled features. With them the head can do whatever the commands alone can,
    # and what the trunk adds is what it sees (the probes and the trunk ablation tell).
    torque_reads_command_features: bool = False
    context_noise_level: int = 15              # label of context frames at inference
    train_context_noise_max: int = 100         # training: context noised at t = s ∈ [1, this)
    train_steps: int = 1                       # step grid it is trained on (1: T-1 → 0 only)
    sample_steps: int = 1                      # steps at inference


@dataclass
class TrainConfig:
    """One stage's optimiser and loop (AdamW as in the facts file)."""

    lr: float = 8e-5
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 1000
    # The learning rate at a run's last step as a fraction of `lr`: 1 keeps it constant after
    # warm-up; below 1 it follows a half cosine down to lr·final_lr_fraction over the run's
    # steps (from the step it starts or resumes at) — the anneal that settles a model's last
    # figures.
    final_lr_fraction: float = 1.0
    grad_clip: float = 1.0
    batch_size: int = 4
    steps: int = 20000
    checkpoint_every: int = 1000
    log_every: int = 50                        # history points (learning curve)
    val_every: int = 500
    val_batches: int = 4
    # Train the torque head alone on the frozen trunk (`train dynamics --init M --head-only`):
    # a readout refit, one forward pass of the trunk a step and no backward through it.
    head_only: bool = False
    # Stage 2, "own context": the last `own_context_frames` context frames of a fraction
    # `own_context_fraction` of each batch's windows are the model's own rollout (made without
    # gradient from the recorded frames before them, exactly as a run-time step makes them)
    # instead of recorded ones, while the newest frame and every torque target stay recorded. At
    # run time the context is always the model's own output; a model trained on recorded context
    # only drifts from what it was trained on (models/tiny4/README.md). 0: recorded context only.
    # With K > 0 every training window is T + K long (the recorded share too), so an episode's
    # first K windows from rest, and episodes shorter than T + K steps, are not trained on.
    own_context_frames: int = 0
    own_context_fraction: float = 0.5
    # Stage 2: the decay of an exponential moving average of the weights, what the run's
    # model.pt files hold (hw_core/model/weight_average.py); 0: the weights as trained.
    ema_decay: float = 0.0


@dataclass
class ModelConfig:
    name: str = "tiny"
    data: DataConfig = field(default_factory=DataConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    autoencoder: AutoencoderConfig = field(default_factory=AutoencoderConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    train_autoencoder: TrainConfig = field(default_factory=TrainConfig)
    train_dynamics: TrainConfig = field(default_factory=TrainConfig)
    seed: int = 0                              # model init and the predictor's noise

    @property
    def image_size(self) -> int:
        return self.autoencoder.image_size

    @property
    def window(self) -> int:
        return self.data.window

    def validate(self) -> None:
        ae, dyn = self.autoencoder, self.dynamics

        def bad(key, why):
            raise ModelConfigError(f"model config {self.name!r}: {key}: {why}")

        if ae.image_size % 4:
            bad("autoencoder.image_size", f"{ae.image_size} is not a multiple of 4")
        if dyn.latent_size * 4 != ae.image_size:
            bad("dynamics.latent_size", f"{dyn.latent_size} should be image_size/4 = {ae.image_size // 4}")
        if dyn.latent_channels != ae.latent_channels:
            bad("dynamics.latent_channels", "must equal autoencoder.latent_channels")
        if ae.image_size % (ae.decoder_patch_size * 2 ** (len(ae.decoder_mult) - 1)):
            bad("autoencoder.decoder_mult", "too many levels for the image size")
        if ae.decoder_injection not in ("light", "controlnet"):
            bad("autoencoder.decoder_injection", f"{ae.decoder_injection!r} (known: light, controlnet)")
        if not 1 <= ae.decoder_sample_steps <= ae.decoder_train_steps:
            bad("autoencoder.decoder_sample_steps", "must be in [1, decoder_train_steps]")
        if not 1 <= dyn.sample_steps <= dyn.train_steps:
            bad("dynamics.sample_steps", "must be in [1, train_steps]")
        if dyn.action_history < 1:
            bad("dynamics.action_history", "must be ≥ 1")
        if self.data.window < 2:
            bad("data.window", "needs at least one context frame and the newest")
        if not 0 < dyn.context_noise_level < dyn.train_context_noise_max <= self.schedule.timesteps:
            bad("dynamics.context_noise_level", "must lie in (0, train_context_noise_max)")
        own = self.train_dynamics
        if not 0 <= own.own_context_frames < self.data.window:
            bad("train_dynamics.own_context_frames", f"{own.own_context_frames}: must lie in [0, window − 1 = "
                f"{self.data.window - 1}] (it replaces context frames, never the newest)")
        if not 0.0 <= own.own_context_fraction <= 1.0:
            bad("train_dynamics.own_context_fraction", f"{own.own_context_fraction}: a fraction of the batch, in [0, 1]")
        for level in (*dyn.linear_attention_levels, *dyn.spatial_attention_levels,
                      *dyn.temporal_attention_levels):
            if not 0 <= level < len(dyn.mult):
                bad("dynamics.*attention_levels", f"level {level} does not exist")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return _build(cls, data, "")


def _build(cls, data: dict, where: str):
    """A dataclass from a dict (what `to_dict` or a JSON file gives), tuples restored."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise ModelConfigError(f"model config: unknown key {where}{key} (known: {', '.join(fields)})")
        default = getattr(cls(), key)
        if dataclasses.is_dataclass(default):
            kwargs[key] = _build(type(default), value, f"{where}{key}.")
        elif isinstance(default, tuple):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


# ----------------------------------------------------------------------------- presets
def tiny() -> ModelConfig:
    """64×64 frames, 16×16×4 latents; steps at ≥ 10 Hz on two CPU cores (batch 1).

    The same kinds of blocks as `iws`, made cheap where batch-1 CPU time goes — the number of
    passes over the (10·16·16 × C) activations far more than FLOPs: widths 16/32, one
    residual block per level, spatial attention (linear) and causal temporal attention in the
    middle only, no temporal attention in the up path so that it runs on the newest frame
    alone, and a decoder on 4×4 pixel blocks (16×16 maps). With the middle's temporal
    attention the only op that mixes frames, a step computes the per-frame part of the stack
    for two frames and keeps the context frames' (rollout.py): the whole step costs what
    about three frames of the window would."""
    cfg = ModelConfig(
        name="tiny",
        autoencoder=AutoencoderConfig(
            image_size=64, encoder_width=16, decoder_channels=16, decoder_mult=(1, 2),
            decoder_res_blocks=1, decoder_attention_ds=(), decoder_head_channels=48,
            decoder_injection="light", decoder_patch_size=4,
            # Trained for the one step it runs: on a three-step grid only a sixth of the pairs
            # drawn were the T-1 → 0 step (one-step decoding 28 dB, three-step 15 dB).
            decoder_train_steps=1, decoder_sample_steps=1),
        dynamics=DynamicsConfig(
            latent_size=16, dim=16, mult=(1, 2), res_blocks=1, heads=2, head_dim=16,
            linear_attention_levels=(), spatial_attention_levels=(), temporal_attention_levels=(),
            middle_linear_attention=True, up_temporal_attention=False,
            emb_dim=128, action_hidden=(64, 128, 128), action_history=8, torque_hidden=32),
        train_autoencoder=TrainConfig(lr=3e-4, warmup_steps=200, batch_size=16, steps=6000,
                                      checkpoint_every=1000, val_every=500),
        train_dynamics=TrainConfig(lr=3e-4, warmup_steps=300, batch_size=8, steps=10000,
                                   checkpoint_every=1000, val_every=500),
    )
    cfg.validate()
    return cfg


def iws() -> ModelConfig:
    """The Interactive World Simulator's published shapes: 128×128, 32×32×4 latents, ~33 M
    parameters (decoder ~27.1 M with its ControlNet branch, dynamics ~5.6 M with widths
    64/128, encoder ~0.7 K, torque head ~181 K = 0.55 %). Meant for a GPU; it constructs and
    runs on a CPU too.

    One deliberate difference: built from the listed decoder facts (64 model channels,
    multipliers [1,2,3], 2 res blocks, attention at ds 2/4, 64 channels per head, ControlNet
    copy of the down path) this UNet has 16.1 M parameters, not the published 27.6 M. The
    preset widens the model channels to 84 to match the published size, so that `iws`
    benchmarks cost what the published model costs; decoder_channels=64 gives the literal
    layout."""
    cfg = ModelConfig(
        name="iws",
        autoencoder=AutoencoderConfig(
            image_size=128, encoder_width=4, decoder_channels=84, decoder_mult=(1, 2, 3),
            decoder_res_blocks=2, decoder_attention_ds=(2, 4, 8), decoder_head_channels=64,
            decoder_dropout=0.1, decoder_injection="controlnet",
            decoder_train_steps=3, decoder_sample_steps=3),
        dynamics=DynamicsConfig(
            latent_size=32, dim=64, mult=(1, 2), res_blocks=2, heads=4, head_dim=128,
            linear_attention_levels=(0,), spatial_attention_levels=(0, 1), emb_dim=256,
            # The command history `tiny` found essential: the torque follows how fast the
            # command moves, which one command does not tell.
            action_hidden=(64, 128, 128), action_history=8, torque_hidden=272),
        train_autoencoder=TrainConfig(lr=8e-5, warmup_steps=10000, batch_size=16, steps=1_000_000,
                                      checkpoint_every=10000, val_every=5000),
        train_dynamics=TrainConfig(lr=8e-5, warmup_steps=10000, batch_size=4, steps=1_000_000,
                                   checkpoint_every=10000, val_every=5000),
    )
    cfg.validate()
    return cfg


PRESETS = {"tiny": tiny, "iws": iws}


def get_config(name: str) -> ModelConfig:
    """A preset by name (`tiny`, `iws`) or a JSON file holding `ModelConfig.to_dict()`."""
    if name in PRESETS:
        return PRESETS[name]()
    path = Path(name)
    if path.suffix == ".json":
        if not path.exists():
            raise ModelConfigError(f"model config file {path} does not exist")
        try:
            cfg = ModelConfig.from_dict(json.loads(path.read_text()))
        except (json.JSONDecodeError, TypeError) as exc:
            raise ModelConfigError(f"model config file {path}: {exc}") from None
        cfg.validate()
        return cfg
    raise ModelConfigError(f"unknown model config {name!r} (known: {', '.join(PRESETS)}, "
                           f"or a .json file)")
