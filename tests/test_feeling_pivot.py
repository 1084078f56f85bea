"""The feeling box_pivot operator (hw_core/robot/operators.py `FeelingPivot`), pure (no
processes): run against the simulated box itself, feeling what the leader would render of the
follower's measured torque (tests/feeling.py)."""

import numpy as np
import pytest

from hw_core.config import load_task
from hw_core.robot.operators import BoxScene, FeelingPivot, PressFeel
from hw_core.sim.episodes import generate_context_episode
from hw_core.sim.follower import SimWorld
from tests import feeling

SEED = 102
FEEL = PressFeel(target_n=2.0, low_n=1.0, high_n=6.0, planned_depth_m=0.015, min_depth_m=-0.005, max_depth_m=0.03)


@pytest.fixture(scope="module")
def world():
    with SimWorld("box_pivot", image_sizes=(64,)) as w:
        yield w


@pytest.fixture(scope="module")
def scene(world, tmp_path_factory):
    path = tmp_path_factory.mktemp("ctx") / f"box_pivot_s{SEED}_context.mcap"
    generate_context_episode(world, SEED, path)
    return BoxScene.from_episode(path)


def drive(world, op: FeelingPivot, feedback_on: bool, limit_s: float = 20.0):
    """tests/feeling.drive on this seed: whether success() was reached, and the phases seen."""
    succeeded = []
    phases = feeling.drive(world, SEED, op, feedback_on, limit_s, watch=lambda w: succeeded.append(w.success()))
    return any(succeeded), phases


def test_the_scene_is_the_box_the_context_starts_with(world, scene):
    world.reset(SEED)
    assert np.allclose(scene.pivot[:2], world.task.pivot[:2], atol=2e-3)
    assert np.allclose(scene.push_direction, world.task.push_direction, atol=1e-6)


def test_feeling_the_face_it_turns_the_box_upright_and_goes_home(world, scene):
    op = FeelingPivot(scene, FEEL, settle_s=0.5, ik=world.ik)
    succeeded, phases = drive(world, op, True)
    assert succeeded and op.felt_contact and phases[-1] == "done"
    assert phases == ["wait", "settle", "approach", "touch", "pivot", "lift", "home", "done"]
    assert np.allclose(op.q_target, scene.home)


def test_feeling_nothing_it_presses_to_its_planned_depth(world, scene):
    op = FeelingPivot(scene, FEEL, settle_s=0.5, ik=world.ik, trace=[])
    _, phases = drive(world, op, False)
    assert not op.felt_contact and phases[-1] == "done"
    depths = [depth for _, phase, _, depth, _ in op.trace if phase == "pivot"]
    assert depths and np.allclose(depths, FEEL.planned_depth_m, atol=1e-3)
    turned = [theta for _, phase, theta, _, _ in op.trace if phase == "pivot"]
    assert max(turned) <= 78.0 + 1e-6          # blind: to stop_deg, no further


def test_past_the_stop_it_turns_on_until_the_push_back_goes(world, scene):
    op = FeelingPivot(scene, FEEL, settle_s=0.5, ik=world.ik)
    t, pressing = 0.0, None
    while op.phase != "lift":
        t += 0.01
        assert t < 30.0, op.phase
        felt = np.zeros(8)
        if op.phase in ("touch", "pivot") and (op.theta < np.radians(85.0) or op.phase == "touch"):
            v = op.path.press_direction(op.theta)
            felt[:7] = -3.0 * v[:7] / float(v[:7] @ v[:7])       # 3 N against the press
            pressing = op.theta
        op(t, op.q_target, felt)
    # it felt the box until 85 deg (past stop_deg, 78), and lifted only once that was gone
    assert op.felt_contact and np.degrees(pressing) >= 84.0 and op.theta >= pressing


def test_it_is_chosen_by_config():
    from hw_core.arm.device import emulated_plant

    cfg = load_task("box_pivot_demos")
    plant = emulated_plant("leader", cfg.leader, cfg.robot.mount)
    assert isinstance(plant.external.script, FeelingPivot) and plant.external.feels
