"""ACTPolicy: frame + joint positions (+ joint torques) → a chunk of k future commanded positions.

    image (B, 3, S, S) ─ ImageEncoder ─→ g² tokens ┐
    q (B, 8)        ─ normalise, Linear ─→ 1 token │
    τ (B, 8)        ─ normalise, Linear ─→ 1 token ├─ + positions ─ transformer encoder ─→ memory
    z (B, latent)   ─ Linear ─────────────→ 1 token │   (τ's token is absent when image_only)
    instruction (B,) ─ Embedding ─────────→ 1 token ┘   (only with cfg.instructions: its index;
                                                          with instruction_film it also FiLMs the image encoder)
    k learned queries ─ transformer decoder (cross-attends to memory) ─ Linear ─→ (B, k, 8)

The output is the normalised chunk (`target_n`): with action_mode "delta" (the default) each
command's offset from q, normalised per chunk step and joint by the training set's offsets
(delta_mean, delta_std: (k, 8)); with "absolute" the commands themselves, normalised like q.
`predict` returns the commands in rad (`chunk_rad`). z comes from the CVAE encoder (latent.py)
over the true chunk in training and is 0 at inference. The loss is ACT's: L1 over the chunk's real (not padded)
entries + kl_weight · KL.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hw_core.policy.config import N_JOINTS, PolicyConfig
from hw_core.policy.image_encoder import ImageEncoder
from hw_core.policy.latent import LatentEncoder, kl_divergence, sample_latent


def frames_to_input(frames_bgr: np.ndarray) -> torch.Tensor:
    """uint8 (..., S, S, 3) BGR → float32 (..., 3, S, S) in [-1, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(frames_bgr)).float()
    return x.movedim(-1, -3) / 127.5 - 1.0


class ACTPolicy(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        d = cfg.d_model
        self.image = ImageEncoder(cfg)
        self.q_in = nn.Linear(N_JOINTS, d)
        self.tau_in = None if cfg.image_only else nn.Linear(N_JOINTS, d)
        self.z_in = nn.Linear(cfg.latent_dim, d)
        self.instruction_in = nn.Embedding(len(cfg.instructions), d) if cfg.instructions else None
        n_state = 2 + (self.tau_in is not None) + (self.instruction_in is not None)   # z, q (, τ) (, instruction)
        self.state_pos = nn.Parameter(torch.zeros(1, n_state, d))
        nn.init.normal_(self.state_pos, std=0.02)
        enc = nn.TransformerEncoderLayer(d, cfg.n_heads, cfg.ff_dim, cfg.dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(enc, cfg.enc_layers, enable_nested_tensor=False)
        dec = nn.TransformerDecoderLayer(d, cfg.n_heads, cfg.ff_dim, cfg.dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(dec, cfg.dec_layers)
        self.queries = nn.Parameter(torch.zeros(1, cfg.chunk, d))
        nn.init.normal_(self.queries, std=0.02)
        self.head = nn.Linear(d, N_JOINTS)
        self.latent = LatentEncoder(cfg)
        # Normalisation (set from the training set, saved with the weights).
        for name in ("q_mean", "tau_mean"):
            self.register_buffer(name, torch.zeros(N_JOINTS))
        for name in ("q_std", "tau_std"):
            self.register_buffer(name, torch.ones(N_JOINTS))
        if cfg.action_mode == "delta":
            self.register_buffer("delta_mean", torch.zeros(cfg.chunk, N_JOINTS))
            self.register_buffer("delta_std", torch.ones(cfg.chunk, N_JOINTS))

    # ------------------------------------------------------------------ normalisation
    def set_normalisation(self, q_mean, q_std, tau_mean, tau_std, delta_mean=None, delta_std=None) -> None:
        """Per joint (8,) for q and τ; per chunk step and joint (k, 8) for the offsets (delta mode;
        left at 0 / 1 when not given)."""
        cfg = self.cfg
        self.q_mean.copy_(torch.as_tensor(q_mean, dtype=torch.float32))
        self.q_std.copy_(torch.as_tensor(q_std, dtype=torch.float32).clamp_min(cfg.min_q_std))
        self.tau_mean.copy_(torch.as_tensor(tau_mean, dtype=torch.float32))
        self.tau_std.copy_(torch.as_tensor(tau_std, dtype=torch.float32).clamp_min(cfg.min_tau_std))
        if cfg.action_mode == "delta" and delta_mean is not None:
            self.delta_mean.copy_(torch.as_tensor(delta_mean, dtype=torch.float32))
            self.delta_std.copy_(torch.as_tensor(delta_std, dtype=torch.float32).clamp_min(cfg.min_delta_std))

    def norm_q(self, q: torch.Tensor) -> torch.Tensor:
        return (q - self.q_mean) / self.q_std

    def target_n(self, q: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """q (B, 8), the chunk (B, k, 8) in rad → what the head is trained to output (B, k, 8)."""
        if self.cfg.action_mode == "delta":
            return (actions - q[:, None] - self.delta_mean) / self.delta_std
        return self.norm_q(actions)

    def chunk_rad(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The inverse of target_n: the head's output (B, k, 8) → the commands in rad."""
        if self.cfg.action_mode == "delta":
            return q[:, None] + x * self.delta_std + self.delta_mean
        return x * self.q_std + self.q_mean

    # ------------------------------------------------------------------ the network
    def decode(self, image, q_n, tau_n, z, instruction=None) -> torch.Tensor:
        """image (B, 3, S, S), q_n, tau_n (B, 8) normalised, z (B, latent), instruction (B,) int
        (the index in cfg.instructions; with instructions only) → (B, k, 8) normalised."""
        state = [self.z_in(z), self.q_in(q_n)]
        if self.tau_in is not None:
            state.append(self.tau_in(tau_n))
        told = None
        if self.instruction_in is not None:
            if instruction is None:
                raise ValueError(f"this policy is told what to do: give one of its instructions "
                                 f"({', '.join(map(repr, self.cfg.instructions))})")
            told = self.instruction_in(instruction)                                   # (B, d)
            state.append(told)
        tokens = torch.cat([torch.stack(state, 1) + self.state_pos, self.image(image, told)], 1)  # (B, n_state + g², d)
        memory = self.encoder(tokens)
        h = self.decoder(self.queries.expand(image.shape[0], -1, -1), memory)               # (B, k, d)
        return self.head(h)

    def forward(self, image, q, tau, actions=None, pad=None, instruction=None):
        """Training (actions given: (B, k, 8) rad, pad (B, k) bool): (chunk_n, μ, logvar);
        inference (actions None): (chunk_n, None, None) with z = 0."""
        q_n, tau_n = self.norm_q(q), (tau - self.tau_mean) / self.tau_std
        if actions is None:
            z = torch.zeros(q.shape[0], self.cfg.latent_dim, device=q.device)
            return self.decode(image, q_n, tau_n, z, instruction), None, None
        mu, logvar = self.latent(q_n, self.target_n(q, actions), pad)
        return self.decode(image, q_n, tau_n, sample_latent(mu, logvar), instruction), mu, logvar

    def loss(self, image, q, tau, actions, pad, instruction=None) -> tuple[torch.Tensor, dict[str, float]]:
        """ACT's loss: L1 over the real entries of the normalised chunk (target_n) + kl_weight · KL."""
        pred, mu, logvar = self(image, q, tau, actions, pad, instruction)
        real = (~pad).unsqueeze(-1).float()                                     # (B, k, 1)
        l1 = ((pred - self.target_n(q, actions)).abs() * real).sum() / (real.sum() * N_JOINTS).clamp_min(1.0)
        kl = kl_divergence(mu, logvar)
        total = l1 + self.cfg.kl_weight * kl
        return total, {"loss": float(total.detach()), "l1": float(l1.detach()), "kl": float(kl.detach())}

    @torch.no_grad()
    def predict(self, image, q, tau, instruction=None) -> torch.Tensor:
        """(B, 3, S, S), (B, 8), (B, 8) (, (B,) int) → the chunk (B, k, 8) in rad, z = 0."""
        pred, _, _ = self(image, q, tau, instruction=instruction)
        return self.chunk_rad(q, pred)

    def instruction_index(self, instruction: str) -> int | None:
        """The index of `instruction` among the policy's (None for a policy without them);
        ValueError naming those it knows if it is not one."""
        if not self.cfg.instructions:
            return None
        if instruction not in self.cfg.instructions:
            raise ValueError(f"instruction {instruction!r}: this policy was trained on "
                             f"{', '.join(map(repr, self.cfg.instructions))}"
                             + (" (none given: set [task] instruction)" if not instruction else ""))
        return self.cfg.instructions.index(instruction)

    @property
    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())
