"""Training behaviour: the torque head reads the middle of the dynamics, a few steps on a
fixed synthetic batch lower both losses, and a saved model predicts exactly what it did."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hw_core.bench.model import fill_zero_branches
from hw_core.model.rollout import WorldModelRunner
from hw_core.model.train import AutoencoderObjective, DynamicsObjective
from hw_core.model.world_model import WorldModel, load_world_model, save_world_model
from tests.test_model_data import micro_config, one_torch_thread  # noqa: F401 (fixture)


def synthetic_window(cfg, batch: int = 4, seed: int = 0):
    """Latents, normalised actions and torques of a window, with torques that depend on the
    latents and the actions (so there is something to learn)."""
    g = torch.Generator().manual_seed(seed)
    frames, size = cfg.window, cfg.dynamics.latent_size
    latents = torch.nn.functional.normalize(torch.randn(batch, frames, 4, size, size, generator=g), dim=2)
    actions = torch.randn(batch, frames, 8 * cfg.dynamics.action_history, generator=g)
    torques = 0.5 * actions[..., :8] + latents.mean(dim=(3, 4)).repeat(1, 1, 2)
    return latents, actions, torques


def test_torque_head_reads_the_middle_of_the_dynamics():
    cfg = micro_config()
    torch.manual_seed(0)
    model = fill_zero_branches(WorldModel(cfg))  # no zero-initialised branch blocks the gradient
    latents, actions, torques = synthetic_window(cfg)
    b, frames = latents.shape[:2]
    t = torch.full((b, frames), 15)
    _, tau = model.dynamics(latents, t, t, actions)
    torch.nn.functional.mse_loss(tau, torques).backward()
    dyn = model.dynamics

    def grad_norm(module):
        return sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)

    assert grad_norm(dyn.torque_head) > 0
    # The torque loss reaches the trunk below the head: input, down path, middle, embeddings …
    for part in (dyn.input, dyn.down[0], dyn.down[-1], dyn.middle, dyn.noise_embedding, dyn.action_embedding):
        assert grad_norm(part) > 0, part
    # … and nothing after the middle: the head reads mid-stack features, not the output.
    for part in (*dyn.up, dyn.out, dyn.out_norm):
        assert grad_norm(part) == 0, part


def overfit(objective, params, batch, steps: int, lr: float):
    """Train on one fixed batch with fixed noise; losses per step (dict of lists)."""
    optimizer = torch.optim.AdamW(params, lr=lr)
    history = {}
    for _ in range(steps):
        torch.manual_seed(0)  # the same noise every step: only the weights change
        losses = objective(*batch)
        optimizer.zero_grad()
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        for key, value in losses.items():
            history.setdefault(key, []).append(float(value.detach()))
    return history


def test_a_few_steps_lower_both_dynamics_losses():
    cfg = micro_config()
    torch.manual_seed(0)
    model = WorldModel(cfg)
    objective = DynamicsObjective(model.dynamics, model.schedule, cfg.dynamics)
    history = overfit(objective, list(model.dynamics.parameters()), synthetic_window(cfg), steps=40, lr=3e-3)
    for key in ("dyn", "tau"):
        first, last = np.mean(history[key][:3]), np.mean(history[key][-3:])
        assert last < 0.7 * first, (key, first, last)


def test_a_few_steps_lower_the_autoencoder_loss():
    cfg = micro_config()
    torch.manual_seed(0)
    model = WorldModel(cfg)
    objective = AutoencoderObjective(model.autoencoder)
    x = torch.linspace(-1, 1, 32)
    images = torch.stack([torch.stack([x[None, :].expand(32, 32), x[:, None].expand(32, 32),
                                       torch.full((32, 32), 0.3 * k - 0.5)]) for k in range(4)])
    history = overfit(objective, list(model.autoencoder.parameters()), (images,), steps=30, lr=3e-3)
    assert np.mean(history["loss"][-3:]) < 0.7 * np.mean(history["loss"][:3])


def test_vision_only_variant_trains_without_torque_loss():
    cfg = micro_config(torque_head=False)
    model = WorldModel(cfg)
    losses = DynamicsObjective(model.dynamics, model.schedule, cfg.dynamics)(*synthetic_window(cfg))
    assert "tau" not in losses and torch.equal(losses["loss"], losses["dyn"])


def test_save_load_gives_identical_predictions(tmp_path):
    cfg = micro_config()
    torch.manual_seed(3)
    model = fill_zero_branches(WorldModel(cfg), seed=3).eval()
    model.norm.set({"action_mean": np.full(8, 0.1), "action_std": np.full(8, 0.5),
                    "tau_mean": np.arange(8) * 0.1, "tau_std": np.full(8, 2.0)})
    model.initial_latents.copy_(torch.nn.functional.normalize(torch.randn_like(model.initial_latents), dim=1))
    model.data_fingerprint, model.step = "abc123", 7
    path = save_world_model(model, tmp_path / "model.pt")
    loaded = load_world_model(path)
    assert loaded.data_fingerprint == "abc123" and loaded.step == 7 and loaded.cfg == cfg

    actions = np.random.default_rng(0).normal(0, 0.3, (5, 8))
    runs = []
    for m in (model, loaded):
        runner = WorldModelRunner(m)
        runs.append([runner.step_frame(a) for a in actions])
    for (frame_a, tau_a), (frame_b, tau_b) in zip(*runs):
        np.testing.assert_array_equal(frame_a, frame_b)
        np.testing.assert_array_equal(tau_a, tau_b)
    # Torques come out in N·m: de-normalised with the stored statistics (the same model with
    # identity statistics gives the normalised numbers).
    import copy

    normalised = copy.deepcopy(model)
    normalised.norm.set({**model.norm.as_dict(), "tau_mean": np.zeros(8), "tau_std": np.ones(8)})
    runner = WorldModelRunner(normalised)
    for a, (_, tau_nm) in zip(actions, runs[0]):
        tau_normalised = runner.step_frame(a)[1]
        assert tau_nm.shape == (8,) and tau_nm.dtype == np.float64
        np.testing.assert_allclose(tau_nm, tau_normalised * 2.0 + np.arange(8) * 0.1, rtol=1e-6, atol=1e-6)


def test_stage_two_takes_the_autoencoder_shapes_of_its_checkpoint(tmp_path):
    import dataclasses

    import pytest

    from hw_core.model.train import TrainingError, with_autoencoder_of

    cfg = micro_config()
    other = dataclasses.replace(cfg, autoencoder=dataclasses.replace(cfg.autoencoder, decoder_channels=16))
    merged = with_autoencoder_of(cfg, other, tmp_path / "autoencoder.pt")
    assert merged.autoencoder == other.autoencoder and merged.dynamics == cfg.dynamics
    # An autoencoder whose latents do not fit the dynamics is refused, naming the file.
    wrong = dataclasses.replace(cfg, autoencoder=dataclasses.replace(cfg.autoencoder, image_size=64))
    with pytest.raises(TrainingError, match="autoencoder.pt"):
        with_autoencoder_of(cfg, wrong, tmp_path / "autoencoder.pt")


def test_learning_rate_warms_up_then_stays_or_anneals_over_the_run():
    from hw_core.model.config import TrainConfig
    from hw_core.model.train import learning_rate_factor

    constant = learning_rate_factor(TrainConfig(warmup_steps=10), start=0, end=100)
    assert constant(0) == 0.1 and constant(9) == 1.0 and constant(99) == 1.0
    # A resumed run anneals from where it starts (step 50) to its last step (150).
    anneal = learning_rate_factor(TrainConfig(warmup_steps=10, final_lr_fraction=0.1), start=50, end=150)
    assert anneal(50) == 1.0 and abs(anneal(100) - 0.55) < 1e-9 and abs(anneal(150) - 0.1) < 1e-9
    values = [anneal(i) for i in range(50, 151)]
    assert all(a >= b for a, b in zip(values, values[1:]))  # never rises while annealing


def test_own_context_is_the_runners_rollout_from_the_recorded_frames_before_it():
    """`--own-context K`: the K newest context frames trained on are what a run-time step
    would have made from the recorded frames before them — the same latents as
    WorldModelRunner with the same noise — and the newest frame (the target) stays recorded."""
    from hw_core.model.dynamics import command_features

    cfg = micro_config()
    torch.manual_seed(2)
    model = fill_zero_branches(WorldModel(cfg), seed=2).eval()
    own = 3
    frames, size = cfg.window, cfg.dynamics.latent_size
    g = torch.Generator().manual_seed(4)
    latents = torch.nn.functional.normalize(torch.randn(1, frames + own, 4, size, size, generator=g), dim=2)
    commands_q = torch.randn(frames + own, 8, generator=g) * 0.3                      # rad, from rest
    features = command_features(model.norm.actions(commands_q), cfg.dynamics.action_history,
                                cfg.data.rate_hz)[None]                              # (1, T+K, 8·H)
    objective = DynamicsObjective(model.dynamics, model.schedule, cfg.dynamics, window=frames,
                                  own_context_frames=own)
    made = objective.own_context(latents, features, torch.Generator().manual_seed(cfg.seed))

    runner = WorldModelRunner(model, keep_context_features=False)
    runner.set_context_latents(latents[0, :frames - 1], commands_q[:frames - 1])
    for k in range(own):
        latent, _ = runner.step(commands_q[frames - 1 + k].numpy())
        torch.testing.assert_close(made[0, frames - 1 + k], latent, rtol=1e-4, atol=1e-5)
        assert not torch.allclose(made[0, frames - 1 + k], latents[0, frames - 1 + k])
    torch.testing.assert_close(made[0, :frames - 1], latents[0, :frames - 1])          # recorded before
    torch.testing.assert_close(made[0, -1], latents[0, -1])                            # the target


def test_training_on_own_context_scores_windows_of_the_models_length():
    """With own context the loss is taken on the last T frames of a T+K batch (the newest
    recorded), and a batch of T frames — validation's — is scored on recorded context as
    without the option."""
    cfg = micro_config()
    torch.manual_seed(0)
    model = fill_zero_branches(WorldModel(cfg))
    own = 2
    latents, actions, torques = synthetic_window(dataclasses.replace(cfg, data=dataclasses.replace(
        cfg.data, window=cfg.window + own)))
    plain = DynamicsObjective(model.dynamics, model.schedule, cfg.dynamics, window=cfg.window)
    every = DynamicsObjective(model.dynamics, model.schedule, cfg.dynamics, window=cfg.window,
                              own_context_frames=own, own_context_fraction=1.0)
    none = DynamicsObjective(model.dynamics, model.schedule, cfg.dynamics, window=cfg.window,
                             own_context_frames=own, own_context_fraction=0.0)
    last = (latents[:, own:], actions[:, own:], torques[:, own:])

    def loss(objective, batch):
        torch.manual_seed(7)
        return objective(*batch)["loss"]

    # Fraction 0: the last T frames as recorded, the same loss as the plain objective on them.
    torch.testing.assert_close(loss(none, (latents, actions, torques)), loss(plain, last))
    # Validation's T-frame batches: recorded context whatever the option.
    torch.testing.assert_close(loss(every, last), loss(plain, last))
    # Fraction 1: the loss is the plain loss of the last T frames with the rolled-out context in
    # place (the same random draws: the rollout's noise first, then the loss's), not the recorded one.
    torch.manual_seed(7)
    made = every.own_context(latents, actions)
    expected = plain(made[:, own:], actions[:, own:], torques[:, own:])["loss"]
    rolled = loss(every, (latents, actions, torques))
    torch.testing.assert_close(rolled, expected)
    assert not torch.allclose(made[:, own:], latents[:, own:])
    # Any other length is a mistake, said so.
    with pytest.raises(ValueError, match="own context"):
        every(latents[:, 1:], actions[:, 1:], torques[:, 1:])
