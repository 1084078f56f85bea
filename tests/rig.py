"""Running the rig as real processes from tests: start, find children, stop, watch status."""

import signal
import subprocess
import sys
from pathlib import Path

from hw_core import topics
from hw_core.transport import Transport, TransportConfig
from tests.helpers import wait_for

REPO = Path(__file__).resolve().parents[1]


def start_rig(rig, duration=None):
    argv = [sys.executable, "-m", "tools.cli", "run", str(rig["config"]), "--out", str(rig["out"])]
    if duration:
        argv += ["--duration", str(duration)]
    return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def child_pid(rig, name):
    module = {"leader": "arm_can --role leader", "follower": "arm_can --role follower"}.get(name, name)
    out = subprocess.run(["pgrep", "-f", f"processes.{module} --config {rig['out']}"],
                         capture_output=True, text=True).stdout.split()
    return int(out[0]) if out else None


def stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.stdout.read()


class StatusWatch:
    """A test-side peer on the rig, reading supervisor/status."""

    def __init__(self, rig):
        self.transport = Transport(TransportConfig(rig=rig["rig"], hub=rig["hub"]), "test")
        self.sub = self.transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
        self.last = None

    def mode(self):
        msg = self.sub.latest()
        if msg is not None:
            self.last = msg
        return self.last.mode if self.last else None

    def wait_mode(self, modes, timeout_s):
        return wait_for(lambda: self.mode() in modes, timeout_s)

    def close(self):
        self.transport.close()




def make_rig(tmp_path, body: str, name: str = "itest") -> dict:
    """A task config of the test's own: a free hub port, a unique rig name, `body` appended."""
    from tests.helpers import free_port

    port = free_port()
    rig_name = f"{name}{port}"
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(f"""
[task]
name = "{name}"
[transport]
rig = "{rig_name}"
hub = "tcp/127.0.0.1:{port}"
{body}
""")
    return {"config": cfg, "out": tmp_path / f"out_{name}", "rig": rig_name,
            "hub": f"tcp/127.0.0.1:{port}"}
