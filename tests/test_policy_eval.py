"""`hapticworld eval policy` in the physics world: seeded starts, the rollout, success, the CLI.

A tiny policy with random weights and rollouts of a few steps (the cap is 200): this checks
the evaluation's mechanics, not a policy's skill.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from hw_core.policy.act import ACTPolicy
from hw_core.policy.checkpoint import save_checkpoint
from hw_core.policy.config import tiny
from hw_core.policy.evaluate import PolicyEvalError, evaluate_policy, run_trial, trial_seed
from tests.rig import REPO

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    torch.manual_seed(0)
    policy = ACTPolicy(tiny())
    policy.set_normalisation(np.zeros(8), np.full(8, 0.2), np.zeros(8), np.full(8, 2.0))
    return save_checkpoint(tmp_path_factory.mktemp("policy") / "policy.pt", policy, step=1)


def test_trial_seeds_depend_on_the_seed_and_the_trial_only():
    assert [trial_seed(5, i) for i in range(3)] == [trial_seed(5, i) for i in range(3)]
    assert len({trial_seed(5, i) for i in range(20)}) == 20
    assert trial_seed(5, 0) != trial_seed(6, 0)


def test_same_seed_same_starts_and_same_rollouts(policy_file):
    torch.set_num_threads(1)
    a = [r.as_dict() for r in evaluate_policy(policy_file, "box_pivot", trials=2, seed=3, max_steps=4)]
    b = [r.as_dict() for r in evaluate_policy(policy_file, "box_pivot", trials=2, seed=3, max_steps=4)]
    for ra, rb in zip(a, b):
        ra.pop("wall_s"), rb.pop("wall_s")
    assert a == b and [r["seed"] for r in a] == [trial_seed(3, 0), trial_seed(3, 1)]
    assert all(r["steps"] == 4 and not r["success"] and r["world"] == "physics" for r in a)

    # The start is the seed's: the same arm pose and objects in a fresh world.
    from hw_core.sim.follower import SimWorld

    with SimWorld("box_pivot", image_sizes=(64,)) as w1, SimWorld("box_pivot", image_sizes=(64,)) as w2:
        s1, s2 = w1.reset(trial_seed(3, 0)), w2.reset(trial_seed(3, 0))
        np.testing.assert_array_equal(s1.q, s2.q)
        assert s1.object_state["poses"] == s2.object_state["poses"]
        assert not np.array_equal(w1.reset(trial_seed(3, 1)).q, s2.q)


def test_a_trial_ends_at_the_first_success_and_feeds_the_policy_the_world(policy_file, monkeypatch):
    from hw_core.policy.runner import PolicyRunner
    from hw_core.sim.follower import SimWorld

    runner = PolicyRunner(policy_file)
    seen = []
    original = runner.step
    runner.step = lambda frame, q, tau: seen.append((frame.shape, np.array(q), np.array(tau))) or original(frame, q, tau)
    with SimWorld("box_pivot", image_sizes=(64,)) as world:
        # As if the task were done after the third step (SimWorld counts its steps from reset).
        monkeypatch.setattr(world, "success", lambda: world.steps >= 3)
        result = run_trial(world, runner, seed=11, max_steps=50)
    assert result.success and result.success_step == 3 and result.steps == 3
    assert [s[0] for s in seen] == [(64, 64, 3)] * 3
    assert all(np.all(np.isfinite(q)) and np.abs(tau).max() > 0 for _, q, tau in seen)   # measured torque (gravity)


def test_a_physics_frame_reaches_the_policy_as_the_cameras_frames_reached_its_demos():
    from hw_core.camera import encode_jpeg
    from hw_core.model.dataset import decode_frame
    from hw_core.policy.judge_data import camera_view

    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[..., 0] = 200                                    # red, as rendered
    rgb[20:40, 20:40] = (10, 200, 30)
    frame = camera_view(rgb, 64)
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert frame[5, 5, 2] > 150 and frame[5, 5, 0] < 50  # BGR
    bgr = rgb[..., ::-1].copy()
    np.testing.assert_array_equal(frame, decode_frame(encode_jpeg(bgr, 64, 64, 85), 64))  # the camera's JPEG


def test_the_learned_world_without_a_judge_names_the_command(policy_file, tmp_path):
    # (the learned world itself: tests/test_judge.py)
    with pytest.raises(PolicyEvalError, match="hapticworld train judge --task wipe"):
        next(evaluate_policy(policy_file, "wipe", world="learned", judge=tmp_path / "judge.pt"))
    with pytest.raises(PolicyEvalError, match="200"):
        next(evaluate_policy(policy_file, "wipe", max_steps=201))


def test_the_cli_prints_a_json_line_per_trial_and_a_summary(policy_file):
    out = subprocess.run([sys.executable, "-m", "tools.cli", "eval", "policy", "--policy", str(policy_file),
                          "--world", "physics", "--task", "box_pivot", "--trials", "2", "--seed", "3",
                          "--max-steps", "3", "--json"], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [line.get("trial") for line in lines[:2]] == [0, 1]
    assert lines[0]["seed"] == trial_seed(3, 0) and lines[0]["steps"] == 3
    assert lines[2] == {"summary": True, "task": "box_pivot", "world": "physics", "policy": str(policy_file),
                        "seed": 3, "max_steps": 3, "trials": 2, "successes": 0, "success_rate": 0.0}
    assert lines[0]["max_steps"] == 3 and lines[0]["full_rollout"] is None   # a physics trial
