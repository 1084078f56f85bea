"""The judge that compares with the start (hw_core/policy/judge.py, `reference` and `objects`):
`kettlebell` succeeds when its target has moved 5 cm, which one frame does not show. Its judge
reads each frame beside the episode's first and gives one logit per kettlebell; the verdict
reads the target's."""

import numpy as np
import pytest
import torch

from hw_core.policy.judge import JudgeScene, SuccessJudge, load_judge, save_judge, scene_of_episode, small, tiny
from hw_core.policy.judge_data import JudgeFrames
from hw_core.policy.judge_train import JudgeTrainConfig, figures_of, train_judge
from hw_core.sim.follower import SimWorld

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def moving_patches(episodes: int = 16, steps: int = 16, size: int = 32, seed: int = 0) -> JudgeFrames:
    """Two patches (red, blue) at random places per episode; in the second half of each episode
    one of them (random) has moved 8 px. Object i's label: patch i has moved; the target is
    random per episode. One frame cannot tell: where a patch started is only in the first."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    frames = rng.integers(150, 190, size=(n, size, size, 3)).astype(np.uint8)
    object_labels = np.zeros((n, 2), bool)
    colours = ((40, 40, 220), (220, 40, 40))            # BGR: red, blue
    targets = rng.integers(0, 2, episodes)
    for e in range(episodes):
        starts = rng.integers(2, size // 2 - 6, (2, 2)) + [[0, 0], [size // 2, 0]]   # apart: top, bottom
        mover = int(rng.integers(0, 2))
        for k in range(steps):
            row = e * steps + k
            for i, (y, x) in enumerate(starts):
                moved = i == mover and k >= steps // 2
                x = x + 8 if moved else x
                frames[row, y:y + 5, x:x + 5] = colours[i]
                object_labels[row, i] = moved
    labels = object_labels[np.arange(n), np.repeat(targets, steps)]
    return JudgeFrames(frames=frames, labels=labels, episode=np.repeat(np.arange(episodes), steps),
                       step=np.tile(np.arange(steps), episodes), commands=np.zeros((n, 8), np.float32),
                       seeds=np.arange(episodes), scenarios=np.array(["solve"] * episodes), task="kettlebell",
                       run_seed=1, object_labels=object_labels, targets=targets)


def reference_judge(objects: int = 2) -> SuccessJudge:
    cfg = tiny("kettlebell")
    cfg.objects = objects
    cfg.stem, cfg.widths = 8, (16, 32)
    return SuccessJudge(cfg)


def test_kettlebells_judge_reads_the_first_frame_and_one_logit_per_kettlebell():
    cfg = small("kettlebell")
    assert cfg.reference and cfg.objects == 3
    assert not small("wipe").reference and small("wipe").objects == 1
    judge = SuccessJudge(cfg)
    frames = np.zeros((2, 64, 64, 3), np.uint8)
    assert judge.inputs(frames, frames).shape == (2, 6, 64, 64)
    assert judge(judge.inputs(frames, frames)).shape == (2, 3)
    with pytest.raises(ValueError, match="JudgeScene"):
        judge.probability(frames)
    with pytest.raises(ValueError, match="beside the episode's first"):
        judge.probability(frames, JudgeScene(target=1))
    with pytest.raises(ValueError, match="target"):
        judge.probabilities(frames, frames)
    with pytest.raises(ValueError, match="target 3: the kettlebell judge has objects 0 … 2"):
        judge.probability(frames, JudgeScene(reference=frames[0], target=3))


def test_the_verdict_reads_the_targets_logit():
    judge = reference_judge(objects=3)
    with torch.no_grad():
        judge.head.weight.zero_()
        judge.head.bias.copy_(torch.tensor([-8.0, 8.0, -8.0]))      # object 1 has moved, the others not
    frame = np.full((32, 32, 3), 128, np.uint8)
    assert judge.verdict(frame, JudgeScene(reference=frame, target=1))
    assert not judge.verdict(frame, JudgeScene(reference=frame, target=0))
    assert judge.probability(np.stack([frame] * 4), JudgeScene(reference=frame, target=2)).max() < 0.01


def test_a_reference_judge_learns_what_one_frame_cannot_show_and_round_trips(tmp_path):
    data = moving_patches()
    torch.manual_seed(0)
    path = train_judge(data, tmp_path, reference_judge().cfg,
                       JudgeTrainConfig(steps=800, batch_size=32, lr=3e-3, checkpoint_every=400, val_fraction=0.25,
                                        augment=False), log=lambda m: None, progress=False)
    judge, blob = load_judge(path)
    assert judge.cfg.reference and judge.cfg.objects == 2
    fresh = moving_patches(episodes=8, seed=7)
    figures = figures_of(judge, fresh)
    assert figures["accuracy"] >= 0.9, figures
    # told another target, the same frames read the other patch
    other = JudgeFrames(**{**fresh.__dict__, "targets": 1 - fresh.targets,
                           "labels": fresh.object_labels[np.arange(len(fresh)), np.repeat(1 - fresh.targets, 16)]})
    assert figures_of(judge, other)["accuracy"] >= 0.9
    copy = save_judge(tmp_path / "copy.pt", judge, step=blob["step"])
    again, _ = load_judge(copy)
    scene = JudgeScene(reference=fresh.frames[0], target=int(fresh.targets[0]))
    np.testing.assert_array_equal(judge.probability(fresh.frames[:16], scene),
                                  again.probability(fresh.frames[:16], scene))


def test_kettlebells_frames_label_each_kettlebell_and_the_scripted_push_moves_the_target(tmp_path):
    from hw_core.policy.judge_data import RENDER_SIZE, rollout, scenarios_for
    from hw_core.sim.episodes import generate_context_episode

    assert set(scenarios_for("kettlebell")) == {"solve", "play"}
    with SimWorld("kettlebell", image_sizes=(RENDER_SIZE,)) as world:
        frames, labels, _, objects, target = rollout(world, 5, "solve", 32, steps=120)
        assert objects.shape == (120, 3) and 0 <= target < 3
        np.testing.assert_array_equal(objects[:, target], labels)     # success() is the target's column
        assert not labels[0] and labels.any() and not objects[0].any()
        generate_context_episode(world, 5, tmp_path / "ctx.mcap")
        scene = scene_of_episode(tmp_path / "ctx.mcap", "kettlebell", 64)
        assert scene.target == target and scene.reference.shape == (64, 64, 3)
        with pytest.raises(ValueError, match="not box_pivot"):
            scene_of_episode(tmp_path / "ctx.mcap", "box_pivot", 64)


def test_inside_the_model_the_judge_is_told_the_trials_start_and_target(tmp_path, monkeypatch):
    from hw_core.model.world_model import WorldModel, save_world_model
    from hw_core.policy.judge_data import RENDER_SIZE, camera_view
    from hw_core.policy.learned_world import LearnedWorld
    from tests.test_model_data import micro_config
    from hw_core.bench.model import fill_zero_branches

    torch.manual_seed(0)
    model = fill_zero_branches(WorldModel(micro_config()))
    model.norm.set({"action_mean": np.zeros(8), "action_std": np.ones(8), "tau_mean": np.zeros(8),
                    "tau_std": np.ones(8)})
    model_path = save_world_model(model, tmp_path / "model.pt")
    judge_path = save_judge(tmp_path / "judge.pt", SuccessJudge(tiny("kettlebell")), step=1)
    with LearnedWorld("kettlebell", model_path, judge_path) as world:
        told = []
        probability = world.judge.probability
        monkeypatch.setattr(world.judge, "probability", lambda f, scene=None: told.append(scene) or probability(f, scene))
        for seed in (3, 4):
            world.reset(seed)
            p = world.success_probability()
            assert 0.0 <= p <= 1.0
            # the trial's start as physics shows it, and its target, from another world reset alike
            with SimWorld("kettlebell", image_sizes=(RENDER_SIZE,)) as physics:
                start = physics.reset(seed)
                first = camera_view(start.frames[RENDER_SIZE], model.cfg.image_size)
                assert told[-1].target == physics.task.target_index
            np.testing.assert_array_equal(told[-1].reference, first)
