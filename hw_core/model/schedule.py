"""The noise schedule and the two-time consistency map shared by the decoder and the dynamics.

Scheme (the Interactive World Simulator's, chosen over EDM preconditioning):
- A discrete DDPM-style schedule with T = 1000 levels, ᾱ from a sigmoid (Chen 2023, "On the
  importance of noise scheduling"): ᾱ_0 = 1 (clean) … ᾱ_{T-1} = 0 (pure noise).
  q_sample(x₀, t, ε) = √ᾱ_t·x₀ + √(1−ᾱ_t)·ε, with ε clipped to ±6.
- The network predicts v = √ᾱ_t·ε − √(1−ᾱ_t)·x₀; x̂₀ = √ᾱ_t·x_t − √(1−ᾱ_t)·v̂.
- The consistency map from level t to a lower level s:
      G(x_t, t, s) = (s/t)·x_t + (1 − s/t)·x̂₀,
  trained with MSE against x_s = q_sample(x₀, s, the same ε).
- Sampling walks a grid T-1 → … → 0 in 1–3 steps; the dynamics uses one (T-1 → 0).

Why this and not EDM: the facts file gives this recipe for both models, so one small module
serves decoder and dynamics; v-prediction is well conditioned at both ends of the schedule
(at t = T-1 it is −x₀, at t → 0 it is ε) so the one-step T-1 → 0 map is a plain x₀ regression
from pure noise with no c_skip/c_out bookkeeping; and integer levels make the "stabilisation
level" of context frames (15 of 1000) and the step grid exact. EDM's continuous σ would do
the same job with σ_max standing in for T-1.
"""

from __future__ import annotations

import math

import torch

from hw_core.model.config import ScheduleConfig


class NoiseSchedule:
    def __init__(self, cfg: ScheduleConfig):
        self.timesteps = cfg.timesteps
        self.noise_clip = cfg.noise_clip
        u = torch.linspace(0.0, 1.0, cfg.timesteps, dtype=torch.float64)
        lo = 1 / (1 + math.exp(-cfg.sigmoid_start / cfg.sigmoid_tau))
        hi = 1 / (1 + math.exp(-cfg.sigmoid_end / cfg.sigmoid_tau))
        sig = torch.sigmoid((u * (cfg.sigmoid_end - cfg.sigmoid_start) + cfg.sigmoid_start) / cfg.sigmoid_tau)
        alpha_bar = ((hi - sig) / (hi - lo)).clamp(0.0, 1.0)
        alpha_bar[0] = 1.0
        alpha_bar[-1] = 0.0
        self.alpha_bar = alpha_bar.float()                       # (T,)
        # The betas this ᾱ implies (for reference; sampling uses ᾱ directly).
        self.betas = (1 - alpha_bar[1:] / alpha_bar[:-1].clamp_min(1e-12)).clamp(0, 0.999).float()

    # ------------------------------------------------------------------ helpers
    def _coefficients(self, t: torch.Tensor, like: torch.Tensor):
        """√ᾱ_t and √(1−ᾱ_t) for integer levels t (any shape), broadcast over `like`'s
        trailing dimensions."""
        a = self.alpha_bar.to(like.device)[t.long()]
        shape = t.shape + (1,) * (like.dim() - t.dim())
        return a.sqrt().view(shape), (1 - a).sqrt().view(shape)

    def noise_like(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        eps = torch.randn(x.shape, generator=generator, device=x.device, dtype=x.dtype)
        return eps.clamp(-self.noise_clip, self.noise_clip)

    # ------------------------------------------------------------------ the scheme
    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """x_t for levels t whose shape is a prefix of x0's (e.g. (B,) or (B, T))."""
        sa, so = self._coefficients(t, x0)
        return sa * x0 + so * eps

    def x0_from_v(self, x_t: torch.Tensor, t: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        sa, so = self._coefficients(t, x_t)
        return sa * x_t - so * v

    def consistency(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """G(x_t, t, s) = (s/t)·x_t + (1 − s/t)·x̂₀ (t ≥ 1)."""
        x0_hat = self.x0_from_v(x_t, t, v)
        ratio = (s.float() / t.float().clamp_min(1)).view(t.shape + (1,) * (x_t.dim() - t.dim()))
        return ratio * x_t + (1 - ratio) * x0_hat

    def grid(self, steps: int) -> list[int]:
        """The sampling levels for `steps` steps: [T-1, …, 0], e.g. 3 → [999, 666, 333, 0]."""
        top = self.timesteps - 1
        return [round(top * (steps - i) / steps) for i in range(steps + 1)]

    def sample_pairs(self, steps: int, n: int, device=None, generator=None) -> tuple[torch.Tensor, torch.Tensor]:
        """n training pairs (t, s), t > s, drawn uniformly from the pairs of the `steps` grid."""
        levels = self.grid(steps)
        pairs = [(levels[i], levels[j]) for i in range(steps) for j in range(i + 1, steps + 1)]
        table = torch.tensor(pairs, dtype=torch.long, device=device)     # (P, 2)
        pick = torch.randint(len(pairs), (n,), device=device, generator=generator)
        return table[pick, 0], table[pick, 1]
