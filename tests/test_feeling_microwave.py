"""The feeling microwave operator (hw_core/robot/operators.py `FeelingMicrowave`), pure (no
processes): it is run against the simulated microwave itself, feeling what the leader would
render of the follower's measured torque (−gain·(τ − g), clamped as the demonstrations' rig)."""

from dataclasses import replace

import numpy as np
import pytest

from hw_core.config import ConfigError, load_task
from hw_core.robot.operators import FeelingMicrowave, MicrowaveScene, PullFeel
from hw_core.sim.episodes import generate_context_episode
from hw_core.sim.follower import SimWorld
from tests import feeling

SEED = 101


@pytest.fixture(scope="module")
def world():
    with SimWorld("microwave", image_sizes=(64,)) as w:
        yield w


@pytest.fixture(scope="module")
def context(world, tmp_path_factory):
    path = tmp_path_factory.mktemp("ctx") / f"microwave_s{SEED}_context.mcap"
    generate_context_episode(world, SEED, path)
    return path


def drive(world, op: FeelingMicrowave, feedback_on: bool, limit_s: float = 20.0):
    """tests/feeling.drive on this seed: the largest door angle [deg] and the phases seen."""
    widest = [0.0]
    phases = feeling.drive(world, SEED, op, feedback_on, limit_s,
                           watch=lambda w: widest.append(w.task.door_angle_deg(w.data)))
    return max(widest), phases


def test_the_scene_is_the_cabinet_the_context_starts_with(world, context):
    scene = MicrowaveScene.from_episode(context)
    world.reset(SEED)
    assert np.allclose(scene.hinge, world.task.hinge) and scene.yaw == pytest.approx(world.task.yaw)
    from hw_core.paths import REPO_ROOT
    with pytest.raises(ValueError, match="not microwave"):
        MicrowaveScene.from_episode(REPO_ROOT / "data/episodes/wipe_context.mcap")


@pytest.mark.parametrize("feedback_on", [True, False])
def test_it_opens_the_door_past_success_and_goes_home(world, context, feedback_on):
    scene = MicrowaveScene.from_episode(context)
    op = FeelingMicrowave(scene, settle_s=0.5, feedback_on=feedback_on, ik=world.ik)
    widest, phases = drive(world, op, feedback_on)
    assert widest >= 45.0 and phases[-1] == "done"
    assert op.grip_felt == feedback_on and op.attempt == 0 and "regrasp" not in phases
    assert np.allclose(op.q_target, scene.home)


def test_feeling_the_grip_it_pulls_sooner_than_blind(world, context):
    scene = MicrowaveScene.from_episode(context)
    started = {}
    for feedback_on in (True, False):
        op = FeelingMicrowave(scene, settle_s=0.5, feedback_on=feedback_on, ik=world.ik, trace=[])
        drive(world, op, feedback_on)
        started[feedback_on] = next(t for t, phase, *_ in op.trace if phase == "pull")
    assert started[True] < started[False] - 0.5


APPROACH = np.array([1.0, 0.0, -0.5]) / np.linalg.norm([1.0, 0.0, -0.5])


def believed_nearer(context, by_m: float) -> MicrowaveScene:
    """The scene as seen, with the handle believed `by_m` nearer than it is."""
    scene = MicrowaveScene.from_episode(context)
    return replace(scene, hinge=scene.hinge - by_m * APPROACH)


def test_a_grip_that_slips_is_felt_and_taken_again(world, context):
    # 2 cm short: the fingertips pinch the bar, which slips out as the pull begins
    op = FeelingMicrowave(believed_nearer(context, 0.02), PullFeel(), settle_s=0.5, ik=world.ik)
    _, phases = drive(world, op, True)
    assert op.attempt == 1 and op.aim == 0 and phases.index("regrasp") > phases.index("pull")
    assert phases[-1] == "done"
    blind = FeelingMicrowave(believed_nearer(context, 0.02), PullFeel(), settle_s=0.5, feedback_on=False,
                             ik=world.ik)
    widest, phases = drive(world, blind, False)
    assert blind.attempt == 0 and "regrasp" not in phases and widest < 45.0   # it cannot know


def test_closing_on_nothing_it_reaches_further_in_once(world, context):
    op = FeelingMicrowave(believed_nearer(context, 0.06), PullFeel(), settle_s=0.5, ik=world.ik)
    _, phases = drive(world, op, True)
    assert op.attempt == 1 and op.aim == 1 and phases.index("regrasp") < phases.index("pull")
    assert phases.count("regrasp") == 1 and phases[-1] == "done"


def test_it_waits_while_the_door_resists_too_much(world, context):
    op = FeelingMicrowave(MicrowaveScene.from_episode(context), PullFeel(pull_max_n=5.0), settle_s=0.5, ik=world.ik)
    t = 0.0
    while op.phase != "pull":
        t += 0.01
        felt = np.zeros(8)
        if op.phase == "close":
            felt[7] = -0.5          # the squeeze of fingers on the bar
        op(t, op.q_target, felt)
    v = op.path.pull_direction(op.angle, op.radius_m)
    resisting = np.zeros(8)
    resisting[:7] = -20.0 * v[:7] / float(v[:7] @ v[:7])     # 20 N against the pull
    resisting[7] = -0.5
    angle = op.angle
    for _ in range(100):
        t += 0.01
        op(t, op.q_target, resisting)
    assert op.resist_n > 5.0 and op.angle < angle + np.radians(5.0)
    for _ in range(100):
        t += 0.01
        op(t, op.q_target, np.r_[np.zeros(7), -0.5])
    assert op.angle > angle + np.radians(10.0)


def test_the_second_aims_arc_stays_further_in_as_the_door_turns(world, context):
    from hw_core.sim.tasks.microwave import MicrowaveTask

    op = FeelingMicrowave(MicrowaveScene.from_episode(context), ik=world.ik)
    path, tip = op.path, MicrowaveTask().tool.tip_offset
    assert np.allclose(path.at(0.0, 1)[:7], path.grasp(1)[:7], atol=1e-3)
    for angle in (0.3, 0.9):
        apart = world.ik.point(path.at(angle, 1), tip) - world.ik.point(path.at(angle, 0), tip)
        assert np.linalg.norm(apart) == pytest.approx(0.015, abs=0.002)


def test_it_is_chosen_by_config_and_told_the_feedback():
    from hw_core.arm.device import emulated_plant

    for enabled in (True, False):
        cfg = load_task("microwave_demos", {"feedback.enabled": enabled})
        plant = emulated_plant("leader", cfg.leader, cfg.robot.mount)
        assert isinstance(plant.external.script, FeelingMicrowave) and plant.external.feels
        assert plant.external.script.feedback_on is enabled


@pytest.mark.parametrize("lines, message", [
    ('script = "feel_microwave"', r"\[leader.hand\] scene_episode: script feel_microwave needs"),
    ('script = "feel_microwave"\nscene_episode = "data/episodes/microwave_context.mcap"\nopen_deg = 30.0',
     r"\[leader.hand\] open_deg: 30.0: allowed \(45, 95\]"),
    ('script = "feel_microwave"\nscene_episode = "data/episodes/microwave_context.mcap"\ngrip_felt_nm = 1.0',
     r"\[leader.hand\] grip_felt_nm: 1.0 N·m: the felt gripper torque is clamped at 1"),
    ('script = "feel_microwave"\nscene_episode = "data/episodes/microwave_context.mcap"\nfeedback_on = false',
     r"\[leader.hand\] feedback_on: filled in from \[feedback\] enabled"),
])
def test_a_bad_hand_config_names_the_key(tmp_path, lines, message):
    path = tmp_path / "t.toml"
    path.write_text(f'[leader]\ndevice = "emulated"\n[leader.hand]\n{lines}\n')
    with pytest.raises(ConfigError, match=message):
        load_task(str(path))
