"""The inference path: one autoregressive world step at a time over a sliding window.

The window holds the W-1 newest latents (context) and their commanded positions; a step
appends the new command, puts pure noise in the newest slot, and runs the dynamics once
(T-1 → 0): the same forward pass gives the newest latent and the torque of that frame. The
latent is re-normalised (unit length per location, like the encoder's), decoded to a frame
and slid into the context.

Context frames are labelled with the small "stabilisation" noise level (15 of 1000) but no
noise is added at inference: they already carry the model's own error, which is what the
label stands for, and a step stays a pure function of (context, command, seed).

Where the dynamics allow it (`context_cacheable`: no temporal attention before the middle's),
each context frame's per-frame features are computed once, when the frame enters the context,
and kept while it stays in the window; a step then runs the per-frame part of the stack for
two frames (the newest context frame and the frame being generated) instead of W. The result
is the same as running the whole window (tests/test_model_shapes.py checks it).

Used by the learned predictor, by evaluation and by the benchmark, so the three measure the
same code.
"""

from __future__ import annotations

import numpy as np
import torch

from hw_core.model.autoencoder import l2_normalise
from hw_core.model.dataset import frames_to_tensor_layout, tensor_layout_to_frames
from hw_core.model.device import autocast
from hw_core.model.dynamics import command_features
from hw_core.model.torque_head import TorqueReadout
from hw_core.model.world_model import WorldModel


def newest_frame_of_window(dynamics, schedule, context: torch.Tensor, noise: torch.Tensor, actions: torch.Tensor,
                           levels: list[int], context_level: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One world step by the whole window: context latents (B, W-1, C, h, w), labelled
    `context_level` with no noise added; the newest frame from `noise` (B, C, h, w) through the
    sampling grid `levels`; actions (B, W, 8·H) the window's command features. Returns the new
    latent, re-normalised (B, C, h, w), and the normalised torques of the window (B, W, 8) from
    the last level's pass (None without a torque head). The reference a step with kept context
    features must match, and how training makes the model's own context (train.py)."""
    b, frames = context.shape[0], context.shape[1] + 1
    x, tau = noise, None
    for t_level, s_level in zip(levels[:-1], levels[1:]):
        t = torch.full((b, frames), context_level, dtype=torch.long, device=context.device)
        s = t.clone()
        t[:, -1], s[:, -1] = t_level, s_level
        v, tau = dynamics(torch.cat([context, x[:, None]], dim=1), t, s, actions)
        x = schedule.consistency(x, t[:, -1], s[:, -1], v[:, -1].float())
    return l2_normalise(x.float(), dim=1), tau


class WorldModelRunner:
    def __init__(self, model: WorldModel, seed: int | None = None, keep_context_features: bool = True,
                 bf16: bool = False):
        self.model = model.eval()
        self.bf16 = bf16                                        # autocast the stack (device.py)
        # False: run the whole window every step (the reference the kept features must match).
        self.keep_context_features = keep_context_features and model.dynamics.context_cacheable
        self.cfg = model.cfg
        self.context_frames = self.cfg.window - 1
        self.seed = self.cfg.seed if seed is None else seed
        self.device = next(model.parameters()).device
        self.generator = torch.Generator().manual_seed(self.seed)
        # Commands kept: the context frames' and, before them, the history the newest context
        # frames' conditioning reaches back to (dynamics.action_history − 1 more).
        self.history = self.cfg.dynamics.action_history - 1
        self.rate_hz = self.cfg.data.rate_hz
        self.latents = model.initial_latents.clone()           # (W-1, C, h, w)
        self.commands = self._pad_commands(model.norm.actions(model.initial_actions.clone()))  # (H-1 + W-1, 8)
        self._initial = (self.latents.clone(), self.commands.clone())
        self._features = None                                   # kept context features, (W-1, …)
        self._entering = None                                   # (latent, action) whose features are due
        self._levels = model.schedule.grid(self.cfg.dynamics.sample_steps)
        # The torque of a step's frame, in N·m: read by the compiled readout where the step
        # computes that frame alone (kept context), by the torch head in a whole window.
        head = model.dynamics.torque_head
        self._torque_readout = (TorqueReadout(head, model.norm.tau_std, model.norm.tau_mean,
                                              self.cfg.dynamics.torque_reads_action)
                                if head is not None and self.keep_context_features else None)
        # Called with what the compiled readout reads at every step (features, noise and action
        # embeddings, command features): the head fit on rollouts records it (head_on_rollouts).
        self.on_torque_read = None
        self._tau_std, self._tau_mean = (b.detach().cpu().numpy().astype(np.float64)
                                         for b in (model.norm.tau_std, model.norm.tau_mean))
        size = self.cfg.image_size
        self._decoder_noise = model.schedule.noise_like(
            torch.empty(1, 3, size, size), torch.Generator().manual_seed(self.seed + 1)).to(self.device)

    @property
    def reads_torque_per_step(self) -> bool:
        """Whether a step reads its torque through the compiled readout (kept context features)."""
        return self._torque_readout is not None

    # ------------------------------------------------------------------ context
    @torch.inference_mode()
    def encode_frames(self, frames: np.ndarray) -> torch.Tensor:
        """BGR uint8 (N, H, W, 3) at the model's resolution → latents (N, C, h, w)."""
        images = torch.from_numpy(frames_to_tensor_layout(frames)).to(self.device)
        with autocast(self.device, self.bf16):
            return self.model.autoencoder.encode(images).float()

    def set_context(self, frames: np.ndarray, actions_q: np.ndarray) -> None:
        """Start from recorded frames (K, H, W, 3) and their commands (K, 8) — or more
        commands than frames, the earlier ones being those before the first frame. With fewer
        than W-1 frames the first one is repeated before them (a robot at rest until then)."""
        self.set_context_latents(self.encode_frames(frames), torch.as_tensor(actions_q, dtype=torch.float32))

    @torch.inference_mode()
    def set_context_latents(self, latents: torch.Tensor, actions_q: torch.Tensor) -> None:
        """Context latents (K, C, h, w) and commands (≥ K, 8) rad, as in `set_context`."""
        if len(actions_q) < len(latents):
            raise ValueError(f"{len(latents)} context frames but only {len(actions_q)} commands")
        extra = len(actions_q) - len(latents)                  # commands before the first frame
        latents = latents[-self.context_frames:]
        missing = self.context_frames - len(latents)
        if missing > 0:
            latents = torch.cat([latents[:1].expand(missing, *latents.shape[1:]), latents])
            first = actions_q[extra:extra + 1]
            actions_q = torch.cat([actions_q[:extra], first.expand(missing, -1), actions_q[extra:]])
        self.latents = latents.to(self.device).clone()
        self.commands = self._pad_commands(self.model.norm.actions(actions_q.to(self.device).float()))
        self._initial = (self.latents.clone(), self.commands.clone())
        self._features = None
        self.generator.manual_seed(self.seed)

    def reset(self) -> None:
        """Back to the context last set (or the model's initial context), same noise seed."""
        self.latents, self.commands = self._initial[0].clone(), self._initial[1].clone()
        self._features = None
        self.generator.manual_seed(self.seed)

    def _pad_commands(self, commands: torch.Tensor) -> torch.Tensor:
        """The last H-1 + W-1 of these normalised commands, the first repeated before them
        where there are fewer (at rest before)."""
        keep = self.history + self.context_frames
        commands = commands[-keep:]
        if len(commands) < keep:
            commands = torch.cat([commands[:1].expand(keep - len(commands), -1), commands])
        return commands

    def _features_of(self, commands: torch.Tensor, frames: int) -> torch.Tensor:
        """The conditioning of the last `frames` of these kept commands (frames, 8·H)."""
        return command_features(commands, self.history + 1, self.rate_hz)[-frames:]

    # ------------------------------------------------------------------ stepping
    @torch.inference_mode()
    def step(self, action_q) -> tuple[torch.Tensor, np.ndarray | None]:
        """One world step from the newest command (8,) rad → (newest latent (C, h, w),
        its torque (8,) N·m, None for a vision-only model)."""
        with autocast(self.device, self.bf16):
            return self._step(action_q)

    def _step(self, action_q) -> tuple[torch.Tensor, np.ndarray | None]:
        model, schedule = self.model, self.model.schedule
        command = model.norm.actions(torch.as_tensor(np.asarray(action_q, np.float32)).to(self.device))
        commands = torch.cat([self.commands, command[None]])                     # (H-1 + W, 8)
        frames = self.context_frames + 1
        actions = self._features_of(commands, frames)                            # (W, 8·H)
        action = actions[-1]
        noise = schedule.noise_like(torch.empty(self.latents.shape[1:]), self.generator).to(self.device)
        x = noise                                                                 # (C, h, w) at T-1
        context_level = self.cfg.dynamics.context_noise_level
        dynamics, tau = model.dynamics, None
        if self.keep_context_features:
            x, tau = self._step_kept(x, action, context_level)
            latent = l2_normalise(x.float(), dim=0)
        else:
            latent, tau_normalised = newest_frame_of_window(dynamics, schedule, self.latents[None], x[None],
                                                            actions[None], self._levels, context_level)
            latent = latent[0]
            if tau_normalised is not None:
                tau = tau_normalised[0, -1].float().cpu().numpy() * self._tau_std + self._tau_mean  # (8,) N·m
        self.latents = torch.cat([self.latents[1:], latent[None]])
        self.commands = commands[1:]
        if self.keep_context_features:
            self._entering = (latent, action)   # its features are computed with the next step's
        return latent, tau

    def _step_kept(self, x, action, context_level: int):
        """The newest frame from the kept context features (context_cacheable dynamics).
        The frame that entered the context last step gets its features here, in one batch
        with the frame being generated (two frames cost little more than one)."""
        dynamics, schedule, device = self.model.dynamics, self.model.schedule, self.device
        label = torch.full((1,), context_level, dtype=torch.long, device=device)
        if self._features is None:                      # a new context: all its frames at once
            labels = label.expand(self.context_frames)
            self._features = dynamics.context_features(self.latents, labels,
                                                       self._features_of(self.commands, self.context_frames))
            self._entering = None
        tau = None
        for i, (t_level, s_level) in enumerate(zip(self._levels[:-1], self._levels[1:])):
            t = torch.full((1,), t_level, dtype=torch.long, device=device)
            s = torch.full((1,), s_level, dtype=torch.long, device=device)
            if i == 0 and self._entering is not None:
                latent, entering_action = self._entering
                noise_emb, action_emb = dynamics.embed(torch.cat([label, t]), torch.cat([label, s]),
                                                       torch.stack([entering_action, action]))
                h, skips = dynamics.frame_features(torch.stack([latent, x]), noise_emb, action_emb)
                self._features = torch.cat([self._features[1:], h[:1]])
                self._entering = None
                h, skips, noise_emb, action_emb = h[1:], [z[1:] for z in skips], noise_emb[1:], action_emb[1:]
            else:
                noise_emb, action_emb = dynamics.embed(t, s, action[None])
                h, skips = dynamics.frame_features(x[None], noise_emb, action_emb)
            h = dynamics.newest_middle(self._features[None], h, noise_emb, action_emb)
            v = dynamics.up_path(h, skips, noise_emb, action_emb, 1)
            x = schedule.consistency(x, t[0], s[0], v[0].float())
            last = i == len(self._levels) - 2
            if last and dynamics.torque_head is not None:   # (a benchmark switches it off)
                hook = dynamics.torque_features_hook
                read = h if hook is None else hook(h)
                if self.on_torque_read is not None:
                    self.on_torque_read(read, noise_emb, action_emb, action)
                tau = self._torque_readout(read, noise_emb, action_emb, action)  # (8,) N·m
        return x, tau

    @torch.inference_mode()
    def decode(self, latent: torch.Tensor) -> np.ndarray:
        """latent (C, h, w) → BGR uint8 frame (H, W, 3). The decoder's starting noise is the
        same every call, so a frame is a function of its latent alone (and decoding a step
        or not never shifts the dynamics' noise)."""
        with autocast(self.device, self.bf16):
            image = self.model.autoencoder.decode(latent[None], noise=self._decoder_noise)[0]
        return tensor_layout_to_frames(image.float().cpu().numpy())

    def step_frame(self, action_q) -> tuple[np.ndarray, np.ndarray | None]:
        """One world step → (frame BGR uint8 (H, W, 3), torque (8,) N·m or None)."""
        latent, tau = self.step(action_q)
        return self.decode(latent), tau
