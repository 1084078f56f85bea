"""The policy's configuration: one plain dataclass for the model, one for its training.

Presets: `small` (the default: 64×64 frames, d_model 128) and `tiny` (tests: a few thousand
parameters' worth of each part, trains a step in milliseconds on one core). Everything the
checkpoint needs to rebuild the model is in PolicyConfig (saved as a dict beside the weights).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

N_JOINTS = 8  # joint1 … joint7, gripper
ACTION_MODES = ("delta", "absolute")


class PolicyConfigError(ValueError):
    pass


@dataclass
class PolicyConfig:
    name: str = "small"
    image_size: int = 64                  # frames are resized to image_size × image_size (BGR)
    image_only: bool = False              # True: the torques are not an input (the image-only variant)
    # What the policy can be told to do (the episodes' instructions, e.g. "push the red
    # kettlebell"), one learned token each: set by training when its episodes were told more
    # than one thing (kettlebell: which of three; the frame does not say). Empty: no token.
    instructions: list[str] = field(default_factory=list)
    # With instructions: the instruction's embedding also scales and shifts every conv block's
    # channels (FiLM, as RT-1 conditions its image encoder on language), so that what the image
    # tokens show depends on what the policy was told (which colour to look for).
    instruction_film: bool = False
    chunk: int = 10                       # k: future commanded positions per prediction (1 s at 10 Hz)
    # What the head predicts: "delta", each of the k commands as its offset from the command in
    # force (q), normalised per chunk step and joint by the training set's offsets (the same
    # output moves the arm the same way from wherever it is); "absolute", the commands
    # themselves, normalised like q. On wipe's physics demonstrations delta scored 11/20
    # development trials against 7/20 (docs/policies.md).
    action_mode: str = "delta"
    # Image encoder: stride-2 conv blocks, then pooled to a token_grid × token_grid map of tokens.
    conv_channels: list[int] = field(default_factory=lambda: [16, 32, 64])
    token_grid: int = 4
    # Transformer.
    d_model: int = 128
    n_heads: int = 4
    ff_dim: int = 256
    enc_layers: int = 2
    dec_layers: int = 2
    dropout: float = 0.1
    # CVAE.
    latent_dim: int = 16
    cvae_layers: int = 2
    kl_weight: float = 10.0               # ACT's β
    # Temporal ensembling at inference: w_i = exp(-m·i), i = 0 the oldest prediction (ACT's rule).
    ensemble_m: float = 0.01
    # Normalisation floors. A joint that hardly moves in the demonstrations (wipe's gripper)
    # must not make a small difference in the world count as several of its stds: at 0.01 rad,
    # a trial whose gripper started 0.013 rad from the demonstrations' kept the wipe policy off
    # the board (docs/policies.md).
    min_q_std: float = 0.05               # rad
    min_tau_std: float = 0.2              # N·m
    min_delta_std: float = 0.002          # rad: a joint that never moves in the chunk

    def validate(self) -> None:
        def bad(why):
            raise PolicyConfigError(f"policy config {self.name!r}: {why}")
        if self.image_size < 16 or self.image_size % 2 ** len(self.conv_channels):
            bad(f"image_size {self.image_size} must be ≥ 16 and divisible by 2^{len(self.conv_channels)}")
        if self.image_size // 2 ** len(self.conv_channels) < self.token_grid:
            bad("token_grid is larger than the encoder's feature map")
        if self.d_model % self.n_heads:
            bad("d_model must be divisible by n_heads")
        if self.chunk < 1 or self.latent_dim < 1:
            bad("chunk and latent_dim must be ≥ 1")
        if self.action_mode not in ACTION_MODES:
            bad(f"action_mode must be one of {', '.join(ACTION_MODES)}, not {self.action_mode!r}")
        if self.kl_weight < 0 or self.ensemble_m < 0:
            bad("kl_weight and ensemble_m must be ≥ 0")
        if len(self.instructions) == 1 or len(set(self.instructions)) != len(self.instructions) \
                or not all(isinstance(i, str) and i for i in self.instructions):
            bad("instructions must be empty, or two or more different non-empty strings")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> PolicyConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise PolicyConfigError(f"unknown policy config keys: {', '.join(sorted(unknown))}")
        # A policy saved before action_mode existed predicted absolute commands.
        cfg = cls(**{"action_mode": "absolute", **data})
        cfg.validate()
        return cfg


@dataclass
class TrainConfig:
    steps: int = 20_000
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    val_fraction: float = 0.1             # episodes held out by name (hw_core.model.dataset.split_names)
    checkpoint_every: int = 500           # steps; also at the end
    val_batches: int = 4                  # batches of the validation episodes at each checkpoint
    seed: int = 0
    # An episode's idle start is left out: the steps before its commands first leave the start
    # pose by this much (rad, any joint), but the last IDLE_KEPT of them (data.trim_idle_start).
    # A person waits at home before moving; from the same frame and pose ACT cannot tell when,
    # and learns to stay. 0 keeps every step.
    idle_start_rad: float = 0.05
    # Training frames shifted by up to this many pixels each way (edges repeated), a new shift
    # per sample and step: 50 demonstrations are few frames for an encoder trained from scratch.
    # 0: none (the policies shipped so far).
    shift_px: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def small(**overrides) -> PolicyConfig:
    cfg = PolicyConfig(**overrides)
    cfg.validate()
    return cfg


def tiny(**overrides) -> PolicyConfig:
    base = dict(name="tiny", image_size=64, chunk=4, conv_channels=[8, 16, 16], token_grid=2,
                d_model=32, n_heads=2, ff_dim=64, enc_layers=1, dec_layers=1, dropout=0.0,
                latent_dim=4, cvae_layers=1)
    base.update(overrides)
    cfg = PolicyConfig(**base)
    cfg.validate()
    return cfg


PRESETS = {"small": small, "tiny": tiny}


def get_policy_config(name: str, **overrides) -> PolicyConfig:
    if name not in PRESETS:
        raise PolicyConfigError(f"unknown policy config {name!r} (known: {', '.join(PRESETS)})")
    return PRESETS[name](**overrides)
