"""The collect driver's bookkeeping (hw_core/policy/demo_collection.py), without a rig."""

import math

import numpy as np
import pytest

from hw_core.config import load_task
from hw_core.sim.tasks.kettlebell import KettlebellTask
from hw_core.policy.demo_collection import (
    COLLECT_CONFIGS, ArmSettled, Attempt, CollectError, EpisodeWatch, episode_name, episode_seeds, first_success,
    held_out_seeds, read_attempts, rig_overrides, set_arguments, summarize, summary_table,
)
from tools.run_cli import parse_overrides

HOME = np.array([-0.65, 0.45, 0.44, 2.27, 0.64, 0.18, -0.94, -0.28])


def test_one_seed_per_episode_the_same_for_both_conditions_and_training_seeds_only():
    assert episode_seeds(100, 3) == [100, 101, 102]
    assert held_out_seeds("wipe", episode_seeds(100, 20)) == []
    assert held_out_seeds("wipe", [7, 8, 905, 1000]) == [8, 905, 1000]
    assert episode_name("wipe", True, 101) != episode_name("wipe", False, 101)


def test_the_overrides_reach_the_rig_config_as_they_were_meant(tmp_path):
    context = tmp_path / "ctx.mcap"
    context.write_bytes(b"")  # the config only checks that it exists
    overrides = rig_overrides(context, HOME, feedback_on=False, hub="tcp/127.0.0.1:7561")
    args = set_arguments(overrides)
    pairs = [args[i + 1] for i in range(0, len(args), 2)]
    assert args[::2] == ["--set"] * len(pairs)
    assert parse_overrides(pairs) == overrides  # what `hapticworld run --set` reads back
    cfg = load_task(COLLECT_CONFIGS["wipe"], overrides)
    assert cfg.feedback.enabled is False and np.allclose(cfg.leader.hand.home, HOME.round(6))
    assert cfg.inference.learned.context_episode == cfg.leader.hand.scene_episode == str(context)


def test_the_operator_is_told_the_scenes_target_and_each_episode_logs_it(tmp_path):
    from hw_core.data.scene_start import read_scene_start
    from hw_core.policy.demo_collection import ensure_context
    from hw_core.sim.tasks import make_task
    from processes.logger import episode_metadata

    told = set()
    for seed in (100, 101, 102, 103):
        start = read_scene_start(ensure_context("kettlebell", seed, tmp_path), "kettlebell")
        assert start.instruction == make_task("kettlebell").instructions[start.target]
        told.add(start.instruction)
        overrides = rig_overrides(tmp_path / f"kettlebell_s{seed}_context.mcap", start.home, True,
                                  "tcp/127.0.0.1:7561", task="kettlebell", seed=seed, instruction=start.instruction)
        cfg = load_task(COLLECT_CONFIGS["kettlebell"], overrides)
        assert cfg.task.instruction == start.instruction
        assert episode_metadata(cfg, "ep")["instruction"] == start.instruction
    assert len(told) > 1                       # the seeds draw different targets
    wipe = read_scene_start(ensure_context("wipe", 100, tmp_path), "wipe")
    assert (wipe.target, wipe.instruction) == (0, "wipe the marks off the whiteboard")
    with pytest.raises(ValueError, match="not kettlebell"):
        read_scene_start(tmp_path / "wipe_s100_context.mcap", "kettlebell")


def test_a_rig_is_told_what_its_scene_asks_unless_configured_and_a_contradiction_is_named(tmp_path):
    from hw_core.data.episode_reader import read_episode
    from hw_core.data.scene_start import read_scene_start, rig_instruction
    from hw_core.policy.demo_collection import ensure_context
    from processes.logger import episode_metadata

    learned = load_task("kettlebell_learned")
    shipped = read_scene_start(learned.resolve(learned.inference.learned.context_episode), "kettlebell")
    assert rig_instruction(load_task("kettlebell_learned")) == shipped.instruction     # none configured
    assert episode_metadata(load_task("kettlebell_learned"), "ep")["instruction"] == shipped.instruction
    assert rig_instruction(load_task("wipe_learned")) == "wipe the marks off the whiteboard"
    other = next(i for i in ("push the green kettlebell", "push the blue kettlebell") if i != shipped.instruction)
    wrong = load_task("kettlebell_learned", {"task.instruction": other})
    with pytest.raises(ValueError, match="context_episode .* asks"):
        rig_instruction(wrong)
    assert episode_metadata(wrong, "ep")["instruction"] == other     # the logger logs what it was told
    context = ensure_context("kettlebell", 101, tmp_path)            # sim episodes log their instruction
    assert read_episode(context).metadata["instruction"] == read_scene_start(context).instruction
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap")
    with pytest.raises(ValueError, match="broken.mcap"):
        read_scene_start(broken, "kettlebell")


def test_in_physics_the_rig_steps_the_seeds_own_scene_at_the_models_frame_size(tmp_path):
    context = tmp_path / "ctx.mcap"
    context.write_bytes(b"")
    overrides = rig_overrides(context, HOME, feedback_on=True, hub="tcp/127.0.0.1:7561", world="physics",
                              task="wipe", seed=123)
    args = set_arguments(overrides)
    assert parse_overrides([args[i + 1] for i in range(0, len(args), 2)]) == overrides
    cfg = load_task(COLLECT_CONFIGS["wipe"], overrides)
    assert cfg.inference.predictor == "physics" and cfg.feedback.enabled is True
    assert (cfg.inference.physics.task, cfg.inference.physics.seed, cfg.inference.physics.image_size) == ("wipe", 123, 64)
    assert cfg.leader.hand.scene_episode == str(context)   # the hand knows the same scene
    assert episode_name("wipe", True, 123, "physics") not in (episode_name("wipe", True, 123),
                                                             episode_name("wipe", False, 123, "physics"))
    with pytest.raises(CollectError, match="world 'mars'"):
        rig_overrides(context, HOME, True, "tcp/127.0.0.1:7561", world="mars")


def test_another_world_model_reaches_the_rig_and_is_a_condition_of_its_own(tmp_path, capsys):
    """`demos collect --model` (e.g. a vision-only model): the rig's inference runs it, and its
    episodes are counted apart from those of the config's model; it is refused in physics."""
    from tools.cli import main

    context, model = tmp_path / "ctx.mcap", tmp_path / "vision_only.pt"
    context.write_bytes(b"")
    model.write_bytes(b"")
    overrides = rig_overrides(context, HOME, False, "tcp/127.0.0.1:7561", task="microwave", model=model)
    args = set_arguments(overrides)
    assert parse_overrides([args[i + 1] for i in range(0, len(args), 2)]) == overrides
    assert load_task(COLLECT_CONFIGS["microwave"], overrides).inference.learned.model == str(model)
    with pytest.raises(CollectError, match="learned world"):
        rig_overrides(context, HOME, False, "tcp/127.0.0.1:7561", world="physics", model=model)
    attempts = [Attempt(seed=1, feedback="off", episode="a", success=True, episode_s=15.0, wall_s=30.0),
                Attempt(seed=1, feedback="off", episode="v", model=str(model), episode_s=15.0, wall_s=30.0)]
    assert set(summarize(attempts)) == {"off", f"off ({model})"}
    for extra, message in ((["--world", "physics"], "--world physics has none"),
                           ([], "no such file")):
        assert main(["demos", "collect", "--task", "microwave", "--feedback", "off", "--episodes", "1",
                     "--out", str(tmp_path / "out"), "--model", str(tmp_path / "missing.pt")] + extra) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_physics_demonstrations_are_a_condition_of_their_own():
    attempts = [Attempt(seed=1, feedback="on", episode="a", success=True, episode_s=15.0, wall_s=30.0),
                Attempt(seed=1, feedback="on", episode="p", world="physics", success=True, episode_s=15.0,
                        wall_s=30.0, physics_success=True)]
    summary = summarize(attempts)
    assert set(summary) == {"on", "physics on"}
    assert summary["physics on"]["physics_successes"] == 1 and summary["on"]["physics_successes"] == 0
    assert "| physics on | 1 (0) |" in summary_table(summary)
    assert "physics" in attempts[1].line() and "physics" not in attempts[0].line().split("judge")[0]


def away(d: float) -> np.ndarray:
    q = HOME.copy()
    q[3] += d
    return q


def test_an_episode_ends_once_the_operator_has_left_and_is_back_home():
    watch = EpisodeWatch(HOME, cap_s=20.0, back_hold_s=1.0)
    watch.update(0.0, HOME)
    assert watch.started_at_home and watch.end_reason(0.5) is None  # at home, not yet left
    watch.update(3.0, away(0.3))
    watch.update(9.0, away(0.01))      # back ...
    assert watch.end_reason(9.5) is None
    watch.update(9.6, away(0.2))       # ... passing through home is not being back
    watch.update(10.0, away(0.0))
    assert watch.end_reason(10.9) is None
    watch.update(11.0, away(0.0))
    assert watch.end_reason(11.0) == "operator back home"


def test_an_episode_ends_at_the_cap_and_a_late_start_is_seen():
    watch = EpisodeWatch(HOME, cap_s=20.0)
    watch.update(0.0, away(0.4))       # already away when the episode started
    assert watch.started_at_home is False
    assert watch.end_reason(19.9) is None and watch.end_reason(20.0) == "time cap"


def test_an_episode_starts_only_once_the_leader_holds_the_arm_at_home():
    settled = ArmSettled(HOME, tol_rad=0.02, hold_s=0.5)
    assert not settled.update(0.0, away(0.06), enabled=False)   # the hand bears the weight: sagging
    assert not settled.update(0.1, HOME, enabled=False)         # at home, but the motors are off
    assert not settled.update(0.2, away(0.01), enabled=True)    # on and at home: the hold begins
    assert not settled.update(0.6, away(0.03), enabled=True)    # ramping in, off home again
    assert not settled.update(0.7, HOME, enabled=True)
    assert not settled.update(1.1, HOME, enabled=True)
    assert settled.update(1.2, HOME, enabled=True)              # held 0.5 s


def test_success_is_the_first_frame_the_judge_passes():
    assert first_success([0.1, 0.4, 0.7, 0.9], [0.0, 0.1, 0.2, 0.3], 0.5) == 0.2
    assert first_success([0.1, 0.2], [0.0, 0.1], 0.5) is None
    # With a hold, the success is the run's, and its time the run's first frame: a judge that
    # passes the untouched scene is seen as such (judge_void) whatever its hold.
    p, t = [0.9, 0.9, 0.9, 0.2, 0.8, 0.8], [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    assert first_success(p, t, 0.5, hold=3) == 0.0 and first_success(p, t, 0.5, hold=4) is None
    assert first_success([0.2] + p[3:], [0.0] + t[3:], 0.5, hold=2) == 0.4


def test_throughput_per_condition():
    attempts = [Attempt(seed=s, feedback="on", episode="a", success=ok, episode_s=15.0, wall_s=60.0)
                for s, ok in ((1, True), (2, False), (3, True))]
    attempts += [Attempt(seed=1, feedback="off", episode="b", success=False, episode_s=20.0, wall_s=60.0),
                 Attempt(seed=2, feedback="off", episode="b", valid=False, wall_s=30.0)]
    summary = summarize(attempts)
    on, off = summary["on"], summary["off"]
    assert on["attempts"] == 3 and on["successes"] == 2
    assert on["successes_per_episode_min"] == round(2 / 0.75, 3)   # 2 in 45 s of episodes
    assert on["successes_per_wall_min"] == round(2 / 3.0, 3)       # 2 in 180 s with the rigs' start-ups
    assert on["attempts_per_success"] == 1.5
    assert off["attempts"] == 1 and off["invalid"] == 1 and math.isinf(off["attempts_per_success"])
    assert off["wall_min"] == 1.5    # the invalid attempt's rig time still counts
    assert "SUCCESS" in attempts[0].line() and "INVALID" in attempts[4].line()


def test_the_logged_attempts_read_back_into_the_same_table(tmp_path):
    import json

    attempts = [Attempt(seed=1, feedback="on", episode="a", success=True, episode_s=15.0, wall_s=30.0,
                        physics_success=False, physics_marks_left=2, p_success_first=0.8, first_success_s=0.0),
                Attempt(seed=1, feedback="off", episode="b", episode_s=18.0, wall_s=30.0, physics_success=True)]
    for a in attempts:
        (tmp_path / a.feedback).mkdir()
        (tmp_path / a.feedback / "collect.jsonl").write_text(json.dumps(a.as_dict()) + "\n")
    back = read_attempts([tmp_path])
    assert summarize(back) == summarize(attempts)
    table = summary_table(summarize(back))
    assert "| on | 1 (0) | 1," in table and "| 1 of 1 |" in table


def test_collect_refuses_a_judge_of_another_task_and_held_out_seeds(tmp_path, capsys):
    from hw_core.policy.judge import SuccessJudge, save_judge, tiny
    from tools.cli import main

    judge = save_judge(tmp_path / "wipe_judge.pt", SuccessJudge(tiny("wipe")), step=0)
    assert main(["demos", "collect", "--task", "microwave", "--feedback", "on", "--episodes", "1",
                 "--seed", "100", "--out", str(tmp_path / "out"), "--judge", str(judge)]) == 2
    assert "judges 'wipe', not 'microwave'" in capsys.readouterr().err
    assert main(["demos", "collect", "--task", "box_pivot", "--feedback", "off", "--episodes", "2",
                 "--seed", "949", "--out", str(tmp_path / "out"), "--judge", str(judge)]) == 2
    assert "development or test seeds" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_physics_rig_is_told_what_its_seeded_scene_asks_and_a_contradiction_is_named(tmp_path):
    """The physics predictor's world is its seeded scene: the instruction is that scene's
    target, and one configured against it, or a hand scene of another seed, is refused."""
    from hw_core.data.scene_start import rig_instruction, seeded_instruction
    from hw_core.policy.demo_collection import ensure_context

    asked = {seed: seeded_instruction("kettlebell", seed) for seed in range(6)}
    assert set(asked.values()) <= set(KettlebellTask().instructions) and len(set(asked.values())) > 1
    a = next(s for s in asked if asked[s] != asked[0])
    physics = {"inference.predictor": "physics", "inference.physics.task": "kettlebell", "inference.physics.seed": a}
    assert rig_instruction(load_task("kettlebell_physics", physics)) == asked[a]
    with pytest.raises(ValueError, match="physics predictor's scene .* asks"):
        rig_instruction(load_task("kettlebell_physics", physics | {"task.instruction": asked[0]}))
    # the hand's scene of seed 0 beside a physics world of seed a: two scenes, two targets
    context = ensure_context("kettlebell", 0, tmp_path)
    with pytest.raises(ValueError, match="start both from the same scene"):
        rig_instruction(load_task("kettlebell_physics", physics | {"leader.hand.scene_episode": str(context)}))
    assert seeded_instruction("wipe", 3) == "wipe the marks off the whiteboard"
