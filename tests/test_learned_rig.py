"""The learned world model inside the inference process, in the 10 Hz loop of a real rig.

The model is the `tiny` preset at full size (its real step cost), with random weights: this
test is about the loop — one forward pass per tick, frames and torques out, the torque
rendered on the emulated leader — not about what a trained model predicts (that is `eval`'s).
"""

import cv2
import numpy as np
import pytest
import torch

from hw_core.data.episode_reader import read_episode
from hw_core.model.bench import build_benchmark_model
from hw_core.model.config import tiny
from hw_core.model.world_model import save_world_model
from hw_core.robot.model import RobotModel
from tests.rig import make_rig, start_rig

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


@pytest.fixture(scope="module")
def tiny_model_file(tmp_path_factory):
    model = build_benchmark_model(tiny(), seed=3)
    # Torques of the size the arm sees, so that the rendered feedback is well above zero.
    model.norm.set({"action_mean": np.zeros(8), "action_std": np.full(8, 0.5),
                    "tau_mean": np.zeros(8), "tau_std": np.full(8, 1.0)})
    with torch.no_grad():
        model.dynamics.torque_head.mlp[-1].bias.copy_(torch.linspace(-1.0, 1.0, 8))
    return save_world_model(model, tmp_path_factory.mktemp("tiny") / "model.pt")


def test_learned_predictor_runs_the_rig_at_10_hz_with_torque_felt(tmp_path, tiny_model_file):
    rig = make_rig(tmp_path, RIG.format(model=tiny_model_file), "learned")
    proc = start_rig(rig, duration=25)
    output = proc.communicate(timeout=180)[0]
    assert proc.returncode == 0, output
    (path,) = sorted(rig["out"].glob("*.mcap"))
    ep = read_episode(path)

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
