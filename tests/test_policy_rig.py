"""The policy process under the supervisor: a policy drives the world in place of the operator.

A tiny policy with random weights (this is about the loop, not about what a trained policy
does) inside a rig with the virtual_wall predictor (cheap, and its predictions carry the
command they were made for): on every tick the policy reads the newest prediction and
publishes a validated follower/cmd at 10 Hz; inference steps the world with it; on an e-stop
it publishes nothing until the e-stop is released. Everything waits on messages.
"""

import threading

import numpy as np
import pytest
import torch

from hw_core import topics
from hw_core.config import ConfigError, load_task
from hw_core.policy.act import ACTPolicy
from hw_core.policy.checkpoint import save_checkpoint
from hw_core.policy.config import tiny
from hw_core.robot.model import RobotModel
from hw_core.transport import Transport, TransportConfig
from schemas import OperatorCommand
from tests.helpers import wait_for
from tests.rig import make_rig, start_rig, stop

pytestmark = pytest.mark.timeout(300)

RIG = """
[rig]
processes = ["inference", "policy", "logger"]
[safety]
startup_grace_s = 90.0
[inference]
predictor = "virtual_wall"
[policy]
checkpoint = "{checkpoint}"
"""


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    torch.manual_seed(0)
    policy = ACTPolicy(tiny())
    policy.set_normalisation(np.zeros(8), np.full(8, 0.2), np.zeros(8), np.full(8, 2.0))
    return save_checkpoint(tmp_path_factory.mktemp("policy") / "policy.pt", policy, step=1)


class RigPeer:
    """The test on the rig's topics: every follower/cmd, prediction and status, with stamps."""

    def __init__(self, rig):
        self.lock = threading.Lock()
        self.commands, self.predictions, self.statuses = [], [], []
        self.transport = Transport(TransportConfig(rig=rig["rig"], hub=rig["hub"]), "test-policy")
        for topic, into in ((topics.FOLLOWER_CMD, self.commands), (topics.WORLD_PREDICTION, self.predictions),
                            (topics.SUPERVISOR_STATUS, self.statuses)):
            self.transport.on_message(topic, lambda msg, into=into: self._keep(into, msg))
        self.operator = self.transport.publisher(topics.OPERATOR_COMMAND)

    def _keep(self, into, msg):
        with self.lock:
            into.append(msg)

    def mode(self):
        with self.lock:
            return self.statuses[-1].mode if self.statuses else None

    def first_status(self, mode, after_ns=0):
        with self.lock:
            return next((s for s in self.statuses if s.mode == mode and s.header.stamp_ns > after_ns), None)

    def commands_after(self, stamp_ns):
        with self.lock:
            return [c for c in self.commands if c.header.stamp_ns > stamp_ns]

    def order(self, action, until_mode):
        """Publish an operator command until the status shows it took effect; its status."""
        def took():
            self.operator.put(OperatorCommand(action=action))
            return self.first_status(until_mode, after_ns=self.ordered_ns)
        import time
        self.ordered_ns = time.time_ns()
        return wait_for(took, 10, interval_s=0.2)

    def close(self):
        self.transport.close()


def test_policy_drives_the_rig_at_10_hz_and_stops_on_estop(tmp_path, policy_file):
    rig = make_rig(tmp_path, RIG.format(checkpoint=policy_file), "policy")
    peer = RigPeer(rig)
    proc = start_rig(rig)
    try:
        assert wait_for(lambda: peer.mode() == "RUN", 120), peer.mode()
        run_ns = peer.first_status("RUN").header.stamp_ns
        assert wait_for(lambda: len(peer.commands_after(run_ns)) >= 40, 60), len(peer.commands)
        commands = peer.commands_after(run_ns)[-40:]
        # 10 Hz: one command per tick (the rig's ticks are 100 ms apart).
        span_s = (commands[-1].header.stamp_ns - commands[0].header.stamp_ns) / 1e9
        assert 7.0 <= (len(commands) - 1) / span_s <= 13.0, span_s
        assert all(c.header.source == "policy" for c in commands)
        # Valid and safe: finite, within the joint limits, ≤ max_step_rad (0.3) apart.
        q = np.array([c.q for c in commands])
        limits = RobotModel.load("body").limits
        assert np.all(np.isfinite(q)) and np.all(q >= limits.lower - 1e-9) and np.all(q <= limits.upper + 1e-9)
        assert np.abs(np.diff(q, axis=0)).max() <= 0.3 + 1e-9
        # The world is stepped with the policy's commands: predictions were made for them.
        with peer.lock:
            sent = {tuple(np.round(c.q, 9)) for c in peer.commands}
            used = [tuple(np.round(p.action, 9)) for p in peer.predictions[-30:]]
        assert sum(u in sent for u in used) >= 20, "inference does not step with the policy's commands"

        # E-stop: nothing more is published (past the hop that was already on its way) ...
        estop = peer.order("estop", "ESTOP")
        assert estop is not None
        estop_ns = estop.header.stamp_ns
        assert wait_for(lambda: peer.first_status("ESTOP", after_ns=estop_ns + int(1.5e9)), 10)
        after = peer.commands_after(estop_ns + int(0.2e9))
        assert after == [], f"{len(after)} commands during the e-stop"
        # ... until it is released: the policy drives again.
        released = peer.order("release_estop", "RUN")
        assert released is not None
        assert wait_for(lambda: len(peer.commands_after(released.header.stamp_ns)) >= 5, 30)
    finally:
        output = stop(proc)
        peer.close()
    assert "policy: exited" not in output, output[-3000:]


VISION_ONLY_RIG = """
[rig]
processes = ["inference", "policy", "logger"]
[safety]
startup_grace_s = 90.0
[inference]
predictor = "learned"
[inference.learned]
model = "{model}"
[policy]
checkpoint = "{checkpoint}"
"""


def test_a_policy_that_reads_torque_does_not_drive_a_world_that_predicts_none(tmp_path, policy_file):
    """Inside a vision-only world model the predictions carry no torque: a torque-conditioned
    policy would read their placeholder zeros. It sends nothing, and its health says why."""
    import dataclasses

    from hw_core.bench.model import build_benchmark_model
    from hw_core.model.config import tiny as tiny_model
    from hw_core.model.world_model import save_world_model

    cfg = tiny_model()
    vision_only = build_benchmark_model(dataclasses.replace(cfg, dynamics=dataclasses.replace(
        cfg.dynamics, torque_head=False)))
    model = save_world_model(vision_only, tmp_path / "vision_only.pt")
    rig = make_rig(tmp_path, VISION_ONLY_RIG.format(model=model, checkpoint=policy_file), "policyvis")
    peer = RigPeer(rig)
    proc = start_rig(rig)
    try:
        def refused():
            with peer.lock:
                return next((s for s in peer.statuses if "predicts no torque" in s.reason), None)
        status = wait_for(refused, 120)
        assert status is not None, peer.statuses[-1].reason if peer.statuses else "no status"
        assert status.mode in ("STARTING", "SAFE") and "image-only policy" in status.reason, status.reason
        # The policy refused on a prediction it read; this peer's own subscription may see its
        # first one a moment later on a loaded machine.
        assert wait_for(lambda: len(peer.predictions) > 0, 60), "no prediction reached the test's peer"
        with peer.lock:
            assert not any(p.torque_predicted for p in peer.predictions)
            assert peer.commands == []
    finally:
        output = stop(proc)
        peer.close()


def test_a_task_says_who_drives(tmp_path):
    base = make_rig(tmp_path, "", "cfg")["config"].read_text()

    def load(body):
        path = tmp_path / "t.toml"
        path.write_text(base + body)
        return load_task(str(path))

    cfg = load('[rig]\nprocesses = ["inference", "policy"]\n[policy]\ncheckpoint = "p.pt"\n')
    assert "policy" in cfg.rig.processes and cfg.policy.max_step_rad == 0.3
    for body, key in (('[rig]\nprocesses = ["leader", "inference", "policy"]\n[policy]\ncheckpoint = "p.pt"\n',
                       "either the operator"),
                      ('[rig]\nprocesses = ["inference", "policy"]\n', "[policy] checkpoint"),
                      ('[rig]\nprocesses = ["sim_follower", "policy"]\n[policy]\ncheckpoint = "p.pt"\n',
                       "[follower] follow"),
                      ('[rig]\nprocesses = ["logger", "policy"]\n[policy]\ncheckpoint = "p.pt"\n', "sim_follower"),
                      ('[policy]\nmax_step_rad = 2.0\n', "allowed range")):
        with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
            load(body)


SIM_RIG = """
[rig]
processes = ["sim_follower", "policy"]
[safety]
startup_grace_s = 90.0
[camera]
width = 64
height = 64
[sim]
task = "box_pivot"
[follower]
follow = "command"
[policy]
checkpoint = "{checkpoint}"
"""


def test_policy_drives_the_sim_follower_from_its_camera_and_measured_torque(tmp_path, policy_file):
    """The `follower` source: no model, no inference; the sim follower's frames and
    follower/state in, follower/cmd out, and the simulated arm moves only by those commands."""
    rig = make_rig(tmp_path, SIM_RIG.format(checkpoint=policy_file), "policysim")
    peer = RigPeer(rig)
    states = []
    peer.transport.on_message(topics.FOLLOWER_STATE, lambda s: states.append(np.array(s.q)))
    proc = start_rig(rig)
    try:
        assert wait_for(lambda: peer.mode() == "RUN", 120), peer.mode()
        run_ns = peer.first_status("RUN").header.stamp_ns
        assert wait_for(lambda: len(peer.commands_after(run_ns)) >= 30, 60), len(peer.commands)
        commands = peer.commands_after(run_ns)[-30:]
        span_s = (commands[-1].header.stamp_ns - commands[0].header.stamp_ns) / 1e9
        assert 7.0 <= (len(commands) - 1) / span_s <= 13.0, span_s
        q = np.array([c.q for c in commands])
        assert np.all(np.isfinite(q)) and np.abs(np.diff(q, axis=0)).max() <= 0.3 + 1e-9
        assert np.ptp(np.array(states[-200:]), axis=0).max() > 0.01    # the arm follows the policy
    finally:
        output = stop(proc)
        peer.close()
    assert "policy: exited" not in output, output[-3000:]


def policy_task_configs():
    from hw_core.paths import TASKS

    return sorted(p.stem for p in TASKS.glob("*_policy.toml"))


@pytest.mark.parametrize("name", policy_task_configs())
def test_a_policy_task_drives_inside_its_tasks_shipped_model_with_its_shipped_policy(name):
    from hw_core.model.shipped import shipped_model_for
    from hw_core.policy.checkpoint import load_policy, shipped_policy_path

    cfg = load_task(name)
    task = name.removesuffix("_policy")
    assert "policy" in cfg.rig.processes and "leader" not in cfg.rig.processes and "viewer" in cfg.rig.processes
    assert cfg.inference.predictor == "learned"
    assert cfg.resolve(cfg.inference.learned.model) == shipped_model_for({task}).path.resolve()
    assert cfg.resolve(cfg.inference.learned.context_episode).is_file()
    assert cfg.resolve(cfg.policy.checkpoint) == shipped_policy_path(task).resolve()
    policy, blob = load_policy(cfg.resolve(cfg.policy.checkpoint))
    assert blob["step"] > 0 and not policy.cfg.image_only    # the torque-conditioned policy
    if policy.cfg.instructions:                               # told what the context's scene asks
        from hw_core.data.scene_start import read_scene_start

        start = read_scene_start(cfg.resolve(cfg.inference.learned.context_episode), task)
        assert cfg.task.instruction == start.instruction and start.instruction in policy.cfg.instructions


@pytest.mark.parametrize("name", policy_task_configs())
def test_the_shipped_policy_drives_the_rig_inside_its_model_at_10_hz(tmp_path, name):
    """`hapticworld run <task>_policy`, as shipped (its own hub, logger folder and viewer port)."""
    import http.client
    import subprocess
    import sys

    from hw_core.ports import free_port
    from tests.rig import REPO

    port, viewer_port = free_port(), free_port()
    rig = {"rig": f"{name.replace('_', '')}{port}", "hub": f"tcp/127.0.0.1:{port}"}
    argv = [sys.executable, "-m", "tools.cli", "run", name, "--out", str(tmp_path / "out"),
            "--set", f'transport.hub="{rig["hub"]}"', "--set", f'transport.rig="{rig["rig"]}"',
            "--set", f"viewer.port={viewer_port}"]
    peer = RigPeer(rig)
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert wait_for(lambda: peer.mode() == "RUN", 180), peer.mode()
        run_ns = peer.first_status("RUN").header.stamp_ns
        assert wait_for(lambda: len(peer.commands_after(run_ns)) >= 30, 90), len(peer.commands)
        commands = peer.commands_after(run_ns)[:30]
        assert all(c.header.source == "policy" for c in commands)
        span_s = (commands[-1].header.stamp_ns - commands[0].header.stamp_ns) / 1e9
        assert 7.0 <= (len(commands) - 1) / span_s <= 13.0, span_s
        # The model steps with the policy's commands, and predicts frames and torques for them.
        with peer.lock:
            sent = {tuple(np.round(c.q, 9)) for c in peer.commands}
            made = [p for p in peer.predictions if tuple(np.round(p.action, 9)) in sent]
        assert len(made) >= 20 and all(p.predictor == "learned" and p.frame for p in made)
        assert max(float(np.max(np.abs(p.tau_hat))) for p in made) > 0.5   # the arm's torque, not zeros
        # The operator view is up beside it.
        conn = http.client.HTTPConnection("127.0.0.1", viewer_port, timeout=5)
        conn.request("GET", "/")
        assert conn.getresponse().status == 200
        conn.close()
    finally:
        output = stop(proc)
        peer.close()
    assert "policy: exited" not in output and "inference: exited" not in output, output[-3000:]
