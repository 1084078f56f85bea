"""`hapticworld bench latency`: from a leader command to the torque reflecting it on the bus.

The rig runs the emulated leader (publishing every CAN cycle), haptics, the logger, and
inference with the `virtual_wall` predictor (its torque depends on the command, so a new
command changes the torque). Each Prediction carries the stamp of the leader state it used
(`action_stamp_ns`); each leader state says which prediction's torque its wire command
renders (`feedback_step`). Latency of step k = stamp of the first CAN cycle rendering k − the
stamp of the command k was made from: leader state → inference → haptics → arm_can → frame.
Measured with inference local (a child of the supervisor) and remote (another host: network
namespaces linked by veth, TLS and access control as on a LAN).
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

from hw_core.bench.rig import start_inference, start_rig, wait_run_argv
from hw_core.config import load_task
from hw_core.ports import free_port
from hw_core.data.episode_reader import read_episode
from hw_core.paths import REPO_ROOT
from hw_core.supervision import percentile

COMMON = """
[safety]
startup_grace_s = 60.0
[leader]
publish_hz = 500.0
[inference]
predictor = "virtual_wall"
{remote}
[inference.virtual_wall]
joint = "joint4"
position_rad = 1.25
stiffness_nm_per_rad = 20.0
"""


def latencies_ms(episode: Path) -> list[float]:
    ep = read_episode(episode)
    made_from = {b["step"]: b["action_stamp_ns"] for _, b in ep.messages("/world/prediction")
                 if b["action_stamp_ns"] > 0}
    states = sorted((b["header"]["stamp_ns"], b["feedback_step"]) for _, b in ep.messages("/leader/state"))
    out = []
    # the first CAN cycle rendering step k (or a later one: k may have been skipped)
    # Steps before the torque stream reached the leader (start-up) are not latency.
    rendered = [s for _, s in states if s >= 0]
    if not rendered:
        return []
    running_max, first_at = rendered[0], {}
    for stamp, step in states:
        if step > running_max:
            for k in range(running_max + 1, step + 1):
                first_at[k] = stamp
            running_max = step
    for k, t_cmd in made_from.items():
        if k in first_at and first_at[k] > t_cmd:
            out.append((first_at[k] - t_cmd) / 1e6)
    return out


def _stop(proc) -> None:
    if proc is not None and proc.poll() is None:
        proc.send_signal(2)  # SIGINT: a clean stop, the episode closed
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()


def _run(rig_cfg: Path, serve_cfg: Path | None, duration_s: float, out: Path,
         rig_exec=lambda a: a, inf_exec=lambda a: a) -> list[float]:
    """Start the rig (and a remote inference), wait for RUN, measure for duration_s, stop."""
    rig = start_rig(load_task(str(rig_cfg)), out, wrap=rig_exec)
    inference = status = None
    try:
        if serve_cfg is not None:
            time.sleep(2.0)
            inference = start_inference(serve_cfg, out / "inference", wrap=inf_exec)
        status = subprocess.Popen(rig_exec(wait_run_argv(rig_cfg, 120)), cwd=REPO_ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if status.communicate(timeout=150)[0].strip() != "RUN":
            raise RuntimeError(f"the rig never reached RUN (see {out / 'logs'})")
        time.sleep(duration_s)
    finally:
        for proc in (status, inference, rig):
            _stop(proc)
    episodes = sorted(out.glob("*.mcap"))
    if not episodes:
        raise RuntimeError(f"the rig wrote no episode (see {out / 'logs'})")
    return latencies_ms(episodes[0])


def run_latency_bench(duration_s: float = 15.0, remote: bool = True) -> list[tuple]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        port = free_port()
        local_cfg = tmp / "local.toml"
        local_cfg.write_text(f"""[task]
name = "latency_local"
[rig]
processes = ["leader", "haptics", "inference", "logger"]
[transport]
rig = "lat{port}"
hub = "tcp/127.0.0.1:{port}"
""" + COMMON.format(remote=""))
        local = _run(local_cfg, None, duration_s, tmp / "local")
        rows += [("local_p50_ms", percentile(local, 50), "ms (command → torque on the wire)"),
                 ("local_p99_ms", percentile(local, 99), "ms"), ("local_samples", len(local), "")]
        if remote:
            rows += _remote(tmp, duration_s)
    return rows


def _remote(tmp: Path, duration_s: float) -> list[tuple]:
    from hw_core.lan import netns
    from hw_core.lan.certs import create_host

    reason = netns.available()
    if reason:
        return [("remote", f"skipped: {reason}", "")]
    addresses = {"rig": "10.231.9.1", "inference": "10.231.9.2"}
    certs = tmp / "certs"
    for name, address in addresses.items():
        create_host(certs, name, [address])

    def tls(name):
        return (f'[transport.tls]\nroot_ca_certificate = "{certs}/ca.pem"\n'
                f'certificate = "{certs}/{name}.pem"\nprivate_key = "{certs}/{name}.key"\n')

    rig_cfg = tmp / "rig.toml"
    rig_cfg.write_text(f"""[task]
name = "latency_remote"
[rig]
processes = ["leader", "haptics", "logger"]
[transport]
rig = "latr"
hub = "tcp/127.0.0.1:7447"
lan_listen = ["tls/{addresses['rig']}:7448"]
inference_hosts = ["inference"]
{tls("rig")}""" + COMMON.format(remote="remote = true"))
    inf_cfg = tmp / "inference.toml"
    inf_cfg.write_text(f"""[task]
name = "latency_remote"
[transport]
rig = "latr"
hub = ""
mode = "client"
connect = ["tls/{addresses['rig']}:7448"]
{tls("inference")}""" + COMMON.format(remote=""))
    lab = netns.Lab(addresses)
    try:
        remote = _run(rig_cfg, inf_cfg, duration_s, tmp / "remote",
                      rig_exec=lambda a: lab.exec("rig", a), inf_exec=lambda a: lab.exec("inference", a))
    finally:
        lab.close()
    return [("remote_p50_ms", percentile(remote, 50), "ms (inference on another host: veth + TLS)"),
            ("remote_p99_ms", percentile(remote, 99), "ms"), ("remote_samples", len(remote), "")]
