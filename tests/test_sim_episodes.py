"""Play-data episodes: written in the phase-1 MCAP format, read back with consistent lengths
and timestamps, reproducible from their seed; `sim play` and `data stats` from the command
line; the physics predictor behind the Predictor interface."""

import json

import numpy as np
import pytest

from hw_core.camera import decode_image
from hw_core.data import read_episode
from hw_core.sim.episodes import STEP_NS, episode_seed, generate_episode
from hw_core.sim.follower import SimWorld
from tools.cli import main

pytestmark = pytest.mark.timeout(240)

START_NS = 1_700_000_000_000_000_000
TOPICS = {
    "/camera/head/image": "foxglove.CompressedImage",
    "/camera/head_64/image": "foxglove.CompressedImage",
    "/follower/state": "hw.JointState",
    "/follower/cmd": "hw.JointCommand",
    "/sim/object_state": "hw.ObjectState",
    "/follower/transforms": "foxglove.FrameTransforms",  # the arm in Foxglove's 3D panel
}
ONCE = {"/robot_description": "std_msgs/String"}  # the URDF, at the start


@pytest.fixture(scope="module")
def wipe_world():
    with SimWorld("wipe") as world:
        yield world


def messages(ep, topic):
    return list(ep.messages(topic))


def test_an_episode_reads_back_with_consistent_lengths_and_timestamps(wipe_world, tmp_path):
    summary = generate_episode(wipe_world, 11, tmp_path / "e.mcap", duration_s=3.0, start_ns=START_NS)
    assert summary.steps == 30
    ep = read_episode(tmp_path / "e.mcap")
    assert ep.complete
    assert {t: info.schema_name for t, info in ep.topics().items()} == TOPICS | ONCE
    assert all(ep.topics()[t].count == 30 for t in TOPICS) and all(ep.topics()[t].count == 1 for t in ONCE)
    expected = [START_NS + k * STEP_NS for k in range(30)]
    for topic in TOPICS:
        times = [t for t, _ in ep.messages(topic)]
        assert times == expected, topic
    assert ep.start_ns == START_NS and ep.duration_s == pytest.approx(2.9)
    assert ep.metadata["task"] == "wipe" and ep.metadata["seed"] == "11" and ep.metadata["source"] == "sim"
    assert ep.metadata["software_version"] and ep.metadata["started_ns"] == str(START_NS)
    assert json.loads(ep.metadata["config"])["sim"]["physics_hz"] == 1000

    for topic, size in (("/camera/head/image", 128), ("/camera/head_64/image", 64)):
        images = list(ep.images(topic))
        assert [fmt for _, fmt, _ in images] == ["jpeg"] * 30
        assert decode_image(images[0][2]).shape == (size, size, 3)
    states = [b for _, b in ep.messages("/follower/state")]
    assert all(s["role"] == "follower" and s["enabled"] and s["motor_state"] == [1] * 8 for s in states)
    assert all(len(s["q"]) == len(s["dq"]) == len(s["tau"]) == len(s["tau_cmd"]) == 8 for s in states)
    assert [s["header"]["seq"] for s in states] == list(range(30))
    commands = [b["q"] for _, b in ep.messages("/follower/cmd")]
    # the command at step k is what the follower is at by step k+1, roughly (free motion here)
    q = np.array([s["q"] for s in states])
    assert np.max(np.abs(np.array(commands[:-1])[:, :7] - q[1:, :7])) < 0.35
    objects = [b for _, b in ep.messages("/sim/object_state")]
    assert objects[0]["task"] == "wipe" and objects[0]["names"][0] == "board"
    assert len(objects[0]["poses"]) == 7 * len(objects[0]["names"])
    assert "marks_left" in objects[0]["value_names"]


def test_an_episode_shows_the_follower_in_foxglove_3d(wipe_world, tmp_path):
    from hw_core.data.arm_scene import ArmScene
    from hw_core.robot.model import RobotModel
    from tests.test_foxglove_3d import assert_matches_fk

    generate_episode(wipe_world, 12, tmp_path / "e.mcap", duration_s=1.0, start_ns=START_NS)
    ep = read_episode(tmp_path / "e.mcap")
    scene = ArmScene()
    assert [body["data"] for _, body in ep.messages("/robot_description")] == [scene.urdf]
    states = [b for _, b in ep.messages("/follower/state")]
    transforms = [b for _, b in ep.messages("/follower/transforms")]
    assert len(states) == len(transforms) == 10
    model = RobotModel.load("body")
    for state, message in zip(states, transforms):
        assert_matches_fk(message["transforms"], "follower", state["q"], model, scene.tree.links)


def episode_content(path):
    ep = read_episode(path)
    return {topic: messages(ep, topic) for topic in TOPICS}, ep.metadata


def test_the_same_seed_gives_the_same_episode(wipe_world, tmp_path):
    generate_episode(wipe_world, 5, tmp_path / "a.mcap", duration_s=2.0, start_ns=START_NS)
    generate_episode(wipe_world, 6, tmp_path / "other.mcap", duration_s=2.0, start_ns=START_NS)
    with SimWorld("wipe") as fresh:  # a new world, the same seed
        generate_episode(fresh, 5, tmp_path / "b.mcap", duration_s=2.0, start_ns=START_NS)
    a, meta_a = episode_content(tmp_path / "a.mcap")
    b, meta_b = episode_content(tmp_path / "b.mcap")
    other, _ = episode_content(tmp_path / "other.mcap")
    assert a == b
    assert {k: v for k, v in meta_a.items() if k != "episode"} == {k: v for k, v in meta_b.items() if k != "episode"}
    assert a["/follower/state"] != other["/follower/state"]
    assert episode_seed(3, 0) == episode_seed(3, 0) != episode_seed(3, 1) != episode_seed(4, 1)


def test_sim_play_and_data_stats_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "play"
    argv = ["sim", "play", "--task", "kettlebell", "--episodes", "2", "--seed", "4", "--out", str(out),
            "--duration", "1.5"]
    assert main(argv) == 0
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["kettlebell_s4_e0000.mcap", "kettlebell_s4_e0001.mcap"]
    captured = capsys.readouterr()
    assert "2/2 episodes" in captured.err and "wrote 2 kettlebell episodes" in captured.out
    assert main(argv) == 2  # never overwrites an episode
    assert "exists" in capsys.readouterr().err

    plots = tmp_path / "plots"
    assert main(["data", "stats", str(out), "--plots", str(plots), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["episodes"] == 2 and stats["tasks"] == {"kettlebell": 2} and stats["steps"] == 30
    assert stats["duration_s"]["mean"] == pytest.approx(1.4)
    assert 0.0 <= stats["contact_fraction"] <= 1.0
    joint1 = stats["joints"]["joint1"]
    assert joint1["tau_min_nm"] <= joint1["tau_max_nm"]
    for name in ("torque_traces.png", "command_gap.png", "contact_sheet.png"):
        png = plots / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000

    assert main(["data", "stats", str(out)]) == 0  # the table, plots beside the data
    text = capsys.readouterr().out
    assert "episodes       2 (2 kettlebell)" in text and "joint7" in text
    assert (out / "stats" / "contact_sheet.png").exists()
    assert main(["data", "stats", str(tmp_path / "nothing")]) == 2


def test_sim_play_names_an_episode_whose_state_left_its_range(tmp_path, capsys, monkeypatch):
    import hw_core.sim.episodes as episodes
    from schemas.base import SchemaError

    real = episodes.generate_episode

    def second_fails(world, seed, path, **kwargs):
        if path.name.endswith("e0001.mcap"):
            raise SchemaError("poses[16]: -1011.2 outside [-1000.0, 1000.0]")
        return real(world, seed, path, **kwargs)

    monkeypatch.setattr(episodes, "generate_episode", second_fails)
    out = tmp_path / "play"
    assert main(["sim", "play", "--task", "kettlebell", "--episodes", "3", "--seed", "4", "--out", str(out),
                 "--duration", "0.5"]) == 1
    err = capsys.readouterr().err
    assert "episode kettlebell_s4_e0001 recorded a value outside its message's range (poses[16]" in err
    assert "the 1 episode(s) before it are in" in err and "--first-index 2" in err
    assert [f.name for f in out.glob("*.mcap")] == ["kettlebell_s4_e0000.mcap"]


def test_physics_predictor_steps_the_scene():
    from hw_core.predictors.base import Predictor, PredictorError
    from hw_core.predictors.physics import PhysicsPredictor

    with pytest.raises(PredictorError):
        PhysicsPredictor("juggling")
    predictor = PhysicsPredictor("box_pivot", seed=2, image_size=64)
    try:
        assert isinstance(predictor, Predictor) and predictor.name == "physics"
        assert predictor.model_id == "physics:box_pivot:seed2"
        first = predictor.step(predictor.start_q)
        assert first.frame_format == "jpeg" and (first.width, first.height) == (64, 64)
        assert decode_image(first.frame).shape == (64, 64, 3)
        assert first.tau.shape == (8,) and np.all(np.isfinite(first.tau))
        # it holds still: the torque is the gravity torque the follower feels
        assert first.tau[:7] == pytest.approx(predictor.world.robot.gravity(predictor.last.q)[:7], abs=0.3)
        bent = predictor.start_q.copy()
        bent[3] -= 0.3
        for _ in range(5):
            out = predictor.step(bent)
        assert abs(predictor.last.q[3] - bent[3]) < 0.02
        assert predictor.step(np.full(8, np.nan)).tau.shape == (8,)  # a bad action holds, no crash
        predictor.reset()
        assert predictor.last.q == pytest.approx(predictor.start_q)
        assert not predictor.success() and out.tau.shape == (8,)
    finally:
        predictor.close()


def test_sim_play_microwave_writes_episodes_the_reader_and_data_stats_read(tmp_path, capsys):
    out = tmp_path / "play"
    assert main(["sim", "play", "--task", "microwave", "--episodes", "1", "--seed", "3", "--out", str(out),
                 "--duration", "3"]) == 0
    assert "wrote 1 microwave episodes" in capsys.readouterr().out
    ep = read_episode(out / "microwave_s3_e0000.mcap")
    assert ep.complete and ep.metadata["task"] == "microwave"
    assert {t: info.schema_name for t, info in ep.topics().items()} == TOPICS | ONCE
    assert all(ep.topics()[t].count == 30 for t in TOPICS)
    objects = [b for _, b in ep.messages("/sim/object_state")]
    assert objects[0]["task"] == "microwave" and objects[0]["names"] == ["microwave", "door"]
    assert len(objects[0]["poses"]) == 14
    assert {"door_angle_deg", "handle_held"} <= set(objects[0]["value_names"])
    gripper = [b["q"][7] for _, b in ep.messages("/follower/cmd")]
    assert max(gripper) - min(gripper) > 0.3  # seed 3 opens on its way to the handle

    assert main(["data", "stats", str(out), "--plots", str(tmp_path / "plots"), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["tasks"] == {"microwave": 1} and stats["steps"] == 30


def test_physics_predictor_and_shipped_config_for_the_microwave():
    from hw_core.config import load_task
    from hw_core.predictors.physics import PhysicsPredictor

    cfg = load_task("microwave_physics")
    assert cfg.inference.predictor == "physics" and cfg.inference.physics.task == "microwave"
    predictor = PhysicsPredictor("microwave", seed=cfg.inference.physics.seed, image_size=64)
    try:
        assert predictor.model_id == "physics:microwave:seed0"
        assert np.allclose(predictor.start_q, cfg.leader.hand.home, atol=2e-4)  # the leader starts where the arm does
        first = predictor.step(predictor.start_q)
        assert decode_image(first.frame).shape == (64, 64, 3)
        assert first.tau.shape == (8,) and np.all(np.isfinite(first.tau))
        assert not predictor.success()
    finally:
        predictor.close()
