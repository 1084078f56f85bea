"""Stage 2: the action-conditioned consistency model over a window of latents, with the torque
head reading its middle.

One window holds T frames of latents (T = 10 at 10 Hz): T-1 context frames at a small noise
level and the newest frame, which is generated from pure noise in one step (the two-time
consistency map of schedule.py, T-1 → 0). Every frame j is conditioned by FiLM on its noise
levels (t_j, s_j) and on its commanded joint positions a_j (the command in force at frame j,
i.e. the newest command a_{k-1} for the frame k being generated).

The stack is UNet-shaped but never changes the spatial size: per-frame (1,3,3) conv residual
blocks, spatial attention, causal temporal attention with rotary frame positions; widths
dim·mult, e.g. 64 → 128 down, a middle block at the widest width, 128 → 64 up with skips.
Nothing mixes frames but the causal temporal attention, so frame j depends on frames ≤ j only.

The torque head reads the middle block's output (the widest features) for every frame.
Without up-path temporal attention (`tiny`), the up path runs on the newest frame only.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from hw_core.model.blocks import (
    FrameConv, NoiseLevelEmbedding, ResBlock, SpatialAttention, TemporalAttention, mlp, norm, zero_init,
)
from hw_core.model.config import N_JOINTS, DynamicsConfig
from hw_core.model.torque_head import TorqueHead


class DynamicsLevel(nn.Module):
    """res_blocks residual blocks at one width, then spatial and causal temporal attention
    (either can be left out of a level by the config)."""

    def __init__(self, c_in: int, c_out: int, cfg: DynamicsConfig, level: int, temporal: bool = True):
        super().__init__()
        self.blocks = nn.ModuleList(
            ResBlock(c_in if i == 0 else c_out, c_out, cfg.emb_dim, cfg.emb_dim, cfg.dropout, frame_conv=True)
            for i in range(cfg.res_blocks))
        self.spatial = None
        if level in cfg.spatial_attention_levels:
            self.spatial = SpatialAttention(c_out, cfg.heads, cfg.head_dim,
                                            linear=level in cfg.linear_attention_levels)
        self.temporal = None
        if temporal and level in cfg.temporal_attention_levels:
            self.temporal = TemporalAttention(c_out, cfg.heads, cfg.head_dim)

    def forward(self, h, noise_emb, action_emb, frames: int):
        # h (B·T, C_in, H, W); embeddings (B·T, E) → (B·T, C_out, H, W)
        for block in self.blocks:
            h = block(h, noise_emb, action_emb)
        if self.spatial is not None:
            h = self.spatial(h)
        if self.temporal is not None:
            h = self.temporal(h, frames)
        return h


class MiddleBlock(nn.Module):
    """Residual block, spatial attention (full, or linear if the config says so), causal
    temporal attention, residual block."""

    def __init__(self, channels: int, cfg: DynamicsConfig):
        super().__init__()
        self.block1 = ResBlock(channels, channels, cfg.emb_dim, cfg.emb_dim, cfg.dropout, frame_conv=True)
        self.spatial = SpatialAttention(channels, cfg.heads, cfg.head_dim, linear=cfg.middle_linear_attention)
        self.temporal = TemporalAttention(channels, cfg.heads, cfg.head_dim)
        self.block2 = ResBlock(channels, channels, cfg.emb_dim, cfg.emb_dim, cfg.dropout, frame_conv=True)

    def forward(self, h, noise_emb, action_emb, frames: int):
        h = self.block1(h, noise_emb, action_emb)
        h = self.temporal(self.spatial(h), frames)
        return self.block2(h, noise_emb, action_emb)


class DynamicsModel(nn.Module):
    def __init__(self, cfg: DynamicsConfig):
        super().__init__()
        self.cfg = cfg
        widths = [cfg.dim * m for m in cfg.mult]
        self.noise_embedding = NoiseLevelEmbedding(cfg.dim, cfg.emb_dim)
        # The facts' action MLP: action_dim → 64 → 128 → 128 → embedding, SiLU between.
        self.action_embedding = mlp([N_JOINTS * cfg.action_history, *cfg.action_hidden, cfg.emb_dim])
        self.input = FrameConv(cfg.latent_channels, widths[0])
        self.down = nn.ModuleList()
        c = widths[0]
        for level, width in enumerate(widths):
            self.down.append(DynamicsLevel(c, width, cfg, level))
            c = width
        self.middle = MiddleBlock(widths[-1], cfg)
        self.up = nn.ModuleList()
        for level in reversed(range(len(widths))):
            # Each up level takes the running features and the skip of its down level.
            self.up.append(DynamicsLevel(c + widths[level], widths[level], cfg, level,
                                         temporal=cfg.up_temporal_attention))
            c = widths[level]
        self.out_norm = norm(widths[0])
        self.out = zero_init(FrameConv(widths[0], cfg.latent_channels))
        command_dim = N_JOINTS * cfg.action_history if cfg.torque_reads_command_features else 0
        self.torque_head = (TorqueHead(widths[-1], cfg.emb_dim, cfg.torque_hidden, command_dim=command_dim)
                            if cfg.torque_head else None)
        # Evaluation's trunk ablation: called with the mid-stack features the torque head is about
        # to read, (N, C, H, W); what it returns is read instead. None (always, but in `eval
        # --trunk-mean-from`): the features as they are.
        self.torque_features_hook = None

    @property
    def context_cacheable(self) -> bool:
        """Whether everything before the middle's temporal attention is per-frame (no
        temporal attention in the down levels or the up path): then a context frame's
        features up to there are a function of that frame alone and can be kept from step to
        step (`context_features`, `newest_middle`), so a step computes them for one frame."""
        return not self.cfg.temporal_attention_levels and not self.cfg.up_temporal_attention

    def embed(self, t: torch.Tensor, s: torch.Tensor, actions: torch.Tensor):
        """t, s (N,) levels; actions (N, 8·action_history) command features → noise and
        action embeddings (N, E)."""
        return self.noise_embedding(t, s), self.action_embedding(actions)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor,
                actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """x_t (B, T, C, H, W) noisy latents; t, s (B, T) noise levels per frame (context:
        t = s); actions (B, T, 8·action_history) the frames' command features
        (`command_features` of the normalised commanded positions).
        Returns v̂ (B, T', C, H, W) for the frames the up path runs on (T' = T, or 1 — the
        newest — without up-path temporal attention) and normalised torques (B, T, 8) for
        every frame (None without the head)."""
        b, frames, c, height, width = x_t.shape
        noise_emb, action_emb = self.embed(t.reshape(-1), s.reshape(-1), actions.reshape(b * frames, -1))
        h = self.input(x_t.reshape(b * frames, c, height, width))            # (B·T, w0, H, W)
        skips = []
        for level in self.down:
            h = level(h, noise_emb, action_emb, frames)
            skips.append(h)
        h = self.middle(h, noise_emb, action_emb, frames)                    # (B·T, w_max, H, W)
        tau = None
        if self.torque_head is not None:
            read = h if self.torque_features_hook is None else self.torque_features_hook(h)
            commands = actions.reshape(b * frames, -1) if self.cfg.torque_reads_command_features else None
            tau = self.torque_head(read, self.head_embedding(noise_emb, action_emb), commands).reshape(b, frames, -1)  # (B, T, 8)
        if not self.cfg.up_temporal_attention:
            # Nothing after this mixes frames, and only the newest frame's v̂ is used.
            h, noise_emb, action_emb = (newest_frame(z, b, frames) for z in (h, noise_emb, action_emb))
            skips = [newest_frame(z, b, frames) for z in skips]
            frames = 1
        v = self.up_path(h, skips, noise_emb, action_emb, frames)           # (B·T', C, H, W)
        return v.reshape(b, frames, c, height, width), tau

    def head_embedding(self, noise_emb: torch.Tensor, action_emb: torch.Tensor) -> torch.Tensor:
        """What the torque head reads beside the pooled features (see torque_reads_action)."""
        return noise_emb + action_emb if self.cfg.torque_reads_action else noise_emb

    def up_path(self, h, skips, noise_emb, action_emb, frames: int) -> torch.Tensor:
        for level in self.up:
            h = level(torch.cat([h, skips.pop()], dim=1), noise_emb, action_emb, frames)
        return self.out(F.silu(self.out_norm(h)))

    # ---------------------------------------------------------------- cached context (inference)
    def frame_features(self, x: torch.Tensor, noise_emb: torch.Tensor, action_emb: torch.Tensor):
        """The per-frame part of the stack (needs `context_cacheable`): x (N, C, H, W) →
        (features entering the middle's temporal attention (N, w_max, H, W), skips)."""
        h = self.input(x)
        skips = []
        for level in self.down:
            h = level(h, noise_emb, action_emb, frames=1)
            skips.append(h)
        h = self.middle.spatial(self.middle.block1(h, noise_emb, action_emb))
        return h, skips

    def context_features(self, latents: torch.Tensor, t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Context frames' features, to keep: latents (N, C, H, W), labels t (N,) (t = s),
        actions (N, 8·action_history) command features → (N, w_max, H, W)."""
        noise_emb, action_emb = self.embed(t, t, actions)
        return self.frame_features(latents, noise_emb, action_emb)[0]

    def newest_middle(self, context, h, noise_emb, action_emb) -> torch.Tensor:
        """The rest of the middle block for the newest frame, given the kept context: its
        temporal attention over the window, then block 2 → the features the torque head reads
        (B, w_max, H, W), which `up_path` then finishes: with the torque head on these
        features, the same numbers as `forward`'s newest frame."""
        if not self.context_cacheable:
            raise RuntimeError("kept context features need a dynamics config without down/up temporal attention")
        b, frames = context.shape[0], context.shape[1] + 1
        window = torch.cat([context, h[:, None]], dim=1).flatten(0, 1)       # (B·T, w_max, H, W)
        h = newest_frame(self.middle.temporal(window, frames), b, frames)    # (B, w_max, H, W)
        return self.middle.block2(h, noise_emb, action_emb)


def command_features(commands: torch.Tensor, history: int, rate_hz: float) -> torch.Tensor:
    """What each frame is conditioned on, from consecutive normalised commands (..., L, 8):
    (..., L, 8·history) — frame j's command a_j, then (a_j − a_{j−1})·rate, …,
    (a_{j−history+2} − a_{j−history+1})·rate. Before the first command the sequence is taken
    to have rested there (the first command repeated), as a robot does before an episode."""
    if history == 1:
        return commands
    length = commands.shape[-2]
    rest = commands[..., :1, :].expand(*commands.shape[:-2], history - 1, commands.shape[-1])
    padded = torch.cat([rest, commands], dim=-2)                        # (..., L + history-1, 8)
    features = [commands]
    for k in range(1, history):
        newer = padded[..., history - k:history - k + length, :]           # a_{j-k+1}
        older = padded[..., history - k - 1:history - k - 1 + length, :]   # a_{j-k}
        features.append((newer - older) * rate_hz)
    return torch.cat(features, dim=-1)


def newest_frame(z: torch.Tensor, batch: int, frames: int) -> torch.Tensor:
    """The newest frame's rows of a frame-batch tensor: (B·T, …) → (B, …)."""
    return z.reshape(batch, frames, *z.shape[1:])[:, -1]
