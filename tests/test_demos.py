"""Demonstrations: MCAP episodes → per-step training rows → npz / LeRobot exports → read back.

A synthetic episode pins down the per-step alignment; a short rig run records real
demonstrations (episode start / success / stop and a feedback switch sent over the rig's
topics) and checks that they export and read back with every field.
"""

import json

import numpy as np
import pytest

from hw_core import topics
from hw_core.camera import TestPattern, decode_image, encode_jpeg
from hw_core.data.demos import (
    ARRAY_FIELDS, FORMATS, find_episodes, read_demonstration, read_export, summarize,
)
from hw_core.data.demos import export as export_demos
from hw_core.data.episode_writer import EpisodeWriter
from schemas import (
    EpisodeEvent, Header, JointState, OperatorCommand, Prediction, SystemStatus, TorqueCommand,
)
from schemas.logform import log_records
from tests.helpers import wait_for, write_replay_episode
from tests.rig import StatusWatch, make_rig, start_rig, stop, stop_and_report
from tools.cli import main as cli_main

pytestmark = pytest.mark.timeout(180)

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
STEPS = 10


def assert_same_demonstration(a, b):
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, (name, x.dtype, y.dtype, x.shape, y.shape)
        np.testing.assert_array_equal(x, y, err_msg=name)  # NaN where NaN, exactly
    assert (a.episode_id, a.task, a.instruction, a.source, a.label, a.events) == \
           (b.episode_id, b.task, b.instruction, b.source, b.label, b.events)


# ----------------------------------------------------------------------------- synthetic
def status(mode, feedback, t):
    return SystemStatus(mode=mode, reason="", step=0, tick_rate_hz=10.0, deadline_misses=0,
                        consecutive_misses=0, latency_p50_ms=1.0, latency_p99_ms=2.0,
                        feedback_enabled=feedback, process_names=[], process_alive=[],
                        process_restarts=[], header=Header(source="supervisor", stamp_ns=t))


def event(kind, t):
    return EpisodeEvent(kind=kind, episode="", note=f"{kind} note", header=Header(source="viewer", stamp_ns=t))


def write_synthetic_episode(path, instruction=""):
    """Ten world steps (100…109) with known values; see the assertions for the rules."""
    pattern = TestPattern(32, 32)
    records = []  # (log time, topic, message, keep the frame record)

    def add(t, topic, msg, with_frame=True):
        records.append((t, topic, msg, with_frame))

    add(T0 - 50 * MS, "/supervisor/status", status("RUN", True, T0 - 50 * MS))
    add(T0 - 10 * MS, "/episode/event", event("start", T0 - 10 * MS))
    for k in range(STEPS + 1):
        t = T0 + k * 100 * MS
        add(t - 5 * MS, "/leader/state", JointState(
            role="leader", q=[0.01 * k + 0.1 * j for j in range(8)], dq=[0.0] * 8, tau=[0.0] * 8,
            tau_cmd=[0.0] * 8, motor_state=[1] * 8, enabled=True,
            header=Header(source="leader", stamp_ns=t - 5 * MS)))
        if k == 6:
            add(t - 1 * MS, "/supervisor/status", status("DEGRADED", False, t - 1 * MS))
        frame = encode_jpeg(pattern.read(k), 32, 32, 90)
        add(t, "/world/prediction", Prediction(
            step=100 + k, frame_format="jpeg", width=32, height=32, frame=frame,
            tau_hat=[k + 0.5 * j for j in range(8)], action=[-0.01 * k] * 8, latency_ms=3.0,
            predictor="replay", model_id="test", header=Header(source="inference", stamp_ns=t)),
            with_frame=k < STEPS)  # the last prediction lost its frame (a crash's tail)
        if k < STEPS - 1:  # step 109 is never rendered
            for second in (0, 1):
                ts = t + (20 + 40 * second) * MS
                add(ts, "/leader/torque_cmd", TorqueCommand(
                    tau=[0.1 * k + j + 0.5 * second for j in range(8)], step=100 + k, feedback_on=k < 5,
                    header=Header(source="haptics", stamp_ns=ts)))
        if k == 3:
            add(t + 50 * MS, "/episode/event", event("fail", t + 50 * MS))
        if k == 8:
            add(t + 50 * MS, "/episode/event", event("success", t + 50 * MS))
    add(T0 + 2000 * MS, "/episode/event", event("stop", T0 + 2000 * MS))
    path.parent.mkdir(parents=True, exist_ok=True)
    with EpisodeWriter(path, {"task": "synthetic", "episode": "synthetic_ep", "instruction": instruction}) as writer:
        for t, topic, msg, with_frame in records:
            out = log_records(topic, msg)
            for record in out if with_frame else out[:1]:
                writer.write(record, log_time_ns=t, publish_time_ns=msg.header.stamp_ns)
    return pattern


def test_predictions_made_before_the_episode_reset_the_predictor_are_left_out(tmp_path):
    """A prediction in flight when the logger opened the episode (made before inference took
    the start) belongs to what came before; so does one made before a reset inside it."""
    start_ns, reset_ns = T0 - 10 * MS, T0 + 250 * MS
    earlier_ns = T0 - 5000 * MS                      # the previous episode's start
    made_ns = T0 - 800 * MS                          # a predictor made before the start, not reset yet
    stamps = {0: earlier_ns, 1: start_ns, 2: start_ns, 3: start_ns, 4: 0, 5: start_ns, 6: reset_ns, 7: made_ns}
    records = [(start_ns, "/episode/event", event("start", start_ns))]
    for k, reset_stamp in stamps.items():
        t = T0 + k * 100 * MS
        if k == 3:
            records.append((reset_ns, "/episode/event", event("reset", reset_ns)))
        records.append((t, "/world/prediction", Prediction(
            step=k, frame_format="jpeg", width=8, height=8, frame=encode_jpeg(np.zeros((8, 8, 3), np.uint8), 8, 8, 90),
            tau_hat=[0.0] * 8, action=[0.0] * 8, latency_ms=1.0, predictor="replay", model_id="test",
            reset_stamp_ns=reset_stamp, header=Header(source="inference", stamp_ns=t))))
    path = tmp_path / "stale.mcap"
    with EpisodeWriter(path, {"task": "synthetic", "episode": "stale"}) as writer:
        for t, topic, msg in records:
            for record in log_records(topic, msg):
                writer.write(record, log_time_ns=t, publish_time_ns=msg.header.stamp_ns)
    d = read_demonstration(path)
    # 0: the previous episode's; 3 and 5: made before the reset at 250 ms; 7: by a predictor made
    # before the start that has not taken it. 4: unknown (0, as an older log) is kept.
    assert d.step.tolist() == [1, 2, 4, 6]


def test_a_vision_only_models_steps_have_no_torque(tmp_path):
    """Predictions that say no torque was predicted (a vision-only model) give NaN, not their
    placeholder zeros; an earlier recording (no such field) is read as predicted."""
    records = []
    for k in range(3):
        t = T0 + k * 100 * MS
        records.append((t, Prediction(
            step=k, frame_format="jpeg", width=8, height=8, frame=encode_jpeg(np.zeros((8, 8, 3), np.uint8), 8, 8, 90),
            tau_hat=[0.0] * 8, action=[0.0] * 8, latency_ms=1.0, predictor="learned", model_id="plain",
            torque_predicted=k == 0, header=Header(source="inference", stamp_ns=t))))
    path = tmp_path / "vision_only.mcap"
    with EpisodeWriter(path, {"task": "synthetic", "episode": "vision_only"}) as writer:
        for t, msg in records:
            for record in log_records("/world/prediction", msg):
                writer.write(record, log_time_ns=t, publish_time_ns=t)
    d = read_demonstration(path)
    assert d.tau_hat[0].tolist() == [0.0] * 8 and np.isnan(d.tau_hat[1:]).all()
    # A recording from before the field (Prediction v2): its torque was predicted.
    old = tmp_path / "v2.mcap"
    with EpisodeWriter(old, {"task": "synthetic", "episode": "v2"}) as writer:
        for t, msg in records[:1]:
            for record in log_records("/world/prediction", msg):
                record.body.pop("torque_predicted", None)     # the prediction's record has it, its frame's not
                writer.write(record, log_time_ns=t, publish_time_ns=t)
    assert read_demonstration(old).tau_hat.tolist() == [[0.0] * 8]


def test_a_recorded_episode_becomes_one_row_per_world_step(tmp_path):
    pattern = write_synthetic_episode(tmp_path / "synthetic.mcap")
    d = read_demonstration(tmp_path / "synthetic.mcap")
    assert d.episode_id == "synthetic_ep" and d.task == "synthetic"
    assert d.step.tolist() == list(range(100, 100 + STEPS))        # the frameless step is left out
    np.testing.assert_allclose(d.t_s, np.arange(STEPS) * 0.1, atol=1e-9)
    assert d.frame.shape == (STEPS, 32, 32, 3) and d.frame.dtype == np.uint8
    expected = decode_image(encode_jpeg(pattern.read(4), 32, 32, 90))[:, :, ::-1]
    np.testing.assert_array_equal(d.frame[4], expected)              # RGB, as recorded
    for k in range(STEPS):
        np.testing.assert_allclose(d.command[k], [0.01 * k + 0.1 * j for j in range(8)], rtol=1e-6)
        np.testing.assert_allclose(d.state[k], [-0.01 * k] * 8, rtol=1e-6)
        np.testing.assert_allclose(d.tau_hat[k], [k + 0.5 * j for j in range(8)], rtol=1e-6)
    for k in range(STEPS - 1):                                       # the last render of each step
        np.testing.assert_allclose(d.tau_render[k], [0.1 * k + j + 0.5 for j in range(8)], rtol=1e-6)
    assert np.isnan(d.tau_render[STEPS - 1]).all()                   # never rendered: NaN
    assert d.feedback_on.tolist() == [k < 5 for k in range(STEPS)]
    assert d.feedback_enabled.tolist() == [k < 6 for k in range(STEPS)]
    assert d.mode.tolist() == ["RUN"] * 6 + ["DEGRADED"] * 4
    assert d.label == "success"                                      # the last mark wins
    assert [e["kind"] for e in d.events] == ["start", "fail", "success", "stop"]
    assert d.events[0]["source"] == "viewer" and d.events[1]["note"] == "fail note"


@pytest.mark.parametrize("fmt", FORMATS)
def test_exports_read_back_with_every_field(tmp_path, fmt):
    write_synthetic_episode(tmp_path / "rec" / "a.mcap")
    original = read_demonstration(tmp_path / "rec" / "a.mcap")
    out = export_demos([original, original], tmp_path / fmt, fmt)
    back = read_export(out)
    assert len(back) == 2
    for d in back:
        assert_same_demonstration(original, d)


def test_lerobot_layout(tmp_path):
    write_synthetic_episode(tmp_path / "a.mcap")
    d = read_demonstration(tmp_path / "a.mcap")
    out = export_demos([d, d, d], tmp_path / "lerobot", "lerobot")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10.0
    assert info["total_episodes"] == 3 and info["total_frames"] == 3 * STEPS
    assert info["features"]["observation.images.prediction"]["shape"] == [32, 32, 3]
    assert info["features"]["observation.state"]["names"][-1] == "gripper"
    assert info["features"]["observation.state"]["unit"] == "rad"
    import pyarrow.parquet as pq

    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["length"] for e in episodes] == [STEPS] * 3
    assert [e["dataset_from_index"] for e in episodes] == [0, STEPS, 2 * STEPS]
    assert episodes[0]["hapticworld/label"] == "success" and episodes[0]["tasks"] == ["synthetic"]
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "__index_level_0__": "synthetic"}]
    assert "observation.effort" in json.loads((out / "meta" / "stats.json").read_text())
    table = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    assert set(table.column_names) == set(info["features"])
    assert table.column("index").to_pylist() == list(range(3 * STEPS))
    assert table.column("episode_index").to_pylist()[STEPS] == 1
    assert table.column("timestamp").to_pylist()[1] == pytest.approx(0.1)
    assert table.column("next.done").to_pylist()[:STEPS] == [False] * (STEPS - 1) + [True]
    assert table.column("episode_label").to_pylist() == [1] * (3 * STEPS)


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_instruction_each_operator_was_told_is_kept_and_is_lerobots_task_string(tmp_path, fmt):
    told = ["push the red kettlebell", "push the green kettlebell"]
    demos = []
    for i, instruction in enumerate(told):
        write_synthetic_episode(tmp_path / "rec" / f"{i}.mcap", instruction)
        demos.append(read_demonstration(tmp_path / "rec" / f"{i}.mcap"))
    assert [d.instruction for d in demos] == told
    assert summarize(tmp_path / "rec" / "1.mcap").instruction == told[1]    # demos list shows it
    out = export_demos(demos, tmp_path / fmt, fmt)
    back = read_export(out)
    assert [(d.task, d.instruction) for d in back] == [("synthetic", t) for t in told]
    if fmt == "lerobot":
        import pyarrow.parquet as pq

        episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
        assert [e["tasks"] for e in episodes] == [[t] for t in told]
        tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
        assert [t["__index_level_0__"] for t in tasks] == told


def test_cli_lists_and_exports(tmp_path, capsys):
    rec = tmp_path / "rec"
    write_synthetic_episode(rec / "run1" / "a.mcap")
    write_synthetic_episode(rec / "run1" / "b.mcap")
    (rec / "run1" / "b.recovered.mcap").write_bytes((rec / "run1" / "b.mcap").read_bytes())
    write_replay_episode(rec / "play.mcap", steps=5)                # phase-1 data: no predictions
    assert [p.name for p in find_episodes(rec)] == ["play.mcap", "a.mcap", "b.recovered.mcap"]
    assert cli_main(["demos", "list", str(rec), "--json"]) == 0
    captured = capsys.readouterr()
    rows = json.loads(captured.out)
    assert [r["steps"] for r in rows] == [STEPS, STEPS]
    assert rows[0]["label"] == "success" and rows[0]["feedback_on_fraction"] == pytest.approx(0.5)
    assert "play.mcap: not a demonstration" in captured.err
    assert cli_main(["demos", "list", str(rec)]) == 0
    table = capsys.readouterr().out
    assert "synthetic_ep" in table and "success" in table and "50%" in table
    out = tmp_path / "out"
    assert cli_main(["demos", "export", str(rec), "--format", "npz", "--out", str(out)]) == 0
    assert len(read_export(out)) == 2
    assert cli_main(["demos", "export", str(rec), "--format", "npz", "--out", str(out)]) == 1
    assert "not empty" in capsys.readouterr().err
    assert cli_main(["demos", "export", str(rec), "--format", "npz", "--out", str(tmp_path / "f"),
                     "--label", "fail"]) == 1


# ----------------------------------------------------------------------------- a real rig
RIG = """
[rig]
processes = ["leader", "haptics", "inference", "logger"]
[safety]
startup_grace_s = 30.0
[leader]
device = "emulated"
# Two shared cores: a CPU stall must not trip the emulated motors' own command timeout.
motor_command_timeout_ms = 1000.0
[leader.hand]
script = "sine"
[inference]
predictor = "replay"
[inference.replay]
episode = "{episode}"
[logger]
autostart = false
"""


def test_demonstrations_recorded_on_a_rig_export_and_read_back(tmp_path):
    episode = write_replay_episode(tmp_path / "replay.mcap", steps=60)
    rig = make_rig(tmp_path, RIG.format(episode=episode), "demos")
    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        events = watch.transport.publisher(topics.EPISODE_EVENT)
        commands = watch.transport.publisher(topics.OPERATOR_COMMAND)
        predictions = watch.transport.subscriber(topics.WORLD_PREDICTION, keep_all=True)
        leader = watch.transport.subscriber(topics.LEADER_STATE)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        # The leader enables its motors once the rig is up and its loop steady: wait for it.
        assert wait_for(lambda: leader.latest() is not None, 30), stop(proc)

        def run_steps(n):
            seen = []
            assert wait_for(lambda: seen.extend(predictions.drain()) or len(seen) >= n, 30), len(seen)

        def feedback(on):
            commands.put(OperatorCommand(action="feedback_on" if on else "feedback_off"))
            assert wait_for(lambda: watch.mode() and watch.last.feedback_enabled == on, 10)

        predictions.drain()  # what came before the demonstration does not count
        events.put(EpisodeEvent(kind="start", episode="demo_a", note="first"))
        run_steps(15)
        feedback(False)
        run_steps(15)
        feedback(True)
        run_steps(15)
        events.put(EpisodeEvent(kind="success", episode="", note=""))
        events.put(EpisodeEvent(kind="stop", episode="", note=""))
        events.put(EpisodeEvent(kind="start", episode="demo_b", note="second"))
        run_steps(10)
        events.put(EpisodeEvent(kind="fail", episode="", note=""))
        events.put(EpisodeEvent(kind="stop", episode="", note=""))
        done = lambda: all(p.exists() and summarize(p).complete  # noqa: E731
                           for p in (rig["out"] / "demo_a.mcap", rig["out"] / "demo_b.mcap"))
        assert wait_for(done, 20)
        watch.close()
    finally:
        output = stop(proc)
    assert proc.returncode == 0, output

    a = read_demonstration(rig["out"] / "demo_a.mcap")
    b = read_demonstration(rig["out"] / "demo_b.mcap")
    assert (a.label, b.label) == ("success", "fail")
    assert [e["kind"] for e in a.events] == ["start", "success", "stop"]
    assert a.steps >= 40 and b.steps >= 8
    assert np.all(np.diff(a.step) >= 1)
    assert len({f.tobytes() for f in a.frame}) > 10                  # the frames move
    ok = ~np.isnan(a.command[:, 0])
    assert ok.mean() > 0.9 and np.ptp(a.command[ok, 3]) > 0.01       # the hand moves the leader
    rendered = ~np.isnan(a.tau_render[:, 0])
    assert rendered.mean() > 0.9
    assert np.ptp(a.tau_hat[:, 0]) > 0.1                             # replay torques change per step
    assert a.feedback_enabled.any() and not a.feedback_enabled.all()  # switched off, then on
    assert a.feedback_on.any() and not a.feedback_on.all()
    assert "RUN" in set(a.mode)
    for fmt in FORMATS:
        out = export_demos([a, b], tmp_path / f"export_{fmt}", fmt)
        back = read_export(out)
        assert len(back) == 2
        assert_same_demonstration(a, back[0])
        assert_same_demonstration(b, back[1])
