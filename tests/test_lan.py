"""Inference on another host, over TLS with access control, between network namespaces the
test creates (veth links to a bridge): link cut → SAFE, restored → RUN; a host without a
valid certificate, or with one the policy does not allow, cannot publish on the rig."""

import queue
import subprocess
import sys
import threading
import time

import pytest

from hw_core.data.episode_reader import read_episode
from hw_core.lan.certs import create_host
from hw_core.lan import netns
from tests.helpers import write_replay_episode
from tests.rig import REPO

pytestmark = pytest.mark.timeout(300)

ADDRESSES = {"rig": "10.231.7.1", "inference": "10.231.7.2", "intruder": "10.231.7.3"}
PORT = 7448


@pytest.fixture(scope="module")
def lab():
    reason = netns.available()
    if reason:
        pytest.skip(reason)
    lab = netns.Lab(ADDRESSES)
    yield lab
    lab.close()


def tls(certs, name, ca=None):
    ca = ca or certs
    return f"""[transport.tls]
root_ca_certificate = "{ca}/ca.pem"
certificate = "{certs}/{name}.pem"
private_key = "{certs}/{name}.key"
"""


class Lines:
    """A child's stdout, line by line, without blocking the test."""

    def __init__(self, proc):
        self.proc, self.queue, self.seen = proc, queue.Queue(), []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.queue.put(line.rstrip())

    def wait_for(self, predicate, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if predicate(line):
                return line
        return None


def popen(argv):
    return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_remote_inference_over_tls_link_faults_and_intruders(lab, tmp_path):
    certs = tmp_path / "certs"
    for name, address in ADDRESSES.items():
        create_host(certs, name, [address])
    create_host(tmp_path / "other_ca", "inference", [ADDRESSES["intruder"]])  # a foreign lab
    episode = write_replay_episode(tmp_path / "replay.mcap")
    rig_cfg = tmp_path / "rig.toml"
    rig_cfg.write_text(f"""
[task]
name = "lan"
[rig]
processes = ["leader", "haptics", "logger"]
[safety]
startup_grace_s = 60.0
[transport]
rig = "lan"
hub = "tcp/127.0.0.1:7447"
lan_listen = ["tls/{ADDRESSES['rig']}:{PORT}"]
inference_hosts = ["inference"]
{tls(certs, "rig")}
[inference]
remote = true
""")
    def client_cfg(path, name, cert_dir, ca_dir, extra=""):
        path.write_text(f"""
[task]
name = "lan"
[transport]
rig = "lan"
hub = ""
mode = "client"
connect = ["tls/{ADDRESSES['rig']}:{PORT}"]
{tls(cert_dir, name, ca_dir)}
[inference.replay]
episode = "{episode}"
{extra}""")
        return path

    inf_cfg = client_cfg(tmp_path / "inference.toml", "inference", certs, certs)
    out = tmp_path / "out"
    rig = popen(lab.exec("rig", [sys.executable, "-m", "tools.cli", "run", str(rig_cfg), "--out", str(out)]))
    inference = status = None
    try:
        status = Lines(popen(lab.exec("rig", [sys.executable, "-m", "tools.cli", "status", "--follow",
                                              "--timeout", "30", "--task", str(rig_cfg)])))
        # The rig answers (its supervisor is up and listening) before the inference host dials in.
        assert status.wait_for(lambda l: l.startswith(("STARTING", "SAFE", "RUN")), 90), status.seen[-5:]
        inference = popen(lab.exec("inference", [sys.executable, "-m", "tools.cli", "serve", "inference",
                                                 "--config", str(inf_cfg)]))
        assert status.wait_for(lambda l: l.startswith("RUN"), 90), status.seen[-5:]

        # Cut the inference host's cable: predictions stop (DEGRADED), its heartbeat goes late (SAFE).
        lab.link("inference", up=False)
        t0 = time.monotonic()
        assert status.wait_for(lambda l: l.startswith(("DEGRADED", "SAFE")), 5), status.seen[-5:]
        assert status.wait_for(lambda l: l.startswith("SAFE"), 5), status.seen[-5:]
        assert time.monotonic() - t0 < 3.0
        lab.link("inference", up=True)
        assert status.wait_for(lambda l: l.startswith("RUN"), 60), status.seen[-5:]
        print("\n".join(status.seen))

        # Intruders: a certificate from the lab CA that the policy does not name, and one
        # from another CA. Each tries to publish torque, a follower command and predictions.
        intruder_script = tmp_path / "intrude.py"
        intruder_script.write_text(f"""
import sys, time
from hw_core import topics
from hw_core.config import load_task
from hw_core.transport import Transport, TransportError
from schemas import JointCommand, Prediction, TorqueCommand
cfg = load_task(sys.argv[1])
try:
    t = Transport(cfg.transport, "intruder")
except TransportError as exc:
    print("refused:", exc, flush=True)
    sys.exit(0)
pubs = [t.publisher(x) for x in (topics.LEADER_TORQUE_CMD, topics.FOLLOWER_CMD, topics.WORLD_PREDICTION)]
deadline = time.monotonic() + 3.0  # a route, if the rig lets one form (it should not)
while time.monotonic() < deadline and not any(p.has_subscribers for p in pubs):
    time.sleep(0.02)
for k in range(30):
    pubs[0].put(TorqueCommand(tau=[9.0] * 8, step=k, feedback_on=True))
    pubs[1].put(JointCommand(q=[0.5] * 8))
    pubs[2].put(Prediction(step=k, frame_format="jpeg", width=1, height=1, frame=b"x", tau_hat=[50.0] * 8,
                           action=[0.0] * 8, latency_ms=0.0, predictor="intruder", model_id="intruder"))
    time.sleep(0.05)
print("connected and published", flush=True)
t.close()
""")
        wrong_name = client_cfg(tmp_path / "intruder.toml", "intruder", certs, certs)
        foreign = client_cfg(tmp_path / "foreign.toml", "inference", tmp_path / "other_ca", tmp_path / "other_ca")
        for cfg in (wrong_name, foreign):
            result = subprocess.run(lab.exec("intruder", [sys.executable, str(intruder_script), str(cfg)]),
                                    cwd=REPO, capture_output=True, text=True, timeout=60)
            assert result.returncode == 0, result.stdout + result.stderr
            if cfg is foreign:
                assert "refused" in result.stdout, result.stdout
            else:
                assert "connected and published" in result.stdout, result.stdout
            print(cfg.name, result.stdout.strip()[:200])
        # What must not happen (an intruder's message logged) has no event to wait for: give
        # the logger a second in which it would have recorded one.
        time.sleep(1.0)
    finally:
        for proc in (status.proc if status else None, inference, rig):
            if proc is not None and proc.poll() is None:
                proc.send_signal(2)
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()
    (episode_file,) = sorted(out.glob("*.mcap"))
    ep = read_episode(episode_file)
    sources = {topic: {b["header"]["source"] for _, b in ep.messages(topic)}
               for topic in ("/leader/torque_cmd", "/world/prediction") if topic in ep.topics()}
    assert "inference" in sources["/world/prediction"]       # the allowed host's predictions
    for topic, seen in sources.items():
        assert "intruder" not in seen, (topic, seen)
    assert "/follower/cmd" not in ep.topics()
