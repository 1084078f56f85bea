"""The success judge (hw_core/policy/judge*.py) and `eval policy --world learned`.

Tiny configs and synthetic frames: these check the mechanics (learning a separable set, the
checkpoint, the figures, the learned world's trial loop, the errors), not a judge's skill on a
task — that is the shipped judge's card (models/judges/wipe/README.md).
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from hw_core.bench.model import fill_zero_branches
from hw_core.model.world_model import WorldModel, save_world_model
from hw_core.policy.act import ACTPolicy
from hw_core.policy.checkpoint import save_checkpoint
from hw_core.policy.config import tiny as tiny_policy
from hw_core.policy.evaluate import PolicyEvalError, evaluate_policy, trial_seed
from hw_core.policy.judge import Figures, SuccessJudge, load_judge, save_judge, tiny
from hw_core.policy.judge_data import DATA_VERSION, JudgeFrames
from hw_core.policy.judge_train import JudgeTrainConfig, JudgeTrainingError, evaluate_judge, ship, train_judge
from hw_core.sim.follower import SimWorld
from tests.rig import REPO
from tests.test_model_data import micro_config

pytestmark = pytest.mark.timeout(300)


def toy_frames(episodes: int = 8, steps: int = 24, size: int = 32, seed: int = 0) -> JudgeFrames:
    """Noisy grey frames; 'not done' frames carry a small dark mark somewhere (as `wipe`'s marks),
    'done' frames none. The second half of every episode is done."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    frames = rng.integers(150, 200, size=(n, size, size, 3)).astype(np.uint8)
    step = np.tile(np.arange(steps), episodes)
    labels = step >= steps // 2
    for i in np.flatnonzero(~labels):
        y, x = rng.integers(0, size - 3, 2)
        frames[i, y:y + 3, x:x + 3] = 20
    return JudgeFrames(frames=frames, labels=labels, episode=np.repeat(np.arange(episodes), steps), step=step,
                       commands=rng.normal(0.0, 0.1, (n, 8)).astype(np.float32),
                       seeds=np.arange(episodes), scenarios=np.array(["solve", "pre_erased"] * (episodes // 2)),
                       task="wipe", run_seed=1)


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("judge")
    path = train_judge(toy_frames(), out, tiny(), JudgeTrainConfig(steps=150, batch_size=16, lr=3e-3,
                                                                   checkpoint_every=100, val_fraction=0.25),
                       log=lambda m: None, progress=False)
    return path


@pytest.fixture(scope="module")
def micro_model(tmp_path_factory):
    torch.manual_seed(0)
    model = fill_zero_branches(WorldModel(micro_config()))
    model.norm.set({"action_mean": np.zeros(8), "action_std": np.ones(8),
                    "tau_mean": np.linspace(-1, 1, 8), "tau_std": np.full(8, 0.5)})
    return save_world_model(model, tmp_path_factory.mktemp("model") / "model.pt")


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    torch.manual_seed(0)
    policy = ACTPolicy(tiny_policy())
    policy.set_normalisation(np.zeros(8), np.full(8, 0.2), np.zeros(8), np.full(8, 2.0))
    return save_checkpoint(tmp_path_factory.mktemp("policy") / "policy.pt", policy, step=1)


def test_the_judge_learns_a_separable_toy_set(trained):
    judge, blob = load_judge(trained)
    val = blob["figures"]["validation"]
    assert val["frames"] == 2 * 24 and val["success_frames"] == 24
    assert val["accuracy"] >= 0.95 and val["recall_success"] >= 0.9 and val["recall_not_success"] >= 0.9
    fresh = toy_frames(episodes=2, seed=5)                       # frames it never saw
    p = judge.probability(fresh.frames)
    assert ((p >= 0.5) == fresh.labels).mean() >= 0.9
    assert blob["history"]["val_step"] == [100, 150] and blob["step"] == 150


def test_the_checkpoint_round_trips_resumes_and_ships_small(trained, tmp_path):
    judge, blob = load_judge(trained)
    copy = save_judge(tmp_path / "copy.pt", judge, step=blob["step"], figures=blob["figures"])
    again, blob2 = load_judge(copy)
    frames = toy_frames(episodes=2, seed=9).frames
    np.testing.assert_array_equal(judge.probability(frames), again.probability(frames))
    same = lambda a, b: json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # noqa: E731 (NaN rates)
    assert again.cfg == judge.cfg and same(blob2["figures"], blob["figures"])

    shipped = ship(trained, tmp_path / "shipped" / "judge.pt")
    kept = torch.load(shipped, weights_only=True)
    assert "optimizer" not in kept and "rng" not in kept and same(kept["figures"], blob["figures"])
    assert shipped.stat().st_size < trained.stat().st_size
    np.testing.assert_allclose(load_judge(shipped)[0].probability(frames), judge.probability(frames), atol=0.02)
    with pytest.raises(JudgeTrainingError, match="no optimiser state"):
        train_judge(toy_frames(), tmp_path / "r", resume=shipped, train_cfg=JudgeTrainConfig(steps=200),
                    log=lambda m: None, progress=False)

    # --resume continues the step count, history and random state to the new total.
    import shutil
    shutil.copy(trained, tmp_path / "judge.pt")
    resumed = train_judge(toy_frames(), tmp_path, resume=tmp_path / "judge.pt",
                          train_cfg=JudgeTrainConfig(steps=170), log=lambda m: None, progress=False)
    assert load_judge(resumed)[1]["step"] == 170
    assert load_judge(resumed)[1]["history"]["val_step"] == [100, 150, 170]
    with pytest.raises(JudgeTrainingError, match="already"):
        train_judge(toy_frames(), tmp_path, resume=resumed, train_cfg=JudgeTrainConfig(steps=170),
                    log=lambda m: None, progress=False)


def test_a_judge_needs_both_classes():
    data = toy_frames()
    data.labels[:] = False
    with pytest.raises(JudgeTrainingError, match="both"):
        train_judge(data, "/tmp/unused-judge", tiny(), JudgeTrainConfig(steps=5), log=lambda m: None, progress=False)


def test_figures_count_each_class():
    f = Figures.of([True, True, False, False, False], [True, False, False, False, True]).as_dict()
    assert f["accuracy"] == pytest.approx(0.6)
    assert f["recall_success"] == 0.5 and f["recall_not_success"] == pytest.approx(2 / 3)
    assert f["missed_success"] == 1 and f["false_success"] == 1


def test_figures_as_trials_succeed_at_an_episodes_first_success_frame(trained):
    from hw_core.policy.judge_train import figures_of

    data = toy_frames(episodes=4, steps=12, seed=3)        # every episode is done in its second half
    data.labels[data.episode == 1] = False                 # episode 1 never succeeds in truth
    data.frames[data.episode == 3] = data.frames[data.episode == 2][0]   # 3 shows a marked board throughout
    data.labels[data.episode == 3] = True
    t = figures_of(load_judge(trained)[0], data)["as_trials"]
    assert t["frames"] == 4 and t["success_frames"] == 3
    # The judge reads episode 1's done halves as done (a false success, whatever its truth), and
    # never sees episode 3 done (missed): episodes 0 and 2 agree.
    assert t["judged_successes"] == 3 and t["false_success"] == 1 and t["missed_success"] == 1
    assert t["accuracy"] == pytest.approx(0.5)

    # A set holding another view of every frame (as with_model_rollouts makes): each view of an
    # episode is a trial of its own, its frames in step order, never joined with the other's.
    from hw_core.policy.judge_data import _with_frames

    marked = data.frames[data.episode == 2][0]
    both = _with_frames(data, np.arange(len(data)), np.repeat(marked[None], len(data), axis=0))
    t2 = figures_of(load_judge(trained)[0], both)["as_trials"]
    assert t2["frames"] == 8 and t2["success_frames"] == 6
    assert t2["judged_successes"] == 3                     # the marked view is never judged done


def test_eval_judge_reports_per_class_figures_on_physics_and_model_frames(trained, micro_model, tmp_path):
    data = toy_frames(episodes=2, steps=12, seed=3)
    data.run_seed = 900
    report = evaluate_judge(trained, data, micro_model)
    assert report["seed_role"] == "dev" and report["episodes"] == 2
    for key in ("physics", "model", "physics_same_steps"):
        f = report[key]
        assert {"accuracy", "recall_success", "recall_not_success", "by_scenario"} <= set(f)
    assert report["physics"]["frames"] == 24
    context = micro_config().window - 1
    assert report["model"]["frames"] == 24 - 2 * context == report["physics_same_steps"]["frames"]

    # The CLI, on frames made earlier (the cache is keyed by task, seed, episodes, size).
    cache = tmp_path / "frames"
    data.save(cache / f"wipe_s900_n2_32px_v{DATA_VERSION}.npz")
    out = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "judge", "--task", "wipe", "--judge", str(trained),
                          "--episodes", "2", "--model", str(micro_model), "--cache", str(cache), "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["physics"]["success_frames"] == int(data.labels.sum()) and report["model"]["frames"] == 18
    text = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "judge", "--task", "wipe", "--judge",
                           str(trained), "--episodes", "2", "--no-model", "--cache", str(cache)],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    assert text.returncode == 0 and "recall success" in text.stdout and "not success" in text.stdout
    assert "as trials" in text.stdout and "judged 2 of 2 episodes, truly 2" in text.stdout


def test_train_judge_refuses_held_out_seeds_and_eval_names_the_missing_judge(tmp_path):
    out = subprocess.run([sys.executable, "-m", "tools.cli", "train", "judge", "--task", "wipe", "--seed", "900"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "dev seed" in out.stderr and "eval judge" in out.stderr
    out = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "judge", "--task", "box_pivot", "--judge",
                          str(tmp_path / "none.pt")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "hapticworld train judge --task box_pivot" in out.stderr


def test_eval_policy_learned_runs_trials_inside_the_model(trained, micro_model, policy_file, monkeypatch):
    from hw_core.policy import learned_world
    from hw_core.policy.learned_world import LearnedWorld

    seen = []
    step = LearnedWorld.step
    monkeypatch.setattr(LearnedWorld, "step", lambda self, c: seen.append(np.array(c)) or step(self, c))
    results = list(evaluate_policy(policy_file, "wipe", world="learned", trials=2, seed=4, max_steps=3,
                                   model=micro_model, judge=trained))
    assert [r.world for r in results] == ["learned"] * 2 and [r.seed for r in results] == [trial_seed(4, i) for i in range(2)]
    assert all(r.steps == 3 or r.success for r in results)
    # Each trial: the model's first step holds the start pose (as inference before a first command).
    assert len(seen) == sum(r.steps for r in results) + 2

    # A trial ends at the judge's first success: the predicted frame is what it reads.
    frames = []
    monkeypatch.setattr(LearnedWorld, "success", lambda self: frames.append(self.obs.frame.shape) or len(frames) >= 3)
    (result,) = evaluate_policy(policy_file, "wipe", world="learned", trials=1, seed=4, max_steps=10,
                                model=micro_model, judge=trained)
    assert result.success and result.success_step == 2 and frames == [(32, 32, 3)] * 3
    assert learned_world.run_learned_trial  # noqa: B018 (the trial loop eval policy runs)

    # Full rollouts run on past the judge's first success; the commands sent are replayed in the
    # trial's physics scene, all of them, and judged by the task's own success().
    replayed = []
    monkeypatch.setattr(LearnedWorld, "replay_in_physics",
                        lambda self, seed, commands: replayed.append((seed, len(commands))) or True)
    frames.clear()
    (full,) = evaluate_policy(policy_file, "wipe", world="learned", trials=1, seed=4, max_steps=6,
                              model=micro_model, judge=trained, full_rollouts=True)
    assert full.success and full.success_step == 2 and full.steps == 6 and full.replay_success is True
    assert full.full_rollout and full.max_steps == 6    # what the tables read to trust the replay
    assert replayed == [(trial_seed(4, 0), 6)]


def test_a_judge_that_holds_succeeds_on_its_kth_frame_in_a_row_and_the_trial_keeps_every_p(
        trained, micro_model, policy_file, tmp_path, monkeypatch):
    from hw_core.policy.judge import first_held
    from hw_core.policy.learned_world import LearnedWorld

    p = [0.9, 0.2, 0.6, 0.7, 0.1, 0.8, 0.5, 0.9, 0.4]
    assert first_held(p, 0.5) == 0 and first_held(p, 0.5, 2) == 3 and first_held(p, 0.5, 3) == 7
    assert first_held(p, 0.95) is None and first_held([], 0.5, 3) is None

    held = ship(trained, tmp_path / "held.pt", hold_frames=3)
    assert load_judge(held)[0].cfg.hold_frames == 3 and load_judge(trained)[0].cfg.hold_frames == 1
    with pytest.raises(JudgeTrainingError, match="≥ 1"):
        ship(trained, tmp_path / "bad.pt", hold_frames=0)

    # Two trials in a row: the first ends on a run two frames long, which must not carry over.
    first = [0.1, 0.2, 0.9, 0.9]
    sequence = iter(first + p + [0.0] * 20)           # the judge's p of each start frame, then of each step's
    monkeypatch.setattr(LearnedWorld, "success_probability", lambda self: next(sequence))
    one, two = evaluate_policy(policy_file, "wipe", world="learned", trials=2, seed=4, max_steps=3,
                               model=micro_model, judge=held, full_rollouts=True)
    assert not one.success and one.judge_p == first
    assert not two.success and two.judge_p == p[:4]   # 0.9 … no run of three in its first four
    sequence = iter(p + [0.0] * 20)
    (trial,) = evaluate_policy(policy_file, "wipe", world="learned", trials=1, seed=4, max_steps=10,
                               model=micro_model, judge=held, full_rollouts=True)
    assert trial.success and trial.success_step == 7 and trial.steps == 10
    assert trial.judge_p == p + [0.0, 0.0]            # every frame's p, past the verdict too


def test_inside_a_vision_only_model_only_an_image_only_policy_is_evaluated(trained, tmp_path):
    """A vision-only model predicts no torque: an image-only policy runs inside it, one that reads
    torques is refused by name (it would read placeholder zeros)."""
    torch.manual_seed(0)
    plain = save_world_model(fill_zero_branches(WorldModel(micro_config(torque_head=False))), tmp_path / "plain.pt")
    reads = ACTPolicy(tiny_policy())
    image_only = ACTPolicy(tiny_policy(image_only=True))
    for p in (reads, image_only):
        p.set_normalisation(np.zeros(8), np.full(8, 0.2), np.zeros(8), np.full(8, 2.0))
    with pytest.raises(PolicyEvalError, match="vision-only world model .* reads torques"):
        next(evaluate_policy(save_checkpoint(tmp_path / "reads.pt", reads, step=1), "wipe", world="learned",
                             trials=1, seed=4, max_steps=2, model=plain, judge=trained))
    (result,) = evaluate_policy(save_checkpoint(tmp_path / "image_only.pt", image_only, step=1), "wipe",
                                world="learned", trials=1, seed=4, max_steps=2, model=plain, judge=trained)
    assert result.world == "learned" and (result.steps == 2 or result.success)


def test_eval_policy_learned_cli_prints_one_line_per_trial(trained, micro_model, policy_file):
    out = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "policy", "--policy", str(policy_file),
                          "--world", "learned", "--task", "wipe", "--trials", "2", "--seed", "4", "--max-steps", "2",
                          "--model", str(micro_model), "--judge", str(trained), "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [line.get("trial") for line in lines[:2]] == [0, 1] and all(x["world"] == "learned" for x in lines[:2])
    assert lines[2]["summary"] and lines[2]["trials"] == 2 and lines[2]["world"] == "learned"
    assert all(isinstance(x["replay_success"], bool) for x in lines[:2])
    assert lines[2]["replay_successes"] == sum(x["replay_success"] for x in lines[:2])
    assert lines[2]["full_rollouts"] is False and lines[2]["max_steps"] == 2


def test_eval_policy_learned_without_a_judge_names_the_command(policy_file, micro_model, tmp_path):
    with pytest.raises(PolicyEvalError, match="hapticworld train judge --task wipe"):
        next(evaluate_policy(policy_file, "wipe", world="learned", model=micro_model, judge=tmp_path / "none.pt"))
    with pytest.raises(PolicyEvalError, match="does not exist"):
        next(evaluate_policy(policy_file, "wipe", world="learned", model=tmp_path / "none.pt", judge=tmp_path / "x"))
    out = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "policy", "--policy", str(policy_file),
                          "--world", "learned", "--task", "wipe", "--judge", str(tmp_path / "none.pt")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "hapticworld train judge --task wipe" in out.stderr


def test_the_replay_in_physics_is_the_tasks_own_success_of_those_commands(trained, micro_model, monkeypatch):
    from hw_core.policy.learned_world import LearnedWorld

    with LearnedWorld("wipe", micro_model, trained) as world:
        start = world.reset(7).q
        assert world.replay_in_physics(7, [start] * 3) is False          # holding still erases nothing
        # It replays every command from the seed's own scene and asks the task's success().
        stepped, resets = [], []
        reset, step = world.sim.reset, world.sim.step
        monkeypatch.setattr(world.sim, "reset", lambda seed: resets.append(seed) or reset(seed))
        monkeypatch.setattr(world.sim, "step", lambda q, render=True: stepped.append(np.array(q)) or step(q, render))
        monkeypatch.setattr(world.sim, "success", lambda: len(stepped) >= 2)
        commands = [start + 0.01 * k for k in range(4)]
        assert world.replay_in_physics(7, commands) is True
        assert resets == [7] and len(stepped) == 4 and np.allclose(stepped[3], commands[3])


def test_an_open_door_is_success_and_the_scripted_pull_opens_it():
    from hw_core.policy.judge_data import RENDER_SIZE, camera_view, open_door, rollout, scenarios_for

    assert set(scenarios_for("microwave")) == {"solve", "pre_opened", "play"}
    with SimWorld("microwave", image_sizes=(RENDER_SIZE,)) as world:
        world.reset(7)
        shut = camera_view(world.render(RENDER_SIZE), 64)
        open_door(world, np.radians(40.0))
        assert not world.success()
        open_door(world, np.radians(60.0))
        assert world.success()
        opened = camera_view(world.render(RENDER_SIZE), 64)
        assert np.abs(shut.astype(int) - opened).max() > 40
        _, labels, *_ = rollout(world, 7, "solve", 32, steps=80)   # the door past 45 deg within 8 s
        assert not labels[0] and labels.any()


def test_a_standing_box_is_success_and_the_scripted_pivot_stands_it_up():
    from hw_core.policy.judge_data import RENDER_SIZE, rollout, scenarios_for, stand_box

    assert set(scenarios_for("box_pivot")) == {"solve", "pre_upright", "play"}
    with SimWorld("box_pivot", image_sizes=(RENDER_SIZE,)) as world:
        world.reset(5)
        assert not world.success()
        stand_box(world)
        for _ in range(5):       # it stays up, at rest
            world.step(world.joint_state()[0], render=False)
        assert world.success()
        _, labels, *_ = rollout(world, 5, "solve", 32, steps=60)
        assert not labels[0] and labels.any()


def test_erased_marks_are_success_in_the_wipe_world():
    from hw_core.policy.judge_data import RENDER_SIZE, camera_view, erase_marks
    from hw_core.sim.follower import SimWorld
    from hw_core.sim.tasks.wipe import NUM_MARKS

    with SimWorld("wipe", image_sizes=(RENDER_SIZE,)) as world:
        world.reset(7)
        before = camera_view(world.render(RENDER_SIZE), 64)
        erase_marks(world, range(NUM_MARKS - 1))
        assert not world.success()
        erase_marks(world, [NUM_MARKS - 1])
        assert world.success()
        after = camera_view(world.render(RENDER_SIZE), 64)
        assert before.shape == after.shape == (64, 64, 3) and np.abs(before.astype(int) - after).max() > 40


def test_the_model_view_adds_each_frame_as_the_autoencoder_shows_it(micro_model):
    from hw_core.policy.judge_data import with_model_view

    data = toy_frames(episodes=2, steps=6)
    both = with_model_view(data, micro_model)
    assert len(both) == 2 * len(data) and both.frames.shape[1:] == data.frames.shape[1:]
    np.testing.assert_array_equal(both.labels, np.concatenate([data.labels, data.labels]))
    np.testing.assert_array_equal(both.episode, np.concatenate([data.episode, data.episode]))
    np.testing.assert_array_equal(both.frames[:len(data)], data.frames)
    assert not np.array_equal(both.frames[len(data):], data.frames)


def test_the_model_rollouts_add_the_models_own_frames_labelled_by_physics(micro_model, tmp_path, monkeypatch):
    from hw_core.policy.judge_data import JudgeDataError, model_frames, with_model_rollouts
    from hw_core.model.rollout import WorldModelRunner
    from hw_core.model.world_model import load_world_model

    data = toy_frames(episodes=2, steps=14)
    both = with_model_rollouts(data, micro_model, cache_dir=tmp_path)
    model = load_world_model(micro_model)
    rows, frames = model_frames(model, data)
    context = WorldModelRunner(model).context_frames
    assert len(rows) == len(data) - 2 * context and len(both) == len(data) + len(rows)  # each episode after its context
    np.testing.assert_array_equal(np.unique(data.step[rows]), np.arange(context, 14))
    np.testing.assert_array_equal(both.frames[:len(data)], data.frames)
    np.testing.assert_array_equal(both.frames[len(data):], frames)                  # the runner's rollout, as eval judge's
    for name in ("labels", "episode", "step", "commands", "object_labels"):
        np.testing.assert_array_equal(getattr(both, name)[len(data):], getattr(data, name)[rows])
    np.testing.assert_array_equal(both.first_rows(np.arange(len(both))), data.first_rows(np.r_[np.arange(len(data)), rows]))
    cached = list(tmp_path.glob("*_rollouts_*.npz"))
    assert len(cached) == 1
    import hw_core.policy.judge_data as judge_data

    def no_rollout(*args, **kwargs):
        raise AssertionError("rolled out again instead of reading the cache")
    monkeypatch.setattr(judge_data, "model_frames", no_rollout)
    again = with_model_rollouts(data, micro_model, cache_dir=tmp_path)           # from the cache
    np.testing.assert_array_equal(again.frames, both.frames)
    other = toy_frames(episodes=2, steps=14, seed=1)                            # other episodes, same names
    with pytest.raises(AssertionError, match="rolled out again"):
        with_model_rollouts(other, micro_model, cache_dir=tmp_path)
    with pytest.raises(JudgeDataError, match="no such world model"):
        with_model_rollouts(data, tmp_path / "missing.pt")


def test_judge_hold_reads_the_rule_off_saved_trials_by_balanced_accuracy(tmp_path):
    from hw_core.policy.judge_train import hold_figures

    stray = [0.1] * 5 + [0.9] + [0.1] * 30              # one stray frame judged done
    held = [0.1] * 5 + [0.9] * 12 + [0.1] * 19         # 12 frames in a row
    trials = [{"trial": i, "task": "wipe", "world": "learned", "seed": i, "success": False, "steps": 36,
               "full_rollout": True, "judge_p": p, "replay_success": truth}
              for i, (p, truth) in enumerate([(stray, False)] * 6 + [(held, True)] * 2)]
    one, ten, twenty = hold_figures(trials, [1, 10, 20])
    assert one["judged_successes"] == 8 and one["false_success"] == 6 and one["balanced_accuracy"] == 0.5
    assert ten["judged_successes"] == 2 and ten["balanced_accuracy"] == 1.0 and ten["agreement"] == 1.0
    # Never passing agrees with 6 of 8 but recalls no success: balanced accuracy says so.
    assert twenty["judged_successes"] == 0 and twenty["agreement"] == 0.75 and twenty["balanced_accuracy"] == 0.5
    with pytest.raises(JudgeTrainingError, match="full-rollouts"):
        hold_figures([{"trial": 0, "world": "learned", "judge_p": None, "replay_success": True}], [1])

    cells = tmp_path / "cells"
    cells.mkdir()
    (cells / "a.learned.jsonl").write_text("".join(json.dumps(t) + "\n" for t in trials) + json.dumps({"summary": True}) + "\n")
    out = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "judge-hold", str(cells), "--holds", "1,10,20",
                          "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["best_hold_frames"] == 10 and [r["hold_frames"] for r in report["holds"]] == [1, 10, 20]
    assert report["task"] == "wipe" and "NaN" not in out.stdout
    bad = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "judge-hold", str(cells), "--holds", "0,3"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--holds" in bad.stderr
    # Trials that stopped at the live verdict kept no frames after it: refused, by file.
    (cells / "a.learned.jsonl").write_text("".join(json.dumps(t | {"full_rollout": False}) + "\n" for t in trials))
    stopped = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "judge-hold", str(cells)],
                             cwd=REPO, capture_output=True, text=True, timeout=120)
    assert stopped.returncode == 2 and "--full-rollouts" in stopped.stderr and "a.learned.jsonl" in stopped.stderr


def test_a_world_models_own_judge_is_the_default_inside_it(tmp_path, monkeypatch):
    import hw_core.paths
    from hw_core.policy.judge import shipped_judge_path

    monkeypatch.setattr(hw_core.paths, "MODELS", tmp_path)
    folder = tmp_path / "judges" / "wipe"
    folder.mkdir(parents=True)
    (folder / "judge.pt").write_bytes(b"")
    (folder / "judge_tiny4v.pt").write_bytes(b"")
    assert shipped_judge_path("wipe") == folder / "judge.pt"
    assert shipped_judge_path("wipe", "models/tiny4v/model.pt") == folder / "judge_tiny4v.pt"
    assert shipped_judge_path("wipe", "models/tiny4/model.pt") == folder / "judge.pt"    # none of its own
