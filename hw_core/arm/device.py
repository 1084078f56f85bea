"""Open an arm by config: a real OpenArm on its CAN bus, or the emulated arm.

Both paths end in the same `MotorBus` speaking the Damiao MIT protocol: the emulated arm is
motor emulators on top of an arm integrated with Pinocchio (plus, for a leader, the emulated
operator's hand; for a follower, an optional joint-space contact wall), either

- `emulator = "in_process"` (the default): behind a frame port of this process
  (`InProcessArmBus`), computed in the arm loop's own thread, so the loop's rate also pays for
  the simulated arm; or
- `emulator = "process"`: in a child process (`processes/arm_emulator.py`) that this arm
  starts when it opens the bus and stops when it closes it, over a `udp_loopback` python-can
  bus (hw_core/can/bus.py `LoopbackUdpBus`): the loop then does what it does on a real
  adapter, and the simulated arm runs on another core. The child gets PR_SET_PDEATHSIG (it
  dies with the arm process); a restarted arm starts a fresh one. Only the `wrong_type` fault
  drill runs there (the others reach into an emulator of this process; the config says so).
"""

from __future__ import annotations

import ctypes
import json
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from dataclasses import asdict, dataclass
from typing import Iterator

import numpy as np

from hw_core.can.bus import UDP_LOOPBACK, ArmConfig, BusConfig, BusOpenError, MotorBus
from hw_core.can.motor import openarm_v10_motors
from hw_core.can.protocol import MotorState
from hw_core.config import ArmSection, FaultConfig
from hw_core.robot.plant import (
    ContactWall, OperatorHand, PinocchioArmPlant, PoseScript, PressScript, SineScript, load_plant_data,
)


def bus_config(arm: ArmSection) -> BusConfig:
    return BusConfig(interface=arm.interface, channel=arm.channel, bitrate=arm.bitrate, fd=arm.fd,
                     data_bitrate=arm.data_bitrate)


def arm_config(arm: ArmSection) -> ArmConfig:
    timeout = arm.motor_command_timeout_ms / 1000.0 if arm.motor_command_timeout_ms > 0 else None
    return ArmConfig(command_timeout_s=timeout, late_limit=arm.motor_late_limit)


# The automatic [leader]/[follower] min_loop_hz of a real arm (at most half its loop_hz).
REAL_MIN_LOOP_HZ = 100.0


def min_loop_hz(arm: ArmSection) -> float | None:
    """The rate below which the arm's enabled loop is a fault: as configured, or (0, automatic)
    100 Hz for a real arm and none for an emulated one, whose loop also computes the simulated
    arm, so that its rate measures the machine's load rather than the bus (it still warns)."""
    if arm.min_loop_hz > 0:
        return arm.min_loop_hz
    return min(REAL_MIN_LOOP_HZ, arm.loop_hz / 2) if arm.device == "real" else None


def wrong_type_of(motor_type: str) -> str:
    """Another motor type with other ranges, for the `wrong_type` drill."""
    return "DM4310" if motor_type != "DM4310" else "DM4340"


def operator_hand(arm: ArmSection) -> OperatorHand | None:
    hand = arm.hand
    if hand.script == "none":
        return None
    figures = load_plant_data()["operator_hand"]
    home = list(hand.home) or figures["home"]
    if hand.script == "press":
        script = PressScript(home, hand.press_joint, hand.press_offset_rad,
                             ramp_s=hand.press_ramp_s, hold_s=hand.press_hold_s,
                             start_s=hand.press_start_s, repeat_s=hand.press_repeat_s)
    elif hand.script == "pose":
        script = PoseScript(home, hand.target, start_s=hand.press_start_s,
                            ramp_s=hand.press_ramp_s, hold_s=hand.press_hold_s, repeat_s=hand.press_repeat_s)
    elif hand.script == "feel_wipe":
        script = feeling_wipe(hand, home)
    elif hand.script == "feel_microwave":
        script = feeling_microwave(hand, home)
    elif hand.script == "feel_box_pivot":
        script = feeling_pivot(hand, home)
    elif hand.script == "feel_kettlebell":
        script = feeling_push(hand, home)
    else:
        script = SineScript(home, figures["sine_amplitude"], figures["sine_frequency_hz"])
    return OperatorHand(script, stiffness=list(hand.stiffness) or None, damping=list(hand.damping) or None)


def seen_scene(scene_class, hand, home):
    """The scene a feeling operator saw: `scene_class.from_episode` of [leader.hand]
    scene_episode (relative to the repository root), with the arm at the hand's `home`."""
    from dataclasses import replace

    from hw_core.paths import REPO_ROOT

    path = Path(hand.scene_episode).expanduser()
    scene = scene_class.from_episode(path if path.is_absolute() else REPO_ROOT / path)
    return replace(scene, home=np.asarray(home, float))


def feeling_wipe(hand, home):
    """The feeling wipe operator of [leader.hand] (script "feel_wipe"), starting at `home`."""
    from hw_core.robot.operators import FeelingWipe, PressFeel, WipeScene

    feel = PressFeel(target_n=hand.feel_target_n, low_n=hand.feel_band_n[0], high_n=hand.feel_band_n[1],
                     planned_depth_m=hand.planned_depth_m)
    return FeelingWipe(seen_scene(WipeScene, hand, home), feel, passes=hand.wipe_passes, settle_s=hand.press_start_s)


def feeling_microwave(hand, home):
    """The feeling microwave operator of [leader.hand] (script "feel_microwave"), starting at `home`."""
    from hw_core.robot.operators import FeelingMicrowave, MicrowaveScene, PullFeel

    feel = PullFeel(grip_felt_nm=hand.grip_felt_nm, pull_max_n=hand.pull_max_n, open_deg=hand.open_deg)
    return FeelingMicrowave(seen_scene(MicrowaveScene, hand, home), feel, settle_s=hand.press_start_s,
                            feedback_on=hand.feedback_on is not False)


def feeling_pivot(hand, home):
    """The feeling box_pivot operator of [leader.hand] (script "feel_box_pivot"), starting at `home`."""
    from hw_core.robot.operators import BoxScene, FeelingPivot, PressFeel

    feel = PressFeel(target_n=hand.feel_target_n, low_n=hand.feel_band_n[0], high_n=hand.feel_band_n[1],
                     planned_depth_m=hand.planned_depth_m, min_depth_m=-0.005, max_depth_m=0.03)
    return FeelingPivot(seen_scene(BoxScene, hand, home), feel, settle_s=hand.press_start_s)


def feeling_push(hand, home):
    """The feeling kettlebell operator of [leader.hand] (script "feel_kettlebell"), starting at `home`."""
    from hw_core.robot.operators import FeelingPush, KettlebellScene, PushFeel

    feel = PushFeel(contact_n=hand.feel_target_n, push_m=hand.push_m, planned_m=hand.push_m)
    return FeelingPush(seen_scene(KettlebellScene, hand, home), feel, settle_s=hand.press_start_s)


def emulated_plant(role: str, arm: ArmSection, mount: str) -> PinocchioArmPlant:
    home = load_plant_data()["operator_hand"]["home"]
    external = None
    if role == "leader":
        home = list(arm.hand.home) or home  # the leader starts where its hand holds it
        external = operator_hand(arm)
    elif arm.wall.enabled:
        w = arm.wall
        external = ContactWall(w.joint, w.position_rad, stiffness=w.stiffness_nm_per_rad, side=w.side)
    plant = PinocchioArmPlant(mount=mount, q0=home, external=external)
    if isinstance(external, OperatorHand):
        external.feel = plant.felt_torque  # what the hand holding this arm feels
    return plant


@dataclass
class EmulatorProcess:
    """An emulated arm served by a child process: the udp_loopback port it answers on, its pid."""
    port: int
    proc: subprocess.Popen

    @property
    def pid(self) -> int:
        return self.proc.pid

    def exited(self) -> "int | None":
        """Its exit code once it has ended (then its motors answer nothing), else None."""
        return self.proc.poll()


@dataclass
class Arm:
    motors: MotorBus
    emulator: object | None = None     # ArmEmulator of an arm emulated in this process
    plant: PinocchioArmPlant | None = None
    emulator_process: EmulatorProcess | None = None  # or the child process emulating it
    where: str = ""                    # the bus, as the arm's log names it


class FaultDrill:
    """Injects the configured fault into an emulated arm once its time has come. `slow_loop`
    stalls the loop itself: from then on every poll (once per CAN cycle) takes `stall_ms`."""

    CODES = {"over_temperature": MotorState.MOS_OVER_TEMPERATURE,
             "over_current": MotorState.OVER_CURRENT}

    def __init__(self, fault: FaultConfig, emulator, start_s: float):
        self.fault, self.emulator, self.due = fault, emulator, start_s + fault.after_s
        self.done = fault.kind == "none" or emulator is None
        self.stalling = False

    def poll(self, now: float) -> None:
        if self.stalling:
            time.sleep(self.fault.stall_ms / 1000.0)
            return
        if self.done or now < self.due:
            return
        self.done = True
        if self.fault.kind == "slow_loop":
            self.stalling = True
            return
        motor = self.emulator.motor(self.fault.motor)
        with self.emulator.lock:
            if self.fault.kind in self.CODES:
                motor.inject_fault(self.CODES[self.fault.kind])
            elif self.fault.kind == "silence":
                motor.silent = True
            elif self.fault.kind == "corrupt":
                motor.corrupt = True
            elif self.fault.kind == "late":
                motor.late = True


def emulated_arm(role: str, arm: ArmSection, mount: str):
    """The ArmEmulator of an emulated arm (its motors on its Pinocchio plant), as configured."""
    from hw_core.can.emulator import ArmEmulator

    plant = emulated_plant(role, arm, mount)
    actual_types = {}
    if arm.fault.kind == "wrong_type":  # flashed for another type from the start: enable refuses it
        configured = {m.name: m.motor_type for m in openarm_v10_motors()}
        actual_types[arm.fault.motor] = wrong_type_of(configured[arm.fault.motor])
    # Motor law at 1 kHz: the plant's own substep, stable for OpenArm's gains.
    return ArmEmulator(plant, substep_s=0.001, actual_types=actual_types)


def wire_log_for(role: str, arm: ArmSection, run_dir=None):
    """The WireLog an emulated arm with `wire_log` set writes (under `run_dir`), or None."""
    if not arm.wire_log:
        return None
    from hw_core.can.emulator_server import WireLog

    path = Path(run_dir or ".") / arm.wire_log
    path.parent.mkdir(parents=True, exist_ok=True)
    return WireLog(path, channel=role)


@contextmanager
def open_arm(role: str, arm: ArmSection, mount: str, run_dir=None) -> Iterator[Arm]:
    """The arm's motor bus (and, emulated in this process, its emulator and plant). Every motor
    is disabled when the block ends. An emulated arm with `wire_log` set writes every frame on
    its bus (both ways) to that candump file (under `run_dir`). Raises BusOpenError if the bus
    (or an emulator process) cannot be opened."""
    if arm.device == "real":
        with MotorBus(bus_config(arm), arm_config(arm)) as motors:
            yield Arm(motors, where=f"{arm.interface}:{arm.channel} (real)")
        return
    if arm.emulator == "process":
        with emulator_process(role, arm, mount, run_dir) as child:
            config = BusConfig(interface=UDP_LOOPBACK, channel=str(child.port), fd=arm.fd)
            with MotorBus(config, arm_config(arm)) as motors:
                yield Arm(motors, emulator_process=child,
                          where=f"{UDP_LOOPBACK}:{child.port} (emulated in process {child.pid})")
        return
    from hw_core.can.emulator_server import InProcessArmBus

    emulator = emulated_arm(role, arm, mount)
    emulated = InProcessArmBus(emulator, wire_log=wire_log_for(role, arm, run_dir))
    try:
        with MotorBus(BusConfig(interface="virtual", channel="in-process-arm"), arm_config(arm),
                      bus=emulated) as motors:
            yield Arm(motors, emulator, emulator.plant, where="an in-process bus (emulated in this process)")
    finally:
        emulated.shutdown()


# How long an emulator process may take to load the robot model and open its bus (a loaded
# 2-core machine takes seconds to import pinocchio).
EMULATOR_START_TIMEOUT_S = 60.0
EMULATOR_READY = "emulator ready on port "


def die_with_parent(parent_pid: int) -> None:
    """Called by the emulator process first: SIGTERM when the arm process that started it dies
    (SIGKILLed included), so no emulated arm outlives its host. (Done in the child, not in a
    preexec_fn: the arm process has zenoh's threads, and forking code must not run there.)"""
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


@contextmanager
def emulator_process(role: str, arm: ArmSection, mount: str, run_dir=None,
                     start_timeout_s: float = EMULATOR_START_TIMEOUT_S) -> Iterator[EmulatorProcess]:
    """An emulated arm in a child process (`python -m processes.arm_emulator`), serving on a
    `udp_loopback` bus; yields its port (to open a MotorBus on) and pid. The child is told the arm's
    config section (a JSON file) and prints one line when its bus is open; it is stopped
    (SIGTERM, then SIGKILL) when the block ends. Raises BusOpenError naming what went wrong."""
    from hw_core.paths import REPO_ROOT

    with tempfile.NamedTemporaryFile("w", suffix=".json", prefix=f"{role}-emulator-", delete=False) as f:
        json.dump({role: asdict(arm), "robot": {"mount": mount}}, f)
    argv = [sys.executable, "-m", "processes.arm_emulator", "--config", f.name, "--role", role,
            "--run-dir", str(Path(run_dir or ".").resolve()), "--parent-pid", str(os.getpid())]
    proc = subprocess.Popen(argv, cwd=REPO_ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
    try:
        yield EmulatorProcess(_wait_ready(proc, start_timeout_s), proc)
    finally:
        Path(f.name).unlink(missing_ok=True)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        proc.stdout.close()


def _wait_ready(proc: subprocess.Popen, timeout_s: float) -> int:
    """The port the emulator process prints once its bus is open (bounded by `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as selector:
        selector.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if not selector.select(timeout=max(0.0, deadline - time.monotonic())):
                continue
            line = proc.stdout.readline()
            if line.startswith(EMULATOR_READY):
                return int(line[len(EMULATOR_READY):])
            if not line:  # stdout closed: the child ended (its error is in this process's log)
                code = proc.wait(5.0)
                raise BusOpenError(f"the emulated arm's process exited with code {code} before its bus was open "
                                   f"(its error is above in this log)")
    raise BusOpenError(f"the emulated arm's process did not open its bus within {timeout_s:g} s "
                       f"(a machine too loaded to start it?)")
