"""The torque readout: 8 joint torques per frame from the dynamics' widest mid-stack features.

For every frame of the window: average-pool the middle block's features over the latent's
locations, append that frame's embedding — its noise levels (so the head knows whether it
looks at a clean-ish context frame or at the frame being generated), plus, by default, its
command (`torque_reads_action`) — and map them through a small MLP to 8 normalised torques.
It is a readout: a few hundred K parameters on a ~34 M model, one pooled vector per frame,
so it adds almost nothing to a step.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from hw_core.model.blocks import mlp
from hw_core.model.config import N_JOINTS


class TorqueHead(nn.Module):
    def __init__(self, feature_channels: int, emb_dim: int, hidden: int, n_out: int = N_JOINTS):
        super().__init__()
        # The mid-stack features' scale drifts while the trunk trains: normalise what is read.
        self.feature_norm = nn.LayerNorm(feature_channels)
        self.mlp = mlp([feature_channels + emb_dim, hidden, hidden, n_out])
        # The MLP's layers, collected once and applied as functions: at batch 1 the module
        # calls and the walk over the Sequential would cost as much as the layers' arithmetic.
        self._linears = tuple(m for m in self.mlp if isinstance(m, nn.Linear))

    def forward(self, features: torch.Tensor, noise_emb: torch.Tensor) -> torch.Tensor:
        # features (N, C, H, W) mid-stack, N = B·T frames; noise_emb (N, E) the frame's embedding → (N, 8)
        norm = self.feature_norm
        pooled = F.layer_norm(features.mean(dim=(2, 3)), norm.normalized_shape, norm.weight, norm.bias, norm.eps)
        x = torch.cat([pooled, noise_emb], dim=1)                           # (N, C + E)
        *hidden_layers, out = self._linears
        for layer in hidden_layers:
            x = F.silu(F.linear(x, layer.weight, layer.bias))
        return F.linear(x, out.weight, out.bias)
