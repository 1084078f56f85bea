"""Building blocks shared by the decoder and the dynamics: convs, norms, FiLM, residual blocks,
spatial and causal temporal attention, embeddings.

Layout of the dynamics: a window of T frames is kept as a "frame batch" (B·T, C, H, W), so
every per-frame op (conv, norm, spatial attention) is a plain 2D op, and only temporal
attention regroups the tensor by location. Nothing here mixes frames except
`TemporalAttention`, which is causal: frame j never sees frames after j.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def group_count(channels: int) -> int:
    """GroupNorm groups: as many as possible up to 32, with at least 4 channels each."""
    for groups in (32, 16, 8, 4, 2):
        if channels % groups == 0 and channels // groups >= 4:
            return groups
    return 1


def norm(channels: int) -> nn.GroupNorm:
    # Applied to (N, C, H, W): on the frame batch this normalises each frame on its own.
    return nn.GroupNorm(group_count(channels), channels)


def zero_init(module: nn.Module) -> nn.Module:
    """Zero weights and bias: a residual branch (or an injection) starts as a no-op."""
    for p in module.parameters():
        nn.init.zeros_(p)
    return module


def sinusoidal_embedding(levels: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """levels (...,) numbers (noise levels 0…T-1) → (..., dim) sin/cos features."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=levels.device) / half)
    angles = levels.float()[..., None] * freqs                       # (..., half)
    return torch.cat([angles.cos(), angles.sin()], dim=-1)


class FrameConv(nn.Module):
    """A Conv3d with kernel (1,3,3) — a 3×3 conv applied to every frame on its own.

    The weights are a Conv3d's (C_out, C_in, 1, 3, 3); forward runs them as a conv2d over the
    frame batch, which computes the same thing 2–3× faster on a CPU than Conv3d does.
    """

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.conv = nn.Conv3d(c_in, c_out, kernel_size=(1, 3, 3), padding=(0, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C_in, H, W) → (N, C_out, H, W)
        return F.conv2d(x, self.conv.weight.squeeze(2), self.conv.bias, padding=1)


class Pointwise(nn.Module):
    """A 1×1 convolution — the same linear map over channels at every location — written as
    one batched matmul, so (N, C, H, W) tensors never change layout around it."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.linear = nn.Linear(c_in, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C_in, H, W) → (N, C_out, H, W)
        n, c, height, width = x.shape
        weight, bias = self.linear.weight, self.linear.bias
        out = torch.baddbmm(bias[None, :, None].expand(n, -1, height * width),
                            weight[None].expand(n, -1, -1), x.reshape(n, c, height * width))
        return out.view(n, -1, height, width)


class FiLM(nn.Module):
    """scale and shift from a per-sample embedding, applied as h·(1 + scale) + shift."""

    def __init__(self, emb_dim: int, channels: int):
        super().__init__()
        self.proj = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * channels))

    def forward(self, emb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # emb (N, E) → scale, shift (N, C) each
        return self.proj(emb).chunk(2, dim=1)


class ResBlock(nn.Module):
    """GroupNorm → SiLU → conv → GroupNorm + FiLM(noise levels) [+ FiLM(action)] → SiLU →
    dropout → conv, plus a skip. `frame_conv` picks the dynamics' (1,3,3) Conv3d over plain
    Conv2d. The last conv starts at zero, so a fresh block is the identity."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int, action_emb_dim: int = 0,
                 dropout: float = 0.0, frame_conv: bool = False):
        super().__init__()
        conv = FrameConv if frame_conv else (lambda a, b: nn.Conv2d(a, b, 3, padding=1))
        self.norm1 = norm(c_in)
        self.conv1 = conv(c_in, c_out)
        self.norm2 = norm(c_out)
        self.noise_film = FiLM(emb_dim, c_out)
        self.action_film = FiLM(action_emb_dim, c_out) if action_emb_dim else None
        self.dropout = nn.Dropout(dropout)
        self.conv2 = zero_init(conv(c_out, c_out))
        self.skip = Pointwise(c_in, c_out) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, noise_emb: torch.Tensor,
                action_emb: torch.Tensor | None = None) -> torch.Tensor:
        # x (N, C_in, H, W); noise_emb, action_emb (N, E) → (N, C_out, H, W)
        h = self.conv1(F.silu(self.norm1(x)))
        scale, shift = self.noise_film(noise_emb)                          # (N, C_out) each
        scale = 1 + scale
        if self.action_film is not None:
            # (h·a + b)·c + d = h·(a·c) + (b·c + d): both FiLMs folded into one pass over h.
            scale2, shift2 = self.action_film(action_emb)
            scale, shift = scale * (1 + scale2), shift * (1 + scale2) + shift2
        h = torch.addcmul(shift[:, :, None, None], self.norm2(h), scale[:, :, None, None])
        h = self.conv2(self.dropout(F.silu(h)))
        return self.skip(x) + h


def softmax_last(x: torch.Tensor) -> torch.Tensor:
    """softmax over the last axis, written out: over a short last axis (the 10 frames of a
    window) this is ~5× faster on a CPU than torch.softmax."""
    e = (x - x.amax(dim=-1, keepdim=True)).exp()
    return e / e.sum(dim=-1, keepdim=True)


class SpatialAttention(nn.Module):
    """Self-attention among the H·W locations of each image (or frame), pre-norm, residual.

    `linear=True` uses linear attention (softmax over features for queries, over locations
    for keys; Shen et al. 2021): cost O(L·d²) instead of O(L²·d), for the large maps. Its
    queries, keys and values stay in the (N, heads, d, L) layout the projection gives.
    """

    def __init__(self, channels: int, heads: int, head_dim: int, linear: bool = False):
        super().__init__()
        self.heads, self.head_dim, self.linear = heads, head_dim, linear
        self.norm = norm(channels)
        self.qkv = Pointwise(channels, 3 * heads * head_dim)
        self.out = zero_init(Pointwise(heads * head_dim, channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C, H, W) → same
        n, _, height, width = x.shape
        qkv = self.qkv(self.norm(x)).view(n, 3, self.heads, self.head_dim, height * width)
        q, k, v = qkv.unbind(1)                                            # (N, heads, d, L) each
        if self.linear:
            # (the 1/√d of dot-product attention is a constant factor here: out learns it)
            context = k.softmax(dim=-1) @ v.transpose(-1, -2)              # (N, heads, d, d)
            out = context.transpose(-1, -2) @ q.softmax(dim=2)             # (N, heads, d, L)
            out = out.reshape(n, self.heads * self.head_dim, height, width)
        else:
            # SDPA's fast kernel wants contiguous (N, heads, L, d): one copy in, one out.
            q, k, v = qkv.permute(1, 0, 2, 4, 3).contiguous().unbind(0)
            out = F.scaled_dot_product_attention(q, k, v)                  # (N, heads, L, d)
            out = out.transpose(-1, -2).reshape(n, self.heads * self.head_dim, height, width)
        return x + self.out(out)


def rotary_matrices(frames: int, heads: int, head_dim: int, device=None) -> torch.Tensor:
    """The rotary position embedding as one rotation per frame: (T, heads·d, heads·d),
    block-diagonal over heads, rotating feature pairs (i, i + d/2) of each head by the angle
    t·10000^(-2i/d) (Su et al., RoFormer)."""
    half = head_dim // 2
    freqs = 1.0 / (10000 ** (torch.arange(half, device=device, dtype=torch.float32) / half))
    angles = torch.arange(frames, device=device, dtype=torch.float32)[:, None] * freqs     # (T, half)
    cos, sin = angles.cos(), angles.sin()
    rotation = torch.zeros(frames, heads * head_dim, heads * head_dim, device=device)
    i = torch.arange(half, device=device)
    for h in range(heads):
        a, b = h * head_dim + i, h * head_dim + half + i
        rotation[:, a, a], rotation[:, a, b] = cos, -sin
        rotation[:, b, a], rotation[:, b, b] = sin, cos
    return rotation


class TemporalAttention(nn.Module):
    """Causal self-attention along time at every location, rotary frame positions.

    Positions are relative (rotary), so a sliding window sees the same thing at every step.
    The rotation of frame t is linear, so it is folded into that frame's query/key
    projection (R_t·W): the projection emits rotated queries and keys and no pass over the
    activations is spent on it. Written out (scores, mask, softmax) rather than with SDPA's
    is_causal: for T = 10 the explicit form is several times faster on a CPU.
    """

    def __init__(self, channels: int, heads: int, head_dim: int):
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        self.norm = norm(channels)
        self.qkv = nn.Linear(channels, 3 * heads * head_dim)  # applied per frame, as a 1×1 conv
        self.out = zero_init(Pointwise(heads * head_dim, channels))
        self._constants: dict = {}  # (frames, device) → rotations and causal mask, built once

    def constants(self, frames: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        key = (frames, str(device))
        if key not in self._constants:
            rotation = rotary_matrices(frames, self.heads, self.head_dim, device)
            future = torch.ones(frames, frames, dtype=torch.bool, device=device).triu(1)  # key j > query i
            self._constants[key] = (rotation, future)
        return self._constants[key]

    def frame_projections(self, frames: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-frame qkv weights (T, 3·h·d, C) and biases (T, 3·h·d, 1): queries and keys
        rotated for frame t, queries also scaled by 1/√d."""
        rotation, _ = self.constants(frames, device)
        hd = self.heads * self.head_dim
        (wq, wk, wv), (bq, bk, bv) = self.qkv.weight.split(hd), self.qkv.bias.split(hd)
        scale = self.head_dim ** -0.5
        weight = torch.cat([rotation @ (wq * scale), rotation @ wk, wv.expand(frames, -1, -1)], dim=1)
        bias = torch.cat([rotation @ (bq * scale), rotation @ bk, bv.expand(frames, -1)], dim=1)
        return weight, bias[:, :, None]

    def forward(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        # x (B·T, C, H, W) with T = frames → same
        bt, c, height, width = x.shape
        b, locations = bt // frames, height * width
        heads, d = self.heads, self.head_dim
        weight, bias = self.frame_projections(frames, x.device)
        h = self.norm(x).view(b, frames, c, locations)
        qkv = torch.matmul(weight, h) + bias                                    # (B, T, 3·h·d, L)
        # One copy regroups by location: (3, B·L, heads, T, d)
        qkv = qkv.view(b, frames, 3, heads, d, locations).permute(2, 0, 5, 3, 1, 4)
        q, k, v = qkv.reshape(3, b * locations, heads, frames, d).unbind(0)
        _, future = self.constants(frames, x.device)
        scores = (q @ k.transpose(-1, -2)).masked_fill(future, float("-inf"))  # (B·L, heads, T, T)
        out = softmax_last(scores) @ v                                           # (B·L, heads, T, d)
        out = out.view(b, locations, heads, frames, d).permute(0, 3, 2, 4, 1).reshape(bt, heads * d, height, width)
        return x + self.out(out)


class Downsample(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C, H, W) → (N, C, H/2, W/2)
        return self.conv(x)


class Upsample(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C, H, W) → (N, C, 2H, 2W)
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with SiLU between them: sizes [a, b, c] → a→b, SiLU, b→c."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class NoiseLevelEmbedding(nn.Module):
    """The two noise levels (from t, to s) → one embedding: sin/cos features of each,
    concatenated, through a 2-layer MLP."""

    def __init__(self, base_dim: int, emb_dim: int):
        super().__init__()
        self.base_dim = base_dim
        self.mlp = nn.Sequential(nn.Linear(2 * base_dim, emb_dim), nn.SiLU(), nn.Linear(emb_dim, emb_dim))

    def forward(self, t: torch.Tensor, s: torch.Tensor) -> torch.Tensor:  # (...,) each → (..., E)
        return self.mlp(torch.cat([sinusoidal_embedding(t, self.base_dim),
                                   sinusoidal_embedding(s, self.base_dim)], dim=-1))
