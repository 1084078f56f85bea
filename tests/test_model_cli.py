"""`hapticworld train` and `hapticworld eval` end to end on a few small episodes, and the
errors that name what to fix."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from hw_core.model import evaluate as evaluate_module
from tests.test_model_data import micro_config, one_torch_thread, write_play_directory  # noqa: F401 (fixture)
from tools import model_cli


def run(argv) -> int:
    parser = argparse.ArgumentParser(prog="hapticworld")
    sub = parser.add_subparsers(dest="command", required=True)
    model_cli.register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data = write_play_directory(root / "play", count=3, seconds=7.0)
    config = root / "micro.json"
    config.write_text(json.dumps(micro_config().to_dict()))
    return root, data, config


def test_train_both_stages_resume_and_eval(workspace, capsys):
    root, data, config = workspace
    out, cache = root / "out", root / "cache"
    common = ["--config", str(config), "--data", str(data), "--out", str(out), "--cache-dir", str(cache)]
    assert run(["train", "autoencoder", *common, "--steps", "4"]) == 0
    assert (out / "autoencoder.pt").exists() and (out / "autoencoder_curves.png").exists()
    assert run(["train", "dynamics", *common, "--steps", "4"]) == 0
    for name in ("dynamics.pt", "model.pt", "dynamics_curves.png"):
        assert (out / name).exists(), name
    assert "dynamics" in capsys.readouterr().err  # the progress bar and summary go to stderr

    assert run(["train", "dynamics", *common, "--steps", "6", "--resume", str(out / "dynamics.pt")]) == 0
    from hw_core.model.world_model import read_checkpoint

    checkpoint = read_checkpoint(out / "dynamics.pt")
    assert checkpoint["step"] == 6 and "optimizer" in checkpoint and checkpoint["normalisation"]
    assert "optimizer" not in read_checkpoint(out / "model.pt")  # the inference file stays small
    # every checkpoint's model is kept, for scoring checkpoints afterwards
    assert read_checkpoint(out / "model_4.pt")["step"] == 4 and read_checkpoint(out / "model_6.pt")["step"] == 6

    # Fine-tuning: a new run from the model file's weights and normalisation, step count from 0.
    tuned = root / "tuned"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(tuned), "--cache-dir", str(cache),
                "--init", str(out / "model.pt"), "--steps", "2", "--lr", "2e-4"]) == 0
    assert "fine-tuning" in capsys.readouterr().err
    start, finetuned = read_checkpoint(out / "model.pt"), read_checkpoint(tuned / "dynamics.pt")
    assert finetuned["step"] == 2
    # the shapes are the model's; how it trained is this run's own, as its flags said
    assert {k: v for k, v in finetuned["config"].items() if k != "train_dynamics"} == \
        {k: v for k, v in start["config"].items() if k != "train_dynamics"}
    assert start["config"]["train_dynamics"]["steps"] == 6
    assert finetuned["config"]["train_dynamics"]["steps"] == 2 and finetuned["config"]["train_dynamics"]["lr"] == 2e-4
    assert finetuned["normalisation"] == start["normalisation"]
    assert all(torch.equal(start["state_dict"][k], v)  # the frozen autoencoder is the model's own
               for k, v in finetuned["state_dict"].items() if k.startswith("autoencoder."))
    # Variant (b): the same weights, the head now reading the command embedding too.
    assert not start["config"]["dynamics"]["torque_reads_action"]
    reads_command = root / "reads_command"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(reads_command), "--cache-dir", str(cache),
                "--init", str(out / "model.pt"), "--steps", "1", "--head-reads-command"]) == 0
    assert read_checkpoint(reads_command / "model.pt")["config"]["dynamics"]["torque_reads_action"]
    assert run(["train", "dynamics", *common, "--steps", "7", "--resume", str(out / "dynamics.pt"),
                "--head-reads-command"]) == 2
    assert "a resumed run keeps its head" in capsys.readouterr().err

    # Own context: a fine-tuning whose windows are partly the model's rollout, recorded in its config and
    # kept by a resumed run; an --init run from it starts on recorded context again.
    own = root / "own"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(own), "--cache-dir", str(cache),
                "--init", str(out / "model.pt"), "--steps", "2", "--own-context", "2",
                "--own-context-fraction", "1"]) == 0
    assert read_checkpoint(own / "model.pt")["config"]["train_dynamics"]["own_context_frames"] == 2
    assert run(["train", "dynamics", "--data", str(data), "--out", str(own), "--cache-dir", str(cache),
                "--resume", str(own / "dynamics.pt"), "--steps", "3"]) == 0
    assert read_checkpoint(own / "dynamics.pt")["config"]["train_dynamics"]["own_context_frames"] == 2
    assert run(["train", "dynamics", "--data", str(data), "--out", str(root / "own2"), "--cache-dir", str(cache),
                "--init", str(own / "model.pt"), "--steps", "1"]) == 0
    assert read_checkpoint(root / "own2" / "model.pt")["config"]["train_dynamics"]["own_context_frames"] == 0
    capsys.readouterr()
    assert run(["train", "dynamics", *common, "--steps", "7", "--resume", str(out / "dynamics.pt"),
                "--own-context", "10"]) == 2
    assert "own_context_frames" in capsys.readouterr().err

    # A readout refit: a new, wider head trained alone; the trunk stays the model's, bit for bit.
    refit = root / "refit"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(refit), "--cache-dir", str(cache),
                "--init", str(out / "model.pt"), "--steps", "2", "--head-only", "--torque-hidden", "24"]) == 0
    before, after = read_checkpoint(out / "model.pt"), read_checkpoint(refit / "model.pt")
    assert after["config"]["dynamics"]["torque_hidden"] == 24 and after["config"]["train_dynamics"]["head_only"]
    head = "dynamics.torque_head."
    assert all(torch.equal(before["state_dict"][k], v) for k, v in after["state_dict"].items() if not k.startswith(head))
    assert after["state_dict"][head + "mlp.0.weight"].shape[0] == 24
    # Resumed, it stays head-only (the trunk still the model's).
    assert run(["train", "dynamics", "--data", str(data), "--out", str(refit), "--cache-dir", str(cache),
                "--resume", str(refit / "dynamics.pt"), "--steps", "3"]) == 0
    resumed = read_checkpoint(refit / "model.pt")
    assert resumed["step"] == 3
    assert all(torch.equal(before["state_dict"][k], v) for k, v in resumed["state_dict"].items() if not k.startswith(head))
    assert not all(torch.equal(after["state_dict"][k], v) for k, v in resumed["state_dict"].items() if k.startswith(head))
    # A head that reads the command features too: a new head, wider by them, the trunk as it was.
    with_commands = root / "refit_commands"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(with_commands), "--cache-dir", str(cache),
                "--init", str(out / "model.pt"), "--steps", "1", "--head-only", "--head-reads-command-features"]) == 0
    refit_cfg = read_checkpoint(with_commands / "model.pt")
    assert refit_cfg["config"]["dynamics"]["torque_reads_command_features"]
    first = refit_cfg["state_dict"][head + "mlp.0.weight"]
    assert first.shape[1] == before["state_dict"][head + "mlp.0.weight"].shape[1] + 8 * before["config"]["dynamics"]["action_history"]
    # A model made by a refit fine-tunes whole again unless told otherwise.
    whole = root / "whole_again"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(whole), "--cache-dir", str(cache),
                "--init", str(refit / "model.pt"), "--steps", "1"]) == 0
    again = read_checkpoint(whole / "model.pt")
    assert not again["config"]["train_dynamics"]["head_only"]
    assert not all(torch.equal(resumed["state_dict"][k], v) for k, v in again["state_dict"].items() if not k.startswith(head))
    # Without a model to refit, it says what to give.
    assert run(["train", "dynamics", *common, "--steps", "7", "--head-only"]) == 2
    assert "give the model with --init" in capsys.readouterr().err

    capsys.readouterr()
    assert run(["eval", str(data), "--model", str(out / "model.pt"), "--json", "--out", str(root / "eval"),
                "--cache-dir", str(cache)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["model_step"] == 6 and result["data_matches_training"]
    assert set(result["psnr_db"]) == {"1", "10", "50"} and result["psnr_db"]["1"] > 0
    assert result["torque_rmse_nm"] > 0 and len(result["torque_nrmse_per_joint_pct"]) == 8
    assert any((root / "eval").glob("torque_*.png"))

    assert run(["eval", str(data), "--model", str(out / "model.pt"), "--out", str(root / "eval"),
                "--cache-dir", str(cache)]) == 0
    table = capsys.readouterr().out
    assert "torque RMSE" in table and "frame PSNR at 50 steps" in table


@pytest.fixture(scope="module")
def trained_model(workspace):
    """A micro model trained for a few steps on the workspace's play episodes."""
    root, data, config = workspace
    out = root / "trained"
    common = ["--config", str(config), "--data", str(data), "--out", str(out), "--cache-dir", str(root / "cache")]
    assert run(["train", "autoencoder", *common, "--steps", "2"]) == 0
    assert run(["train", "dynamics", *common, "--steps", "2"]) == 0
    return out / "model.pt"


def eval_json(capsys, *argv) -> dict:
    capsys.readouterr()
    assert run(["eval", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_eval_scores_every_episode_the_model_was_not_trained_on(workspace, trained_model, tmp_path, capsys):
    import shutil

    from hw_core.model.dataset import PlayDataset
    root, data, _ = workspace
    cache = ["--cache-dir", str(root / "cache"), "--out", str(tmp_path / "eval")]
    cfg = micro_config()
    split = PlayDataset.from_directory(data, cfg.data, cfg.image_size, root / "cache")

    # Its own training folder: only the episodes outside its training split.
    result = eval_json(capsys, str(data), "--model", str(trained_model), *cache)
    assert result["episode_names"] == split.val_names and result["episodes"] == len(split.val_names)

    # A folder of fresh held-out episodes is scored whole, whatever their names hash to.
    fresh = write_play_directory(tmp_path / "fresh", count=4, seconds=2.0)
    result = eval_json(capsys, str(fresh), "--model", str(trained_model), *cache)
    assert result["episode_names"] == [f"play_{i:02d}.mcap" for i in range(4)]
    assert "trained on none of them" in result["episode_choice"]

    # A training episode copied in under another name is recognised by its content and left out.
    shutil.copy(data / split.train_names[0], fresh / "copied.mcap")
    result = eval_json(capsys, str(fresh), "--model", str(trained_model), *cache)
    assert "copied.mcap" not in result["episode_names"] and len(result["episode_names"]) == 4
    assert "1 of the folder's 5 were in its training set" in result["episode_choice"]

    # The readable report lists the episodes it scored.
    capsys.readouterr()
    assert run(["eval", str(fresh), "--model", str(trained_model), *cache]) == 0
    assert "play_00.mcap, play_01.mcap, play_02.mcap, play_03.mcap" in capsys.readouterr().out


def test_eval_without_a_model_file_knows_only_its_fingerprint(workspace, trained_model, tmp_path, capsys):
    """A model file written before models listed their training episodes: its own training
    folder gives its validation split, any other folder is scored whole."""
    from hw_core.model.dataset import PlayDataset
    from hw_core.model.world_model import read_checkpoint
    root, data, _ = workspace
    old = tmp_path / "old.pt"
    payload = read_checkpoint(trained_model)
    del payload["training_episodes"]
    torch.save(payload, old)
    cache = ["--cache-dir", str(root / "cache"), "--out", str(tmp_path / "eval")]
    cfg = micro_config()
    split = PlayDataset.from_directory(data, cfg.data, cfg.image_size, root / "cache")
    result = eval_json(capsys, str(data), "--model", str(old), *cache)
    assert result["episode_names"] == split.val_names
    assert "validation split of the model's own training data" in result["episode_choice"]
    fresh = write_play_directory(tmp_path / "fresh", count=2, seconds=2.0)
    result = eval_json(capsys, str(fresh), "--model", str(old), *cache)
    assert result["episode_names"] == ["play_00.mcap", "play_01.mcap"]


def test_eval_without_model_picks_the_shipped_model_of_the_episodes_task(workspace, trained_model, tmp_path,
                                                                          capsys, monkeypatch):
    import shutil
    root, _, _ = workspace
    models = tmp_path / "models"
    (models / "micro").mkdir(parents=True)
    shutil.copy(trained_model, models / "micro" / "model.pt")
    (models / "micro" / "README.md").write_text("# micro\n\n| | |\n|---|---|\n| tasks | `test`, `other` |\n")
    (models / "card_only").mkdir()
    (models / "card_only" / "README.md").write_text("| tasks | `test` |\n")  # no model.pt: not shipped
    monkeypatch.setattr(evaluate_module, "MODELS", models)
    fresh = write_play_directory(tmp_path / "fresh", count=2, seconds=2.0)  # metadata task "test"
    result = eval_json(capsys, str(fresh), "--cache-dir", str(root / "cache"), "--out", str(tmp_path / "eval"))
    assert result["model"] == str(models / "micro" / "model.pt")
    assert result["model_choice"] == "the shipped model of task 'test' (models/micro)"

    capsys.readouterr()
    assert run(["eval", str(fresh), "--cache-dir", str(root / "cache"), "--out", str(tmp_path / "eval")]) == 0
    captured = capsys.readouterr()
    assert "the shipped model of task 'test' (models/micro)" in captured.out + captured.err


def test_errors_name_what_to_fix(workspace, tmp_path, capsys, monkeypatch):
    root, data, config = workspace
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(["train", "autoencoder", "--config", str(config), "--data", str(empty)]) == 2
    assert f"no episodes (*.mcap) in {empty}" in capsys.readouterr().err
    assert run(["train", "autoencoder", "--config", "tinny", "--data", str(data)]) == 2
    assert "unknown model config 'tinny'" in capsys.readouterr().err
    # Stage 2 without a stage-1 checkpoint says how to make one.
    assert run(["train", "dynamics", "--config", str(config), "--data", str(data), "--out", str(tmp_path / "o"),
                "--cache-dir", str(root / "cache")]) == 2
    err = capsys.readouterr().err
    assert "autoencoder.pt does not exist" in err and "hapticworld train autoencoder" in err
    # --init is a stage-2 start from a whole model.
    assert run(["train", "autoencoder", "--config", str(config), "--data", str(data), "--out", str(tmp_path / "ae"),
                "--cache-dir", str(root / "cache"), "--steps", "1"]) == 0
    ae = tmp_path / "ae" / "autoencoder.pt"
    assert run(["train", "dynamics", "--data", str(data), "--init", str(ae), "--cache-dir", str(root / "cache")]) == 2
    assert "give it as --autoencoder" in capsys.readouterr().err
    assert run(["train", "autoencoder", "--data", str(data), "--init", str(ae)]) == 2
    assert "--init starts a new stage-2 run" in capsys.readouterr().err
    assert run(["train", "dynamics", "--data", str(data), "--init", str(ae.parent / "model.pt"),
                "--final-lr-fraction", "0", "--cache-dir", str(root / "cache")]) == 2
    assert "--final-lr-fraction 0.0: must lie in (0, 1]" in capsys.readouterr().err
    # eval without --model and no shipped model for the episodes' task ("test") says what to pass.
    monkeypatch.setattr(evaluate_module, "MODELS", tmp_path / "models")
    assert run(["eval", str(data), "--cache-dir", str(root / "cache")]) == 2
    err = capsys.readouterr().err
    assert "no shipped model is trained on task 'test'" in err and "pass --model M" in err


def test_commands_only_baseline_learns_the_servo_torque(workspace, tmp_path, capsys):
    """The fixture's torque is a servo term on the command's recent change plus a term of the
    position: a history of commands predicts it far better than the torques' mean does."""
    root, data, _ = workspace
    held = write_play_directory(tmp_path / "held", count=2, seconds=7.0)
    common = ["--data", str(data), "--eval", str(held), "--cache-dir", str(root / "cache"), "--json"]
    saved = tmp_path / "baseline.pt"
    assert run(["baseline", *common, "--history", "4", "--steps", "800", "--save", str(saved)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["history"] == 4 and result["episodes"] == 2 and len(result["torque_nrmse_per_joint_pct"]) == 8
    assert result["parameters"] == 8 * 4 * 256 + 256 + 256 * 256 + 256 + 256 * 8 + 8

    from hw_core.model.dataset import PlayDataset
    from hw_core.model.evaluate import torque_figures
    cfg = micro_config()
    train = PlayDataset.from_directory(data, cfg.data, cfg.image_size, root / "cache")
    evaluated = PlayDataset.from_directory(held, cfg.data, cfg.image_size, root / "cache")
    mean = train.torques[train.rows("train")].mean(0)
    measured = [evaluated.episode(n)["torques"] for n in evaluated.names]
    constant = torque_figures([(m, np.tile(mean, (len(m), 1)).astype(float)) for m in measured])
    assert result["torque_rmse_nm"] < 0.5 * constant["torque_rmse_nm"]

    # The saved baseline is the one scored: its predictions give the same figures again.
    from hw_core.model.baseline import load_baseline
    from hw_core.model.config import get_config
    baseline = load_baseline(saved)
    again = []
    for name in evaluated.names:
        episode = evaluated.episode(name)
        predicted = baseline.predict(episode["actions"])
        predicted[:get_config("tiny").window - 1] = np.nan  # the baseline's layout is tiny's
        again.append((episode["torques"], predicted))
    assert torque_figures(again)["torque_rmse_nm"] == pytest.approx(result["torque_rmse_nm"], rel=1e-5)
    with pytest.raises(Exception, match="hapticworld baseline"):
        load_baseline(tmp_path / "missing.pt")

    # Against free-motion replays identical to the episodes, the contact error is the torque error.
    import shutil
    shutil.copytree(held, tmp_path / "free")
    assert run(["baseline", *common, "--history", "4", "--steps", "800", "--free-motion", str(tmp_path / "free")]) == 0
    with_contact = json.loads(capsys.readouterr().out)
    assert with_contact["contact"]["torque_rmse_nm"] == pytest.approx(with_contact["torque_rmse_nm"])
    # --load scores the saved baseline without training it again: the same figures.
    assert run(["baseline", "--load", str(saved), *common[2:]]) == 0
    loaded = json.loads(capsys.readouterr().out)
    assert loaded["loaded"] == str(saved) and loaded["torque_rmse_nm"] == pytest.approx(result["torque_rmse_nm"])
    assert run(["baseline", *common[2:]]) == 2
    assert "--data TRAIN_DIR" in capsys.readouterr().err

    assert run(["baseline", *common, "--history", "0"]) == 2
    assert "--history 0" in capsys.readouterr().err


def test_keep_checkpoints_keeps_only_the_newest_model_files(workspace, trained_model, tmp_path, capsys):
    root, data, _ = workspace
    out = tmp_path / "kept"
    common = ["train", "dynamics", "--data", str(data), "--init", str(trained_model), "--cache-dir", str(root / "cache")]
    assert run([*common, "--out", str(out), "--steps", "30", "--keep-checkpoints", "2"]) == 0   # every 10 steps
    assert sorted(p.name for p in out.glob("model_*.pt")) == ["model_20.pt", "model_30.pt"]
    assert (out / "model.pt").exists() and (out / "dynamics.pt").exists()
    assert run([*common, "--out", str(tmp_path / "none"), "--steps", "1", "--keep-checkpoints", "0"]) == 2
    assert "--keep-checkpoints 0" in capsys.readouterr().err


def test_the_frames_baseline_reads_a_world_models_own_frames_as_eval_rolls_it_out(workspace, trained_model, tmp_path,
                                                                                  capsys):
    """`baseline --frames F --on-model-frames M`: the same baseline scored on the recorded frames
    and on M's rollouts (segments and whole episodes), with the figures of each."""
    root, data, _ = workspace
    model = trained_model
    held = write_play_directory(tmp_path / "held", count=1, seconds=4.0)
    common = ["--eval", str(held), "--cache-dir", str(root / "cache"), "--json"]
    assert run(["baseline", "--data", str(data), *common, "--frames", "2", "--steps", "30", "--hidden", "32",
                "--on-model-frames", str(model), "--segment", "10", "--save", str(tmp_path / "b.pt")]) == 0
    result = json.loads(capsys.readouterr().out)
    own = result["on_model_frames"]
    assert own["model"] == str(model) and own["segment"] == 10
    for kind in ("segments", "whole_episodes"):
        assert np.isfinite(own[kind]["torque_rmse_nm"]) and len(own[kind]["torque_nrmse_per_joint_pct"]) == 8
    # the model's frames are not the recorded ones, so the torque read off them differs
    assert own["segments"]["torque_rmse_nm"] != pytest.approx(result["torque_rmse_nm"], rel=1e-6)
    # a baseline trained at the model's frame size (32 px here) is scored again at it
    assert run(["baseline", "--load", str(tmp_path / "b.pt"), *common, "--on-model-frames", str(model),
                "--segment", "10", "--no-whole"]) == 0
    again = json.loads(capsys.readouterr().out)["on_model_frames"]
    assert "whole_episodes" not in again
    assert again["segments"]["torque_rmse_nm"] == pytest.approx(own["segments"]["torque_rmse_nm"], rel=1e-5)
    # frames of another size than the model makes are refused, naming both
    assert run(["baseline", "--load", str(tmp_path / "b.pt"), *common, "--on-model-frames", str(model),
                "--image-size", "48"]) == 2
    assert "--image-size 48 px" in capsys.readouterr().err
    # a commands-only baseline has no frames to read: refused before anything trains
    assert run(["baseline", "--data", str(data), *common, "--steps", "5", "--on-model-frames", str(model)]) == 2
    assert "--frames F" in capsys.readouterr().err
    # flags that would mean nothing are refused, naming them
    assert run(["baseline", "--load", str(tmp_path / "b.pt"), *common, "--frames", "2", "--steps", "9"]) == 2
    assert "--steps, --frames: how to train a baseline" in capsys.readouterr().err
    assert run(["baseline", "--data", str(data), *common, "--segment", "10"]) == 2
    assert "--segment: how to roll a world model out" in capsys.readouterr().err
    assert run(["baseline", "--data", str(data), *common, "--image-size", "32"]) == 2
    err = capsys.readouterr().err
    assert "--image-size 32" in err and "give --frames F" in err


def test_the_shipped_cards_name_their_tasks():
    from hw_core.model.shipped import NoShippedModel, card_tasks, shipped_model_for, shipped_models

    assert card_tasks("| file | x |\n| tasks | `wipe`, `box_pivot` |\n") == ("wipe", "box_pivot")
    assert card_tasks("no table") == ()
    assert shipped_model_for({"wipe"}).name == "tiny"  # models/tiny/README.md
    assert {shipped_model_for({t}).name for t in ("box_pivot", "kettlebell", "microwave")} == {"tiny4"}
    # tiny4r is shipped beside tiny4 but is the default for no task (its card says why): a card
    # without a `tasks` row names nothing, so tiny4 keeps every task it had.
    for name in ("tiny4r", "tiny4r2", "tiny4v"):
        assert next(m for m in shipped_models() if m.name == name).tasks == ()
    assert shipped_model_for({"wipe"}).name == "tiny"
    for tasks, named in (({"juggling"}, "no shipped model is trained on task 'juggling'"),
                         ({"wipe", "kettlebell"}, "several tasks (kettlebell, wipe)"),
                         (set(), "names no task")):
        with pytest.raises(NoShippedModel, match="--model") as caught:
            shipped_model_for(tasks)
        assert named in str(caught.value)



@pytest.mark.parametrize("name, step, needed", [
    ("tiny4r", 12000, ("sim replay --rearranged", "--resume", "--rearrange-version 1")),
    ("tiny4r2", 1000, ("--rearrange-version 2", "--ema-decay 0.999", "runs/model/s15e/model_1000.pt")),
])
def test_the_rearranged_replay_models_load_and_their_cards_name_how_they_were_made(name, step, needed):
    from hw_core.model.world_model import load_world_model
    from tests.rig import REPO

    path = REPO / "models" / name / "model.pt"
    model = load_world_model(path)
    assert model.cfg.name == "tiny" and model.has_torque_head and model.step == step
    assert model.cfg.dynamics.torque_reads_action and not model.cfg.dynamics.torque_reads_command_features
    assert path.stat().st_size < 5_000_000
    card = (path.parent / "README.md").read_text()
    for needed in (*needed, "hapticworld train dynamics", "hapticworld eval probe", model.data_fingerprint[:12],
                   "Test set"):
        assert needed in card, f"the {name} card does not mention {needed!r}"

def test_the_vision_only_model_loads_without_a_head_and_its_card_names_how_it_was_made():
    from hw_core.model.world_model import load_world_model
    from tests.rig import REPO

    path = REPO / "models" / "tiny4v" / "model.pt"
    model = load_world_model(path)
    assert model.cfg.name == "tiny" and not model.has_torque_head and model.step == 3000
    card = (path.parent / "README.md").read_text()
    for needed in ("--no-torque-head", "--init models/tiny4/model.pt", "--ema-decay 0.999", model.data_fingerprint[:12],
                   "torque_predicted"):
        assert needed in card, f"the tiny4v card does not mention {needed!r}"


def test_eval_reports_arm_joints_whole_episodes_contact_torque_and_the_trunk_ablation(workspace, trained_model,
                                                                                     tmp_path, capsys):
    import shutil

    root, data, _ = workspace
    # A "free-motion replay" identical to the episodes: their contact torque is zero, so the
    # prediction's contact error is its whole torque error, and no joint has a contact peak.
    free = tmp_path / "free"
    shutil.copytree(data, free)
    common = [str(data), "--model", str(trained_model), "--episodes", "all", "--segment", "20",
              "--cache-dir", str(root / "cache"), "--out", str(tmp_path / "eval")]
    result = eval_json(capsys, *common, "--free-motion", str(free))
    per_joint = result["torque_nrmse_per_joint_pct"]
    arm = [v for v in per_joint[:7] if v is not None]
    assert result["torque_nrmse_arm_mean_pct"] == pytest.approx(sum(arm) / len(arm))
    assert result["contact"]["torque_rmse_nm"] == pytest.approx(result["torque_rmse_nm"])
    assert result["contact"]["torque_nrmse_per_joint_pct"] == [None] * 8
    assert result["seed_roles"] == {"train": 0, "dev": 0, "test": 0, "none": 3}

    # Whole episodes: one rollout from the first context, never re-anchored, over the same steps.
    whole = result["whole_episode"]
    assert whole["torque_rmse_nm"] != result["torque_rmse_nm"] and len(whole["torque_nrmse_per_joint_pct"]) == 8
    assert whole["contact"]["torque_rmse_nm"] == pytest.approx(whole["torque_rmse_nm"])
    # … and its frames 50 steps in (the 7 s episodes are too short for 100 and 150).
    assert whole["psnr_samples"] == {"50": 3, "100": 0, "150": 0}
    assert whole["psnr_db"]["50"] > 0 and whole["psnr_db"]["100"] is None
    capsys.readouterr()
    assert run(["eval", *common, "--free-motion", str(free)]) == 0
    table = capsys.readouterr().out
    assert "over the 7 arm joints" in table and "whole episodes, never re-anchored" in table
    assert "contact torque" in table
    assert "PSNR at  50 steps of whole episodes" in table and "n/a (episodes too short)" in table

    # The trunk ablation: the head reads a constant in place of the trunk's features.
    ablated = eval_json(capsys, *common, "--no-whole", "--trunk-mean-from", str(data))
    assert ablated["ablation"]["trunk_features"] == "training mean" and "whole_episode" not in ablated
    assert ablated["torque_rmse_nm"] != result["torque_rmse_nm"]

    # A replay folder missing an episode names it and the command that makes it.
    (free / "play_01.mcap").unlink()
    assert run(["eval", *common, "--free-motion", str(free)]) == 2
    err = capsys.readouterr().err
    assert "no replay of play_01.mcap" in err and "sim replay --without-objects" in err


def test_seed_roles_and_training_refuses_held_out_seeds(workspace, tmp_path, capsys):
    import shutil

    from hw_core.model.seeds import episode_role, role_counts

    assert episode_role("wipe_s3_e0001.mcap") == "train" and episode_role("wipe_s8_e0000") == "dev"
    assert episode_role("kettlebell_s8_e0000.mcap") == "train"   # 8 is a development seed of wipe only
    assert episode_role("sub/microwave_s900_e0002.mcap") == "dev"
    assert episode_role("box_pivot_s1000_e0019.mcap") == "test" and episode_role("play_00.mcap") is None
    assert role_counts(["wipe_s1_e0000", "wipe_s1000_e0000", "x"]) == {"train": 1, "dev": 0, "test": 1, "none": 1}

    root, data, config = workspace
    mixed = tmp_path / "mixed"
    shutil.copytree(data, mixed)
    shutil.copy(mixed / "play_00.mcap", mixed / "wipe_s1000_e0003.mcap")
    assert run(["train", "autoencoder", "--config", str(config), "--data", str(mixed), "--out", str(tmp_path / "o"),
                "--cache-dir", str(root / "cache"), "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert "wipe_s1000_e0003.mcap" in err and "training must not see them" in err


def test_train_head_fits_the_head_on_the_models_own_rollouts(workspace, capsys):
    """`train head`: the torque head of a trained model fitted on its open-loop rollouts over
    training episodes; the trunk stays as it was, the rollouts are kept for a second fit."""
    import dataclasses

    from hw_core.model.world_model import read_checkpoint

    root, data, _ = workspace
    cfg = micro_config()
    cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(
        cfg.dynamics, temporal_attention_levels=(), up_temporal_attention=False))   # steps keep context features
    config = root / "micro_kept.json"
    config.write_text(json.dumps(cfg.to_dict()))
    out, cache = root / "kept", root / "cache"
    common = ["--config", str(config), "--data", str(data), "--out", str(out), "--cache-dir", str(cache)]
    assert run(["train", "autoencoder", *common, "--steps", "2"]) == 0
    assert run(["train", "dynamics", *common, "--steps", "2"]) == 0
    fitted = root / "head_fit"
    argv = ["train", "head", "--init", str(out / "model.pt"), "--data", str(data), "--out", str(fitted),
            "--cache-dir", str(cache), "--episodes", "3", "--segment", "5", "--steps", "30", "--batch-size", "16"]
    capsys.readouterr()
    assert run(argv) == 0
    err = capsys.readouterr().err
    assert "rolling" in err and "held-out rollout torque loss" in err
    before, after = read_checkpoint(out / "model.pt"), read_checkpoint(fitted / "model.pt")
    head = "dynamics.torque_head."
    assert all(torch.equal(before["state_dict"][k], v) for k, v in after["state_dict"].items() if not k.startswith(head))
    assert not all(torch.equal(before["state_dict"][k], v) for k, v in after["state_dict"].items() if k.startswith(head))
    summary = json.loads((fitted / "head_on_rollouts.json").read_text())
    assert summary["records"] > 0 and summary["held_out_steps"] > 0
    assert np.isfinite(summary["held_out_loss_before"]) and np.isfinite(summary["held_out_loss_after"])
    # A second fit with other settings reuses the rollouts.
    assert run(argv[:-4] + ["--steps", "10", "--batch-size", "16"]) == 0
    assert "rollout records of" in capsys.readouterr().err
    # Without the model, it says what to give; a model whose steps run the whole window is refused.
    assert run(["train", "head", "--data", str(data), "--out", str(fitted)]) == 2
    assert "--init M" in capsys.readouterr().err
    whole_window = root / "out" / "model.pt"          # test_train_both_stages_resume_and_eval's micro model
    if whole_window.exists():
        assert run(["train", "head", "--init", str(whole_window), "--data", str(data), "--out", str(root / "x"),
                    "--cache-dir", str(cache), "--episodes", "2"]) == 2
        assert "keep the context features" in capsys.readouterr().err


def test_a_vision_only_model_from_a_trained_one_keeps_its_trunk_and_drops_the_head(workspace, trained_model,
                                                                                     capsys):
    from hw_core.model.world_model import load_world_model, read_checkpoint

    root, data, _ = workspace
    out = root / "vision_only"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(out), "--cache-dir", str(root / "cache"),
                "--init", str(trained_model), "--steps", "1", "--no-torque-head"]) == 0
    made, start = read_checkpoint(out / "model.pt"), read_checkpoint(trained_model)
    assert not made["config"]["dynamics"]["torque_head"]
    assert not any(k.startswith("dynamics.torque_head.") for k in made["state_dict"])
    assert set(made["state_dict"]) == {k for k in start["state_dict"] if not k.startswith("dynamics.torque_head.")}
    assert all(torch.equal(start["state_dict"][k], v) for k, v in made["state_dict"].items() if k.startswith("autoencoder."))
    assert load_world_model(out / "model.pt").dynamics.torque_head is None
    capsys.readouterr()
    assert run(["train", "dynamics", "--data", str(data), "--out", str(root / "x"), "--cache-dir", str(root / "cache"),
                "--init", str(trained_model), "--steps", "1", "--no-torque-head", "--head-only"]) == 2
    assert "choose one" in capsys.readouterr().err


def test_a_weight_average_is_what_model_pt_holds_and_a_resumed_run_goes_on_averaging(workspace, trained_model,
                                                                                         capsys):
    from hw_core.model.world_model import read_checkpoint

    root, data, _ = workspace
    out, cache = root / "averaged", root / "cache"
    common = ["--data", str(data), "--out", str(out), "--cache-dir", str(cache), "--lr", "1e-2"]
    assert run(["train", "dynamics", *common, "--init", str(trained_model), "--steps", "3", "--ema-decay", "0.9"]) == 0
    trained, used = read_checkpoint(out / "dynamics.pt"), read_checkpoint(out / "model.pt")
    average = trained["weight_average"]
    assert average["updates"] == 3 and trained["config"]["train_dynamics"]["ema_decay"] == 0.9
    names = set(average["average"])
    assert names and all(n.startswith("dynamics.") for n in names)          # the trained part only
    assert all(torch.equal(used["state_dict"][n], t) for n, t in average["average"].items())
    assert not all(torch.equal(trained["state_dict"][n], t) for n, t in average["average"].items())
    start = read_checkpoint(trained_model)["state_dict"]   # and it has moved from where it started
    assert not all(torch.equal(start[n], t) for n, t in average["average"].items())
    from hw_core.model.world_model import load_world_model   # the checkpoint loads as the model it makes
    loaded = load_world_model(out / "dynamics.pt").state_dict()
    assert all(torch.equal(loaded[n], t) for n, t in average["average"].items())
    assert run(["train", "dynamics", *common, "--resume", str(out / "dynamics.pt"), "--steps", "5"]) == 0
    resumed = read_checkpoint(out / "dynamics.pt")
    assert resumed["weight_average"]["updates"] == 5 and resumed["config"]["train_dynamics"]["ema_decay"] == 0.9
    # fine-tuning the averaged model is a run of its own: no average unless asked
    again = root / "from_averaged"
    assert run(["train", "dynamics", "--data", str(data), "--out", str(again), "--cache-dir", str(cache),
                "--init", str(out / "model.pt"), "--steps", "1"]) == 0
    assert read_checkpoint(again / "dynamics.pt")["config"]["train_dynamics"]["ema_decay"] == 0.0
    assert "weight_average" not in read_checkpoint(again / "dynamics.pt")
    capsys.readouterr()
    assert run(["train", "autoencoder", "--data", str(data), "--out", str(root / "ae_avg"), "--cache-dir", str(cache),
                "--config", str(workspace[2]), "--steps", "1", "--ema-decay", "0.9"]) == 2
    assert "--ema-decay" in capsys.readouterr().err
    assert run(["train", "head", "--data", str(data), "--init", str(trained_model), "--out", str(root / "head_avg"),
                "--ema-decay", "0.9"]) == 2
    assert "train dynamics" in capsys.readouterr().err
