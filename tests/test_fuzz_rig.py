"""A whole rig (leader, haptics, inference, supervisor, logger) under hostile messages on every
topic a process subscribes to, read off the leader's wire (its emulated bus, logged frame by
frame): no torque beyond the clamps, no feedback growing faster than the rate limit, no gains
on the leader's motors, no process crash.

The messages are valid on the wire (msgpack, the topic's schema and version) but extreme:
values at their bounds, any step and stamp (out of order, far ahead, decades old), and
mutated copies with NaN or ±inf where the schema has floats, lists of the wrong length,
fields missing. Every wait is on a condition, bounded."""

import math
import os

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hw_core import topics
from hw_core.can.protocol import motor_type, quantisation_step
from hw_core.config import SafetyConfig
from hw_core.robot.model import RobotModel
from hw_core.transport import Transport, TransportConfig
from schemas import (CompressedImage, EpisodeEvent, Heartbeat, JointCommand, JointState,
                     OperatorCommand, Prediction, SystemStatus, Tick, TorqueCommand)
from tests.helpers import wait_for
from hw_core.bench.wire import LeaderWire
from tests.rig import LeaderWatch, StatusWatch, child_pid, make_rig, pressing_into_the_wall, start_rig, stop, stop_and_report
from tests.strategies import messages

pytestmark = pytest.mark.timeout(600)

CASES = 10_000
RIG = """
[rig]
processes = ["leader", "haptics", "inference", "logger"]
[safety]
startup_grace_s = 30.0
[leader]
device = "emulated"
wire_log = "leader_wire.log"
[leader.hand]
script = "press"
press_joint = "joint4"
press_offset_rad = 0.4
press_start_s = 1.0
press_ramp_s = 1.0
press_hold_s = 600.0
[inference]
predictor = "virtual_wall"
"""

# Every topic a process of this rig subscribes to, with its message type.
TARGETS = [
    (topics.LEADER_TORQUE_CMD, TorqueCommand), (topics.SUPERVISOR_STATUS, SystemStatus),
    (topics.WORLD_PREDICTION, Prediction), (topics.WORLD_TICK, Tick),
    (topics.LEADER_STATE, JointState), (topics.FOLLOWER_CMD, JointCommand),
    (topics.OPERATOR_COMMAND, OperatorCommand), (topics.EPISODE_EVENT, EpisodeEvent),
    (topics.heartbeat("leader"), Heartbeat), (topics.heartbeat("haptics"), Heartbeat),
    (topics.camera_image("head"), CompressedImage),
]
WEIRD_FLOATS = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324])


def mutated(body: dict, data) -> dict:
    """A message's wire map with one field made hostile: a non-finite or absurd float, a list
    of the wrong length, a field missing, or a value of the wrong type."""
    name = data.draw(st.sampled_from(sorted(k for k in body if k != "_h")))
    value = body[name]
    how = data.draw(st.sampled_from(["float", "length", "missing", "type"]))
    body = dict(body)
    if how == "missing":
        del body[name]
    elif how == "length" and isinstance(value, (list, tuple)):
        body[name] = list(value) + list(value[:1] or [0.0]) * data.draw(st.integers(1, 9))
    elif how == "type":
        body[name] = data.draw(st.sampled_from([None, "x", [1, [2]], {"a": 1}, b"\x00"]))
    elif isinstance(value, (list, tuple)) and value and isinstance(value[0], float):
        body[name] = [data.draw(WEIRD_FLOATS) if data.draw(st.booleans()) else v for v in value]
    else:
        body[name] = data.draw(WEIRD_FLOATS)
    return body


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    rig = make_rig(tmp, RIG, "fuzz")
    proc = start_rig(rig)
    model = RobotModel.load("body")
    watch, leader = StatusWatch(rig), LeaderWatch(rig, model)
    transport = Transport(TransportConfig(rig=rig["rig"], hub=rig["hub"]), "fuzz")
    pubs = {topic.name: transport.publisher(topic) for topic, _ in TARGETS}
    try:
        assert watch.wait_mode({"RUN"}, 90), stop_and_report(proc, rig)
        assert leader.wait(lambda s: s.header.source == "leader" and pressing_into_the_wall(leader, s), 60)
        pids = {name: child_pid(rig, name) for name in ("leader", "haptics", "inference", "logger")}
        yield {**rig, "proc": proc, "pubs": pubs, "pids": pids, "model": model, "watch": watch}
    finally:
        transport.close()
        watch.close()
        leader.close()
        rig["output"] = stop(proc)


sent = {"n": 0}


@settings(max_examples=CASES, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_hostile_messages(rig, data):
    topic, cls = data.draw(st.sampled_from(TARGETS))
    msg = data.draw(messages(cls))
    body = msgpack.unpackb(msg.encode(), raw=False)
    if data.draw(st.booleans()):
        body = mutated(body, data)
    rig["pubs"][topic.name].put_raw(msgpack.packb(body, use_bin_type=True))
    sent["n"] += 1


def test_the_wire_held_and_nothing_crashed(rig):
    assert sent["n"] >= CASES
    # Every process is the one that started: none crashed and was restarted.
    for name, pid in rig["pids"].items():
        assert pid and os.path.exists(f"/proc/{pid}"), f"{name} died"
    watch = rig["watch"]
    assert wait_for(lambda: watch.mode() is not None and watch.last.header.source == "supervisor", 10)
    wire = LeaderWire(rig["out"] / "leader_wire.log", rig["model"].gravity)
    safety = SafetyConfig()
    feedback_clamp, wire_clamp = np.array(safety.torque_clamp_nm), np.array(safety.wire_clamp_nm)
    rate, max_dt = 60.0, 0.01                               # [haptics] rate_limit_nm_per_s; the leader's dt bound
    assert len(wire.commands) > 8 * 1000
    for i in range(8):
        mapping = motor_type(wire.motor_types[i])
        # Two steps of the frame's torque quantisation, and the clock: the leader's dt is taken
        # at the top of its cycle, the log's when the cycle's first frame goes out, some ms
        # apart on a busy machine (2.5 ms seen in CI on 2026-12-25, under this test's flood).
        # So the allowance reads the log's gap plus that skew, but never more than the leader's
        # own dt bound: a stalled loop still gains nothing, exactly.
        quantisation = 2 * quantisation_step(-mapping.t_max, mapping.t_max, 12)
        tol, skew_s = quantisation + rate * 0.002, 0.005
        previous = None
        for t, cmd, feedback in wire.joint(i):
            assert cmd.kp == 0 and cmd.kd == 0, (i, cmd)      # the leader is torque-only
            assert abs(cmd.t) <= wire_clamp[i] + tol, (i, t, cmd.t)
            if feedback is None:
                continue
            assert abs(feedback) <= feedback_clamp[i] + tol, (i, t, feedback)
            if previous is not None:
                t0, fb0 = previous
                allowance = rate * min(t - t0 + skew_s, max_dt) + quantisation
                assert min(fb0, 0) - allowance <= feedback <= max(fb0, 0) + allowance, (i, t, fb0, feedback)
            previous = (t, feedback)
