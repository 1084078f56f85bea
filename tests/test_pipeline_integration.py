"""The rig as real processes on loopback: supervisor, camera, inference (replay), logger."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hw_core import topics
from hw_core.data.episode_reader import read_episode
from hw_core.data.recover import recover
from hw_core.transport import Transport, TransportConfig
from hw_core.topics import FIXED_TOPICS, Topic, QoS
from tests.helpers import free_port, wait_for, write_replay_episode
from tests.rig import REPO, StatusWatch, child_pid, start_rig, stop, stop_and_report
pytestmark = pytest.mark.timeout(180)


@pytest.fixture()
def rig(tmp_path):
    """A task config of the test's own (free hub port, unique rig name, test episode)."""
    episode = write_replay_episode(tmp_path / "replay.mcap")
    port = free_port()
    rig_name = f"test{os.getpid()}x{port}"
    cfg = tmp_path / "task.toml"
    cfg.write_text(f"""
[task]
name = "itest"
[rig]
processes = ["camera", "inference", "logger"]
[transport]
rig = "{rig_name}"
hub = "tcp/127.0.0.1:{port}"
[safety]
heartbeat_timeout_ms = 500.0
startup_grace_s = 20.0
[camera]
width = 64
height = 64
[inference.replay]
episode = "{episode}"
[logger]
out = "{tmp_path / 'unused'}"
""")
    return {"config": cfg, "out": tmp_path / "out", "rig": rig_name, "hub": f"tcp/127.0.0.1:{port}"}


def episodes(out: Path):
    return sorted(out.glob("*.mcap"))


def test_run_records_every_topic_and_exits_cleanly(rig):
    # Stopped once the rig has run (RUN, then 25 predictions seen), not after a fixed time: a
    # machine slow to start the processes must not fail it.
    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        # The supervisor's loop runs real-time where the machine allows it (root here; the
        # status line says why not elsewhere), and its children do not inherit it.
        realtime = os.sched_getscheduler(proc.pid) & 0xFF == os.SCHED_FIFO
        children_normal = all(os.sched_getscheduler(child_pid(rig, name)) == os.SCHED_OTHER
                              for name in ("camera", "inference", "logger"))
        predictions, seen = watch.transport.subscriber(topics.WORLD_PREDICTION, keep_all=True), []
        assert wait_for(lambda: seen.extend(predictions.drain()) or len(seen) >= 25, 60)
        watch.close()
    finally:
        output = stop(proc)
    assert proc.returncode == 0, output
    assert "stopped after" in output and "RUN" in output
    assert realtime or "real-time scheduling" in output, output
    assert children_normal
    (path,) = episodes(rig["out"])
    ep = read_episode(path)
    assert ep.complete
    names = set(ep.topics())
    for topic in ("/camera/head/image", "/world/tick", "/world/prediction", "/world/prediction/frame",
                  "/supervisor/status", "/episode/event", "/heartbeat/camera", "/heartbeat/inference"):
        assert topic in names, f"{topic} missing from {sorted(names)}"
    assert ep.metadata["task"] == "itest" and "software_version" in ep.metadata
    predictions = [body for _, body in ep.messages("/world/prediction")]
    assert len(predictions) >= 20
    assert predictions[0]["predictor"] == "replay"
    # The replay plays the recorded torques back: tau_j = 0.1·j + 0.01·k.
    tau = predictions[5]["tau_hat"]
    assert tau[3] - tau[0] == pytest.approx(0.3)
    assert child_pid(rig, "camera") is None and child_pid(rig, "logger") is None  # no orphans


def test_sigkill_logger_loses_at_most_the_last_second(rig):
    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        time.sleep(3.0)
        pid = child_pid(rig, "logger")
        (first,) = episodes(rig["out"])
        os.kill(pid, signal.SIGKILL)
        killed_at_ns = time.time_ns()
        # The supervisor restarts the logger, which opens a new episode.
        assert wait_for(lambda: len(episodes(rig["out"])) >= 2, 30)
        watch.close()
    finally:
        stop(proc)
    with pytest.raises(Exception):
        import mcap.reader
        with open(first, "rb") as f:
            list(mcap.reader.make_reader(f).iter_messages())
    fixed = first.with_suffix(".recovered.mcap")
    report = recover(first, fixed)
    assert report.messages > 0
    ep = read_episode(fixed)
    assert ep.complete
    ticks = [body for _, body in ep.messages("/world/tick")]
    steps = [t["step"] for t in ticks]
    assert steps == list(range(steps[0], steps[0] + len(steps)))  # nothing lost in between
    newest_ns = max(t["header"]["stamp_ns"] for t in ticks)
    assert killed_at_ns - newest_ns <= 1.2e9  # at most the last second (+ one tick)


def test_inference_stopped_or_killed_degrades_then_recovers(rig):
    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        pid = child_pid(rig, "inference")

        os.kill(pid, signal.SIGSTOP)          # hung: misses, then heartbeat late
        t0 = time.monotonic()
        assert watch.wait_mode({"DEGRADED", "SAFE"}, 2.0)
        assert time.monotonic() - t0 < 0.6    # two missed 100 ms deadlines (+ polling)
        assert watch.wait_mode({"SAFE"}, 2.0)
        assert "inference" in watch.last.reason
        os.kill(pid, signal.SIGCONT)
        assert watch.wait_mode({"RUN"}, 10.0)

        os.kill(pid, signal.SIGKILL)          # dead: SAFE, restarted, RUN again
        assert watch.wait_mode({"SAFE"}, 3.0)
        assert watch.wait_mode({"RUN"}, 30.0)
        assert child_pid(rig, "inference") not in (None, pid)
        assert watch.last.process_restarts[watch.last.process_names.index("inference")] >= 1
        watch.close()
    finally:
        output = stop(proc)
    assert proc.returncode == 0, output


def test_random_bytes_on_every_topic_crash_nothing_and_are_counted(rig):
    import random

    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        hb = watch.transport.raw_subscriber(topics.ALL_HEARTBEATS)
        rng = random.Random(1)
        targets = FIXED_TOPICS + [topics.camera_image("head")]
        pubs = [watch.transport.publisher(Topic(t.name, t.msg_type, QoS.LOSSLESS)) for t in targets]
        for _ in range(20):
            for pub in pubs:
                pub.put_raw(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))))
            time.sleep(0.02)
        dropped = {}

        def counted():
            for _, msg in hb.drain():
                dropped[msg.process] = msg.dropped_messages
            return all(dropped.get(p, 0) > 0 for p in ("logger", "inference", "supervisor"))

        assert wait_for(counted, 10.0), dropped
        time.sleep(1.0)
        assert watch.mode() == "RUN"
        assert sum(watch.last.process_restarts) == 0
        watch.close()
    finally:
        output = stop(proc)
    assert proc.returncode == 0, output


def test_estop_latches_and_ctrl_c_leaves_no_orphan(rig):
    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        cli = [sys.executable, "-m", "tools.cli", "estop", "--task", str(rig["config"])]
        assert subprocess.run(cli, cwd=REPO, capture_output=True, timeout=30).returncode == 0
        assert watch.wait_mode({"ESTOP"}, 5)
        time.sleep(1.0)
        assert watch.mode() == "ESTOP"                     # latched
        subprocess.run(cli + ["--release"], cwd=REPO, capture_output=True, timeout=30)
        assert watch.wait_mode({"RUN"}, 5)
        pids = [child_pid(rig, n) for n in ("camera", "inference", "logger")]
        assert all(pids)
        watch.close()
    finally:
        output = stop(proc)                                # SIGINT, as Ctrl-C
    assert proc.returncode == 0, output
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()


def test_full_disk_and_missing_camera_are_safe_with_the_reason(tmp_path, rig):
    disk = tmp_path / "small_disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(disk)],
                             capture_output=True).returncode == 0
    if not mounted:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        text = rig["config"].read_text()
        text = text.replace("[camera]\n", '[camera]\nsource = "/nonexistent/video.mp4"\n')
        text = text.replace("[logger]\n", f'[logger]\nepisodes_dir = "{disk}"\n')
        rig["config"].write_text(text)
        proc = start_rig(rig)
        try:
            watch = StatusWatch(rig)
            reasons = set()

            def seen_both():
                if watch.mode() is not None:
                    reasons.add(watch.last.reason)
                joined = " ".join(reasons)
                return "No space left on device" in joined and "no such file" in joined

            assert wait_for(seen_both, 60), reasons
            assert watch.wait_mode({"SAFE"}, 40)            # once the start-up grace is over
            watch.close()
        finally:
            stop(proc)
        (episode,) = sorted(disk.glob("*.mcap"))
        ep = read_episode(episode)                     # what was written is still readable
        assert ep.message_count > 0
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_unwritable_run_directory_is_one_clear_error(tmp_path, rig):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    out = subprocess.run([sys.executable, "-m", "tools.cli", "run", str(rig["config"]), "--out",
                          str(blocker / "run")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "cannot create the run directory" in out.stdout and "a_file" in out.stdout
