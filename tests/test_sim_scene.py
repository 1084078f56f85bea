"""The simulated world's scenes and follower: built from the project's robot description, they
load and step, the follower holds and tracks, torques stay inside the motor limits."""

import os

import numpy as np
import pytest

import hw_core.sim  # noqa: F401  (GL backend before mujoco)
import mujoco

from hw_core.robot.description import JOINT_NAMES, load_data
from hw_core.sim.follower import SimWorld
from hw_core.sim.motors import FOLLOWER_KD, FOLLOWER_KP, torque_limits
from hw_core.sim.tasks import TASK_NAMES

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def kettlebell_world():
    with SimWorld("kettlebell", image_sizes=(64,)) as world:
        yield world


def test_gl_backend_is_chosen_before_mujoco():
    assert os.environ["MUJOCO_GL"] in ("egl", "osmesa", "glfw", "glx")


@pytest.mark.parametrize("task", TASK_NAMES)
def test_each_scene_loads_steps_and_holds(task):
    with SimWorld(task, image_sizes=(64,)) as world:
        first = world.reset(seed=3)
        assert first.frames[64].shape == (64, 64, 3) and first.frames[64].dtype == np.uint8
        assert first.frames[64].std() > 5  # a scene, not a blank image
        for _ in range(5):
            result = world.step(world.q_cmd)  # hold the start pose
        assert result.q.shape == result.dq.shape == result.tau.shape == (8,)
        assert np.all(np.isfinite(result.tau))
        assert np.max(np.abs(result.q[:7] - first.q[:7])) < 0.02
        assert result.object_state["task"] == task
        assert len(result.object_state["poses"]) == 7 * len(result.object_state["names"])
        assert result.object_state["success"] is False
        assert not result.object_state["contact"]
        assert world.time_s > 0.5


def test_scene_has_the_description_masses_limits_and_kinematics(kettlebell_world):
    m, d = kettlebell_world.model, kettlebell_world.data
    data = load_data()
    for link in ("link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand"):
        assert m.body(link).mass[0] == pytest.approx(data["links"][link]["mass"], rel=1e-9)
        assert m.body(link).ipos == pytest.approx(data["links"][link]["com"], abs=1e-9)
    for side in ("left", "right"):
        assert m.body(f"{side}_finger").mass[0] == pytest.approx(data["fingers"][f"{side}_finger"]["mass"])
    for name in JOINT_NAMES[:7]:
        j = data["joints"][name]
        assert tuple(m.joint(name).range) == pytest.approx((j["lower"], j["upper"]))
    # the tcp site sits where RobotModel's forward kinematics puts hand_tcp
    rng = np.random.default_rng(0)
    w = kettlebell_world
    for _ in range(5):
        q = rng.uniform(w.lower, w.upper)
        w._set_arm(q)
        mujoco.mj_kinematics(m, d)
        assert w.tcp_position() == pytest.approx(w.robot.tcp_pose(q)[:3, 3], abs=1e-6)


def test_mujoco_gravity_matches_the_robot_model(kettlebell_world):
    """Same masses, coms and kinematics: MuJoCo's gravity torque = Pinocchio's g(q) (the gripper
    rotor adds 0.1 g at the hand)."""
    w = kettlebell_world
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(w.lower, w.upper)
        w._set_arm(q)
        mujoco.mj_forward(w.model, w.data)
        bias = w.data.qfrc_bias[w.qvel_adr]
        assert np.max(np.abs(bias[:7] - w.robot.gravity(q)[:7])) < 2e-3
        assert abs(bias[7]) < 1e-9  # the fingers' weight cancels on the gripper motor


def test_follower_gains_and_motor_limits(kettlebell_world):
    m = kettlebell_world.model
    assert FOLLOWER_KP.tolist() == [240, 240, 240, 240, 24, 31, 25, 16]
    assert FOLLOWER_KD.tolist() == [3, 3, 3, 3, 0.2, 0.2, 0.2, 0.2]
    assert torque_limits().tolist() == [54, 54, 28, 28, 10, 10, 10, 10]
    for i in range(8):
        assert m.actuator_gainprm[i, 0] == FOLLOWER_KP[i]
        assert m.actuator_biasprm[i, 1:3].tolist() == [-FOLLOWER_KP[i], -FOLLOWER_KD[i]]
    assert m.opt.timestep <= 1 / 500  # physics at >= 500 Hz


def test_follower_tracks_in_free_space_and_clips_torque(kettlebell_world):
    w = kettlebell_world
    start = w.reset(seed=0)
    target = start.q.copy()
    target[3] -= 0.2  # elbow, in the air
    for _ in range(10):
        result = w.step(target)
    assert abs(result.q[3] - target[3]) < 0.01
    assert np.max(np.abs(result.dq)) < 0.05
    # a position target far away: each motor saturates at its limit, never beyond
    for sign in (1.0, -1.0):
        w.data.ctrl[:] = w.data.qpos[w.qpos_adr] + sign * 10.0
        mujoco.mj_step(w.model, w.data)
        assert np.abs(w.data.actuator_force) == pytest.approx(torque_limits())
    w.reset(seed=0)


def test_bad_commands_hold_the_previous_one(kettlebell_world):
    w = kettlebell_world
    start = w.reset(seed=0)
    for bad in (np.full(8, np.nan), np.zeros(3), [np.inf] * 8):
        result = w.step(bad)
    assert np.max(np.abs(result.q[:7] - start.q[:7])) < 0.02


@pytest.mark.parametrize("task", TASK_NAMES)
def test_the_table_work_area_is_reachable_with_the_tool(task):
    """Points on and above the table, the tool held as the task holds it (FK/IK of RobotModel)."""
    from hw_core.sim.ik import TcpIK
    from hw_core.sim.scene import TABLE_TOP_Z
    from hw_core.sim.tasks import make_task

    tool = make_task(task).tool
    ik = TcpIK()
    q = np.array([0.0, 0.3, 0.0, 1.6, 0.0, 0.0, 0.0, 0.0])
    for x in (0.2, 0.3, 0.4):
        for y in (-0.35, -0.2, -0.05):
            for z in (TABLE_TOP_Z + 0.01, TABLE_TOP_Z + 0.08):
                r = ik.solve(q, [x, y, z], axis=tool.axis, direction=tool.direction, point=tool.tip_offset,
                             iterations=150)
                assert r.position_error_m < 3e-3 and r.rotation_error_rad < 0.02, (x, y, z)
                assert np.all(ik.model.within_limits(r.q))


def test_an_object_pushed_off_the_table_lands_on_the_floor():
    # Once it fell without end: 14 s later its pose left the schema's range and `sim play` stopped.
    with SimWorld("kettlebell", image_sizes=()) as world:
        world.reset(seed=3)
        world.task.place(world.model, world.data, 0, (0.95, -0.1))   # past the table's far edge
        for _ in range(20):
            result = world.step(world.q_cmd, render=False)
        z = result.object_state["poses"][2]
        assert -0.01 < z < 0.1, z                                    # on the floor, at rest
        assert all(abs(v) < 1000 for v in result.object_state["poses"])


def test_an_episode_in_which_nothing_falls_plays_as_it_did_before_the_floor_was_solid(tmp_path):
    # The last follower state of box_pivot seed 5, episode 0, as recorded for models/tiny4's
    # training data (data/play/train) before the floor caught objects. With the floor's
    # collision geom in the world body this episode ended 1.96 rad away (scene.floor_catcher_xml).
    from hw_core.data.episode_reader import read_episode
    from hw_core.sim.episodes import episode_name, episode_seed, generate_episode

    recorded_last_q = (-0.43240088875546423, -0.15675709324432568, -0.485712429511118, 2.3730550722287003,
                       -0.7920320940800832, 0.6513585891797108, -1.16770602143685, -0.00016127746056805134)
    with SimWorld("box_pivot", image_sizes=(64,)) as world:
        path = tmp_path / f"{episode_name('box_pivot', 5, 0)}.mcap"
        generate_episode(world, episode_seed(5, 0), path, play_version=1)
    states = [m for _, m in read_episode(path).messages("/follower/state")]
    assert len(states) == 200
    assert np.max(np.abs(np.subtract(states[-1]["q"], recorded_last_q))) < 1e-9
