"""The simulated world in the live pipeline (issue 4, "Done when").

Fast checks of the pieces first: the pose script, its config, the real-time simulated world and
the follower as a haptic source. Then the shipped tasks as real processes, measured from the
MCAP episode:
- wipe_physics: the emulated hand presses the simulated eraser 3 cm into the whiteboard through
  the physics predictor; the contact is felt on the leader (rendered torque against the press)
  and the leader goes less deep with feedback on than off;
- wipe_sim_teleop: the sim follower copies the emulated leader in real time; follower/state
  carries the contact torque, the camera frames are recorded, and haptics renders the contact.
"""

import subprocess
import sys

import numpy as np
import pytest

from hw_core import topics
from hw_core.camera import decode_image
from hw_core.config import ConfigError, load_task
from hw_core.data.episode_reader import read_episode
from hw_core.robot.model import RobotModel
from hw_core.robot.plant import PoseScript
from hw_core.sim.ik import TcpIK
from hw_core.sim.scene import TABLE_TOP_Z
from hw_core.sim.tasks.wipe import BOARD_HALF_M, pad_contact_point_in_tcp
from schemas import EpisodeEvent, OperatorCommand
from tests.helpers import free_port, wait_for
from tests.rig import REPO, StatusWatch, stop

pytestmark = pytest.mark.timeout(240)

BOARD_SURFACE_Z = TABLE_TOP_Z + 2 * BOARD_HALF_M[2]  # the board lies on the table; only x, y vary
WIPE = load_task("wipe_physics")
HOME, TARGET = np.array(WIPE.leader.hand.home), np.array(WIPE.leader.hand.target)


# ----------------------------------------------------------------------------- the pieces
def test_pose_script_ramps_home_to_target_and_back():
    script = PoseScript(HOME, TARGET, start_s=1.0, ramp_s=2.0, hold_s=3.0)
    assert np.allclose(script(0.5)[0], HOME)
    q_mid, dq_mid = script(2.0)
    assert np.allclose(q_mid, (HOME + TARGET) / 2)
    assert np.all(np.sign(dq_mid) == np.sign(TARGET - HOME))        # moving toward the target
    assert np.allclose(script(4.0)[0], TARGET) and np.allclose(script(4.0)[1], 0.0)
    assert np.allclose(script(script.duration_s + 0.1)[0], HOME)


def test_pose_hand_config_is_validated_and_sets_the_start_pose():
    with pytest.raises(ConfigError, match=r"\[leader.hand\] target"):
        load_task("wipe_physics", {"leader.hand.target": []})
    with pytest.raises(ConfigError, match=r"\[leader.hand\] home: expected 8 numbers"):
        load_task("wipe_physics", {"leader.hand.home": [0.0] * 7})
    from hw_core.arm.device import emulated_plant

    plant = emulated_plant("leader", WIPE.leader, WIPE.robot.mount)
    assert np.allclose(plant.state()[0], HOME)
    hand = WIPE.leader.hand
    assert np.allclose(plant.external.target(hand.press_start_s + hand.press_ramp_s)[0], TARGET)
    # The hand's grip: plant.json's unless the config gives one.
    from hw_core.arm.device import operator_hand
    from hw_core.robot.plant import load_plant_data

    assert np.allclose(operator_hand(WIPE.leader).stiffness, load_plant_data()["operator_hand"]["stiffness"])
    firm = load_task("wipe_physics", {"leader.hand.stiffness": [30, 30, 15, 15, 3, 3, 3, 10]}).leader
    assert operator_hand(firm).stiffness[7] == 10.0


def test_sim_section_and_haptics_source_are_validated():
    cfg = load_task("wipe_sim_teleop")
    assert cfg.haptics.source == "follower" and cfg.sim.task == "wipe"
    assert "sim_follower" in cfg.rig.processes and "inference" not in cfg.rig.processes
    with pytest.raises(ConfigError, match=r"\[haptics\] source"):
        load_task("wipe_sim_teleop", {"haptics.source": "model"})
    with pytest.raises(ConfigError, match=r"\[sim\] task"):
        load_task("wipe_sim_teleop", {"sim.task": "juggle"})
    assert load_task("kettlebell_physics").inference.physics.task == "kettlebell"


def test_shipped_home_is_where_the_scene_starts():
    from hw_core.sim.live import LiveSimWorld

    sim = LiveSimWorld("wipe", seed=0, image_size=32)
    try:
        assert np.allclose(sim.start_q, HOME, atol=2e-4)
        assert np.allclose(load_task("wipe_sim_teleop").leader.hand.home, HOME)
        # it keeps level with the wall clock, and a stall is skipped, not replayed in a burst
        sim.advance(100.0)
        t0 = sim.world.time_s
        for k in range(1, 11):
            sim.advance(100.0 + 0.01 * k)
        assert sim.world.time_s - t0 == pytest.approx(0.1, abs=sim.world.tick_s)
        sim.advance(103.0)
        assert sim.stalls == 1 and sim.world.time_s - t0 == pytest.approx(0.1 + sim.max_catch_up_s, abs=0.01)
    finally:
        sim.close()


def test_follower_source_renders_the_contact_against_the_press():
    from hw_core.haptics.filters import LowPassFilter
    from hw_core.haptics.render import HapticRenderer

    model = RobotModel.load("body")
    renderer = HapticRenderer(model.gravity, LowPassFilter(50.0), gain=np.ones(8),
                              clamp_nm=np.full(8, 10.0), rate_limit_nm_per_s=1e6, fade_s=0.0)
    pressing = -np.sign(TARGET - HOME)                   # the world resists the motion home → target
    renderer.on_follower_state(model.gravity(TARGET) - pressing, TARGET)
    for _ in range(200):
        tau = renderer.step(0.005, feedback_allowed=True)
    assert tau @ (TARGET - HOME) < 0 and np.allclose(tau[:7], pressing[:7], atol=1e-3)


# ----------------------------------------------------------------------------- real runs
def run_shipped(tmp_path, task: str, name: str, duration_s: float, *settings: str, operator=None):
    """`hapticworld run <task>` on a free port of the test's own, `operator(rig)` (if given)
    acting on the rig while it runs; the episode read back."""
    port = free_port()
    rig = {"rig": f"{name}{port}", "hub": f"tcp/127.0.0.1:{port}"}
    out = tmp_path / name
    argv = [sys.executable, "-m", "tools.cli", "run", task, "--out", str(out), "--duration", str(duration_s),
            "--set", f"transport.hub={rig['hub']}", "--set", f"transport.rig={rig['rig']}"]
    for setting in settings:
        argv += ["--set", setting]
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        if operator is not None:
            operator(rig)
        output = proc.communicate(timeout=duration_s + 60)[0]
    finally:
        if proc.poll() is None:
            stop(proc)
    assert proc.returncode == 0, output[-3000:]
    (path,) = sorted(out.glob("*.mcap"))
    return read_episode(path), output[-2000:]


class Operator:
    """What an operator does once the rig runs: reset the world (`hapticworld episode reset`),
    then, if asked, switch feedback on (`hapticworld feedback on`), before the press begins.

    Why: until the leader's first state, the inference process steps the physics predictor
    toward q = 0 (its start action), so the simulated arm swings down and back and can leave
    the eraser caught under the board; the reset puts the scene back at its start pose, where
    the leader already is. Feedback stays off until then, so that transient is not felt."""

    def __init__(self, feedback_on: bool):
        self.feedback_on = feedback_on

    def __call__(self, rig):
        watch = StatusWatch(rig)
        try:
            events = watch.transport.publisher(topics.EPISODE_EVENT)
            commands = watch.transport.publisher(topics.OPERATOR_COMMAND)
            leader = watch.transport.subscriber(topics.LEADER_STATE)
            predictions = watch.transport.subscriber(topics.WORLD_PREDICTION, keep_all=True)
            assert watch.wait_mode({"RUN"}, 60), "the rig never reached RUN"
            first = wait_for(leader.latest, 30)
            assert first is not None, "no leader state"
            # Inference has the leader's pose once a prediction is made for a command near it.
            near = lambda p: np.abs(np.array(p.action) - np.array(first.q)).max() < 0.05  # noqa: E731
            assert wait_for(lambda: any(near(p) for p in predictions.drain()), 30), "inference never took the leader's pose"
            events.put(EpisodeEvent(kind="reset", episode="", note="world back to its start"))
            if self.feedback_on:
                # Two seconds of world steps after the reset (its transient is not to be felt),
                # then feedback on, repeated until the supervisor shows it on.
                after_reset = []
                assert wait_for(lambda: after_reset.extend(predictions.drain()) or len(after_reset) >= 20, 30)

                def feedback_is_on():
                    commands.put(OperatorCommand(action="feedback_on"))
                    return watch.mode() is not None and watch.last.feedback_enabled

                assert wait_for(feedback_is_on, 10), "the supervisor never switched feedback on"
        finally:
            watch.close()


def stamped(ep, topic):
    """(t [s] from the first leader state, body) of every message on a topic."""
    t0 = next(ep.messages("/leader/state"))[1]["header"]["stamp_ns"]
    return [((b["header"]["stamp_ns"] - t0) / 1e9, b) for _, b in ep.messages(topic)]


def in_window(rows, start_s, end_s):
    return [b for t, b in rows if start_s <= t <= end_s]


PRESS = ("leader.hand.press_start_s=6.0", "leader.hand.press_ramp_s=1.5", "leader.hand.press_hold_s=3.5")
# the leader's plant clock starts with its first state: free before 6 s, at the target 7.5–11 s
FREE, HOLD = (2.5, 5.5), (8.0, 11.0)
PAD = pad_contact_point_in_tcp()
MODEL = RobotModel.load("body")
IK = TcpIK(MODEL)


def pad_depth(q) -> float:
    """How far [m] the eraser's pad would be below the board surface at q (< 0: above it)."""
    return float(BOARD_SURFACE_Z - IK.point(np.asarray(q), PAD)[2])


def contact_effort(tau, q) -> float:
    """|τ − g(q)| over joint1..4 [N·m]: the follower's effort beyond holding itself up."""
    return float(np.linalg.norm((np.asarray(tau) - MODEL.gravity(np.asarray(q)))[:4]))


def leader_depth(ep) -> float:
    held = in_window(stamped(ep, "/leader/state"), *HOLD)
    assert len(held) > 50, f"{len(held)} leader states while the hand holds the press"
    return float(np.mean([pad_depth(b["q"]) for b in held]))


def test_wipe_physics_contact_is_felt_and_feedback_reduces_penetration(tmp_path):
    """Done when: the emulated leader against the physics predictor, the contact felt."""
    off, log_off = run_shipped(tmp_path, "wipe_physics", "wpoff", 32, "feedback.enabled=false", *PRESS,
                               operator=Operator(feedback_on=False))
    on, log_on = run_shipped(tmp_path, "wipe_physics", "wpon", 32, "feedback.enabled=false", *PRESS,
                             operator=Operator(feedback_on=True))

    # Feedback off, the hand presses the leader ~3 cm into the board, and the predicted torque
    # (the simulated follower's measured torque) rises well above free motion.
    def effort(ep, window):
        return np.mean([contact_effort(p["tau_hat"], p["action"])
                        for p in in_window(stamped(ep, "/world/prediction"), *window)])

    depth_off, depth_on = leader_depth(off), leader_depth(on)
    assert depth_off > 0.015, (depth_off, log_off)
    assert effort(off, HOLD) > 3.0 and effort(off, HOLD) > 3 * effort(off, FREE), log_off

    # Feedback on: the rendered torque during the press pushes back against it, clearly above
    # what free motion just before the press renders ...
    commands = stamped(on, "/leader/torque_cmd")
    assert all(b["feedback_on"] for b in in_window(commands, *HOLD)), log_on
    fb_free = np.array([b["tau"] for b in in_window(commands, 5.0, 5.9)])
    fb_hold = np.array([b["tau"] for b in in_window(commands, *HOLD)])
    press_dir = (TARGET - HOME) / np.linalg.norm(TARGET - HOME)
    against = -(fb_hold @ press_dir)                     # N·m along the way back out
    assert np.mean(against) > 0.1, (np.mean(against), log_on)
    assert np.abs(fb_hold[:, :4]).max() > 0.4, log_on
    assert np.abs(fb_hold[:, :4]).mean() > 2 * np.abs(fb_free[:, :4]).mean(), log_on
    # ... and the leader goes less deep into the board.
    assert depth_on < 0.6 * depth_off, (depth_on, depth_off, log_on)


def test_wipe_sim_teleop_records_contact_torques_and_frames(tmp_path):
    """Done when: the emulated leader against the simulated follower (phase 1), the contact felt."""
    ep, log = run_shipped(tmp_path, "wipe_sim_teleop", "simtele", 28,
                          "camera.width=64", "camera.height=64", *PRESS)
    recorded = ep.topics()
    follower = stamped(ep, "/follower/state")
    t = np.array([row[0] for row in follower])
    assert len(follower) > 0.7 * 100 * (t[-1] - t[0]), (len(follower), t[-1] - t[0], log)  # ~100 Hz
    frames = [(fmt, data) for _, fmt, data in ep.images("/camera/head/image")]   # at [camera] fps
    assert len(frames) > 0.6 * 10 * (t[-1] - t[0]), (len(frames), log)
    assert frames[-1][0] == "jpeg" and decode_image(frames[-1][1]).shape == (64, 64, 3)

    def effort(window):
        return np.mean([contact_effort(b["tau"], b["q"]) for b in in_window(follower, *window)])

    # The follower touches the board and its measured torque shows the contact ...
    pressed = in_window(follower, *HOLD)
    assert max(pad_depth(b["q"]) for b in pressed) > -0.008, log
    assert effort(HOLD) > 0.8 and effort(HOLD) > 2 * effort(FREE), (effort(HOLD), effort(FREE), log)
    # ... which haptics renders on the leader, holding it near the surface (its hand aims 3 cm in).
    fb_hold = np.array([b["tau"] for b in in_window(stamped(ep, "/leader/torque_cmd"), *HOLD)])
    assert np.abs(fb_hold[:, :4]).mean() > 0.15, log
    assert leader_depth(ep) < 0.015, log
    assert "/world/prediction" not in recorded          # phase 1: no model in the loop
