"""Shapes and parameter counts of the world model's configs (`iws` is built on a CPU too)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hw_core.bench.model import fill_zero_branches
from hw_core.model.config import ModelConfigError, ModelConfig, get_config, iws, tiny
from hw_core.model.schedule import NoiseSchedule
from hw_core.model.world_model import WorldModel
from tests.test_model_data import one_torch_thread  # noqa: F401 (fixture)


def window_inputs(cfg, batch: int, frames: int):
    size, channels = cfg.dynamics.latent_size, cfg.dynamics.latent_channels
    x = torch.randn(batch, frames, channels, size, size)
    t = torch.full((batch, frames), cfg.dynamics.context_noise_level)
    s = t.clone()
    t[:, -1], s[:, -1] = cfg.schedule.timesteps - 1, 0
    return x, t, s, torch.randn(batch, frames, 8 * cfg.dynamics.action_history)


def test_tiny_shapes_and_counts():
    cfg = tiny()
    model = WorldModel(cfg).eval()
    counts = model.parameter_counts()
    assert counts["total"] == sum(p.numel() for p in model.parameters())
    assert counts["total"] == counts["encoder"] + counts["decoder"] + counts["dynamics"] + counts["torque_head"]
    assert counts["total"] < 5_000_000  # a CPU model
    assert 0 < counts["torque_head"] < 0.02 * counts["total"]
    with torch.no_grad():
        images = torch.rand(2, 3, 64, 64) * 2 - 1
        latents = model.autoencoder.encode(images)
        assert latents.shape == (2, 4, 16, 16)
        torch.testing.assert_close(latents.norm(dim=1), torch.ones(2, 16, 16))  # unit length per location
        assert model.autoencoder.decode(latents).shape == (2, 3, 64, 64)
        v, tau = model.dynamics(*window_inputs(cfg, batch=2, frames=cfg.window))
    # tiny's up path mixes no frames and runs on the newest frame only; torques for all frames.
    assert not cfg.dynamics.up_temporal_attention
    assert v.shape == (2, 1, 4, 16, 16)
    assert tau.shape == (2, 10, 8)


def test_iws_builds_on_a_cpu_with_the_published_sizes():
    cfg = iws()
    model = WorldModel(cfg)
    counts = model.parameter_counts()
    # Facts file: ~34 M in all, decoder ~27.6 M, dynamics ~5.8 M, encoder ~700, head 181 K (~0.5 %).
    assert 30e6 < counts["total"] < 38e6
    assert 25e6 < counts["decoder"] < 30e6
    assert 5.3e6 < counts["dynamics"] < 6.3e6
    assert counts["encoder"] < 1000
    assert 150e3 < counts["torque_head"] < 220e3
    assert 0.003 < counts["torque_head"] / counts["total"] < 0.008
    widths = [cfg.dynamics.dim * m for m in cfg.dynamics.mult]
    assert widths == [64, 128]
    with torch.no_grad():
        # Two frames are enough to check the shapes (ten would only take longer).
        v, tau = model.dynamics.eval()(*window_inputs(cfg, batch=1, frames=2))
        assert v.shape == (1, 2, 4, 32, 32) and tau.shape == (1, 2, 8)
        latent = model.autoencoder.encode(torch.zeros(1, 3, 128, 128))
        assert latent.shape == (1, 4, 32, 32)
        t = torch.tensor([999])
        out = model.autoencoder.decoder.eval()(torch.randn(1, 3, 128, 128), t, torch.tensor([0]), latent)
        assert out.shape == (1, 3, 128, 128)


def test_vision_only_variant_has_no_head():
    cfg = tiny()
    plain_cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, torque_head=False))
    with_head, plain = WorldModel(cfg), WorldModel(plain_cfg)
    assert plain.dynamics.torque_head is None and not plain.has_torque_head
    assert plain.parameter_counts()["total"] == with_head.parameter_counts()["total"] - with_head.parameter_counts()["torque_head"]
    with torch.no_grad():
        v, tau = plain.dynamics.eval()(*window_inputs(cfg, batch=1, frames=3))
    assert tau is None and v.shape == (1, 1, 4, 16, 16)


def test_dynamics_is_causal_in_time():
    """Frame j's output depends on frames ≤ j only: changing the last frame changes nothing before it."""
    cfg = tiny()
    # With temporal attention in the up path too, so that v̂ comes out for every frame.
    cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, up_temporal_attention=True))
    torch.manual_seed(0)
    dynamics = fill_zero_branches(WorldModel(cfg).dynamics).eval()
    x, t, s, a = window_inputs(cfg, batch=1, frames=4)
    with torch.no_grad():
        v1, tau1 = dynamics(x, t, s, a)
        x2, a2 = x.clone(), a.clone()
        x2[:, -1] += 1.0
        a2[:, -1] += 1.0
        v2, tau2 = dynamics(x2, t, s, a2)
    torch.testing.assert_close(v1[:, :-1], v2[:, :-1], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(tau1[:, :-1], tau2[:, :-1], rtol=1e-4, atol=1e-5)
    assert not torch.allclose(v1[:, -1], v2[:, -1])


@pytest.mark.parametrize("reads_command_features", [False, True])
def test_kept_context_features_give_the_whole_windows_numbers(reads_command_features):
    """tiny's rollout keeps each context frame's per-frame features instead of recomputing
    the window: over a rollout longer than the window (frames enter and leave) it predicts
    the same latents and torques as running the whole window every step (with the head that
    reads the command features too: the compiled readout gets the same ones)."""
    import dataclasses

    from hw_core.model.rollout import WorldModelRunner

    cfg = tiny()
    cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(
        cfg.dynamics, torque_reads_command_features=reads_command_features))
    torch.manual_seed(1)
    model = fill_zero_branches(WorldModel(cfg)).eval()
    assert model.dynamics.context_cacheable
    cached, whole = WorldModelRunner(model), WorldModelRunner(model, keep_context_features=False)
    context = torch.nn.functional.normalize(torch.randn(cfg.window - 1, 4, 16, 16), dim=1)
    actions = torch.randn(cfg.window - 1, 8) * 0.3
    for runner in (cached, whole):
        runner.set_context_latents(context, actions)
    generator = torch.Generator().manual_seed(5)
    for _ in range(cfg.window + 3):
        action = (torch.randn(8, generator=generator) * 0.3).numpy()
        latent_cached, tau_cached = cached.step(action)
        latent_whole, tau_whole = whole.step(action)
        torch.testing.assert_close(latent_cached, latent_whole, rtol=1e-4, atol=1e-5)
        assert abs(tau_cached - tau_whole).max() < 1e-4


@pytest.mark.parametrize("reads_action, command_dim", [(True, 0), (False, 0), (True, 16), (False, 16)])
def test_compiled_torque_readout_is_the_torque_head_in_newton_metres(reads_action, command_dim):
    """The readout a step runs is the torch head's function, de-normalised: the same N·m for
    any weights (LayerNorm gain and bias included) and for features far from zero mean, with
    and without the command features as an input."""
    from hw_core.model.torque_head import TorqueHead, TorqueReadout

    torch.manual_seed(3)
    head = TorqueHead(feature_channels=24, emb_dim=40, hidden=16, command_dim=command_dim).eval()
    with torch.no_grad():
        for p in head.parameters():
            p.normal_(0.0, 0.5)
    tau_std, tau_mean = torch.rand(8) * 2 + 0.1, torch.randn(8)
    readout = TorqueReadout(head, tau_std, tau_mean, reads_action)
    for offset in (0.0, 30.0):
        features = torch.randn(1, 24, 6, 6) * 2 + offset
        noise_emb, action_emb = torch.randn(1, 40), torch.randn(1, 40)
        commands = torch.randn(command_dim) * 3 if command_dim else None
        embedding = noise_emb + action_emb if reads_action else noise_emb
        with torch.inference_mode():
            expected = (head(features, embedding, None if commands is None else commands[None])[0].double()
                        * tau_std.double() + tau_mean.double())
            got = readout(features, noise_emb, action_emb, commands)
        assert got.shape == (8,) and got.dtype == np.float64
        np.testing.assert_allclose(got, expected.numpy(), rtol=1e-4, atol=1e-4)
    # Its fast-math flags keep NaN meaning NaN: broken features give a torque the haptics refuse.
    features[0, 3, 2, 2] = float("nan")
    assert np.isnan(readout(features, noise_emb, action_emb, commands)).all()


def test_command_features_are_the_command_and_its_recent_rates():
    from hw_core.model.dynamics import command_features

    commands = torch.tensor([[0.0], [1.0], [3.0], [6.0]]).expand(4, 8)          # (L, 8)
    features = command_features(commands, history=3, rate_hz=10.0)             # (L, 24)
    assert features.shape == (4, 24)
    torch.testing.assert_close(features[:, 0], commands[:, 0])
    torch.testing.assert_close(features[:, 8], torch.tensor([0.0, 10.0, 20.0, 30.0]))   # (a_j − a_{j−1})·rate
    torch.testing.assert_close(features[:, 16], torch.tensor([0.0, 0.0, 10.0, 20.0]))   # one step further back
    assert command_features(commands, history=1, rate_hz=10.0) is commands


def test_schedule_and_consistency_map():
    schedule = NoiseSchedule(tiny().schedule)
    ab = schedule.alpha_bar
    assert ab[0] == 1.0 and ab[-1] == 0.0 and torch.all(ab[1:] <= ab[:-1])
    assert schedule.grid(3) == [999, 666, 333, 0] and schedule.grid(1) == [999, 0]
    x0 = torch.randn(2, 4, 8, 8)
    eps = torch.randn_like(x0)
    t = torch.tensor([999, 500])
    x_t = schedule.q_sample(x0, t, eps)
    sa, so = ab[t].sqrt().view(2, 1, 1, 1), (1 - ab[t]).sqrt().view(2, 1, 1, 1)
    v = sa * eps - so * x0  # the true v: a map to s = 0 must land exactly on x0
    torch.testing.assert_close(schedule.x0_from_v(x_t, t, v), x0, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(schedule.consistency(x_t, t, torch.tensor([0, 0]), v), x0, rtol=1e-4, atol=1e-4)
    # s = t would be the identity (context frames are never mapped, but the formula says so).
    torch.testing.assert_close(schedule.consistency(x_t, t, t, v), x_t)
    tt, ss = schedule.sample_pairs(3, 100)
    assert torch.all(tt > ss) and set(tt.tolist()) <= {999, 666, 333}


def test_configs_round_trip_and_name_errors(tmp_path):
    cfg = tiny()
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    path = tmp_path / "c.json"
    import json

    path.write_text(json.dumps(iws().to_dict()))
    assert get_config(str(path)) == iws()
    with pytest.raises(ModelConfigError, match="unknown model config 'tinny'.*tiny, iws"):
        get_config("tinny")
    with pytest.raises(ModelConfigError, match="latent_size"):
        dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, latent_size=8)).validate()


def test_bf16_autocast_steps_like_float32_and_devices_are_named():
    """bf16 autocast (the GPU option) runs the same rollout to within bf16 rounding — here on
    the CPU, which has bf16 too — and a device that is not there is named with what to use."""
    from hw_core.model.device import DeviceError, resolve_device
    from hw_core.model.rollout import WorldModelRunner

    cfg = tiny()
    torch.manual_seed(1)
    model = fill_zero_branches(WorldModel(cfg)).eval()
    full, half = WorldModelRunner(model), WorldModelRunner(model, bf16=True)
    context = torch.nn.functional.normalize(torch.randn(cfg.window - 1, 4, 16, 16), dim=1)
    for runner in (full, half):
        runner.set_context_latents(context, torch.zeros(cfg.window - 1, 8))
    for k in range(3):
        action = np.full(8, 0.1 * k)
        (latent_full, tau_full), (latent_half, tau_half) = full.step(action), half.step(action)
        assert latent_half.dtype == torch.float32 and np.all(np.isfinite(tau_half))
        assert torch.nn.functional.cosine_similarity(latent_full.flatten(), latent_half.flatten(), dim=0) > 0.95
        assert abs(tau_half - tau_full).max() < 0.1 * abs(tau_full).max() + 1e-3
    assert full.decode(latent_full).shape == half.decode(latent_half).shape == (64, 64, 3)

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(DeviceError, match="cpu, cuda"):
        resolve_device("gpu0")
    with pytest.raises(DeviceError, match="only cpu and cuda"):
        resolve_device("meta")
    if not torch.cuda.is_available():
        with pytest.raises(DeviceError, match="sees no CUDA GPU.*use cpu"):
            resolve_device("cuda")
