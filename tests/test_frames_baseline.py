"""The baseline that also reads the recorded frames (`hapticworld baseline --frames F`): the
reference for how much the frames tell about the torque beyond the commands."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hw_core.model.baseline import CommandBaseline, fit_baseline, frame_stack, load_baseline, save_baseline
from hw_core.model.config import get_config
from hw_core.model.dataset import PlayDataset
from tests.test_model_cli import run
from tests.test_model_data import one_torch_thread, write_play_directory  # noqa: F401 (fixture)


def test_frame_stack_gives_the_frames_before_each_row_oldest_first_never_before_its_episode():
    pixels = torch.arange(6, dtype=torch.uint8)[:, None, None, None].expand(6, 2, 2, 3).contiguous()
    rows, starts = torch.tensor([0, 1, 4, 5]), torch.tensor([0, 0, 3, 3])   # episodes rows 0–2 and 3–5
    stacked = frame_stack(pixels, rows, starts, frames=2)                    # (4, 6, 2, 2)
    assert stacked.shape == (4, 6, 2, 2)
    seen = (stacked[:, ::3, 0, 0] * 255).round().long().tolist()             # channel 0 of each frame
    assert seen == [[0, 0], [0, 0], [3, 3], [3, 4]]                          # row 5 reads rows 3, 4


def scene_torque_dataset(episodes: int, steps: int = 40, size: int = 32, seed: int = 0) -> PlayDataset:
    """Commands that never move; each frame's brightness is random, and the torque of a step is
    that of the frame before it: only the frames tell the torque."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    brightness = rng.uniform(0, 1, n)
    frames = np.broadcast_to((brightness * 255).astype(np.uint8)[:, None, None, None], (n, size, size, 3)).copy()
    torques = np.zeros((n, 8), np.float32)
    for e in range(episodes):
        rows = np.arange(e * steps, (e + 1) * steps)
        torques[rows[1:], :] = 3.0 * brightness[rows[:-1], None]
    actions = np.zeros((n, 8), np.float32)
    names = [f"scene_s1_e{e:04d}.mcap" for e in range(episodes)]
    return PlayDataset(names, frames, actions, torques, [steps] * episodes, "synthetic", get_config("tiny").data)


def test_the_frames_baseline_reads_what_only_the_frames_show(one_torch_thread):
    train, held = scene_torque_dataset(12), scene_torque_dataset(2, seed=1)
    common = dict(history=2, hidden=64, steps=300, batch_size=64, lr=3e-3)
    commands_only = fit_baseline(train, **common)
    with_frames = fit_baseline(train, frames=1, **common)

    def rmse(baseline):
        predicted = baseline.predict(held.actions, held.frames if baseline.frames else None)
        return float(np.sqrt(((predicted - held.torques)[1:] ** 2).mean()))

    assert rmse(with_frames) < 0.4 * rmse(commands_only)
    assert with_frames.parameter_count > commands_only.parameter_count   # the CNN counts
    with pytest.raises(ValueError, match="recorded frames"):
        with_frames.predict(held.actions)


def test_a_saved_frames_baseline_loads_as_it_was_and_the_probes_refuse_it(tmp_path):
    stats = {k: np.zeros(8) if "mean" in k else np.ones(8) for k in ("action_mean", "action_std", "tau_mean", "tau_std")}
    torch.manual_seed(0)
    baseline = CommandBaseline(history=4, hidden=16, rate_hz=10.0, norm_stats=stats, frames=2)
    path = save_baseline(baseline, tmp_path / "frames.pt")
    loaded = load_baseline(path)
    assert loaded.frames == 2
    actions = np.random.default_rng(0).normal(size=(12, 8))
    frames = np.random.default_rng(1).integers(0, 255, (12, 64, 64, 3), dtype=np.uint8)
    np.testing.assert_array_equal(loaded.predict(actions, frames), baseline.predict(actions, frames))

    from hw_core.model.evaluate import EvaluationError
    from hw_core.model.probe import baseline_predictor
    with pytest.raises(EvaluationError, match="without --frames"):
        baseline_predictor(path)


def test_hapticworld_baseline_frames_trains_scores_and_refuses_what_it_must(tmp_path, capsys, one_torch_thread):
    data = write_play_directory(tmp_path / "play", count=2, seconds=5.0)
    held = write_play_directory(tmp_path / "held", count=1, seconds=5.0)
    common = ["--eval", str(held), "--cache-dir", str(tmp_path / "cache"), "--json"]
    assert run(["baseline", "--data", str(data), *common, "--frames", "2", "--steps", "20", "--hidden", "32",
                "--save", str(tmp_path / "b.pt")]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 2 and result["baseline"] == "commands and 2 recorded frames"
    assert np.isfinite(result["torque_rmse_nm"])
    assert run(["baseline", "--load", str(tmp_path / "b.pt"), *common]) == 0   # scored again, with its frames
    assert json.loads(capsys.readouterr().out)["torque_rmse_nm"] == pytest.approx(result["torque_rmse_nm"], rel=1e-5)

    # at another size: trained at 40 px, and scored again at it without being told
    assert run(["baseline", "--data", str(data), *common, "--frames", "1", "--steps", "5", "--hidden", "16",
                "--image-size", "40", "--save", str(tmp_path / "b40.pt")]) == 0
    capsys.readouterr()
    assert load_baseline(tmp_path / "b40.pt").image_size == 40
    assert run(["baseline", "--load", str(tmp_path / "b40.pt"), *common]) == 0
    assert np.isfinite(json.loads(capsys.readouterr().out)["torque_rmse_nm"])

    assert run(["baseline", "--data", str(data), *common, "--frames", "9"]) == 2
    assert "--frames 9" in capsys.readouterr().err
    # a control trains on training seeds only, as the world model does
    dev = write_play_directory(tmp_path / "dev", count=1, seconds=2.0)
    (dev / "play_00.mcap").rename(dev / "wipe_s900_e0000.mcap")
    assert run(["baseline", "--data", str(dev), *common]) == 2
    assert "development or test seeds" in capsys.readouterr().err


def test_on_model_frames_reads_recorded_frames_before_each_rollout_and_the_models_own_from_its_start(monkeypatch):
    """Each segment's steps read the recorded frames before the segment's start and the model's
    own frames from it on; whole episodes, from the first W−1 recorded frames."""
    from types import SimpleNamespace

    from hw_core.model import baseline as baseline_module

    context, n, segment = 3, 11, 4
    recorded = np.full((n, 8, 8, 3), 10, np.uint8)
    held = PlayDataset(["ep_s1_e0000.mcap"], recorded, np.zeros((n, 8), np.float32), np.zeros((n, 8), np.float32),
                       [n], "synthetic", get_config("tiny").data)

    class Runner:
        context_frames = context

        def __init__(self, model):
            pass

        def encode_frames(self, frames):
            return frames

    def roll_out(runner, latents, frames, actions, length, frames_out=None):
        for start in range(context, len(frames), length):   # the model's frame k says which rollout made it
            for k in range(start, min(start + length, len(frames))):
                frames_out[k] = 100 + length

    monkeypatch.setattr("hw_core.model.rollout.WorldModelRunner", Runner)
    monkeypatch.setattr("hw_core.model.evaluate.roll_out", roll_out)

    class Reader:   # a frames baseline that records, per call, what each predicted step read
        frames, image_size = 2, 8

        def __init__(self):
            self.calls = []

        def predict(self, actions, seen, start=0):
            self.calls.append((start, {k: [int(seen[max(k - j, 0)][0, 0, 0]) for j in (2, 1)]
                                       for k in range(start, len(actions))}))
            return np.zeros((len(actions), 8))

    reader = Reader()
    model = SimpleNamespace(cfg=SimpleNamespace(image_size=8))
    out = baseline_module.score_on_model_frames(reader, model, "m.pt", held, held.names, None, segment)
    assert {"segments", "whole_episodes"} <= set(out) and out["segment"] == segment
    own_segment, own_whole = 100 + segment, 100 + n
    assert [start for start, _ in reader.calls] == [3, 7, 3]        # segments at 3 and 7, then the whole episode
    (_, first), (_, second), (_, whole) = reader.calls
    assert first[3] == [10, 10] and first[4] == [10, own_segment] and first[6] == [own_segment] * 2
    assert second[7] == [10, 10] and second[8] == [10, own_segment]  # recorded before the second segment too
    assert whole[3] == [10, 10] and whole[9] == [own_whole] * 2
    assert set(first) == {3, 4, 5, 6} and set(second) == {7, 8, 9, 10}
