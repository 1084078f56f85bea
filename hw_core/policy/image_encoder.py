"""The image encoder: a small conv net from a BGR frame to a grid of tokens.

    frame (B, 3, S, S) in [-1, 1]
      → len(conv_channels) blocks [conv 3×3 stride 2, GroupNorm, SiLU, conv 3×3, GroupNorm, SiLU]
      → (B, C, S / 2^n, S / 2^n)
      (with cfg.instruction_film: each block's output x · (1 + γ) + β, γ, β (B, C) from the
       instruction's embedding (B, d_model), zero at the start: FiLM)
      → adaptive average pool to (B, C, g, g), g = token_grid
      → 1×1 conv to d_model, flattened → tokens (B, g·g, d_model) with a learned position each
"""

from __future__ import annotations

import torch
from torch import nn

from hw_core.policy.config import PolicyConfig


def _groups(channels: int) -> int:
    return next(g for g in (8, 4, 2, 1) if channels % g == 0)


class ConvBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.GroupNorm(_groups(c_out), c_out), nn.SiLU(),
            nn.Conv2d(c_out, c_out, 3, padding=1), nn.GroupNorm(_groups(c_out), c_out), nn.SiLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)  # (B, c_in, H, W) → (B, c_out, H/2, W/2)


class ImageEncoder(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        chans = [3, *cfg.conv_channels]
        self.blocks = nn.ModuleList([ConvBlock(a, b) for a, b in zip(chans, chans[1:])])
        self.film = None
        if cfg.instructions and cfg.instruction_film:
            self.film = nn.ModuleList([nn.Linear(cfg.d_model, 2 * c) for c in cfg.conv_channels])
            for layer in self.film:                     # the identity until trained
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)
        self.pool = nn.AdaptiveAvgPool2d(cfg.token_grid)
        self.proj = nn.Conv2d(chans[-1], cfg.d_model, 1)
        self.n_tokens = cfg.token_grid ** 2
        self.pos = nn.Parameter(torch.zeros(1, self.n_tokens, cfg.d_model))
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, image: torch.Tensor, instruction: torch.Tensor | None = None) -> torch.Tensor:
        """image (B, 3, S, S); instruction (B, d_model), the instruction's embedding (FiLM only)."""
        x = image
        for i, block in enumerate(self.blocks):
            x = block(x)
            if self.film is not None:
                gamma, beta = self.film[i](instruction).chunk(2, dim=-1)        # (B, C) each
                x = x * (1 + gamma[..., None, None]) + beta[..., None, None]
        # x: (B, C, S/2^n, S/2^n)
        x = self.proj(self.pool(x))            # (B, d, g, g)
        x = x.flatten(2).transpose(1, 2)       # (B, g·g, d)
        return x + self.pos
