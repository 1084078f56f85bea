"""The learned world model inside the inference process, in the 10 Hz loop of a real rig.

The model is the `tiny` preset at full size (its real step cost), with random weights: this
test is about the loop — one forward pass per tick, frames and torques out, the torque
rendered on the emulated leader — not about what a trained model predicts (that is `eval`'s).
"""

import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from hw_core.data.episode_reader import read_episode
from hw_core.bench.model import build_benchmark_model
from hw_core.model.config import tiny
from hw_core.model.world_model import save_world_model
from hw_core.robot.model import RobotModel
from tests.helpers import free_port
from tests.rig import REPO, make_rig, start_rig

pytestmark = pytest.mark.timeout(240)

RIG = """
[rig]
processes = ["leader", "haptics", "inference", "logger"]
[safety]
startup_grace_s = 60.0
[leader]
device = "emulated"
[leader.hand]
script = "sine"
[inference]
predictor = "learned"
[inference.learned]
model = "{model}"
"""


@pytest.fixture(scope="module", autouse=True)
def compiled_torque_readout():
    """Compile the torque readout once here, so the rig's inference process finds it in
    numba's on-disk cache: in a fresh clone the first compile takes a few seconds, which
    would shift when the model's first prediction arrives against the demo's timed hand."""
    from hw_core.model.torque_head import TorqueHead, TorqueReadout

    TorqueReadout(TorqueHead(32, 128, 32), torch.ones(8), torch.zeros(8), reads_action=True)


@pytest.fixture(scope="module")
def tiny_model_file(tmp_path_factory):
    model = build_benchmark_model(tiny(), seed=3)
    # Torques of the size the arm sees, so that the rendered feedback is well above zero.
    model.norm.set({"action_mean": np.zeros(8), "action_std": np.full(8, 0.5),
                    "tau_mean": np.zeros(8), "tau_std": np.full(8, 1.0)})
    with torch.no_grad():
        model.dynamics.torque_head.mlp[-1].bias.copy_(torch.linspace(-1.0, 1.0, 8))
    return save_world_model(model, tmp_path_factory.mktemp("tiny") / "model.pt")


def run_rig(tmp_path, model_file, name: str, duration: int):
    """The rig of RIG inside `model_file` for `duration` s → (its one episode, its output)."""
    rig = make_rig(tmp_path, RIG.format(model=model_file), name)
    proc = start_rig(rig, duration=duration)
    output = proc.communicate(timeout=180)[0]
    assert proc.returncode == 0, output
    (path,) = sorted(rig["out"].glob("*.mcap"))
    return read_episode(path), output


def test_learned_predictor_runs_the_rig_at_10_hz_with_torque_felt(tmp_path, tiny_model_file):
    ep, output = run_rig(tmp_path, tiny_model_file, "learned", duration=25)

    statuses = [body for _, body in ep.messages("/supervisor/status")]
    run = [s for s in statuses if s["mode"] == "RUN"]
    assert run, output
    first_run_step = run[0]["step"]
    predictions = [body for _, body in ep.messages("/world/prediction")
                   if body["step"] >= first_run_step]
    assert predictions and all(p["predictor"] == "learned" for p in predictions)
    assert predictions[0]["model_id"].startswith("learned:")

    # One prediction per tick: the steps after RUN began are (nearly) all answered, and the
    # supervisor stayed in RUN for the rest of the run.
    steps = sorted({p["step"] for p in predictions})
    span = steps[-1] - steps[0] + 1
    assert span >= 100, (span, output)                     # ≥ 10 s of running at 10 Hz
    assert len(steps) >= 0.95 * span, (len(steps), span)
    after = [s["mode"] for s in statuses if s["step"] >= first_run_step]
    assert after.count("RUN") >= 0.95 * len(after), after

    # Frames are the model's 64×64 JPEGs and change as the arm moves; torques are finite.
    images = [data for _, _, data in ep.images("/world/prediction/frame")][-len(predictions):]
    frames = [cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) for data in images[::20]]
    assert all(f is not None and f.shape == (64, 64, 3) for f in frames)
    assert any(np.abs(a.astype(int) - b.astype(int)).mean() > 0.5 for a, b in zip(frames, frames[1:]))
    tau_hat = np.array([p["tau_hat"] for p in predictions])
    assert np.all(np.isfinite(tau_hat)) and np.ptp(tau_hat, axis=0).max() > 0.0

    # The leader renders it: its command differs from gravity compensation by the feedback.
    model = RobotModel.load("body")
    states = [body for _, body in ep.messages("/leader/state") if body["enabled"]]
    extra = [np.abs(np.array(s["tau_cmd"]) - model.gravity(np.array(s["q"]))).max() for s in states[-200:]]
    assert max(extra) > 0.3, max(extra)


def test_a_vision_only_model_in_the_rig_renders_nothing(tmp_path):
    """A vision-only model predicts frames and no torque: its predictions say so, and the leader
    feels nothing with feedback on (rendering its placeholder zeros as a torque would push the
    leader by gain · g(q), up to the clamps)."""
    import dataclasses

    cfg = tiny()
    model = build_benchmark_model(dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics,
                                                                                        torque_head=False)), seed=3)
    ep, output = run_rig(tmp_path, save_world_model(model, tmp_path / "vision_only.pt"), "vision_only", duration=20)
    statuses = [body for _, body in ep.messages("/supervisor/status")]
    run = [s for s in statuses if s["mode"] == "RUN"]
    assert run and all(s["feedback_enabled"] for s in run), output
    predictions = [body for _, body in ep.messages("/world/prediction") if body["step"] >= run[0]["step"]]
    assert len(predictions) >= 10, output
    assert not any(p["torque_predicted"] for p in predictions)
    # Once the leader's enable ramp (0.5 s) is over, its commanded torque is its own gravity
    # compensation alone: nothing rendered.
    robot = RobotModel.load("body")
    enabled = [(t, body) for t, body in ep.messages("/leader/state") if body["enabled"]]
    states = [body for t, body in enabled if t >= enabled[0][0] + 1e9]
    assert len(states) >= 20, output
    extra = [np.abs(np.array(s["tau_cmd"]) - robot.gravity(np.array(s["q"]))).max() for s in states]
    assert max(extra) < 0.05, max(extra)
    torque_cmds = np.array([body["tau"] for _, body in ep.messages("/leader/torque_cmd")])
    assert len(torque_cmds) and np.abs(torque_cmds).max() == 0.0


# ----------------------------------------------------------------------------- the shipped model
SHIPPED = REPO / "models" / "tiny" / "model.pt"


def test_shipped_model_is_the_demos_and_has_its_card():
    from hw_core.config import load_task
    from hw_core.model.world_model import load_world_model

    cfg = load_task("demo")
    assert cfg.inference.predictor == "learned" and cfg.resolve(cfg.inference.learned.model) == SHIPPED
    model = load_world_model(SHIPPED)
    assert model.cfg.name == "tiny" and model.has_torque_head and model.step > 0
    assert SHIPPED.stat().st_size < 5_000_000                      # small enough to commit
    card = (SHIPPED.parent / "README.md").read_text()
    for needed in ("hapticworld train autoencoder", "hapticworld train dynamics", "hapticworld eval",
                   model.data_fingerprint[:12], "torque RMSE"):
        assert needed in card, f"the model card does not mention {needed!r}"


def test_demo_presses_the_board_inside_the_shipped_model_and_the_leader_feels_it(tmp_path):
    """Done when: the README's demo runs the emulated leader inside the shipped learned model
    with the torque felt on the leader (the viewer is left out here; tests/test_viewer.py)."""
    port = free_port()
    out = tmp_path / "demo"
    argv = [sys.executable, "-m", "tools.cli", "run", "demo", "--out", str(out), "--duration", "24",
            "--set", f"transport.hub=tcp/127.0.0.1:{port}", "--set", f"transport.rig=demo{port}",
            "--set", 'rig.processes=["leader","haptics","inference","logger"]']
    proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=150)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-3000:]
    (path,) = sorted(out.glob("*.mcap"))
    ep = read_episode(path)
    t0 = next(ep.messages("/leader/state"))[1]["header"]["stamp_ns"]

    def window(topic, start_s, end_s):
        return [b for _, b in ep.messages(topic) if start_s <= (b["header"]["stamp_ns"] - t0) / 1e9 <= end_s]

    predictions = window("/world/prediction", 0.0, 1e9)
    assert predictions and all(p["model_id"].startswith("learned:tiny/model.pt") for p in predictions)
    # The hand presses from 4 s (at the target 6–12 s after the leader's first state): the
    # model predicts the follower's effort beyond gravity rising against the board ...
    model = RobotModel.load("body")

    def effort(p):
        return float(np.linalg.norm((np.array(p["tau_hat"]) - model.gravity(np.array(p["action"])))[:4]))

    free = [effort(p) for p in window("/world/prediction", 1.0, 3.8)]
    held = [effort(p) for p in window("/world/prediction", 7.5, 11.5)]
    assert free and held, output[-2000:]
    assert np.mean(held) > EFFORT_RATIO * np.mean(free), (np.mean(held), np.mean(free), output[-2000:])
    # ... and haptics renders it on the leader, pushing back along the way out of the board.
    home, target = (np.array(load_demo_hand(k)) for k in ("home", "target"))
    press_dir = (target - home) / np.linalg.norm(target - home)
    felt_free = np.array([b["tau"] for b in window("/leader/torque_cmd", 1.0, 3.8)])
    felt_held = np.array([b["tau"] for b in window("/leader/torque_cmd", 7.5, 11.5)])
    assert np.mean(-(felt_held @ press_dir)) > 0.5, output[-2000:]
    assert np.abs(felt_held[:, :4]).mean() > 3 * np.abs(felt_free[:, :4]).mean(), output[-2000:]


EFFORT_RATIO = 3.0


def load_demo_hand(key):
    from hw_core.config import load_task

    return getattr(load_task("demo").leader.hand, key)
