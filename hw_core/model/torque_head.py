"""The torque readout: 8 joint torques per frame from the dynamics' widest mid-stack features.

For every frame of the window: average-pool the middle block's features over the latent's
locations, append that frame's embedding — its noise levels (so the head knows whether it
looks at a clean-ish context frame or at the frame being generated), plus, as an option, its
command (`torque_reads_action`) — and, as another option, the frame's command features
themselves (`torque_reads_command_features`), and map them through a small MLP to 8
normalised torques.
It is a readout: a few hundred K parameters on a ~34 M model, one pooled vector per frame,
so it adds almost nothing to a step.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hw_core.model.blocks import mlp
from hw_core.model.config import N_JOINTS


class TorqueHead(nn.Module):
    def __init__(self, feature_channels: int, emb_dim: int, hidden: int, n_out: int = N_JOINTS,
                 command_dim: int = 0):
        super().__init__()
        # The mid-stack features' scale drifts while the trunk trains: normalise what is read.
        self.feature_norm = nn.LayerNorm(feature_channels)
        self.command_dim = command_dim
        self.mlp = mlp([feature_channels + emb_dim + command_dim, hidden, hidden, n_out])
        # The MLP's layers, collected once and applied as functions: at batch 1 the module
        # calls and the walk over the Sequential would cost as much as the layers' arithmetic.
        self._linears = tuple(m for m in self.mlp if isinstance(m, nn.Linear))

    def forward(self, features: torch.Tensor, noise_emb: torch.Tensor,
                commands: torch.Tensor | None = None) -> torch.Tensor:
        # features (N, C, H, W) mid-stack, N = B·T frames; noise_emb (N, E) the frame's embedding;
        # commands (N, A) its command features (a head with command_dim A) → (N, 8)
        norm = self.feature_norm
        pooled = F.layer_norm(features.mean(dim=(2, 3)), norm.normalized_shape, norm.weight, norm.bias, norm.eps)
        x = torch.cat([pooled, noise_emb] + ([commands] if self.command_dim else []), dim=1)  # (N, C + E [+ A])
        *hidden_layers, out = self._linears
        for layer in hidden_layers:
            x = F.silu(F.linear(x, layer.weight, layer.bias))
        return F.linear(x, out.weight, out.bias)


class TorqueReadout:
    """The head of a trained model at batch 1, compiled to one machine-code function that
    gives N·m directly: what a world step runs to read one frame's torque.

    At batch 1 the head's arithmetic is ~6 500 multiply-adds. Run as torch ops it is nine
    dispatches, each costing many times that arithmetic: 36–54 µs in a loop, ~115 µs inside a
    `tiny` step, where every op's code path is cold after the trunk's convolutions. As numpy
    ops it is worse inside a step (30 µs in a loop, 190–270 µs in a step). Compiled, it is one
    call: 6–10 µs in a loop, 55–110 µs in a step (measured on the 2-core machine). The LayerNorm's gain and centring are folded into the first layer
    (W·(g·(p − p̄)/σ + b) = (W·g − row means)·p / σ + W·b), the de-normalisation into the last
    (τ = std·(W·x + b) + mean). Numbers agree with `TorqueHead` to float32 rounding. The weights
    are read once, when it is built; the function is compiled then too (cached on disk after
    the first time), so no step waits for the compiler.
    """

    def __init__(self, head: TorqueHead, tau_std: torch.Tensor, tau_mean: torch.Tensor, reads_action: bool):
        def array(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().double().numpy()

        def weights(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(a, np.float32)

        norm = head.feature_norm
        channels = norm.normalized_shape[0]
        first, *hidden, last = head._linears
        w, b = array(first.weight), array(first.bias)
        w, w_command = w[:, :w.shape[1] - head.command_dim], w[:, w.shape[1] - head.command_dim:]
        gain = w[:, :channels] * array(norm.weight)
        std, mean = array(tau_std), array(tau_mean)
        width = w.shape[0]
        self._weights = (
            weights(gain - gain.mean(axis=1, keepdims=True)),                      # (hidden, C)
            weights(w[:, channels:]),                                              # (hidden, E)
            weights(b + w[:, :channels] @ array(norm.bias)),                       # (hidden,)
            weights(np.reshape([array(layer.weight) for layer in hidden], (-1, width, width))),
            weights(np.reshape([array(layer.bias) for layer in hidden], (-1, width))),
            weights(array(last.weight) * std[:, None]),                            # (8, hidden)
            weights(array(last.bias) * std + mean),                                # (8,)
            weights(w_command),                                                    # (hidden, A), A ≥ 0
        )
        self._channels, self._eps, self._reads_action = channels, float(norm.eps), reads_action
        self._command_dim = head.command_dim
        self._no_commands = np.zeros(0, np.float32)   # what a head without them is given, made once
        self(torch.zeros(1, channels, 1, 1), torch.zeros(1, w.shape[1] - channels),
             torch.zeros(1, w.shape[1] - channels), torch.zeros(self._command_dim))  # compile now

    def __call__(self, features: torch.Tensor, noise_emb: torch.Tensor, action_emb: torch.Tensor,
                 commands: torch.Tensor | None = None) -> np.ndarray:
        """features (1, C, H, W) mid-stack; noise_emb, action_emb (1, E); commands (A,) the
        frame's command features (a head that reads them) → torque (8,) N·m."""
        command_values = self._no_commands
        if self._command_dim:
            command_values = commands.detach().float().reshape(-1).cpu().numpy()
            if command_values.shape[0] != self._command_dim:
                raise ValueError(f"the head reads {self._command_dim} command features, got {command_values.shape[0]}")
        if features.device.type != "cpu":            # pool where the features are; move C numbers
            features, noise_emb, action_emb = features.mean((2, 3)).cpu(), noise_emb.cpu(), action_emb.cpu()
        if features.dtype != torch.float32:          # bf16 autocast: the readout is float32
            features, noise_emb, action_emb = features.float(), noise_emb.float(), action_emb.float()
        return _readout(features.numpy().reshape(self._channels, -1), noise_emb.numpy()[0],
                        action_emb.numpy()[0], self._reads_action, *self._weights, self._eps, command_values)


# reassociation (vectorised sums) and contraction (fused multiply-add), but NaN and ∞ keep
# their meaning: a broken feature map must give a NaN torque, which the haptics refuse to render.
_FAST_MATH = {"reassoc", "contract", "nsz", "arcp"}


@numba.njit(cache=True, nogil=True, fastmath=_FAST_MATH)
def _readout(features, noise_emb, action_emb, reads_action, first_pooled, first_embedding,
             first_bias, hidden_weight, hidden_bias, last_weight, last_bias, first_command, eps, commands):
    # features (C, N) a frame's mid-stack features over its N locations; embeddings (E,)
    channels, locations = features.shape
    width, emb_dim = first_embedding.shape
    pooled = np.empty(channels)
    for c in range(channels):
        total = 0.0
        for n in range(locations):
            total += features[c, n]
        pooled[c] = total / locations
    mean = pooled.sum() / channels
    variance = 0.0
    for c in range(channels):
        variance += (pooled[c] - mean) ** 2
    inverse_std = 1.0 / np.sqrt(variance / channels + eps)
    embedding = np.empty(emb_dim)
    for e in range(emb_dim):
        embedding[e] = noise_emb[e] + action_emb[e] if reads_action else noise_emb[e]
    x = np.empty(width)
    for j in range(width):
        from_pooled, from_embedding = 0.0, 0.0
        for c in range(channels):
            from_pooled += first_pooled[j, c] * pooled[c]
        for e in range(emb_dim):
            from_embedding += first_embedding[j, e] * embedding[e]
        for a in range(commands.shape[0]):
            from_embedding += first_command[j, a] * commands[a]
        v = from_pooled * inverse_std + from_embedding + first_bias[j]
        x[j] = v / (1.0 + np.exp(-v))                                    # SiLU
    y = np.empty(width)
    for k in range(hidden_weight.shape[0]):
        for j in range(width):
            v = hidden_bias[k, j]
            for i in range(width):
                v += hidden_weight[k, j, i] * x[i]
            y[j] = v / (1.0 + np.exp(-v))
        x[:] = y
    torques = np.empty(last_weight.shape[0])
    for j in range(last_weight.shape[0]):
        v = last_bias[j]
        for i in range(width):
            v += last_weight[j, i] * x[i]
        torques[j] = v
    return torques
