"""The tasks' physics: success checks on scripted successful and unsuccessful trajectories, the
kettlebells' resistance ordered by mass, the wipe's deeper press that raises the torque while
the view barely changes, and the microwave door that opens only when its handle is held, pulls
back harder the further it is open and swings shut when let go. No timed assertions; every loop
is bounded."""

import numpy as np
import pytest

from hw_core.sim.follower import SimWorld
from hw_core.sim.play import Waypoint, operator_for, run_waypoints
from hw_core.sim.tasks.kettlebell import MASSES_KG
from hw_core.sim.scene import TABLE_TOP_Z

pytestmark = pytest.mark.timeout(240)


def pushing_torque(results) -> float:
    """Mean norm of the motors' torque beyond gravity feed-forward (tau - t_ff = the PD part:
    what the contact costs) over the steps in contact."""
    in_contact = [r for r in results if r.object_state["contact"]]
    assert len(in_contact) >= 3
    return float(np.mean([np.linalg.norm((r.tau - r.tau_cmd)[:7]) for r in in_contact]))


# ----------------------------------------------------------------------------- kettlebell
@pytest.fixture(scope="module")
def kettlebell_world():
    with SimWorld("kettlebell", render=False) as world:
        yield world


def push_kettlebell(world, index: int, push_m: float, direction=(0.0, -1.0, 0.0)):
    """The same scripted push on kettlebell `index`, placed alone at one spot."""
    world.reset(seed=0)
    world.task.place(world.model, world.data, index, (0.31, -0.18))
    for _ in range(3):
        world.step(world.q_cmd)  # let it settle
    world.task.after_settle(world.model, world.data)  # distances count from here
    op = operator_for(world, seed=0)
    bell = world.task.targets(world.model, world.data)["kettlebells"][index]
    d = np.array(direction)
    return run_waypoints(world, op, op.motions.push(op.tip, bell["centre"] - d * bell["radius"], d, push_m,
                                                    speed=0.06))


def test_kettlebell_pushing_torque_orders_by_mass(kettlebell_world):
    torques = [pushing_torque(push_kettlebell(kettlebell_world, i, 0.08)) for i in range(3)]
    assert MASSES_KG == (2.3, 4.5, 6.8)
    assert torques[0] < torques[1] < torques[2], torques
    assert torques[2] > 1.3 * torques[0]  # clearly different


def test_kettlebell_success_fires_when_the_target_is_pushed_far_enough(kettlebell_world):
    w = kettlebell_world
    push_kettlebell(w, 1, 0.12)
    assert w.task.moved_m(w.data)[1] >= w.task.success_distance_m
    assert w.success() and w.step(w.q_cmd).object_state["success"]


def test_kettlebell_success_does_not_fire_for_a_short_push_or_another_kettlebell(kettlebell_world):
    w = kettlebell_world
    push_kettlebell(w, 0, -0.015)  # stops short of touching it
    assert w.task.moved_m(w.data)[0] < 0.01 and not w.success()
    push_kettlebell(w, 2, 0.12)    # pushes kettlebell 2 ...
    w.task.target_index = 0        # ... while the target is kettlebell 0 (placed away)
    assert w.task.moved_m(w.data)[2] >= 0.05 and not w.success()


# ----------------------------------------------------------------------------- box_pivot
@pytest.fixture(scope="module")
def box_world():
    with SimWorld("box_pivot", render=False) as world:
        yield world


def pivot_episode(world, seed: int, motion: str):
    world.reset(seed)
    op = operator_for(world, seed=0)
    box = lambda: world.task.targets(world.model, world.data)  # noqa: E731
    if motion == "full":
        waypoints = op.motions.pivot(op.tip, box, stop_tilt_deg=76.0)
    elif motion == "partial":
        waypoints = op.motions.pivot(op.tip, box, stop_tilt_deg=40.0)
    else:  # horizontal at the top edge: out of the friction cone
        waypoints = op.motions.slip_push(op.tip, box, push_m=0.05, steps=10, height_m=0.054)
    results = run_waypoints(world, op, waypoints)
    results += [world.step(op.q_cmd) for _ in range(15)]  # hands off: let it settle
    return results


def test_box_pivot_success_fires_after_a_pivot_inside_the_friction_cone(box_world):
    outcomes = []
    for seed in (0, 1, 3):
        results = pivot_episode(box_world, seed, "full")
        outcomes.append(box_world.success())
        if outcomes[-1]:
            assert results[-1].object_state["values"]["tilt_deg"] >= 75.0
            assert results[-1].object_state["success"]
    assert sum(outcomes) >= 2, outcomes  # a contact-rich pivot: allow one miss in three


@pytest.mark.parametrize("motion", ["partial", "slip"])
def test_box_pivot_success_does_not_fire_when_released_halfway_or_slipping(box_world, motion):
    results = pivot_episode(box_world, 0, motion)
    tilts = [r.object_state["values"]["tilt_deg"] for r in results]
    assert max(tilts) > 10.0            # it did tilt ...
    assert tilts[-1] < 10.0             # ... and fell back
    assert not box_world.success()


# ----------------------------------------------------------------------------- wipe
@pytest.fixture(scope="module")
def wipe_world():
    with SimWorld("wipe", image_sizes=(128,)) as world:
        yield world


def wipe_marks(world, press_m: float, max_strokes: int = 25):
    """Stroke over the nearest mark left, pressing press_m into the board, until none is left."""
    world.reset(seed=2)
    op = operator_for(world, seed=0)
    for _ in range(max_strokes):
        t = world.task.targets(world.model, world.data)
        left = t["marks_xy"][~t["erased"]]
        if len(left) == 0:
            break
        aim = left[np.argmin(np.linalg.norm(left - op.tip[:2], axis=1))]
        start, end = aim + [0.015, 0.0], aim - [0.015, 0.0]
        run_waypoints(world, op, op.motions.wipe(op.tip, start, end, t["surface_z"], press_m, lift_m=0.03))
    return world.task.marks_left()


def test_wipe_success_fires_when_every_mark_is_wiped_with_force(wipe_world):
    assert wipe_marks(wipe_world, press_m=0.015) == 0
    assert wipe_world.success() and wipe_world.step(wipe_world.q_cmd).object_state["success"]


def test_wipe_success_does_not_fire_without_contact_force(wipe_world):
    # the same strokes, 1 cm above the board: no normal force, nothing erased
    assert wipe_marks(wipe_world, press_m=-0.01, max_strokes=10) == 10
    assert not wipe_world.success()
    assert not wipe_world.step(wipe_world.q_cmd).object_state["success"]


def test_wipe_erases_only_above_the_force_threshold(wipe_world):
    """The erasing rule itself: a mark under the pad goes only while the pad presses >= 4 N."""
    w = wipe_world
    w.reset(seed=2)
    task, m, d = w.task, w.model, w.data
    mark = task._marks[0]
    d.geom_xpos[mark] = d.geom_xpos[task._pad]  # pretend mark 0 lies under the pad
    task.erase_force_n = 1e9                    # no force is enough
    task.on_control_tick(m, d)
    assert not task.erased[0]
    task.erase_force_n = -1.0                   # any contact state is enough
    d.geom_xpos[mark] = d.geom_xpos[task._pad]
    task.on_control_tick(m, d)
    task.erase_force_n = 4.0
    assert task.erased[0] and task.marks_left() == 9


def test_wipe_pressing_deeper_raises_torque_while_the_view_barely_changes(wipe_world):
    w = wipe_world
    w.reset(seed=5)
    op = operator_for(w, seed=0)
    t = w.task.targets(w.model, w.data)
    spot, surface = t["board_centre"][:2] + [0.0, 0.04], t["surface_z"]
    run_waypoints(w, op, op.motions.wipe(op.tip, spot, spot, surface, 0.0, lift_m=0.04)[:-1])

    def settle_at(depth_m: float):
        tip = np.array([spot[0], spot[1], surface - depth_m])
        return run_waypoints(w, op, [Waypoint(tip, op.motions.gripper_closed)] * 8)[-1]

    presses = [settle_at(d) for d in (0.004, 0.012, 0.02)]
    push = [float(np.linalg.norm((r.tau - r.tau_cmd)[:7])) for r in presses]
    assert push[0] < push[1] < push[2], push
    assert push[2] > push[0] + 1.0
    tips_z = [op.tip_at(r.q)[2] for r in presses]
    assert max(tips_z) - min(tips_z) < 0.004  # the board stops the pad: 16 mm deeper command
    pressed_change = np.abs(presses[2].frames[128].astype(float) - presses[0].frames[128]).mean()

    # the same 16 mm command change in the air moves the arm and changes the view much more
    lifted = settle_at(-0.05)
    moved = run_waypoints(w, op, [Waypoint(op.tip + [0.0, 0.016, 0.0], op.motions.gripper_closed)] * 8)[-1]
    free_change = np.abs(moved.frames[128].astype(float) - lifted.frames[128]).mean()
    assert pressed_change < 0.5 * free_change, (pressed_change, free_change)


# ----------------------------------------------------------------------------- microwave
@pytest.fixture(scope="module")
def microwave_world():
    with SimWorld("microwave", render=False) as world:
        yield world


def pull_door(world, goal_deg: float, short_m: float = 0.0):
    """Grasp the shut door's handle (or `short_m` short of it: the fingers close on nothing) and
    pull along the handle's arc toward goal_deg; the steps of the grasp and of the pull."""
    world.reset(seed=0)
    op = operator_for(world, seed=0)
    t = world.task.targets(world.model, world.data)
    approach = op._approach()
    offset = -approach * short_m
    grasp = run_waypoints(world, op, op.motions.grasp(op.tip, t["handle_centre"] + offset, approach, close_rad=0.0))
    pull = run_waypoints(world, op, op.motions.door_arc(t["hinge"], t["yaw"], 0.0, np.radians(goal_deg), 0.1, 0.0,
                                                        offset))
    return grasp, pull


def door_deg(result) -> float:
    return result.object_state["values"]["door_angle_deg"]


def test_microwave_success_fires_once_the_door_is_open_45_deg(microwave_world):
    w = microwave_world
    start = w.reset(seed=1)
    assert abs(door_deg(start)) < 0.5 and not w.success() and not start.object_state["success"]
    task = w.task
    task.place(w.model, w.data, task.hinge, task.yaw, np.radians(44.0))
    assert not w.success()
    task.place(w.model, w.data, task.hinge, task.yaw, np.radians(46.0))
    assert w.success()


def test_microwave_spring_closes_the_released_door_through_its_damping(microwave_world):
    w = microwave_world
    w.reset(seed=1)
    op = operator_for(w, seed=0)
    run_waypoints(w, op, op.motions.path(op.tip, [[0.22, -0.42, 0.5]], 0.2))  # out of the door's way
    w.task.place(w.model, w.data, w.task.hinge, w.task.yaw, np.radians(70.0))
    results = [w.step(w.q_cmd) for _ in range(15)]
    angles = [door_deg(r) for r in results]
    assert not any(r.object_state["contact"] for r in results)
    assert 40.0 < angles[0] < 65.0          # swinging back, slowed by the damping
    assert np.all(np.diff(angles[:4]) < 0)  # closing ...
    assert abs(angles[-1]) < 1.0            # ... until shut (held against its stop by the preload)


def test_microwave_grasped_pull_opens_the_door_and_the_arm_feels_it(microwave_world):
    w = microwave_world
    grasp, pull = pull_door(w, 60.0)
    assert grasp[-1].object_state["values"]["handle_held"] == 1.0
    held_angles = [door_deg(r) for r in pull]
    assert held_angles[-1] >= 50.0 and w.success()          # the door follows the handle's arc
    assert np.all(np.diff(held_angles) > -0.5)
    assert all(r.object_state["values"]["handle_held"] == 1.0 for r in pull)
    held = [float(np.linalg.norm((r.tau - r.tau_cmd)[:7])) for r in pull]
    early = held[int(np.argmax(np.array(held_angles) > 15.0))]
    assert held[-1] > early + 1.5, (early, held[-1])        # the spring pulls back harder as the door opens

    _, missed_pull = pull_door(w, 60.0, short_m=0.045)        # the same pull, closed 4.5 cm short of the bar
    assert max(abs(door_deg(r)) for r in missed_pull) < 1.0 and not w.success()
    assert not any(r.object_state["contact"] for r in missed_pull)
    missed = [float(np.linalg.norm((r.tau - r.tau_cmd)[:7])) for r in missed_pull]
    assert held[-1] > 3.0 * missed[-1] and held[-1] - missed[-1] > 2.0, (held[-1], missed[-1])
    assert pull[-1].tau[7] > 1.0 and abs(missed_pull[-1].tau[7]) < 0.2  # the gripper squeezes the bar, or nothing


def test_microwave_play_varies_the_gripper_and_opens_the_door(microwave_world):
    w = microwave_world
    w.reset(seed=1)
    op = operator_for(w, seed=1)
    grip, held, angles = [], [], []
    for _ in range(150):
        q = op.next_command()
        r = w.step(q)
        grip.append(q[7])
        held.append(r.object_state["values"]["handle_held"])
        angles.append(door_deg(r))
    assert min(grip) < -0.6 and max(grip) > -0.05 and np.std(grip) > 0.2
    assert len(set(np.round(grip, 2))) > 10                  # open, closing, closed, loosened: not two values
    assert 0.1 < np.mean(held) < 0.9 and max(angles) > 30.0
    assert "open_door" in op.history and len(set(op.history)) >= 3


# ----------------------------------------------------------------------------- play versions
def test_the_cli_knows_the_tasks_and_play_versions_the_simulation_has():
    from hw_core.sim import play
    from hw_core.sim.tasks import TASK_NAMES
    from hw_core.sim.tasks.base import REARRANGE_VERSION, REARRANGE_VERSIONS
    from tools import sim_cli

    assert set(sim_cli.TASK_NAMES) == set(TASK_NAMES)
    assert (sim_cli.PLAY_VERSIONS, sim_cli.PLAY_VERSION) == (play.PLAY_VERSIONS, play.PLAY_VERSION)
    assert (sim_cli.REARRANGE_VERSIONS, sim_cli.REARRANGE_VERSION) == (REARRANGE_VERSIONS, REARRANGE_VERSION)


def test_play_version_2_pushes_beside_the_box_without_touching_it():
    from hw_core.sim.play import PlayOperator

    with SimWorld("box_pivot", render=False) as world:
        for seed in (3, 4):
            world.reset(seed=seed)
            targets = lambda: world.task.targets(world.model, world.data)  # noqa: E731
            assert "miss" not in PlayOperator(world.task, world.ik, seed, targets, play_version=1).menu()
            op = operator_for(world, seed=seed)
            assert op.play_version == 2 and "miss" in op.menu()
            for _ in range(3):
                waypoints = op.play_miss_box()
                results = run_waypoints(world, op, waypoints)
                assert not any(r.object_state["contact"] for r in results)
                # … a push all the same: down at the box's height, along a line 4-10 cm long
                box_z = targets()["box_centre"][2]
                low = [w.tip for w in waypoints if abs(w.tip[2] - box_z) < 1e-6]
                stroke = max(np.linalg.norm(a[:2] - b[:2]) for a in low for b in low)
                assert 0.04 <= stroke <= 0.15, stroke
