"""An emulated arm in another process (`[leader] emulator = "process"`): the arm's motor bus
talks to it over a `udp_loopback` python-can bus, as it would to a real adapter.

Behaviour only (no timing): it enables, reads states and renders torque; its wire log; it dies
with its arm; a child that cannot start and a config that cannot work say what to fix. Every
wait is on a condition and bounded."""

import os
import re
import time

import can
import numpy as np
import pytest

from hw_core.arm.device import emulator_process, open_arm
from hw_core.can.bus import UDP_LOOPBACK, BusConfig, BusOpenError, LoopbackUdpBus, open_can_port
from hw_core.can.emulator_server import read_wire_log
from hw_core.can.protocol import Frame, decode_feedback
from hw_core.config import ArmSection, ConfigError, HandConfig, load_task
from hw_core.robot.model import RobotModel
from tests.helpers import wait_for

pytestmark = pytest.mark.timeout(180)

JOINT4 = 3


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie not yet reaped by its parent counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_the_loopback_bus_carries_frames_both_ways_and_only_from_its_peer():
    server = LoopbackUdpBus("0", serve=True)                   # the emulator's end: any free port
    host = open_can_port(BusConfig(UDP_LOOPBACK, str(server.port), fd=True))   # as a MotorBus opens it
    stranger = LoopbackUdpBus(str(server.port))
    try:
        host.send(Frame(0x05, b"\x7f\xff\x7f\xf0\x00\x00\x08\x00"))
        got = wait_for(lambda: server.recv(0.05), 5)
        assert (got.arbitration_id, bytes(got.data), got.is_fd, got.bitrate_switch) == (
            0x05, b"\x7f\xff\x7f\xf0\x00\x00\x08\x00", True, True)
        # The serving end's answers go to the sender, together, once it next waits for a frame.
        server.send(can.Message(arbitration_id=0x15, data=b"\x09", is_extended_id=False))
        server.send(can.Message(arbitration_id=0x16, data=bytes(8), is_extended_id=False, is_fd=True))
        assert host.recv(0.2) is None
        assert server.recv(0.0) is None                                  # it waits: out they go
        assert wait_for(lambda: host.recv(0.05), 5) == Frame(0x15, b"\x09")
        assert not host.last_fd
        assert host.recv(0.0) == Frame(0x16, bytes(8)) and host.last_fd   # in the same datagram
        # Another socket of this machine speaking to the emulator gets its answers; the host
        # never takes them for its motors'.
        stranger.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        assert wait_for(lambda: server.recv(0.05), 5) is not None
        server.send(can.Message(arbitration_id=0x11, data=b"", is_extended_id=False))
        server.recv(0.0)
        assert wait_for(lambda: stranger.recv(0.05), 5) is not None
        assert host.recv(0.2) is None
    finally:
        host.shutdown()
        for bus in (server, stranger):
            bus.shutdown()


def test_an_arm_emulated_in_another_process_enables_reads_its_state_and_renders_torque(tmp_path):
    model = RobotModel.load("body")
    arm = ArmSection(emulator="process", wire_log="wire.log", hand=HandConfig(script="none"))
    with open_arm("leader", arm, "body", run_dir=tmp_path) as opened:
        assert opened.emulator is None and opened.emulator_process is not None  # nothing emulated here
        child = opened.emulator_process
        assert _alive(child.pid)
        motors = opened.motors
        motors.enable()
        assert all(m.state == 1 for m in motors.motors)                   # every motor enabled
        q, _, _ = motors.state_arrays()
        assert q.shape == (8,) and np.all(np.isfinite(q))

        # Gravity compensation plus 2 N·m on joint4: the motors report the torque they apply
        # (what the host sent, to the 12-bit quantisation), and joint4 moves with it.
        start_q4 = q[JOINT4]

        def pushed():
            q, dq, tau = (np.asarray(a) for a in motors.state_arrays())
            wire = model.gravity(q)
            wire[JOINT4] += 2.0
            motors.send_torques(wire)
            time.sleep(0.002)  # about a CAN cycle, so the emulated arm moves between commands
            return abs(tau[JOINT4] - wire[JOINT4]) < 0.05 and abs(q[JOINT4] - start_q4) > 0.05
        assert wait_for(pushed, 30, interval_s=0.0), motors.state_arrays()
        assert all(m.bad_frames == 0 for m in motors.motors)
    # Closed: the motors were disabled (the last frames on the wire), and the child is gone.
    assert wait_for(lambda: not _alive(child.pid), 10)
    frames = [f for _, f in read_wire_log(tmp_path / "wire.log")]
    sent_disable = {f.arbitration_id for f in frames if f.data == b"\xff" * 7 + b"\xfd"}
    assert sent_disable == set(range(1, 9))
    answers = [decode_feedback(f, "DM4310") for f in frames if f.arbitration_id == 0x18]
    assert answers[-1].state == 0                                        # the gripper says disabled


def test_the_emulator_process_dies_with_its_arm_process(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "host.py"
    script.write_text(
        "import sys, time\n"
        "from hw_core.arm.device import open_arm\n"
        "from hw_core.config import ArmSection\n"
        "with open_arm('leader', ArmSection(emulator='process'), 'body') as arm:\n"
        "    print(arm.emulator_process.pid, flush=True)\n"
        "    time.sleep(120)\n")
    from hw_core.paths import REPO_ROOT

    host = subprocess.Popen([sys.executable, str(script)], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)))
    try:
        line = host.stdout.readline()                 # bounded by the test's timeout
        child = int(line)
        assert _alive(child)
        host.kill()                                   # SIGKILL: no cleanup code runs in the host
        host.wait(10)
        assert wait_for(lambda: not _alive(child), 10), "the emulator outlived its arm process"
    finally:
        if host.poll() is None:
            host.kill()
            host.wait(10)


def test_a_child_that_cannot_start_says_so():
    broken = ArmSection(emulator="process", hand=HandConfig(script="no-such-script"))  # its config fails there
    with pytest.raises(BusOpenError, match=r"emulated arm's process exited with code 2 before its bus was open"):
        with emulator_process("leader", broken, "body"):
            pass


@pytest.mark.parametrize("body, key, fix", [
    ('[leader]\nemulator = "elsewhere"\n', r"\[leader\] emulator", "not one of in_process, process"),
    ('[leader]\ndevice = "real"\nchannel = "can0"\nemulator = "process"\n', r"\[leader\] emulator",
     'set device = "emulated"'),
    ('[follower]\nemulator = "process"\n[follower.fault]\nkind = "late"\n', r"\[follower.fault\] kind",
     r'set \[follower\] emulator = "in_process"'),
])
def test_config_errors_name_the_key_and_the_fix(tmp_path, body, key, fix):
    path = tmp_path / "t.toml"
    path.write_text(body)
    with pytest.raises(ConfigError, match=key) as caught:
        load_task(str(path))
    assert re.search(fix, str(caught.value)), caught.value


def test_a_wrong_type_motor_is_refused_by_an_emulator_in_another_process_too():
    from hw_core.can.bus import MotorMismatch
    from hw_core.config import FaultConfig

    arm = ArmSection(emulator="process", fault=FaultConfig(kind="wrong_type", motor="joint4"))
    with open_arm("leader", arm, "body") as opened:
        with pytest.raises(MotorMismatch, match=r"joint4 \(DM4340, id 0x04\): register TMAX \(23\) reads 10"):
            opened.motors.enable()


def test_the_leader_process_renders_the_wall_on_an_arm_emulated_in_another_process(tmp_path):
    """End to end as processes: arm_can (leader) starts its emulator, enables once the rig is
    up, and the hand pressing into the virtual wall feels it (haptics → leader → the wire →
    the emulated motors); an emulator that dies is a latched fault and a restarted arm with a
    fresh emulator; stopping the rig stops the emulator too."""
    import signal
    import subprocess

    from tests.rig import LeaderWatch, StatusWatch, child_pid, make_rig, pressing_into_the_wall, start_rig, stop, stop_and_report

    def emulators_of(arm_pid):
        return subprocess.run(["pgrep", "-P", str(arm_pid), "-f", "processes.arm_emulator"],
                              capture_output=True, text=True).stdout.split()

    rig = make_rig(tmp_path, """
[rig]
processes = ["leader", "haptics", "inference"]
[safety]
startup_grace_s = 30.0
[leader]
device = "emulated"
emulator = "process"
[leader.hand]
script = "press"
press_joint = "joint4"
press_offset_rad = 0.4
press_start_s = 1.0
press_ramp_s = 1.0
press_hold_s = 60.0
[inference]
predictor = "virtual_wall"
[inference.virtual_wall]
joint = "joint4"
position_rad = 1.35
stiffness_nm_per_rad = 20.0
""", "emuproc")
    proc = start_rig(rig)
    watch = leader = None
    try:
        watch, leader = StatusWatch(rig), LeaderWatch(rig, RobotModel.load("body"))
        assert watch.wait_mode({"RUN"}, 90), stop_and_report(proc, rig)
        state = leader.wait(lambda s: s.enabled and pressing_into_the_wall(leader, s), 60)
        assert state is not None, stop(proc)
        arm_pid = child_pid(rig, "leader")
        emulators = emulators_of(arm_pid)
        assert len(emulators) == 1, emulators
        # The emulator dies: the arm faults (its motors are silent), ends, and the supervisor
        # restarts it with an emulator of its own.
        os.kill(int(emulators[0]), signal.SIGKILL)
        assert watch.wait_for_reason("fault latched: leader:", 30), watch.last
        restarted = wait_for(lambda: (child_pid(rig, "leader") or arm_pid) != arm_pid
                             and emulators_of(child_pid(rig, "leader")), 60)
        assert restarted and restarted != emulators, stop(proc)
    finally:
        for watcher in (watch, leader):
            if watcher is not None:
                watcher.close()
        output = stop(proc)
    assert wait_for(lambda: not _alive(int(restarted[0])), 20), output
    log = (rig["out"] / "logs" / "leader.log").read_text()
    assert "leader enabled on udp_loopback:" in log and f"(emulated in process {emulators[0]})" in log, log
    assert "the emulated arm's process (pid" in log and "ended with code -9" in log, log


def test_an_emulator_process_that_dies_is_a_silent_arm_and_says_it_has_ended():
    import signal

    from hw_core.can.bus import MotorsNotAnswering

    with open_arm("leader", ArmSection(emulator="process"), "body") as opened:
        motors, child = opened.motors, opened.emulator_process
        motors.enable()
        motors.send_torques([0.0] * 8)
        assert child.exited() is None
        os.kill(child.pid, signal.SIGKILL)
        assert wait_for(lambda: child.exited() is not None, 10)
        with pytest.raises(MotorsNotAnswering, match="no feedback for"):
            wait_for(lambda: motors.send_torques([0.0] * 8) and False, 10, interval_s=0.001)
        assert child.exited() == -signal.SIGKILL           # what arm_can checks, to end and be restarted


def test_a_follower_emulated_in_another_process_tracks_a_pd_command():
    from hw_core.can.protocol import MitCommand

    with open_arm("follower", ArmSection(emulator="process"), "body") as opened:
        motors = opened.motors
        motors.enable()
        q0, _, _ = motors.state_arrays()
        target = q0.copy()
        target[JOINT4] += 0.2
        model = RobotModel.load("body")

        def tracked():
            q, _, _ = motors.state_arrays()
            g = model.gravity(q)
            motors.send_mit([MitCommand(p=float(p), kp=40.0, kd=1.0, t=float(t)) for p, t in zip(target, g)])
            time.sleep(0.002)
            return abs(q[JOINT4] - target[JOINT4]) < 0.03
        assert wait_for(tracked, 30, interval_s=0.0), (motors.state_arrays()[0], target)
