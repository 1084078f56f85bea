"""Fault handling of the whole rig, read off the leader's wire torque (JointState.tau_cmd: what
the leader last put in its MIT frames, published every other loop cycle here): e-stop, a hung
inference, a predictor producing garbage. Every wait is on a condition, bounded."""

import os
import signal
import subprocess
import sys
import time

import pytest

from hw_core import topics
from hw_core.robot.model import RobotModel
from hw_core.transport import Transport, TransportConfig
from tests.helpers import wait_for
from tests.rig import REPO, LeaderWatch, pressing_into_the_wall, StatusWatch, child_pid, make_rig, start_rig, stop, stop_and_report

pytestmark = pytest.mark.timeout(240)

PRESSING = """
[rig]
processes = ["leader", "haptics", "inference", "logger"]
[safety]
startup_grace_s = 30.0
[leader]
device = "emulated"
publish_hz = 250.0
[leader.hand]
script = "press"
press_joint = "joint4"
press_offset_rad = 0.4
press_start_s = 1.0
press_ramp_s = 1.0
press_hold_s = 120.0
[inference]
predictor = "virtual_wall"
[inference.virtual_wall]
joint = "joint4"
position_rad = 1.35
stiffness_nm_per_rad = {stiffness}
"""


class PredictionWatch:
    def __init__(self, rig):
        self.predictions = []
        self.transport = Transport(TransportConfig(rig=rig["rig"], hub=rig["hub"]), "test-predictions")
        self.transport.on_message(topics.WORLD_PREDICTION, self.predictions.append)

    def close(self):
        self.transport.close()


class FirstEstop:
    """The stamp of the first ESTOP status the supervisor publishes."""

    def __init__(self, rig):
        self.stamps = []
        self.transport = Transport(TransportConfig(rig=rig["rig"], hub=rig["hub"]), "test-estop")
        self.transport.on_message(topics.SUPERVISOR_STATUS,
                                  lambda s: self.stamps.append(s.header.stamp_ns) if s.mode == "ESTOP" else None)

    def wait(self):
        assert wait_for(lambda: self.stamps, 5)
        return self.stamps[0]

    def close(self):
        self.transport.close()


def pressing_rig(tmp_path, name, stiffness=20.0):
    rig = make_rig(tmp_path, PRESSING.format(stiffness=stiffness), name)
    proc = start_rig(rig)
    watch, leader = StatusWatch(rig), LeaderWatch(rig, RobotModel.load("body"))
    return rig, proc, watch, leader


def test_estop_zeroes_the_feedback_on_the_wire_at_once_and_is_confirmed(tmp_path):
    rig, proc, watch, leader = pressing_rig(tmp_path, "estop")
    first_estop = FirstEstop(rig)
    try:
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        assert leader.wait(lambda s: pressing_into_the_wall(leader, s), 60), stop(proc)
        estop = subprocess.run([sys.executable, "-m", "tools.cli", "estop", "--task", str(rig["config"])],
                               cwd=REPO, capture_output=True, text=True, timeout=60)
        assert estop.returncode == 0 and "the rig is in ESTOP" in estop.stdout, estop
        estop_ns = first_estop.wait()                # the supervisor published ESTOP (it acted)
        assert leader.wait(lambda s: s.header.stamp_ns > estop_ns + 0.5e9, 10)
    finally:
        output = stop(proc)
        watch.close()
        leader.close()
        first_estop.close()
    just_before = [leader.feedback(s) for s in leader.states
                   if estop_ns - 100e6 < s.header.stamp_ns < estop_ns]
    assert just_before and max(just_before) > 0.5, output     # feedback was being felt
    after = leader.since(estop_ns)
    first_zero = next(s for s in after if leader.feedback(s) < 0.05)
    latency_ms = (first_zero.header.stamp_ns - estop_ns) / 1e6
    # From its first clean cycle on, every cycle the leader runs carries no feedback: the e-stop
    # latches. How soon that cycle comes (≤ 20 ms here when the machine is quiet) is a figure of
    # `hapticworld bench faults`, not of a test: on two loaded cores the status's hop to the
    # leader alone has taken 25 ms. Within one world step all the same: fresh feedback keeps
    # streaming from haptics, so only the e-stop path itself can zero it this soon.
    assert latency_ms < 100.0, (latency_ms, output)
    assert all(leader.feedback(s) < 0.05 for s in after if s.header.stamp_ns >= first_zero.header.stamp_ns), output


def test_a_hung_inference_leaves_no_predicted_torque_on_the_wire(tmp_path):
    rig, proc, watch, leader = pressing_rig(tmp_path, "hang")
    predictions = PredictionWatch(rig)
    pid = None
    try:
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        assert leader.wait(lambda s: pressing_into_the_wall(leader, s), 60), stop(proc)
        pid = child_pid(rig, "inference")
        os.kill(pid, signal.SIGSTOP)
        assert leader.wait(lambda s: s.header.stamp_ns > predictions.predictions[-1].header.stamp_ns + 1e9, 10)
        last_prediction_ns = predictions.predictions[-1].header.stamp_ns
        assert watch.wait_mode({"SAFE"}, 10)         # a hung process: heartbeat late
    finally:
        if pid:
            os.kill(pid, signal.SIGCONT)
        output = stop(proc)
        watch.close()
        leader.close()
        predictions.close()
    after = leader.since(last_prediction_ns)
    # One world step plus the staleness limit (150 ms) after the last prediction, and the hops
    # from haptics to the leader's next cycle: every cycle from then on carries no feedback.
    later = [s for s in after if last_prediction_ns + 170e6 < s.header.stamp_ns < last_prediction_ns + 1e9]
    assert later and max(leader.feedback(s) for s in later) < 0.05, output


def test_a_predictor_producing_garbage_is_refused_and_drives_the_rig_to_safe(tmp_path):
    # The stiffest wall allowed, 2.2 rad deep, asks for ~1100 N·m: beyond the message bound.
    rig = make_rig(tmp_path, PRESSING.format(stiffness=500.0).replace("position_rad = 1.35", "position_rad = -1.0"),
                   "garbage")
    proc = start_rig(rig)
    watch = StatusWatch(rig)
    try:
        assert watch.wait_mode({"SAFE"}, 60), stop_and_report(proc, rig)
        assert watch.wait_for_reason("predictor virtual_wall: joint4", 30), watch.last
        pid = child_pid(rig, "inference")
        assert not watch.wait_mode({"RUN"}, 2.0)
        assert child_pid(rig, "inference") == pid     # the process stayed up
        names = list(watch.last.process_names)
        assert watch.last.process_restarts[names.index("inference")] == 0
    finally:
        output = stop(proc)
        watch.close()
    log = (rig["out"] / "logs" / "inference.log").read_text()
    assert "not published: predictor virtual_wall: joint4 τ̂ =" in log, output


def test_supervisor_death_fades_feedback_then_ramps_gravity_out_on_the_wire(tmp_path):
    from hw_core.can.emulator_server import read_wire_log
    from hw_core.can.motor import openarm_v10_motors
    from hw_core.can.protocol import SpecialCommand, decode_mit_command

    body = PRESSING.format(stiffness=20.0).replace('publish_hz = 250.0', 'publish_hz = 250.0\nwire_log = "leader_wire.log"')
    rig = make_rig(tmp_path, body, "orphan")
    proc = start_rig(rig)
    watch, leader = StatusWatch(rig), LeaderWatch(rig, RobotModel.load("body"))
    try:
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        assert leader.wait(lambda s: pressing_into_the_wall(leader, s), 60), stop(proc)
        leader_pid = child_pid(rig, "leader")
        # Timed before the kill: the supervisor dies no earlier. Timed after the wait, a loaded
        # machine's slow wait made the leader's 0.7 s of fade and ramp look shorter than it was.
        killed_s = time.time()
        proc.kill()                                   # the supervisor dies (SIGKILL)
        proc.wait(10)
        assert wait_for(lambda: not os.path.exists(f"/proc/{leader_pid}"), 15), "arm_can did not exit"
    finally:
        watch.close()
        leader.close()
        stop(proc)
    motors = {m.send_id: m for m in openarm_v10_motors()}
    frames = [(t, f) for t, f in read_wire_log(rig["out"] / "leader_wire.log") if t > killed_s - 0.05]
    def special(f):  # enable / disable / zero / clear: FF×7 then the command byte
        return f.data[:7] == b"\xff" * 7

    disables = {f.arbitration_id for _, f in frames if special(f) and f.data[7] == SpecialCommand.DISABLE}
    mit = [(t, f.arbitration_id, decode_mit_command(f, motors[f.arbitration_id].motor_type).t)
           for t, f in frames if f.arbitration_id in motors and not special(f)]
    by_motor = {i: [(t, tau) for t, j, tau in mit if j == i] for i in motors}
    for send_id, series in by_motor.items():
        times = [t for t, _ in series]
        torques = [tau for _, tau in series]
        # The leader kept its loop going through the fade (0.2 s) and the ramp (0.5 s) …
        assert times[-1] - killed_s > 0.6, (motors[send_id].name, times[-1] - killed_s)
        # … without a step the hand would feel. Bound, however late a cycle comes: feedback
        # grows at most at the 60 N·m/s rate limit (until the SIGTERM lands) and fades out over
        # 0.2 s (≤ 6 N·m / 0.2 s = 30 N·m/s), gravity ramps out over 0.5 s (≤ 20 N·m/s) and
        # changes as the pressed arm moves; plus 0.1 N·m for the leader's clock against the log's.
        for (t0, a), (t1, b) in zip(series, series[1:]):
            assert abs(b - a) <= 120.0 * (t1 - t0) + 0.1, (motors[send_id].name, t1 - killed_s, a, b)
        assert abs(torques[-1]) < 0.1, (motors[send_id].name, torques[-1])
    # … while holding gravity compensation during the fade: the joint that carries the most
    # gravity still has most of its torque 0.15 s after the supervisor died.
    heaviest = max(by_motor, key=lambda i: abs(by_motor[i][0][1]))
    at_kill = by_motor[heaviest][0][1]
    during_fade = next(tau for t, tau in by_motor[heaviest] if t > killed_s + 0.15)
    assert abs(during_fade) > 0.5 * abs(at_kill), (at_kill, during_fade)
    assert disables == set(motors)                    # and then every motor was disabled


def test_missed_deadlines_fade_feedback_off_the_wire_then_reach_safe(tmp_path):
    rig, proc, watch, leader = pressing_rig(tmp_path, "misses")
    modes = []
    pid = None
    try:
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        assert leader.wait(lambda s: pressing_into_the_wall(leader, s), 60), stop(proc)
        pid = child_pid(rig, "inference")
        transport = watch.transport
        transport.on_message(topics.SUPERVISOR_STATUS,
                             lambda s: modes.append((s.header.stamp_ns, s.mode, s.reason)))
        # Inference answers late, not never: stopped 250 ms in every 300 (its heartbeat stays
        # within the hung limit), so deadlines are missed in a row.

        def safe_for_misses():
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.25)
            os.kill(pid, signal.SIGCONT)
            time.sleep(0.05)
            return any(m == "SAFE" and r.startswith("deadline misses for") for _, m, r in modes)
        assert wait_for(safe_for_misses, 20, interval_s=0.0), modes[-10:]
    finally:
        if pid:
            os.kill(pid, signal.SIGCONT)
        output = stop(proc)
        watch.close()
        leader.close()
    # SAFE by the misses' own rule, after DEGRADED, by the supervisor's account of how long the
    # misses went on (a heartbeat late under load may have shown SAFE in between).
    safe_ns, _, reason = next(x for x in modes if x[1] == "SAFE" and x[2].startswith("deadline misses for"))
    assert float(reason.split()[3]) >= 1.0, reason                 # safe_after_degraded_s = 1 s
    # The stretch without RUN that ended there began with DEGRADED.
    stretch = []
    for t, m, _ in reversed([x for x in modes if x[0] < safe_ns]):
        if m not in ("DEGRADED", "SAFE"):
            break
        stretch.append((t, m))
    degraded_ns = next(t for t, m in reversed(stretch) if m == "DEGRADED")
    # From DEGRADED on, feedback fades off the wire within the fade (0.2 s) and stays off.
    after = [s for s in leader.since(degraded_ns + 0.25e9) if s.header.stamp_ns < safe_ns]
    assert after and max(leader.feedback(s) for s in after) < 0.05, output
