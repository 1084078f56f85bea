"""The feeling kettlebell operator (hw_core/robot/operators.py `FeelingPush`), pure (no
processes): run against the simulated kettlebells themselves, feeling what the leader would
render of the follower's measured torque (tests/feeling.py)."""

import numpy as np
import pytest

from hw_core.robot.operators import FeelingPush, KettlebellScene, PushFeel, push_heading
from hw_core.sim.episodes import generate_context_episode
from hw_core.sim.follower import SimWorld
from tests import feeling

SEED = 103


@pytest.fixture(scope="module")
def world():
    with SimWorld("kettlebell", image_sizes=(64,)) as w:
        yield w


@pytest.fixture(scope="module")
def scene(world, tmp_path_factory):
    path = tmp_path_factory.mktemp("ctx") / f"kettlebell_s{SEED}_context.mcap"
    generate_context_episode(world, SEED, path)
    return KettlebellScene.from_episode(path)


def drive(world, op: FeelingPush, feedback_on: bool, limit_s: float = 20.0):
    """tests/feeling.drive on this seed: how far each kettlebell moved [m] by the end, whether
    success() was reached, and the phases seen."""
    succeeded = []
    phases = feeling.drive(world, SEED, op, feedback_on, limit_s, watch=lambda w: succeeded.append(w.success()))
    return world.task.moved_m(world.data), any(succeeded), phases


def test_the_scene_is_the_kettlebells_the_context_starts_with(world, scene):
    world.reset(SEED)
    truth = world.task.targets(world.model, world.data)
    assert scene.target_index == truth["target_index"]
    for seen, bell in zip(scene.centres, truth["kettlebells"]):
        assert np.allclose(seen, bell["centre"], atol=2e-3)
    assert np.allclose(scene.radii, [b["radius"] for b in truth["kettlebells"]])


def test_feeling_the_ball_it_pushes_the_target_on_from_where_it_felt_it_and_goes_home(world, scene):
    feel = PushFeel()
    op = FeelingPush(scene, feel, settle_s=0.5, ik=world.ik, trace=[])
    moved, succeeded, phases = drive(world, op, True)
    assert phases == ["wait", "settle", "approach", "touch", "push", "back", "home", "done"]
    assert succeeded and op.felt_contact and np.allclose(op.q_target, scene.home)
    assert op.contact_s is not None and -0.02 < op.contact_s < 0.01      # felt where the scene showed it
    others = [m for i, m in enumerate(moved) if i != scene.target_index]
    assert moved[scene.target_index] >= 0.05 and max(others) < 0.005      # only the target moved
    assert op.path.reaches(0.10)                                          # a push the arm reaches


def test_feeling_nothing_it_pushes_to_its_plan(world, scene):
    feel = PushFeel(planned_m=0.03)
    op = FeelingPush(scene, feel, settle_s=0.5, ik=world.ik)
    moved, succeeded, phases = drive(world, op, False)
    assert not op.felt_contact and phases[-1] == "done"
    assert op.contact_s is None and op.s == pytest.approx(0.03, abs=1e-9)     # where it pushed to
    assert 0.005 < moved[scene.target_index] < 0.05 and not succeeded    # 3 cm pushes it too short


def test_when_the_ball_gets_away_it_closes_in_faster():
    scene = KettlebellScene(home=np.zeros(8), centres=np.array([[0.3, -0.2, 0.37], [0.6, 0.3, 0.37],
                                                                [0.6, 0.5, 0.37]]),
                            radii=np.array([0.04, 0.05, 0.06]), target_index=0)
    from hw_core.sim.ik import TcpIK
    from hw_core.sim.tasks.kettlebell import KettlebellTask

    ik = TcpIK()
    scene = KettlebellScene(home=ik.solve(np.zeros(8), np.array(KettlebellTask().tool.home_tip)).q,
                            centres=scene.centres, radii=scene.radii, target_index=0)
    op = FeelingPush(scene, PushFeel(), settle_s=0.1, ik=ik)
    t, speeds, last_s = 0.0, [], None
    while op.phase != "back":
        t += 0.01
        assert t < 20.0, op.phase
        felt = np.zeros(8)
        if op.phase in ("touch", "push") and 0.0 <= op.s < 0.03:
            v = op.path.direction(op.s)
            felt[:7] = -5.0 * v[:7] / float(v[:7] @ v[:7])        # 5 N against the push, 0 to 3 cm in
        op(t, op.q_target, felt)
        if op.phase == "push":
            if last_s is not None:
                speeds.append((op.s, (op.s - last_s) / 0.01))
            last_s = op.s
    assert op.felt_contact and 0.0 <= op.contact_s < 0.01 and op.s == pytest.approx(op.contact_s + 0.10)
    early = [v for s, v in speeds if 0.0 < s < 0.025]
    late = [v for s, v in speeds if 0.06 < s < 0.095]       # the push-back gone for over lost_s
    assert early and late and np.allclose(early, 0.05, rtol=0.05) and np.allclose(late, 0.08, rtol=0.05)


def test_the_push_direction_keeps_clear_of_the_other_kettlebells():
    scene = KettlebellScene(home=np.zeros(8), centres=np.array([[0.3, -0.2, 0.37], [0.3, -0.37, 0.37],
                                                                [0.47, -0.2, 0.37]]),
                            radii=np.array([0.04, 0.05, 0.06]), target_index=0)
    # from the hand at (0, -0.2) straight ahead is +x, onto kettlebell 2: it turns aside
    u = push_heading(scene, (0.0, -0.2), push_m=0.08, standoff_m=0.04)
    assert abs(u[2]) == 0 and np.linalg.norm(u) == pytest.approx(1.0)
    assert u[0] < 0.95 and u[1] > 0.0            # not into 2 (ahead) nor 1 (at -y)
    blocked = KettlebellScene(home=np.zeros(8), centres=np.array([[0.3, -0.2, 0.37], [0.3, -0.34, 0.37],
                                                                  [0.3, -0.06, 0.37]]),
                              radii=np.array([0.04, 0.05, 0.06]), target_index=0)
    u = push_heading(blocked, (0.0, -0.2), push_m=0.08, standoff_m=0.04)
    assert abs(u[1]) < 0.4                       # along x, between the two beside it


def test_a_context_that_is_not_kettlebell_is_refused(tmp_path):
    with SimWorld("box_pivot", image_sizes=(64,)) as w:
        generate_context_episode(w, 1, tmp_path / "box.mcap")
    with pytest.raises(ValueError, match="not kettlebell"):
        KettlebellScene.from_episode(tmp_path / "box.mcap")


def test_it_is_chosen_by_config():
    from hw_core.arm.device import emulated_plant
    from hw_core.config import load_task

    cfg = load_task("kettlebell_demos")
    plant = emulated_plant("leader", cfg.leader, cfg.robot.mount)
    op = plant.external.script
    assert isinstance(op, FeelingPush) and plant.external.feels
    assert op.feel.contact_n == cfg.leader.hand.feel_target_n and op.feel.push_m == cfg.leader.hand.push_m


@pytest.mark.parametrize("key, value, names", [
    ("leader.hand.push_m", "0.02", "push_m"),
    ("leader.hand.feel_target_n", "0.2", "feel_target_n"),
])
def test_config_mistakes_name_the_key(key, value, names):
    from hw_core.config import ConfigError, load_task

    with pytest.raises(ConfigError, match=names):
        load_task("kettlebell_demos", overrides={key: float(value)})
