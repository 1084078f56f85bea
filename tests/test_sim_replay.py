"""Replays of simulated episodes (hw_core/sim/replay.py, `hapticworld sim replay`): with the
objects a replay reproduces the episode's measured torques; without them (free motion) the
torque differs where the episode touched something and agrees before it did; the replay lies
on the original's grid (load_episode) and says in its metadata what it is."""

import numpy as np
import pytest

from hw_core.data import read_episode
from hw_core.model.config import DataConfig
from hw_core.model.dataset import load_episode
from hw_core.sim.episodes import generate_episode
from hw_core.sim.follower import SimWorld
from hw_core.sim.replay import FREE_MOTION, REARRANGED, WITH_OBJECTS, ReplayError, read_recorded, replay_episode
from hw_core.sim.scene import TABLE_X, TABLE_Y
from tools.cli import main

pytestmark = pytest.mark.timeout(240)

START_NS = 1_700_000_000_000_000_000
# Seed 1 of the kettlebell task pushes a kettlebell from step 15 on (play.py, its first motion).
SEED, STEPS, FIRST_CONTACT = 1, 24, 15
# With the objects the replay is the same deterministic computation as the episode (the same
# scene, seed and commands; commands are logged as JSON, exactly as float64), so its torques
# come out bit-identical here; the tolerance only allows for another build's rounding.
FAITHFUL_NM = 1e-9
# Before the first contact the two scenes differ only in bodies the arm does not touch: the
# arm's dynamics are the same to the solver's convergence.
FREE_AGREES_NM = 1e-6


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "kettlebell_s1.mcap"
    with SimWorld("kettlebell") as world:
        generate_episode(world, SEED, path, duration_s=STEPS / 10, start_ns=START_NS)
    return path


@pytest.fixture(scope="module")
def free_replay(episode, tmp_path_factory):
    out = tmp_path_factory.mktemp("free") / episode.name
    summary = replay_episode(episode, out, FREE_MOTION)
    return summary


def test_a_replay_with_the_objects_reproduces_the_recorded_torques(episode, tmp_path):
    summary = replay_episode(episode, tmp_path / episode.name, WITH_OBJECTS)
    original, replay = read_recorded(episode), read_recorded(summary.path)
    assert original.contact[FIRST_CONTACT:].any()  # the episode is one with contact
    assert np.array_equal(replay.commands, original.commands)
    assert np.abs(replay.torques - original.torques).max() <= FAITHFUL_NM
    assert np.array_equal(replay.contact, original.contact)
    assert summary.torque_difference_max_nm <= FAITHFUL_NM


def test_a_free_motion_replay_differs_in_contact_and_agrees_before_it(episode, free_replay):
    original, free = read_recorded(episode), read_recorded(free_replay.path)
    assert np.array_equal(free.commands, original.commands)
    assert not free.contact.any()
    first = int(np.argmax(original.contact))
    assert first >= 10
    before = np.abs(free.torques[:first] - original.torques[:first]).max()
    assert before <= FREE_AGREES_NM
    in_contact = np.abs(free.torques[original.contact] - original.torques[original.contact])[:, :7]
    assert in_contact.max(axis=1).max() > 1.0  # N·m: the push costs torque that free motion does not
    assert np.linalg.norm(in_contact, axis=1).mean() > 0.5


def test_the_free_replay_lies_on_the_original_grid_and_names_what_it_is(episode, free_replay):
    cfg = DataConfig()
    a, b = load_episode(episode, cfg, 64), load_episode(free_replay.path, cfg, 64)
    assert np.array_equal(a["times_ns"], b["times_ns"]) and len(a["times_ns"]) == STEPS
    assert np.array_equal(a["actions"], b["actions"])
    meta = read_episode(free_replay.path).metadata
    assert meta["replay"] == "free_motion" and meta["replay_of"] == read_episode(episode).metadata["episode"]
    assert meta["task"] == "kettlebell" and meta["seed"] == str(SEED) and meta["started_ns"] == str(START_NS)
    assert set(read_episode(free_replay.path).topics()) == set(read_episode(episode).topics())


def test_sim_replay_from_the_command_line(episode, tmp_path, capsys):
    assert main(["sim", "replay", str(episode), "--without-objects", "--out", str(tmp_path)]) == 0
    assert (tmp_path / episode.name).is_file()
    assert "free motion" in capsys.readouterr().out
    # never overwrites, and names what to change
    assert main(["sim", "replay", str(episode), "--out", str(tmp_path)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["sim", "replay", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x")]) == 2
    assert "no such episode file" in capsys.readouterr().err


def test_only_simulated_episodes_replay(tmp_path):
    from hw_core.data.episode_writer import EpisodeWriter

    path = tmp_path / "real.mcap"
    with EpisodeWriter(path, {"task": "kettlebell", "source": "teleop"}):
        pass
    with pytest.raises(ReplayError, match="not a simulated episode"):
        read_recorded(path)


@pytest.mark.parametrize("task", ["wipe", "box_pivot", "kettlebell", "microwave"])
def test_without_objects_the_arm_starts_where_the_same_seed_starts_it_among_them(task):
    with SimWorld(task, render=False) as full, SimWorld(task, render=False, without_objects=True) as free:
        a, b = full.reset(5), free.reset(5)
        # the same draws, the same start; the settle differs only in the solver's last bits (the
        # microwave's door rests on its stop, a constraint solved together with the arm's)
        assert np.array_equal(free.q_cmd, full.q_cmd)
        assert np.abs(a.q - b.q).max() <= 1e-12 and np.abs(a.tau - b.tau).max() <= 1e-12
        assert b.object_state["names"] == [] and not b.object_state["contact"] and not free.success()
        assert free.model.nbody < full.model.nbody   # the objects are not in its scene
        held = {free.model.body(i).name for i in range(free.model.nbody)}
        if task == "wipe":
            assert "eraser" in held   # the held tool stays


# The first object's position in seed 5's version-1 rearranged scene (m), as tiny4r's data has it.
VERSION_1_SEED_5 = {"wipe": (0.607711, -0.226271, 0.326), "box_pivot": (0.616567, -0.523136, 0.349998),
                    "kettlebell": (0.309836, -0.39224, 0.319998), "microwave": (0.463661, -0.114239, 0.32)}


@pytest.mark.parametrize("task", ["wipe", "box_pivot", "kettlebell", "microwave"])
def test_rearranged_the_arm_starts_as_the_seed_starts_it_and_the_objects_lie_elsewhere(task):
    """Version 1 (models/tiny4r's data): everything the play aims at moved out of its way."""
    with SimWorld(task, render=False) as full, SimWorld(task, render=False, rearranged=True, rearrange_version=1) as moved:
        for seed in (5, 6):
            a, b = full.reset(seed), moved.reset(seed)
            assert np.array_equal(moved.q_cmd, full.q_cmd) and np.abs(a.q - b.q).max() <= 1e-9
            assert a.object_state["names"] == b.object_state["names"]
            here = np.array(a.object_state["poses"]).reshape(-1, 7)[:, :3]
            there = np.array(b.object_state["poses"]).reshape(-1, 7)[:, :3]
            moved_m = np.linalg.norm(here - there, axis=1)
            # what the play aims at is elsewhere: the board and its marks, the box (its fixture
            # stays), every kettlebell (each on another's spot), the cabinet and its door
            aimed_at = moved_m[:1] if task == "box_pivot" else moved_m
            assert aimed_at.min() >= 0.035
            assert np.all(np.abs(there[:, 2] - here[:, 2]) <= 0.01)   # at the same height, at rest
            if task in ("box_pivot", "kettlebell"):                  # loose objects stay on the table
                assert np.all((TABLE_X[0] + 0.05 <= there[:, 0]) & (there[:, 0] <= TABLE_X[1] - 0.05))
                assert np.all((TABLE_Y[0] + 0.05 <= there[:, 1]) & (there[:, 1] <= TABLE_Y[1] - 0.05))
            assert not b.object_state["contact"]
        if task == "kettlebell":   # the same spots, each taken by another mass
            spots = lambda s: sorted(map(tuple, np.round(np.array(s.object_state["poses"]).reshape(-1, 7)[:, :2], 6)))  # noqa: E731
            assert spots(a) == spots(b)
        assert moved.reset(5).object_state["poses"] == moved.reset(5).object_state["poses"]  # from the seed
        # version 1 stays what models/tiny4r was trained on (checked then against its replays, bit for bit)
        first_object = np.array(moved.reset(5).object_state["poses"][:3])
        assert np.allclose(first_object, VERSION_1_SEED_5[task], atol=1e-6)


def test_rearranged_version_2_puts_boxes_beside_the_path_and_holds_doors_open_where_the_closed_door_stood():
    from hw_core.sim.tasks.box_pivot import BESIDE_M
    from hw_core.sim.tasks.microwave import AJAR_DEG, handle_position

    seeds = range(8)
    with SimWorld("box_pivot", render=False) as full, SimWorld("box_pivot", render=False, rearranged=True) as moved:
        beside = 0
        for seed in seeds:
            full.reset(seed)
            u, yaw, here = full.task.push_direction, full.task.yaw, full.data.xpos[full.task._box].copy()
            fixture = full.data.mocap_pos.copy()
            moved.reset(seed)
            there = moved.data.xpos[moved.task._box]
            assert np.array_equal(moved.data.mocap_pos, fixture)                     # the fixture stays
            shift = there - here
            if abs(shift @ u) < 1e-6:                                                # slid sideways
                beside += 1
                assert BESIDE_M[0] - 1e-6 <= abs(shift[:2] @ [-u[1], u[0]]) <= BESIDE_M[1] + 1e-6
                assert abs(moved.task.tilt_deg(moved.data)) < 1.0 and moved.task.yaw == yaw
            else:                                                                     # the far corner
                assert there[0] > 0.55
            assert TABLE_Y[0] + 0.05 <= there[1] <= TABLE_Y[1] - 0.05
        assert 0 < beside < len(seeds)
    with SimWorld("microwave", render=False) as full, SimWorld("microwave", render=False, rearranged=True) as moved:
        ajar = 0
        for seed in seeds:
            full.reset(seed)
            hinge, yaw = full.task.hinge.copy(), full.task.yaw
            moved.reset(seed)
            task = moved.task
            if task.latch_rad is None:                                               # moved back
                assert np.linalg.norm(task.hinge - hinge) >= 0.035
                continue
            ajar += 1
            angle = task.door_angle_rad(moved.data)
            assert AJAR_DEG[0] <= np.degrees(angle) <= AJAR_DEG[1] and np.array_equal(task.hinge, hinge)
            assert task.yaw == pytest.approx(yaw + angle)
            assert np.allclose(handle_position(task.hinge, task.yaw, angle), handle_position(hinge, yaw, 0.0), atol=1e-9)
            for _ in range(5):                                   # held there while nothing holds the handle
                moved.step(moved.q_cmd, render=False)
            assert task.door_angle_rad(moved.data) == pytest.approx(angle) and not moved.success()
        assert 0 < ajar < len(seeds)
    for task in ("wipe", "kettlebell"):                          # the same scenes in both versions
        with SimWorld(task, render=False, rearranged=True, rearrange_version=1) as one, \
                SimWorld(task, render=False, rearranged=True) as two:
            assert one.reset(3).object_state["poses"] == two.reset(3).object_state["poses"]


def test_a_door_held_open_lets_go_once_the_gripper_holds_the_handle_and_the_pull_winds_the_spring(tmp_path):
    # Seed 1's version-2 scene holds the door open; its play grasps the handle at ~2.4 s and pulls.
    path = tmp_path / "microwave_s1.mcap"
    with SimWorld("microwave") as world:
        generate_episode(world, 1, path, duration_s=5.0, start_ns=START_NS)
    replay = replay_episode(path, tmp_path / "r" / path.name, REARRANGED)
    meta = read_episode(replay.path).metadata
    assert '"rearrange_version": 2' in meta["config"]

    def door(p):
        values = [dict(zip(b["value_names"], b["values"])) for _, b in read_episode(p).messages("/sim/object_state")]
        return np.array([v["door_angle_deg"] for v in values]), np.array([v["handle_held"] > 0 for v in values])

    (closed, held_closed), (opened, held) = door(path), door(replay.path)
    assert held.any() and held_closed.any()
    first = int(np.argmax(held))   # (the latch may let go a tick before a step's end finds the grip)
    assert first >= 10 and np.ptp(opened[:first - 1]) < 1e-6 and opened[0] > 5.0        # held open until the grasp …
    assert opened.max() > closed.max() + 5.0                             # … then pulled further open than closed
    # the same pull from further open: the spring, wound further, costs more torque
    assert replay.torque_difference_max_nm > 0.5


def test_a_rearranged_replay_meets_another_scene_and_says_so(episode, tmp_path):
    summary = replay_episode(episode, tmp_path / episode.name, REARRANGED)
    original = read_recorded(episode)
    meta = read_episode(summary.path).metadata
    assert meta["replay"] == "rearranged" and meta["replay_of"] == read_episode(episode).metadata["episode"]
    replay = read_episode(summary.path)
    moved = np.array([body["tau"] for _, body in replay.messages("/follower/state")])
    first = int(np.argmax(original.contact))
    # before the push the arm moves as in the original; the push made for one kettlebell
    # meets another (or none), and the torque it costs changes
    assert np.abs(moved[:first] - original.torques[:first]).max() <= FREE_AGREES_NM
    assert np.abs(moved[first:, :7] - original.torques[first:, :7]).max() > 0.5
    # a replay keeps the original's seed and commands: replayed with the objects it is the
    # original again, and says it replays the original
    again = replay_episode(summary.path, tmp_path / "again" / episode.name, WITH_OBJECTS)
    assert again.torque_difference_max_nm > 0.5                              # against the rearranged one
    assert np.abs(read_recorded(again.path).torques - original.torques).max() <= FAITHFUL_NM
    assert read_episode(again.path).metadata["replay_of"] == read_episode(episode).metadata["episode"]
    assert read_episode(again.path).metadata["replay_source"] == episode.name
    with pytest.raises(ReplayError, match="replay mode"):
        replay_episode(episode, tmp_path / "x.mcap", "sideways")
    assert main(["sim", "replay", str(episode), "--without-objects", "--rearranged", "--out", str(tmp_path / "x")]) == 2
    assert main(["sim", "replay", str(episode), "--rearrange-version", "1", "--out", str(tmp_path / "x")]) == 2


def test_a_probe_episode_is_not_replayed_and_a_folder_is_checked_before_any_is_written(episode, tmp_path, capsys):
    from hw_core.data.episode_writer import EpisodeWriter

    probe = tmp_path / "in" / "probe.mcap"
    probe.parent.mkdir()
    with EpisodeWriter(probe, {"task": "kettlebell", "source": "sim", "seed": "0", "probe": "kettlebell/masses",
                               "probe_variant": "mass_2.3kg"}):
        pass
    with pytest.raises(ReplayError, match="a probe episode"):
        read_recorded(probe)
    out = tmp_path / "out"
    assert main(["sim", "replay", str(episode), str(probe), "--out", str(out)]) == 2
    assert not (out / episode.name).exists()      # nothing written: the probe was found first
    # the same file name from two folders would collide in --out: refused before any is written
    import shutil

    twin = tmp_path / "twin" / episode.name
    twin.parent.mkdir()
    shutil.copy(episode, twin)
    assert main(["sim", "replay", str(episode), str(twin), "--out", str(out)]) == 2
    assert not (out / episode.name).exists()
    # a simulated episode without the commands to replay is found before any is written too
    empty = tmp_path / "empty" / "kettlebell_s1_e0001.mcap"
    empty.parent.mkdir()
    with EpisodeWriter(empty, {"task": "kettlebell", "source": "sim", "seed": "1"}):
        pass
    assert main(["sim", "replay", str(episode), str(empty), "--out", str(out)]) == 2
    assert not (out / episode.name).exists()
    assert "no /follower/cmd messages" in capsys.readouterr().err
