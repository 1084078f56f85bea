"""MotorBus against the emulated arm: over python-can `virtual` in this process (the emulator
served in a thread), and `can emulate` + `can scan` across processes over `udp_multicast`
inside a private network namespace.

Every wait is bounded; nothing asserts on how long anything took.
"""

import json
import math
import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from hw_core.can.bus import ArmConfig, BusConfig, MotorBus, MotorFault, MotorMismatch, MotorsNotAnswering
from hw_core.can.emulator import ArmEmulator, RigidJointsPlant
from hw_core.can.emulator_server import EmulatedBus
from hw_core.can.protocol import MitCommand, MotorState, Register

REPO = Path(__file__).resolve().parents[1]

# Generous deadlines: a healthy emulator answers at once, so they only matter for silent motors,
# and a loaded test machine must not turn into missed feedback.
ARM = ArmConfig(feedback_deadline_s=0.2, silence_limit_s=0.5, reply_timeout_s=0.2)
HOLD = [MitCommand(p=0.0, kp=5.0, kd=0.5)] * 8  # a gentle hold at zero


@pytest.fixture
def emulated():
    with EmulatedBus(ArmEmulator(RigidJointsPlant())) as emulated:
        yield emulated
        assert emulated.server.error is None


def all_disabled(emu: ArmEmulator) -> bool:
    with emu.lock:
        return not any(m.enabled for m in emu.motors)


def run_until(condition, mb: MotorBus, commands=HOLD, max_s=20.0):
    """Send `commands` until condition() holds, for at most max_s seconds.

    Bounded in time, not in cycles: the emulated arm moves with the clock, so on a fast
    machine a few hundred cycles can pass before the joints have had time to settle.
    """
    deadline = time.monotonic() + max_s
    while not condition() and time.monotonic() < deadline:
        mb.send_mit(commands)


# --- round trips on python-can virtual ----------------------------------------------------------


def test_round_trip_over_virtual_bus(emulated):
    emu = emulated.emulator
    target = [MitCommand(p=0.2, kp=30.0, kd=2.0)] * 8
    with MotorBus(emulated.bus_config, ARM) as mb:
        mb.enable()
        assert [m.state for m in mb.motors] == [MotorState.ENABLED] * 8
        with emu.lock:
            assert all(m.enabled for m in emu.motors)
        feedbacks = mb.send_mit(target)
        assert all(fb is not None and fb.state is MotorState.ENABLED for fb in feedbacks)
        run_until(lambda: np.allclose(mb.state_arrays()[0], 0.2, atol=0.01), mb, target)
        q, dq, tau = mb.state_arrays()
        assert np.allclose(q, 0.2, atol=0.01), q
        for m in mb.motors:
            # one command -> one feedback (answered in time, or counted as missed)
            assert m.commands_sent == m.feedbacks_received + m.missed_feedbacks
            assert m.feedbacks_received > 0 and m.bad_frames == 0
    assert all_disabled(emu)  # disabled on exit


def test_torque_commands_reach_the_motors(emulated):
    emu = emulated.emulator
    with MotorBus(emulated.bus_config, ARM) as mb:
        mb.enable()
        tau = [1.0, -1.0, 0.5, -0.5, 0.2, -0.2, 0.1, -0.1]
        feedbacks = mb.send_torques(tau)
        for fb, t, m in zip(feedbacks, tau, mb.motors):
            step = 2 * m.config.limits.t_max / 4095
            assert fb.t == pytest.approx(t, abs=2 * step)  # truncated once each way
        with emu.lock:
            assert [m.command.t for m in emu.motors] == pytest.approx(tau, abs=0.03)


def test_context_manager_disables_on_an_exception(emulated):
    with pytest.raises(KeyboardInterrupt):
        with MotorBus(emulated.bus_config, ARM) as mb:
            mb.enable()
            mb.send_mit(HOLD)
            raise KeyboardInterrupt
    assert all_disabled(emulated.emulator)


def test_nan_is_rejected_before_anything_is_sent(emulated):
    with MotorBus(emulated.bus_config, ARM) as mb:
        mb.enable()
        sent_before = [m.commands_sent for m in mb.motors]
        with pytest.raises(ValueError):
            mb.send_mit(HOLD[:7] + [MitCommand(t=math.nan)])
        assert [m.commands_sent for m in mb.motors] == sent_before
        with pytest.raises(ValueError):
            mb.send_mit(HOLD[:3])  # one command per motor


def test_send_before_enable_is_refused(emulated):
    with MotorBus(emulated.bus_config, ARM) as mb:
        with pytest.raises(RuntimeError, match="enable"):
            mb.send_mit(HOLD)


# --- enable report, faults, silence, command timeout --------------------------------------------


def test_enable_names_the_motor_that_does_not_answer(emulated):
    emu = emulated.emulator
    with emu.lock:
        emu.motor("joint5").silent = True
    with MotorBus(emulated.bus_config, ARM) as mb:
        with pytest.raises(MotorsNotAnswering) as caught:
            mb.enable()
        assert caught.value.motors == ("joint5",)
        assert caught.value.codes == (None,)
        message = str(caught.value)
        assert "joint5 (DM4310, id 0x05, feedback id 0x15)" in message and "no answer" in message
        assert "joint4" not in message and "joint6" not in message
        assert not mb.enabled
    assert all_disabled(emu)  # the ones that did enable were disabled again


def test_enable_reports_a_motor_already_in_error(emulated):
    emu = emulated.emulator
    with emu.lock:
        emu.motor("joint2").inject_fault(MotorState.UNDER_VOLTAGE)
    with MotorBus(emulated.bus_config, ARM) as mb:
        with pytest.raises(MotorFault, match=r"joint2 \(DM8009, id 0x02\): under-voltage \(0x9\)") as caught:
            mb.enable()
        assert caught.value.codes == (MotorState.UNDER_VOLTAGE,)
    assert all_disabled(emu)


def test_motor_fault_disables_everything_and_names_motor_and_code(emulated):
    emu = emulated.emulator
    with MotorBus(emulated.bus_config, ARM) as mb:
        mb.enable()
        mb.send_mit(HOLD)
        with emu.lock:
            emu.motor("joint3").inject_fault(MotorState.MOS_OVER_TEMPERATURE)
        with pytest.raises(MotorFault) as caught:
            mb.send_mit(HOLD)
        assert "joint3 (DM4340, id 0x03): MOS over-temperature (0xB)" in str(caught.value)
        assert caught.value.motors == ("joint3",) and caught.value.codes == (0xB,)
        assert not mb.enabled
        assert mb.motors[2].t_mos >= 100
        assert all_disabled(emu)
        with pytest.raises(RuntimeError):
            mb.send_mit(HOLD)  # no more commands until enabled again
        # clear the error, enable again
        answers = mb.clear_errors()
        assert answers["joint3"].state is MotorState.DISABLED
        mb.enable()
        mb.send_mit(HOLD)


def test_a_motor_silent_for_longer_than_the_limit_is_a_fault(emulated):
    emu = emulated.emulator
    with MotorBus(emulated.bus_config, ARM) as mb:
        mb.enable()
        mb.send_mit(HOLD)
        with emu.lock:
            emu.motor("joint7").silent = True
        with pytest.raises(MotorsNotAnswering) as caught:
            run_until(lambda: False, mb)
        assert caught.value.motors == ("joint7",)
        assert "joint7 (DM4310, id 0x07): no feedback for" in str(caught.value)
        assert mb.motors[6].missed_feedbacks > 0 and mb.motors[6].consecutive_missed > 0
    assert all_disabled(emu)  # joint7 hears (and obeys) the disable even though it is silent


def test_corrupted_frames_are_counted_and_the_motor_reported(emulated):
    emu = emulated.emulator
    with emu.lock:
        emu.motor("gripper").corrupt = True
    with MotorBus(emulated.bus_config, ARM) as mb:
        with pytest.raises(MotorsNotAnswering, match="gripper"):
            mb.enable()
        assert mb.motors[7].bad_frames > 0


def test_command_timeout_drops_motors_out_with_0xD(emulated):
    emu = emulated.emulator
    # 0.2 s: long enough that a loaded machine's stall between the enable and the first command
    # does not already drop the motors out (a fault raised outside the check below)
    arm = ArmConfig(feedback_deadline_s=0.2, silence_limit_s=0.5, reply_timeout_s=0.2, command_timeout_s=0.2)
    with MotorBus(emulated.bus_config, arm) as mb:
        mb.enable()  # writes TIMEOUT = 0.2 s / 50 µs = 4000 first
        with emu.lock:
            assert [m.registers[Register.TIMEOUT] for m in emu.motors] == [4000] * 8
        mb.send_mit(HOLD)
        # the host stops sending (as if it hung); wait until the motors have dropped out
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            with emu.lock:
                if all(m.state == MotorState.COMMUNICATION_LOST for m in emu.motors):
                    break
            time.sleep(0.01)
        with pytest.raises(MotorFault) as caught:
            mb.send_mit(HOLD)
        assert set(caught.value.codes) == {0xD}
        assert "joint1 (DM8009, id 0x01): communication lost (command timeout) (0xD)" in str(caught.value)


# --- motors are checked, not trusted -------------------------------------------------------------


def test_enable_refuses_a_motor_whose_ranges_are_another_types():
    emu = ArmEmulator(RigidJointsPlant(), actual_types={"joint3": "DM4310"})
    with EmulatedBus(emu) as emulated:
        with MotorBus(emulated.bus_config, ARM) as mb:
            with pytest.raises(MotorMismatch) as caught:
                mb.enable()
            assert not mb.enabled
        assert emulated.server.error is None
    assert caught.value.motors == ("joint3",)
    message = str(caught.value)
    assert message.startswith("enable refused: joint3 (DM4340, id 0x03): ")
    assert "register TMAX (23) reads 10, the configured DM4340 needs 28" in message
    assert "register VMAX (22) reads 30, the configured DM4340 needs 10" in message
    assert "joint4" not in message
    assert emu.frame_counts["enable"] == 0 and emu.frame_counts["mit"] == 0  # nothing was enabled
    assert all_disabled(emu)


def test_enable_refuses_a_motor_in_another_control_mode(emulated):
    emu = emulated.emulator
    with emu.lock:
        emu.motor("joint6").registers[Register.CTRL_MODE] = 3  # velocity mode
    with MotorBus(emulated.bus_config, ARM) as mb:
        with pytest.raises(MotorMismatch) as caught:
            mb.enable()
    assert caught.value.motors == ("joint6",)
    assert "joint6 (DM4310, id 0x06): register CTRL_MODE (10) reads VEL (3), the configured DM4310 needs MIT (1)" \
        in str(caught.value)
    assert emu.frame_counts["enable"] == 0
    assert all_disabled(emu)


def test_enable_reads_every_motors_mode_and_ranges_before_enabling(emulated):
    with MotorBus(emulated.bus_config, ARM) as mb:
        mb.enable()
        assert mb.enabled
    counts = emulated.emulator.frame_counts
    assert counts["read"] == 4 * 8  # CTRL_MODE, PMAX, VMAX, TMAX of each motor


LATE_BY_S = 0.006  # a late motor's answer on the fake clock: past the 5 ms feedback deadline


class ClockedArmPort:
    """The emulated arm as a frame port on a fake clock: an answer falls due at once, a late
    motor's LATE_BY_S after the frame, and waiting in recv moves the clock on (no real time
    passes, so nothing here depends on how loaded the machine is)."""

    def __init__(self, emulator: ArmEmulator):
        self.emulator = emulator
        self.now = 0.0
        self.pending: list = []  # (due, order, Frame)

    def send(self, frame, timeout=None, fd=None):
        replies, late = self.emulator.handle_with_lateness(frame)
        delay = LATE_BY_S if late else 0.0
        self.pending += [(self.now + delay, len(self.pending) + self.now, r) for r in replies]
        self.pending.sort(key=lambda item: item[:2])

    def recv(self, timeout_s):
        if self.pending and self.pending[0][0] <= self.now + timeout_s:
            self.now = max(self.now, self.pending[0][0])
            return self.pending.pop(0)[2]
        self.now += timeout_s
        return None

    def shutdown(self):
        pass


def clocked_bus(monkeypatch, arm: ArmConfig):
    import hw_core.can.bus as bus_module

    port = ClockedArmPort(ArmEmulator(RigidJointsPlant()))
    monkeypatch.setattr(bus_module, "mono_s", lambda: port.now)
    return port, MotorBus(BusConfig(interface="virtual", channel="clocked"), arm, bus=port)


LATE_ARM = ArmConfig(feedback_deadline_s=0.005, silence_limit_s=0.05, late_window=20, late_limit=10)
LOOP_REST_S = 0.002  # what the CAN loop spends between exchanges (its period's remainder)


def test_a_motor_that_always_answers_late_is_counted_late_and_faults_at_the_limit(monkeypatch):
    port, mb = clocked_bus(monkeypatch, LATE_ARM)
    with mb:
        mb.enable()  # enable waits reply_timeout_s (50 ms): a 6 ms answer is in time there
        port.emulator.motor("joint3").late = True
        sent = 0
        with pytest.raises(MotorFault) as caught:
            for _ in range(100):
                sent += 1
                mb.send_torques([0.0] * 8)
                port.now += LOOP_REST_S
        joint3 = mb.motors[2]
        assert sent == LATE_ARM.late_limit  # every command missed its deadline: fault at the limit
        assert joint3.late_feedbacks == LATE_ARM.late_limit - 1  # each answer arrived, late
        assert all(m.late_feedbacks == 0 for m in mb.motors if m is not joint3)
    assert not isinstance(caught.value, MotorsNotAnswering)  # it answers: not a silence
    assert caught.value.motors == ("joint3",)
    assert ("joint3 (DM4340, id 0x03): answers late: missed the 5 ms feedback deadline on 10 of its "
            "last 20 commands (limit 10") in str(caught.value)
    assert all_disabled(port.emulator)


def test_a_motor_late_now_and_then_is_counted_but_not_a_fault(monkeypatch):
    port, mb = clocked_bus(monkeypatch, LATE_ARM)
    with mb:
        mb.enable()
        joint3 = port.emulator.motor("joint3")
        for k in range(200):
            joint3.late = k % 4 == 0  # one command in four answered late
            mb.send_torques([0.0] * 8)
            port.now += LOOP_REST_S
        assert mb.enabled
        assert mb.motors[2].late_feedbacks == 50 and mb.motors[2].recent_deadline_misses == 5


def test_late_limit_must_fit_its_window():
    with pytest.raises(ValueError, match="late_limit 30 must be in 1..late_window \\(20\\)"):
        MotorBus(BusConfig(interface="virtual", channel="unused"), ArmConfig(late_window=20, late_limit=30))


def test_a_late_motor_on_the_in_process_arm_is_counted_late_and_faults_at_the_limit():
    """The arm_can path (InProcessArmBus, real time): the late motor's answers arrive after
    the bus stopped waiting, so however the machine is loaded each one is counted late."""
    from hw_core.can.emulator_server import InProcessArmBus

    emu = ArmEmulator(RigidJointsPlant())
    port = InProcessArmBus(emu)
    with MotorBus(BusConfig(interface="virtual", channel="in-process-arm"), LATE_ARM, bus=port) as mb:
        mb.enable()
        emu.motor("joint3").late = True
        sent = 0
        with pytest.raises(MotorFault, match="joint3 .*answers late") as caught:
            for _ in range(100):
                sent += 1
                mb.send_torques([0.0] * 8)
        assert sent == LATE_ARM.late_limit
        assert mb.motors[2].late_feedbacks >= LATE_ARM.late_limit - 1  # (+ the disable's answers, late too)
    assert caught.value.motors == ("joint3",)
    assert all_disabled(emu)


# --- scan ---------------------------------------------------------------------------------------


def test_scan_moves_nothing_and_reports_every_motor():
    q0 = [0.1 * i for i in range(8)]
    emu = ArmEmulator(RigidJointsPlant(q0=q0))
    with EmulatedBus(emu) as emulated:
        with MotorBus(emulated.bus_config, ARM) as mb:
            results = mb.scan()
        assert emulated.server.error is None
    assert [r.name for r in results] == ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7", "gripper"]
    for r, q in zip(results, q0):
        assert r.answered and r.state == MotorState.DISABLED and r.state_text == "disabled (0x0)"
        assert (r.t_mos, r.t_rotor) == (32, 30)
        assert r.position == pytest.approx(q, abs=1e-3)
        assert r.master_id == r.recv_id and r.control_mode == 1
        assert r.motor_type in r.matching_types and r.problems == []
    # nothing that could move a motor was sent, and nothing moved
    counts = emu.frame_counts
    assert set(counts) <= {"refresh", "read"}, counts
    assert counts["refresh"] == 8
    assert all_disabled(emu)
    q, dq = emu.plant.state()
    assert np.array_equal(q, q0) and np.array_equal(dq, np.zeros(8))


def test_scan_tells_silent_and_misconfigured_motors_apart(emulated):
    emu = emulated.emulator
    with emu.lock:
        emu.motor("joint2").silent = True
        emu.motor("joint4").registers[Register.MST_ID] = 0x24  # answers on another id
        emu.motor("joint6").registers[Register.CTRL_MODE] = 2
        emu.motor("gripper").registers[Register.TMAX] = 28.0  # looks like a DM4340
    with MotorBus(emulated.bus_config, ArmConfig(reply_timeout_s=0.2)) as mb:
        results = {r.name: r for r in mb.scan()}
    assert not results["joint2"].answered and results["joint2"].state_text == "no answer"
    assert results["joint4"].answered and results["joint4"].state is None
    assert results["joint4"].problems == ["answers on master id 0x24, configured 0x14"]
    assert results["joint6"].problems == ["control mode 2 (POS_VEL), not MIT"]
    assert "not DM4310" in results["gripper"].problems[0]
    assert results["joint1"].problems == []
    d = results["joint4"].to_dict()
    assert json.loads(json.dumps(d))["problems"] == d["problems"]


# --- configuration ------------------------------------------------------------------------------


def test_bus_config_kwargs_for_several_interfaces():
    fd = BusConfig(interface="socketcan", channel="can0").bus_kwargs()     # CAN-FD by default
    assert fd["fd"] is True and fd["data_bitrate"] == 5_000_000 and fd["receive_own_messages"] is False
    classic = BusConfig(interface="slcan", channel="/dev/ttyACM0", bitrate=1_000_000, fd=False).bus_kwargs()
    assert "data_bitrate" not in classic and classic["bitrate"] == 1_000_000 and classic["fd"] is False
    assert BusConfig(interface="kvaser", channel="0").bus_kwargs()["channel"] == 0
    assert "receive_own_messages" not in BusConfig(interface="udp_multicast", channel="239.0.0.1").bus_kwargs()
    assert BusConfig(interface="pcan", channel="PCAN_USBBUS1", options={"f_clock_mhz": 80}).bus_kwargs()["f_clock_mhz"] == 80


def test_pcan_gets_openarms_fd_bit_timing_from_the_bitrates():
    import can

    timing = BusConfig(interface="pcan", channel="PCAN_USBBUS1").bus_kwargs()["timing"]
    assert isinstance(timing, can.BitTimingFd)
    assert (timing.nom_bitrate, timing.data_bitrate) == (1_000_000, 5_000_000)
    assert (timing.nom_sample_point, timing.data_sample_point) == (75.0, 75.0)
    assert "timing" not in BusConfig(interface="pcan", channel="PCAN_USBBUS1", fd=False).bus_kwargs()


def test_a_classic_socketcan_interface_is_refused_for_fd_with_the_ip_link_fix(tmp_path):
    from hw_core.can.bus import BusOpenError, check_socketcan_fd

    (tmp_path / "can0").mkdir()
    (tmp_path / "can0" / "mtu").write_text("16\n")
    with pytest.raises(BusOpenError) as caught:
        check_socketcan_fd(BusConfig(interface="socketcan", channel="can0"), tmp_path)
    message = str(caught.value)
    assert "can0 is in classic CAN mode (MTU 16, FD needs 72)" in message
    assert "sudo ip link set can0 type can bitrate 1000000 dbitrate 5000000 fd on" in message
    assert "fd = false" in message and "--no-fd" in message
    check_socketcan_fd(BusConfig(interface="socketcan", channel="can0", fd=False), tmp_path)   # classic asked: fine
    (tmp_path / "can0" / "mtu").write_text("72\n")
    check_socketcan_fd(BusConfig(interface="socketcan", channel="can0"), tmp_path)             # FD mode: fine
    check_socketcan_fd(BusConfig(interface="socketcan", channel="can9"), tmp_path)             # absent: python-can says


def test_fd_frames_go_out_with_brs_and_eight_bytes_and_the_emulator_answers_in_fd(emulated):
    import can

    sniffer = can.Bus(interface="virtual", channel=emulated.channel)
    try:
        with MotorBus(emulated.bus_config, ARM) as mb:
            assert mb.bus_config.fd
            mb.enable()
            mb.send_mit(HOLD)
        seen = []
        while (msg := sniffer.recv(timeout=0.2)) is not None:
            seen.append(msg)
    finally:
        sniffer.shutdown()
    commands = [m for m in seen if m.arbitration_id in range(0x01, 0x09)]
    answers = [m for m in seen if m.arbitration_id in range(0x11, 0x19)]
    assert commands and answers
    assert all(m.is_fd and m.bitrate_switch and m.dlc == 8 for m in commands + answers)
    assert all(m.is_fd and m.bitrate_switch for m in seen)  # register reads on 0x7FF too


def test_duplicate_ids_are_refused():
    from hw_core.can.motor import MotorConfig

    motors = (MotorConfig("a", "DM4310", 1, 0x11), MotorConfig("b", "DM4310", 2, 0x11))
    with pytest.raises(ValueError, match="own send id and recv id"):
        MotorBus(BusConfig(interface="virtual", channel="unused"), ArmConfig(motors=motors))


# --- across processes: can emulate + can scan over udp_multicast in a network namespace ---------

MULTICAST_GROUP = "239.74.163.2"


def _ip(*args, timeout=10):
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def netns():
    """A private network namespace with only `lo`, multicast routed to it: udp_multicast traffic
    can never leave it. Deleted afterwards, whatever happens."""
    if shutil.which("ip") is None:
        pytest.skip("the `ip` command (iproute2) is not available")
    name = f"hwtest-{uuid.uuid4().hex[:8]}"
    made = _ip("netns", "add", name)
    if made.returncode != 0:
        pytest.skip(f"cannot create a network namespace (needs root or CAP_SYS_ADMIN): {made.stderr.strip()}")
    try:
        for command in (("link", "set", "lo", "up"), ("route", "add", "224.0.0.0/4", "dev", "lo")):
            result = _ip("netns", "exec", name, "ip", *command)
            assert result.returncode == 0, result.stderr
        yield name
    finally:
        _ip("netns", "delete", name)


def _cli(netns_name: str, *args: str) -> list[str]:
    return ["ip", "netns", "exec", netns_name, sys.executable, "-m", "tools.cli", *args]


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> str:
    """Read proc's stdout until a line containing `needle` (bounded by timeout_s)."""
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline and proc.poll() is None:
        if selector.select(timeout=max(0.0, deadline - time.monotonic())):
            line = proc.stdout.readline()
            seen.append(line)
            if needle in line:
                return line
    raise AssertionError(f"no line with {needle!r} from {proc.args}; got {seen!r}")


# The emulator is another process: on a loaded machine its answer can take longer than the
# default 50 ms a real bus needs, so each scan waits up to 1 s for each answer (a prompt answer
# ends the wait).
SCAN_WAIT = ("--timeout", "1.0")


def test_emulate_and_scan_across_processes_over_udp_multicast(netns):
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    bus_args = ("--interface", "udp_multicast", "--channel", MULTICAST_GROUP)
    emulator = subprocess.Popen(
        _cli(netns, "can", "emulate", *bus_args, "--duration", "120"),
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_line(emulator, "emulating OpenArm", timeout_s=60)
        scan = subprocess.run(
            _cli(netns, "can", "scan", *bus_args, *SCAN_WAIT, "--json"),
            cwd=REPO, env=env, capture_output=True, text=True, timeout=120,
        )
        assert scan.returncode == 0, scan.stderr
        report = json.loads(scan.stdout)
        assert report["answered"] == 8 and report["missing"] == []
        assert [m["motor_type"] for m in report["motors"]] == ["DM8009"] * 2 + ["DM4340"] * 2 + ["DM4310"] * 4
        for m in report["motors"]:
            assert m["state_text"] == "disabled (0x0)" and m["t_mos"] == 32 and m["problems"] == []
        table = subprocess.run(
            _cli(netns, "can", "scan", *bus_args, *SCAN_WAIT), cwd=REPO, env=env, capture_output=True, text=True, timeout=120
        )
        assert table.returncode == 0, table.stderr
        assert "8 of 8 motors answered" in table.stdout and "joint3" in table.stdout
    finally:
        emulator.send_signal(signal.SIGINT)  # Ctrl-C: the emulator stops cleanly
        try:
            out, _ = emulator.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            emulator.kill()
            out, _ = emulator.communicate(timeout=20)
    assert emulator.returncode == 0
    assert "stopped after" in out


def test_emulate_and_scan_over_udp_loopback_on_this_machine():
    """`can emulate --interface udp_loopback --channel 0` prints the port it serves on; `can
    scan` on that port finds the eight motors (no network namespace: 127.0.0.1 only)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    emulator = subprocess.Popen([sys.executable, "-m", "tools.cli", "can", "emulate", "--interface", "udp_loopback",
                                 "--channel", "0", "--duration", "120"],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = _wait_for_line(emulator, "emulating OpenArm", timeout_s=60)
        port = line.split("udp_loopback:")[1].split(";")[0]
        assert int(port) > 0
        scan = subprocess.run([sys.executable, "-m", "tools.cli", "can", "scan", "--interface", "udp_loopback",
                               "--channel", port, *SCAN_WAIT, "--json"], cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=120)
        assert scan.returncode == 0, scan.stderr
        report = json.loads(scan.stdout)
        assert report["answered"] == 8 and report["missing"] == []
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait(30)
