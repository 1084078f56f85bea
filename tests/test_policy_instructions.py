"""A policy told what to do: kettlebell's operator is told which kettlebell to push, and so is
its policy (PolicyConfig.instructions, one learned token per instruction).

Synthetic episodes whose frames and poses are the same whatever they were told pin down that
the token is what tells the policy where to go; the rest checks where the instruction comes
from (the episodes, the trial's scene) and the errors a user can make.
"""

import numpy as np
import pytest
import torch

from hw_core.policy.act import ACTPolicy
from hw_core.policy.checkpoint import load_policy, save_checkpoint
from hw_core.policy.config import PolicyConfigError, TrainConfig, tiny
from hw_core.policy.data import ChunkSamples, PolicyDataError, PolicyEpisode, instruction_vocabulary
from hw_core.policy.runner import PolicyRunner
from hw_core.policy.train import PolicyTrainingError, train_policy

pytestmark = pytest.mark.timeout(300)

UP, DOWN = "push the red kettlebell", "push the green kettlebell"


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def told_episodes(n_episodes=8, steps=20, size=64):
    """Every episode starts at 0 with the same grey frame; told UP, joint 1 moves to +0.6, told
    DOWN to -0.6. Nothing but the instruction says which."""
    episodes = []
    for e in range(n_episodes):
        instruction = UP if e % 2 == 0 else DOWN
        goal = 0.6 if instruction == UP else -0.6
        q = np.zeros((steps, 8), np.float32)
        for j in range(1, steps):
            q[j, 0] = q[j - 1, 0] + 0.3 * (goal - q[j - 1, 0])
        frames = np.full((steps, size, size, 3), 128, np.uint8)
        episodes.append(PolicyEpisode(f"told_{e}", "demonstration", frames, q, np.zeros_like(q), q.copy(),
                                      "success", instruction))
    return episodes


def test_the_vocabulary_is_what_the_episodes_were_told_when_it_varies():
    episodes = told_episodes(4)
    assert instruction_vocabulary(episodes) == sorted([UP, DOWN])
    same = [PolicyEpisode(e.name, e.kind, e.frames, e.q, e.tau, e.actions, e.label, UP) for e in episodes]
    assert instruction_vocabulary(same) == []                 # one instruction tells nothing
    untold = episodes[:3] + [PolicyEpisode("untold", "demonstration", *[getattr(episodes[3], f) for f in
                                           ("frames", "q", "tau", "actions")], "success", "")]
    with pytest.raises(PolicyDataError, match="untold"):
        instruction_vocabulary(untold)
    with pytest.raises(PolicyDataError, match="not one of the policy's"):
        ChunkSamples(episodes, 4, ["push the blue kettlebell", "push the yellow kettlebell"])
    samples = ChunkSamples(episodes, 4, sorted([UP, DOWN]))
    assert set(samples.instruction.tolist()) == {0, 1}
    with pytest.raises(PolicyConfigError, match="instructions"):
        tiny(instructions=[UP])


@pytest.mark.parametrize("film", [False, True])
def test_trained_on_instructions_the_policy_goes_where_it_is_told(tmp_path, film):
    episodes = told_episodes()
    tc = TrainConfig(steps=300, batch_size=32, lr=3e-3, checkpoint_every=300, val_fraction=0.25, idle_start_rad=0.0)
    path = train_policy(None, tmp_path / "run", tiny(kl_weight=1.0, instruction_film=film), tc, episodes=episodes,
                        log=lambda m: None, progress=False)
    policy, _ = load_policy(path)
    assert policy.cfg.instructions == sorted([UP, DOWN])      # kept in the checkpoint
    assert (policy.image.film is not None) == film
    runner = PolicyRunner(path)
    frame, start = np.full((64, 64, 3), 128, np.uint8), np.zeros(8)
    ends = {}
    for told in (UP, DOWN):
        runner.reset()
        runner.instruct(told)
        ends[told] = runner.chunk(frame, start, np.zeros(8))[-1, 0]
    assert ends[UP] > 0.2 and ends[DOWN] < -0.2, ends


def test_film_starts_as_the_identity_and_then_makes_the_image_tokens_depend_on_the_instruction():
    torch.manual_seed(0)
    plain, film = ACTPolicy(tiny(instructions=[DOWN, UP])), ACTPolicy(tiny(instructions=[DOWN, UP], instruction_film=True))
    film.load_state_dict(plain.state_dict(), strict=False)    # the same weights but FiLM's (zero)
    image = torch.rand(2, 3, 64, 64) * 2 - 1
    told = film.instruction_in(torch.tensor([0, 1]))
    assert torch.allclose(film.image(image, told), plain.image(image))
    with torch.no_grad():
        for layer in film.image.film:
            layer.weight.normal_()
    same_image = image[:1].expand(2, -1, -1, -1)
    tokens = film.image(same_image, told)
    assert not torch.allclose(tokens[0], tokens[1])


def test_a_policy_must_be_told_one_of_its_instructions_and_one_without_ignores_them(tmp_path):
    told = save_checkpoint(tmp_path / "told.pt", ACTPolicy(tiny(instructions=[DOWN, UP])), step=1)
    runner = PolicyRunner(told)
    frame = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="none given"):
        runner.step(frame, np.zeros(8), np.zeros(8))
    with pytest.raises(ValueError, match="trained on"):
        runner.instruct("push the blue kettlebell")
    runner.instruct(UP)
    assert runner.step(frame, np.zeros(8), np.zeros(8)).shape == (8,)
    plain = PolicyRunner(save_checkpoint(tmp_path / "plain.pt", ACTPolicy(tiny()), step=1))
    plain.instruct("anything at all")
    assert plain.instruction == ""
    assert plain.step(frame, np.zeros(8), np.zeros(8)).shape == (8,)


def test_each_trial_tells_the_policy_its_scenes_target(tmp_path):
    from hw_core.policy.evaluate import PolicyEvalError, evaluate_policy, trial_seed
    from hw_core.sim.follower import SimWorld
    from hw_core.sim.tasks import make_task

    instructions = sorted(make_task("kettlebell").instructions)
    path = save_checkpoint(tmp_path / "kb.pt", ACTPolicy(tiny(instructions=instructions)), step=1)
    results = list(evaluate_policy(path, "kettlebell", trials=3, seed=5, max_steps=2))
    with SimWorld("kettlebell") as world:
        expected = []
        for i in range(3):
            world.reset(trial_seed(5, i))
            expected.append(world.task.instruction)
    assert [r.instruction for r in results] == expected
    assert all(r.as_dict()["instruction"] for r in results)
    with pytest.raises(PolicyEvalError, match="another task"):
        next(evaluate_policy(path, "wipe", trials=1, max_steps=1))


def test_the_policy_process_refuses_to_drive_untold_and_says_what_to_set(tmp_path):
    from tests.rig import StatusWatch, make_rig, start_rig, stop

    told = save_checkpoint(tmp_path / "told.pt", ACTPolicy(tiny(instructions=[DOWN, UP])), step=1)
    body = f"""
[rig]
processes = ["inference", "policy"]
[safety]
startup_grace_s = 90.0
[inference]
predictor = "virtual_wall"
[policy]
checkpoint = "{told}"
"""
    rig = make_rig(tmp_path, body, "untold")
    watch = StatusWatch(rig)
    proc = start_rig(rig)
    try:
        assert watch.wait_for_reason("[task] instruction", 120), watch.last
        reason = watch.last.reason
    finally:
        stop(proc)
        watch.close()
    assert "is not told what to do" in reason and UP in reason, reason
