"""The `learned` predictor backend: one world step per call, JPEG frame and torques in N·m."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from hw_core.bench.model import fill_zero_branches
from hw_core.model.world_model import WorldModel, save_world_model
from hw_core.predictors.base import PredictorError
from hw_core.predictors.learned import LearnedPredictor
from tests.test_model_data import (  # noqa: F401 (one_torch_thread is a fixture)
    micro_config, one_torch_thread, render, write_play_episode,
)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    torch.manual_seed(0)
    model = fill_zero_branches(WorldModel(micro_config()))
    model.norm.set({"action_mean": np.zeros(8), "action_std": np.ones(8),
                    "tau_mean": np.linspace(-1, 1, 8), "tau_std": np.full(8, 0.5)})
    return save_world_model(model, tmp_path_factory.mktemp("model") / "model.pt")


def test_step_gives_a_jpeg_frame_and_torques(model_file, tmp_path):
    episode = write_play_episode(tmp_path / "context.mcap", seconds=1.0)
    predictor = LearnedPredictor(model_file, context_episode=episode)
    assert predictor.name == "learned" and "model.pt" in predictor.model_id
    # Until a command arrives, inference holds the pose the context ends in.
    from hw_core.model.dataset import load_episode
    ep = load_episode(episode, predictor.model.cfg.data, predictor.model.cfg.image_size)
    np.testing.assert_allclose(predictor.start_q, ep["actions"][predictor.model.cfg.window - 2], rtol=1e-6)
    outputs = [predictor.step(np.full(8, 0.1 * k)) for k in range(4)]
    for out in outputs:
        assert out.frame_format == "jpeg" and (out.width, out.height) == (32, 32)
        frame = cv2.imdecode(np.frombuffer(out.frame, np.uint8), cv2.IMREAD_COLOR)
        assert frame.shape == (32, 32, 3)
        assert out.tau.shape == (8,) and np.all(np.isfinite(out.tau))
    # reset() goes back to the episode start with the same noise: the same predictions again.
    predictor.reset()
    again = [predictor.step(np.full(8, 0.1 * k)) for k in range(4)]
    for a, b in zip(outputs, again):
        assert a.frame == b.frame
        np.testing.assert_array_equal(a.tau, b.tau)


def test_live_frame_context_and_bad_commands(model_file):
    predictor = LearnedPredictor(model_file)  # starts from the model's stored context
    predictor.step(np.zeros(8))
    ok, jpeg = cv2.imencode(".jpg", render(np.zeros(8), 64))
    predictor.set_context_frame(jpeg.tobytes(), np.zeros(8))
    first = predictor.step(np.zeros(8))
    predictor.reset()
    assert predictor.step(np.zeros(8)).frame == first.frame
    # A command of the wrong shape or with NaN is counted and the last good one is used.
    out = predictor.step(np.array([np.nan] * 8))
    assert predictor.rejected_actions == 1 and np.all(np.isfinite(out.tau))
    predictor.step(np.zeros(3))
    assert predictor.rejected_actions == 2


def test_vision_only_model_predicts_no_torque(tmp_path):
    """No torque, not zeros: zeros would be read as a torque (haptics would render −(0 − g))."""
    model = WorldModel(micro_config(torque_head=False))
    predictor = LearnedPredictor(save_world_model(model, tmp_path / "plain.pt"))
    out = predictor.step(np.zeros(8))
    assert out.tau is None and out.frame and not predictor.predicts_torque


def test_clear_errors(tmp_path, model_file):
    with pytest.raises(PredictorError, match=r"nowhere/model\.pt does not exist"):
        LearnedPredictor(tmp_path / "nowhere" / "model.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(PredictorError, match="junk.pt"):
        LearnedPredictor(tmp_path / "junk.pt")
    with pytest.raises(PredictorError, match="context episode .* does not exist"):
        LearnedPredictor(model_file, context_episode=tmp_path / "missing.mcap")


@pytest.mark.parametrize("kept_context", [False, True])
def test_benchmark_times_the_predictor_path_with_and_without_head(kept_context):
    """Whether a step runs the whole window (the torch head) or the newest frame on kept
    context features (the compiled readout), the bench times the torque read inside it, and
    leaves the head as it was."""
    import dataclasses

    from hw_core.bench.model import build_benchmark_model, step_latency

    cfg = micro_config()
    if kept_context:
        cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(
            cfg.dynamics, temporal_attention_levels=(), up_temporal_attention=False))
    model = build_benchmark_model(cfg)
    assert model.dynamics.context_cacheable == kept_context
    times, head_s, threads, plain = step_latency(cfg, steps=3, warmup=1, model=model, compare_vision_only=True)
    assert len(times) == 3 and len(plain) == 3 and threads >= 1
    assert 0 < head_s < float(np.median(times))
    assert "forward" not in vars(model.dynamics.torque_head)      # its own forward again


def test_head_switched_off_is_the_vision_only_variant():
    """The benchmark's vision-only side: the model with its head switched off steps exactly as
    a vision-only model of the same weights, and gets its head back afterwards."""
    import dataclasses

    from hw_core.bench.model import build_benchmark_model, torque_head_switched_off

    cfg = micro_config()
    model = build_benchmark_model(cfg)
    plain_cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, torque_head=False))
    vision_only = WorldModel(plain_cfg)
    vision_only.load_state_dict({k: v for k, v in model.state_dict().items()
                                 if not k.startswith("dynamics.torque_head.")})
    switched, reference = LearnedPredictor.from_model(model), LearnedPredictor.from_model(vision_only)
    actions = np.random.default_rng(1).normal(0.0, 0.3, (3, 8))
    for a in actions:
        with torque_head_switched_off(model):
            got = switched.step(a)
        expected = reference.step(a)
        assert got.tau is None and expected.tau is None
        assert got.frame == expected.frame
    assert model.dynamics.torque_head is not None
    assert np.any(LearnedPredictor.from_model(model).step(actions[0]).tau != 0)
