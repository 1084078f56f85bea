"""The haptic loop as real processes: emulated leader, haptics, inference, supervisor, logger."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hw_core.data.episode_reader import read_episode
from hw_core.robot.model import RobotModel
from tests.helpers import wait_for
from tests.rig import REPO, LeaderWatch, pressing_into_the_wall, StatusWatch, child_pid, make_rig, start_rig, stop, stop_and_report

pytestmark = pytest.mark.timeout(240)

WALL_Q4 = 1.35
PRESS = """
[rig]
processes = ["leader", "haptics", "inference", "logger"]
[safety]
startup_grace_s = 30.0
[feedback]
enabled = {feedback}
[leader]
device = "emulated"
[leader.hand]
script = "press"
press_joint = "joint4"
press_offset_rad = 0.4
press_start_s = {start}
press_ramp_s = 1.0
press_hold_s = 3.0
[inference]
predictor = "virtual_wall"
[inference.virtual_wall]
joint = "joint4"
position_rad = 1.35
stiffness_nm_per_rad = 20.0
"""


def leader_states(out):
    (path,) = sorted(out.glob("*.mcap"))
    return [body for _, body in read_episode(path).messages("/leader/state")]


def run_press(tmp_path, feedback: bool, name: str):
    # The press starts 6 s after the leader is enabled: by then the rig is in RUN.
    rig = make_rig(tmp_path, PRESS.format(feedback=str(feedback).lower(), start=6.0), name)
    proc = start_rig(rig, duration=26)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode == 0, output
    q4 = np.array([s["q"][3] for s in leader_states(rig["out"])])
    return float(np.max(q4) - WALL_Q4), output


def test_feedback_reduces_penetration_into_the_contact(tmp_path):
    without, out_off = run_press(tmp_path, False, "off")
    with_feedback, out_on = run_press(tmp_path, True, "on")
    assert without > 0.15, out_off                    # the hand really presses into the wall
    assert with_feedback < 0.7 * without, (with_feedback, without, out_on)


def test_sigkill_haptics_leaves_gravity_compensation_only(tmp_path):
    # The leader's loop real-time, as for a real arm ([leader] realtime_priority).
    rig = make_rig(tmp_path, PRESS.format(feedback="true", start=1.0).replace(
        "press_hold_s = 3.0", "press_hold_s = 60.0").replace(
        'device = "emulated"\n', 'device = "emulated"\nrealtime_priority = 10\n', 1), "kill")
    proc = start_rig(rig)
    try:
        watch, leader = StatusWatch(rig), LeaderWatch(rig, RobotModel.load("body"))
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        # Where it is permitted (root: this machine), the loop's thread runs SCHED_FIFO.
        loop_thread_fifo = os.sched_getscheduler(child_pid(rig, "leader")) & 0xFF == os.SCHED_FIFO
        assert loop_thread_fifo or os.geteuid() != 0
        # The hand presses into the wall and feedback is felt (waited for, not slept for).
        assert leader.wait(lambda s: pressing_into_the_wall(leader, s), 60), stop(proc)
        os.kill(child_pid(rig, "haptics"), signal.SIGKILL)
        killed_ns = time.time_ns()
        assert leader.wait(lambda s: s.header.stamp_ns > killed_ns + 1.5e9, 30), stop(proc)
        watch.close()
        leader.close()
    finally:
        output = stop(proc)
    staleness_ns = 50e6
    states = leader.states
    # The killed process's last command: the newest step in any state up to the staleness
    # limit after the kill (one may still have been on its way when the signal landed).
    last_step = max(s.feedback_step for s in states if s.header.stamp_ns < killed_ns + staleness_ns)
    before = [leader.feedback(s) for s in states if killed_ns - 1e9 < s.header.stamp_ns < killed_ns]
    # Once stale, it is never applied. The supervisor restarts haptics after 0.5 s; a command
    # of the new process (a newer step) may be felt again.
    after = [leader.feedback(s) for s in states
             if killed_ns + staleness_ns + 5e6 < s.header.stamp_ns < killed_ns + 1.5e9
             and s.feedback_step <= last_step]
    assert before and max(before) > 0.5, output       # feedback was being felt
    assert after and max(after) < 0.05, output        # gravity compensation only


def test_motor_fault_latches_until_the_operator_clears_it(tmp_path):
    rig = make_rig(tmp_path, """
[rig]
processes = ["leader", "logger"]
[leader]
device = "emulated"
[leader.fault]
kind = "over_temperature"
motor = "joint3"
after_s = 3.0
""", "fault")
    proc = start_rig(rig)
    try:
        watch = StatusWatch(rig)
        assert watch.wait_mode({"RUN"}, 60), stop_and_report(proc, rig)
        assert watch.wait_mode({"SAFE"}, 15)
        reason, fault = watch.last.reason, watch.last.fault
        assert "joint3 (DM4340, id 0x03)" in fault and "over-temperature (0xB)" in fault, fault
        assert "hapticworld fault clear" in reason and not watch.last.arms_enable
        # Nothing re-enables the arm by itself: the mode stays SAFE and the fault latched for
        # longer than the process manager's longest backoff would have taken to restart it.
        assert not watch.wait_mode({"RUN", "STARTING"}, 9.0), watch.last
        assert watch.last.fault == fault and watch.last.process_restarts == (0, 0)
        cleared = subprocess.run([sys.executable, "-m", "tools.cli", "fault", "clear", "--task",
                                  str(rig["config"])], cwd=REPO, capture_output=True, text=True,
                                 timeout=60)
        assert cleared.returncode == 0 and "no fault latched" in cleared.stdout, cleared
        assert watch.wait_mode({"RUN"}, 15), watch.last       # re-enabled after the clear
        watch.close()
    finally:
        output = stop(proc)
    log = (rig["out"] / "logs" / "leader.log").read_text()
    assert "motors disabled until the operator clears the fault" in log, log
    assert log.count("leader enabled") == 2, log               # once at start, once after the clear


def test_phase1_teleop_records_play_data(tmp_path):
    rig = make_rig(tmp_path, """
[rig]
processes = ["camera", "leader", "follower", "logger"]
[camera]
width = 64
height = 64
[follower.wall]
enabled = true
joint = "joint4"
position_rad = 1.25
""", "teleop")
    proc = start_rig(rig, duration=14)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode == 0, output
    (path,) = sorted(rig["out"].glob("*.mcap"))
    ep = read_episode(path)
    for topic in ("/camera/head/image", "/leader/state", "/follower/state"):
        assert ep.topics()[topic].count > 20, (topic, output)
    leader = np.array([b["q"] for _, b in ep.messages("/leader/state")])
    follower = [b for _, b in ep.messages("/follower/state")]
    q = np.array([b["q"] for b in follower])
    tau = np.array([b["tau"] for b in follower])
    assert np.ptp(leader[:, 3]) > 0.2                  # the operator's hand moves the leader
    assert np.ptp(q[:, 3]) > 0.1                       # the follower copies it
    assert q[:, 3].max() < 1.25 + 0.15                 # … and is stopped by the wall
    assert tau[:, 3].max() > 3.0                       # pushing into it shows in the torque
