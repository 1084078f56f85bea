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


def stop_and_report(proc, rig, lines: int = 15) -> str:
    """stop(proc)'s output and the end of each process's log: what a failed wait on the rig
    needs to be explained after its temporary directory is gone (as on CI)."""
    report = [stop(proc)]
    for log in sorted((rig["out"] / "logs").glob("*.log")):
        tail = log.read_text(errors="replace").splitlines()[-lines:]
        report.append(f"--- {log.name} (last {len(tail)} lines)\n" + "\n".join(tail))
    return "\n".join(report)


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

    def wait_for_reason(self, text, timeout_s):
        return wait_for(lambda: self.mode() is not None and text in self.last.reason, timeout_s)

    def close(self):
        self.transport.close()


def pressing_into_the_wall(leader, state, wall_q4=1.35):
    """The emulated hand has pushed joint4 past the virtual wall and the leader renders the
    push-back (past the enable ramp, which alone also differs from gravity)."""
    return state.q[3] > wall_q4 + 0.02 and leader.feedback(state) > 0.5


class LeaderWatch:
    """A test-side peer keeping every leader/state it receives: the torque the leader put on
    the wire (tau_cmd) at its q, stamped by the leader, to wait on and to judge."""

    def __init__(self, rig, model):
        self.model = model
        self.states = []
        self.transport = Transport(TransportConfig(rig=rig["rig"], hub=rig["hub"]), "test-leader")
        self.transport.on_message(topics.LEADER_STATE, self.states.append)

    def feedback(self, state):
        """The largest part of the wire torque beyond gravity compensation, N·m."""
        import numpy as np

        return float(np.abs(np.array(state.tau_cmd) - self.model.gravity(np.array(state.q))).max())

    def wait(self, predicate, timeout_s):
        """The first state (from now on) for which predicate(state) holds, or None."""
        start = len(self.states)
        seen = [start]

        def probe():
            for state in self.states[seen[0]:]:
                seen[0] += 1
                if predicate(state):
                    return state
            return None
        return wait_for(probe, timeout_s)

    def since(self, stamp_ns):
        return [s for s in self.states if s.header.stamp_ns > stamp_ns]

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

