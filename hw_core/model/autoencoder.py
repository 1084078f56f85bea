"""Stage 1: the frame autoencoder.

Encoder: 5 layers of 3×3 conv + SiLU, two of them stride 2, to a 4-channel latent at 1/4
resolution, L2-normalised across channels at every location (each location is a point on the
unit sphere, so latents have a fixed scale whatever the image).

Decoder: a consistency model over images — a UNet that maps a noisy image x_t, its noise
levels (t → s) and the latent to v̂ (schedule.py), sampled in 1–3 steps from pure noise. The
latent enters twice: upsampled and concatenated to the UNet's input, and injected along the
down path, either "light" (one zero-initialised conv of the latent per level, resized) or
"controlnet" (a trainable copy of the down path and middle whose outputs are added to the
UNet's skips through zero-initialised 1×1 convs, as in ControlNet). With
decoder_patch_size p > 1 (tiny: 2) the UNet works on p×p pixel blocks folded into channels
(pixel unshuffle), so none of its layers runs at full resolution.

Images are float (N, 3, H, W) in [-1, 1], channels in cv2's BGR order.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from hw_core.model.blocks import (
    Downsample, NoiseLevelEmbedding, ResBlock, SpatialAttention, Upsample, norm, zero_init,
)
from hw_core.model.config import AutoencoderConfig
from hw_core.model.schedule import NoiseSchedule


def l2_normalise(latent: torch.Tensor, dim: int = -3) -> torch.Tensor:
    """Unit length across channels at every location (channels at `dim`, default C of
    (…, C, H, W))."""
    return F.normalize(latent, dim=dim, eps=1e-6)


class Encoder(nn.Module):
    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        w = cfg.encoder_width
        self.layers = nn.ModuleList([
            nn.Conv2d(3, w, 3, padding=1),
            nn.Conv2d(w, w, 3, stride=2, padding=1),   # 1/2
            nn.Conv2d(w, w, 3, padding=1),
            nn.Conv2d(w, w, 3, stride=2, padding=1),   # 1/4
            nn.Conv2d(w, cfg.latent_channels, 3, padding=1),
        ])

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        # images (N, 3, H, W) in [-1, 1] → latents (N, 4, H/4, W/4), unit norm per location
        h = images
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = F.silu(h)
        return l2_normalise(h, dim=1)


class DownPath(nn.Module):
    """The UNet's input conv, its levels of residual blocks (+ attention) and downsamples,
    and the middle block. Used twice by the ControlNet injection (main and control copy)."""

    def __init__(self, cfg: AutoencoderConfig, in_channels: int, emb_dim: int):
        super().__init__()
        ch = cfg.decoder_channels
        self.input = nn.Conv2d(in_channels, ch, 3, padding=1)
        self.blocks = nn.ModuleList()      # one entry per skip: a res block (+attn) or a downsample
        self.skip_channels = [ch]
        c, ds = ch, 1
        for level, m in enumerate(cfg.decoder_mult):
            for _ in range(cfg.decoder_res_blocks):
                layers = nn.ModuleList([ResBlock(c, ch * m, emb_dim, dropout=cfg.decoder_dropout)])
                c = ch * m
                if ds in cfg.decoder_attention_ds:
                    layers.append(SpatialAttention(c, c // cfg.decoder_head_channels, cfg.decoder_head_channels))
                self.blocks.append(layers)
                self.skip_channels.append(c)
            if level < len(cfg.decoder_mult) - 1:
                self.blocks.append(nn.ModuleList([Downsample(c)]))
                self.skip_channels.append(c)
                ds *= 2
        self.out_channels = c
        heads = max(1, c // cfg.decoder_head_channels)
        self.middle = nn.ModuleList([ResBlock(c, c, emb_dim, dropout=cfg.decoder_dropout),
                                     SpatialAttention(c, heads, c // heads),
                                     ResBlock(c, c, emb_dim, dropout=cfg.decoder_dropout)])

    def forward(self, x: torch.Tensor, emb: torch.Tensor, injections: list[torch.Tensor] | None = None):
        """x (N, C_in, H, W); emb (N, E); injections: optional features added after the
        input conv and after each level's downsample (light injection). Returns the skips
        (one per `skip_channels`) and the middle's output."""
        h = self.input(x)
        if injections is not None:
            h = h + injections[0]
        skips = [h]
        level = 0
        for layers in self.blocks:
            for layer in layers:
                h = layer(h, emb) if isinstance(layer, ResBlock) else layer(h)
            if isinstance(layers[0], Downsample):
                level += 1
                if injections is not None:
                    h = h + injections[level]
            skips.append(h)
        h = self.middle[0](h, emb)
        h = self.middle[1](h)
        h = self.middle[2](h, emb)
        return skips, h


class ConsistencyDecoder(nn.Module):
    """latent (N, 4, h, w) + noisy image (N, 3, H, W) + levels (N,), (N,) → v̂ (N, 3, H, W)."""

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.cfg = cfg
        ch = cfg.decoder_channels
        emb_dim = 4 * ch
        # patch_size p > 1: the UNet works on p×p pixel blocks folded into channels (pixel
        # unshuffle) and unfolds its output again, so no layer runs at full resolution.
        self.patch = cfg.decoder_patch_size
        in_channels = 3 * self.patch ** 2 + cfg.latent_channels
        self.noise_embedding = NoiseLevelEmbedding(ch, emb_dim)
        self.down = DownPath(cfg, in_channels, emb_dim)
        self.injection = cfg.decoder_injection
        if self.injection == "light":
            # One conv per resolution level, from the latent resized to that level.
            self.inject = nn.ModuleList(zero_init(nn.Conv2d(cfg.latent_channels, ch * m, 3, padding=1))
                                        for m in [1] + list(cfg.decoder_mult[:-1]))
        else:
            # ControlNet: a trainable copy of the down path reading the latent (and x_t), its
            # outputs added to the main skips and middle through zero-initialised 1×1 convs.
            self.control = DownPath(cfg, in_channels, emb_dim)
            self.control_skips = nn.ModuleList(zero_init(nn.Conv2d(c, c, 1)) for c in self.down.skip_channels)
            self.control_middle = zero_init(nn.Conv2d(self.down.out_channels, self.down.out_channels, 1))
        # Up path: res_blocks + 1 blocks per level, each eating one skip.
        self.up = nn.ModuleList()
        skip_channels = list(self.down.skip_channels)
        c = self.down.out_channels
        ds = 2 ** (len(cfg.decoder_mult) - 1)
        for level in reversed(range(len(cfg.decoder_mult))):
            m = cfg.decoder_mult[level]
            for i in range(cfg.decoder_res_blocks + 1):
                layers = nn.ModuleList([ResBlock(c + skip_channels.pop(), ch * m, emb_dim, dropout=cfg.decoder_dropout)])
                c = ch * m
                if ds in cfg.decoder_attention_ds:
                    layers.append(SpatialAttention(c, c // cfg.decoder_head_channels, cfg.decoder_head_channels))
                if level > 0 and i == cfg.decoder_res_blocks:
                    layers.append(Upsample(c))
                    ds //= 2
                self.up.append(layers)
        self.out_norm = norm(c)
        self.out = zero_init(nn.Conv2d(c, 3 * self.patch ** 2, 3, padding=1))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, s: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        if self.patch > 1:
            x_t = F.pixel_unshuffle(x_t, self.patch)                                # (N, 3p², H/p, W/p)
        size = x_t.shape[-1]
        emb = self.noise_embedding(t, s)                                            # (N, E)
        cond = F.interpolate(latent, size=(size, size), mode="nearest")              # (N, 4, H/p, W/p)
        x = torch.cat([x_t, cond], dim=1)                                            # (N, 3p² + 4, …)
        if self.injection == "light":
            # Conv at the latent's own resolution, then upsample: 16× cheaper than the other
            # way round at full resolution, and as expressive for a nearest-upsampled input.
            injections = [F.interpolate(conv(latent), size=(size >> i, size >> i), mode="nearest")
                          for i, conv in enumerate(self.inject)]
            skips, h = self.down(x, emb, injections)
        else:
            skips, h = self.down(x, emb)
            control_skips, control_h = self.control(x, emb)
            skips = [skip + zc(cs) for skip, zc, cs in zip(skips, self.control_skips, control_skips)]
            h = h + self.control_middle(control_h)
        for layers in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            for layer in layers:
                h = layer(h, emb) if isinstance(layer, ResBlock) else layer(h)
        v = self.out(F.silu(self.out_norm(h)))
        return F.pixel_shuffle(v, self.patch) if self.patch > 1 else v               # (N, 3, H, W)


class Autoencoder(nn.Module):
    def __init__(self, cfg: AutoencoderConfig, schedule: NoiseSchedule):
        super().__init__()
        self.cfg = cfg
        self.schedule = schedule
        self.encoder = Encoder(cfg)
        self.decoder = ConsistencyDecoder(cfg)

    def encode(self, images: torch.Tensor) -> torch.Tensor:  # (N, 3, H, W) → (N, 4, H/4, W/4)
        return self.encoder(images)

    def decode(self, latent: torch.Tensor, steps: int | None = None,
               noise: torch.Tensor | None = None) -> torch.Tensor:
        """latent (N, 4, h, w) → images (N, 3, H, W) in [-1, 1], `steps` consistency steps
        (default: the config's decoder_sample_steps) from pure noise (given, or drawn)."""
        steps = steps or self.cfg.decoder_sample_steps
        n, size = latent.shape[0], self.cfg.image_size
        x = noise if noise is not None else self.schedule.noise_like(latent.new_empty(n, 3, size, size))
        # x is x_{T-1}: ᾱ_{T-1} = 0, so pure noise is exactly the top of the schedule.
        levels = self.schedule.grid(steps)
        for t_level, s_level in zip(levels[:-1], levels[1:]):
            t = torch.full((n,), t_level, dtype=torch.long, device=latent.device)
            s = torch.full((n,), s_level, dtype=torch.long, device=latent.device)
            x = self.schedule.consistency(x, t, s, self.decoder(x, t, s, latent))
        return x.clamp(-1, 1)

    def loss(self, images: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The consistency loss of encoder + decoder on a batch of images (N, 3, H, W):
        MSE(G(x_t, t, s), x_s) with (t, s) from the decoder's step grid and one shared ε."""
        latent = self.encoder(images)
        t, s = self.schedule.sample_pairs(self.cfg.decoder_train_steps, images.shape[0], images.device)
        eps = self.schedule.noise_like(images, generator)
        x_t = self.schedule.q_sample(images, t, eps)
        x_s = self.schedule.q_sample(images, s, eps)
        prediction = self.schedule.consistency(x_t, t, s, self.decoder(x_t, t, s, latent))
        return F.mse_loss(prediction, x_s)
