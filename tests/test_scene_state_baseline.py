"""The baseline that also reads the simulator's recorded scene state (`hapticworld baseline
--scene-state F`): what exact knowledge of the scene gives a predictor of the control's size."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hw_core.data import read_episode
from hw_core.model.baseline import fit_baseline, load_baseline, save_baseline
from hw_core.model.config import get_config
from hw_core.model.dataset import PlayDataset
from hw_core.model.evaluate import EvaluationError
from hw_core.model.scene_state import SceneLayout, layout_of, read_states, state_matrix, state_stack
from tests.test_model_cli import run
from tests.test_model_data import one_torch_thread, write_play_directory  # noqa: F401 (fixture)
from tools.cli import main


@pytest.fixture(scope="module")
def sim_play(tmp_path_factory):
    """Short simulated play of two tasks in one folder (training seeds), and one held-out folder."""
    root = tmp_path_factory.mktemp("scene")
    for task, seed in (("box_pivot", 4), ("microwave", 5)):
        assert main(["sim", "play", "--task", task, "--episodes", "2", "--seed", str(seed), "--out",
                     str(root / "train"), "--duration", "2.0"]) == 0
    assert main(["sim", "play", "--task", "microwave", "--episodes", "2", "--seed", "6", "--out", str(root / "held"),
                 "--duration", "2.0"]) == 0
    return root


def test_each_row_reads_the_state_recorded_at_its_own_step(sim_play, tmp_path):
    cfg = get_config("tiny")
    ds = PlayDataset.from_directory(sim_play / "train", cfg.data, cfg.image_size, cache_dir=tmp_path)
    states = read_states(sim_play / "train", ds)
    assert [len(e) for e in states] == list(ds.lengths)
    layout = layout_of(states)
    assert layout.poses == ("box_pivot/box", "box_pivot/fixture", "microwave/door", "microwave/microwave")
    assert "microwave/door_angle_deg" in layout.values and "box_pivot/tilt_deg" in layout.values
    matrix = state_matrix(states, layout)
    assert matrix.shape == (len(ds.actions), layout.width)

    k = ds.names.index("microwave_s5_e0001.mcap")
    episode = read_episode(sim_play / "train" / ds.names[k])
    follower = [b for _, b in episode.messages("/follower/state")]
    objects = [b for _, b in episode.messages("/sim/object_state")]
    rows = slice(ds.starts[k], ds.starts[k] + ds.lengths[k])
    q_columns = slice(layout.width - 16, layout.width - 8)
    np.testing.assert_allclose(matrix[rows, q_columns], [b["q"][:8] for b in follower[:ds.lengths[k]]], atol=1e-6)
    angle = 7 * len(layout.poses) + layout.values.index("microwave/door_angle_deg")
    door = objects[0]["value_names"].index("door_angle_deg")
    np.testing.assert_allclose(matrix[rows, angle], [b["values"][door] for b in objects[:ds.lengths[k]]], atol=1e-4)
    assert not matrix[rows, :14].any()           # the box's columns: another task's object
    assert matrix[ds.starts[0]:ds.starts[0] + ds.lengths[0], :7].any()   # a box_pivot episode fills them

    # Either half alone: the objects (poses, values, contact) or the arm (q, dq).
    objects_only = state_matrix(states, layout_of(states, ("objects",)))
    arm_only = state_matrix(states, layout_of(states, ("arm",)))
    np.testing.assert_array_equal(np.concatenate([objects_only, arm_only], axis=1), matrix)
    assert arm_only.shape[1] == 16
    with pytest.raises(EvaluationError, match="--scene-parts hand: choose from objects, arm"):
        layout_of(states, ("hand",))

    # A scene of a task the layout was not made on is refused by name.
    narrow = SceneLayout(("box_pivot/box", "box_pivot/fixture"), layout.values)
    with pytest.raises(EvaluationError, match="microwave's object '.*' is not one this baseline was trained on"):
        state_matrix(states, narrow)


def test_state_stack_gives_the_states_before_each_row_newest_first_never_before_its_episode():
    states = torch.arange(6, dtype=torch.float32)[:, None]            # episodes rows 0–2 and 3–5
    rows, starts = torch.tensor([0, 2, 3, 5]), torch.tensor([0, 0, 3, 3])
    assert state_stack(states, rows, starts, 2).tolist() == [[0, 0], [1, 0], [3, 3], [4, 3]]


def hidden_state_dataset(episodes: int, steps: int = 40, seed: int = 0):
    """Commands that never move; a random object height per step, and the torque of a step is
    that of the height the step before: only the scene state tells the torque."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    layout = SceneLayout(("toy/block",), ())
    states = np.zeros((n, layout.width), np.float32)
    states[:, 2] = rng.uniform(0, 1, n)                                # the block's z
    torques = np.zeros((n, 8), np.float32)
    for e in range(episodes):
        rows = np.arange(e * steps, (e + 1) * steps)
        torques[rows[1:], :] = 3.0 * states[rows[:-1], 2:3]
    names = [f"toy_s1_e{e:04d}.mcap" for e in range(episodes)]
    ds = PlayDataset(names, np.zeros((n, 8, 8, 3), np.uint8), np.zeros((n, 8), np.float32), torques,
                     [steps] * episodes, "toy", get_config("tiny").data)
    return ds, layout, states


def test_the_scene_baseline_reads_what_only_the_scene_tells_and_saves_what_it_read(one_torch_thread, tmp_path):
    train, layout, states = hidden_state_dataset(24)
    scene = fit_baseline(train, history=2, hidden=32, steps=400, scene=(1, layout, states))
    commands = fit_baseline(train, history=2, hidden=32, steps=400)
    held, _, held_states = hidden_state_dataset(4, seed=1)
    rows = slice(1, 40)
    truth = held.torques[rows]
    scene_err = np.abs(scene.predict(held.actions[:40], scene=held_states[:40])[rows] - truth).mean()
    commands_err = np.abs(commands.predict(held.actions[:40])[rows] - truth).mean()
    assert scene_err < 0.3 * commands_err
    # scored as the CLI scores it, episode by episode: each episode reads its own rows' states
    from hw_core.model.baseline import score_baseline
    scored = score_baseline(scene, held, held.names, None, 1, held_states)
    assert scored["torque_rmse_nm"] < 0.3 * score_baseline(commands, held, held.names, None, 1)["torque_rmse_nm"]

    loaded = load_baseline(save_baseline(scene, tmp_path / "scene.pt"))
    assert loaded.scene_steps == 1 and loaded.scene_layout == layout
    np.testing.assert_allclose(loaded.predict(held.actions[:40], scene=held_states[:40]),
                               scene.predict(held.actions[:40], scene=held_states[:40]), atol=1e-6)
    with pytest.raises(ValueError, match="scene state"):
        loaded.predict(held.actions[:40])

    from hw_core.model.probe import baseline_predictor
    with pytest.raises(EvaluationError, match="recorded scene state"):
        baseline_predictor(loaded)


def cli(capsys, argv):
    code = run(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_the_command_line_trains_saves_and_scores_a_scene_baseline(sim_play, tmp_path, capsys):
    save = tmp_path / "scene.pt"
    code, out, err = cli(capsys, ["baseline", "--data", str(sim_play / "train"), "--eval", str(sim_play / "held"),
                          "--scene-state", "2", "--steps", "30", "--hidden", "16", "--save", str(save),
                          "--cache-dir", str(tmp_path / "cache"), "--json"])
    assert code == 0, err
    trained = json.loads(out)
    assert trained["scene_state"] == 2 and trained["baseline"] == "commands and 2 recorded scene states"
    code, out, err = cli(capsys, ["baseline", "--load", str(save), "--eval", str(sim_play / "held"),
                          "--cache-dir", str(tmp_path / "cache"), "--json"])
    assert code == 0, err
    loaded = json.loads(out)
    assert loaded["torque_rmse_nm"] == pytest.approx(trained["torque_rmse_nm"])
    assert trained["scene_parts"] == loaded["scene_parts"] == ["objects", "arm"]
    code, out, err = cli(capsys, ["baseline", "--data", str(sim_play / "train"), "--eval", str(sim_play / "held"),
                                  "--scene-state", "2", "--scene-parts", "arm", "--steps", "5", "--hidden", "16",
                                  "--cache-dir", str(tmp_path / "cache"), "--json"])
    assert code == 0, err
    arm = json.loads(out)
    # the first layer reads the arm's 16 columns of each of the 2 steps, not the objects' too
    cfg = get_config("tiny")
    train = PlayDataset.from_directory(sim_play / "train", cfg.data, cfg.image_size, cache_dir=tmp_path / "cache")
    object_width = layout_of(read_states(sim_play / "train", train), ("objects",)).width
    assert arm["scene_parts"] == ["arm"] and trained["parameters"] - arm["parameters"] == 16 * 2 * object_width
    code, out, err = cli(capsys, ["baseline", "--load", str(save), "--eval", str(sim_play / "held"),
                          "--cache-dir", str(tmp_path / "cache")])
    assert code == 0 and "(objects and arm) at the 2 steps before each step" in out


def test_the_command_line_refuses_what_a_scene_baseline_cannot_do(sim_play, tmp_path, capsys):
    held = str(sim_play / "held")
    cache = ["--cache-dir", str(tmp_path / "cache")]
    code, _, err = cli(capsys, ["baseline", "--data", str(sim_play / "train"), "--eval", held, "--scene-state", "2",
                        "--frames", "2", *cache])
    assert code == 2 and "one reference at a time" in err
    code, _, err = cli(capsys, ["baseline", "--data", str(sim_play / "train"), "--eval", held, "--scene-state", "9", *cache])
    assert code == 2 and "--scene-state 9" in err
    code, _, err = cli(capsys, ["baseline", "--data", str(sim_play / "train"), "--eval", held, "--scene-parts", "arm",
                                *cache])
    assert code == 2 and "give --scene-state F" in err
    code, _, err = cli(capsys, ["baseline", "--data", str(sim_play / "train"), "--eval", held, "--scene-state", "1",
                        "--on-model-frames", "models/tiny4/model.pt", *cache])
    assert code == 2 and "reads the scene state, which a world model does not make" in err
    # recordings without a simulator (a real robot's, or these synthetic ones) carry no scene
    other = write_play_directory(tmp_path / "real", count=2, seconds=2.0)
    code, _, err = cli(capsys, ["baseline", "--data", str(other), "--eval", str(other), "--scene-state", "1",
                        "--steps", "5", *cache])
    assert code == 2 and "no /sim/object_state" in err and "hapticworld sim play" in err
    # the arm alone needs no simulator: the follower's q and dq are in every recording
    code, _, err = cli(capsys, ["baseline", "--data", str(other), "--eval", str(other), "--scene-state", "1",
                                "--scene-parts", "arm", "--steps", "5", "--hidden", "8", *cache])
    assert code == 0, err
    code, _, err = cli(capsys, ["baseline", "--data", str(other), "--eval", str(other), "--scene-state", "1",
                                "--scene-parts", "hand", *cache])
    assert code == 2 and "--scene-parts hand: choose from objects, arm" in err
