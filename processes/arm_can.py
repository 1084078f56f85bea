"""arm_can process: one arm's CAN loop, role leader or follower, real or emulated by config.

leader:   ≥ 500 Hz; torque = own gravity compensation + the newest TorqueCommand (faded when
          stale, off unless the supervisor allows feedback), clamped right before the wire;
          publishes leader/state (q, dq, measured τ, wire τ) at ≥ 100 Hz.
follower: PD tracking of leader/state (phase 1) or follower/cmd (a policy) with OpenArm's
          follower gains; holds position and says so when commands stop; publishes
          follower/state with the measured torque.
The motors are enabled only once the supervisor gives permission (every process up, no
fault latched) and the loop holds its rate (hw_core/arm/enable.py). At enable the arm logs its
bus load (hw_core/can/busload.py), as a warning above 70 %, which its heartbeat then carries.
Both ramp torque in after enabling and out before disabling. A motor fault disables the arm
and is reported (heartbeat "fault": the supervisor latches SAFE, naming the motor and the
code); the arm stays disabled, and the process up, until the operator clears it (`hapticworld
fault clear`). An enabled loop below 90 % of `loop_hz` says so (heartbeat "warn"); below
`min_loop_hz` (by default 100 Hz for a real arm, none for an emulated one) it reports a fault
the same way, its motors staying enabled (gravity held, no feedback in SAFE).
"""

import argparse
import sys
import time

import numpy as np

from hw_core import topics
from hw_core.arm.device import FaultDrill, min_loop_hz, open_arm
from hw_core.arm.enable import EnableGate, worst_health
from hw_core.arm.follower import FollowerControl, FollowerGains
from hw_core.arm.leader import LeaderControl, LeaderLimits
from hw_core.can.bus import BusOpenError
from hw_core.can.busload import arm_bus_load, bus_load_report
from hw_core.can.motor import MotorFault
from hw_core.clock import mono_s, stamp_ns
from hw_core.robot.model import RobotModel
from hw_core.runtime import ProcessRuntime, process_args, request_realtime
from schemas import JointState


def leader_control(cfg, model) -> LeaderControl:
    s, arm = cfg.safety, cfg.leader
    return LeaderControl(model.gravity, LeaderLimits(
        feedback_clamp_nm=np.array(s.torque_clamp_nm), wire_clamp_nm=np.array(s.wire_clamp_nm),
        staleness_s=s.staleness_ms / 1000, status_timeout_s=s.status_timeout_ms / 1000,
        velocity_limit=np.array(arm.velocity_limit_rad_s), lower=model.limits.lower,
        upper=model.limits.upper, ramp_s=arm.ramp_s, fade_s=cfg.haptics.fade_s,
        rate_limit_nm_per_s=cfg.haptics.rate_limit_nm_per_s), gravity_compensation=arm.gravity_compensation)


def follower_control(cfg, model) -> FollowerControl:
    arm = cfg.follower
    gains = FollowerGains(kp=np.array(arm.kp), kd=np.array(arm.kd), max_speed=np.array(arm.max_speed_rad_s),
                          lower=model.limits.lower, upper=model.limits.upper,
                          command_timeout_s=arm.command_timeout_ms / 1000, ramp_s=arm.ramp_s)
    return FollowerControl(gains, model.gravity if arm.gravity_compensation else None)


def main(argv=None) -> int:
    role_parser = argparse.ArgumentParser(add_help=False)
    role_parser.add_argument("--role", choices=["leader", "follower"], required=True)
    role_args, rest = role_parser.parse_known_args(argv)
    role = role_args.role
    cfg, args = process_args(role, rest)
    arm = getattr(cfg, role)
    model = RobotModel.load(cfg.robot.mount)
    with ProcessRuntime(role, cfg) as rt:
        try:
            with open_arm(role, arm, cfg.robot.mount, args.run_dir) as device:
                run_arm(rt, role, cfg, arm, model, device)
        except BusOpenError as exc:
            rt.set_health("error", f"{role}: {exc}")
            rt.heartbeat(force=True)
            rt.log.error("%s: %s", role, exc)
            return 3
    return 0


def run_arm(rt: ProcessRuntime, role: str, cfg, arm, model, device) -> None:
    """The loop: motors disabled until the rig can feed them (EnableGate), enabled, and after a
    fault disabled again until the operator has cleared it."""
    state_pub = rt.transport.publisher(topics.LEADER_STATE if role == "leader" else topics.FOLLOWER_STATE)
    status_sub = rt.transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
    torque_sub = rt.transport.subscriber(topics.LEADER_TORQUE_CMD)
    command_sub = rt.transport.subscriber(topics.LEADER_STATE if arm.follow == "leader" else topics.FOLLOWER_CMD)
    motors = device.motors
    gate = EnableGate(1.0 / arm.loop_hz, cfg.safety.status_timeout_ms / 1000, min_rate_hz=min_loop_hz(arm))
    publish_every = max(1, round(arm.loop_hz / arm.publish_hz))
    bus_load = arm_bus_load(arm.loop_hz, len(motors.motors), arm.bitrate, arm.fd, arm.data_bitrate)
    bus_report = bus_load_report(bus_load, arm.loop_hz, len(motors.motors))
    bus_health = ("warn", bus_report) if bus_load.warn else ("ok", "")  # carried while enabled
    control, drill, faulted_before = None, None, False
    q = dq = tau = wire = np.zeros(8)
    refused = request_realtime(arm.realtime_priority)
    if refused:
        rt.log.warning("[%s] realtime_priority: %s", role, refused)
    for cycle in rt.loop(arm.loop_hz):
        now, now_wall_ns = mono_s(), stamp_ns()  # the cycle's instant: its law's clock, its state's stamp
        gate.on_cycle(cycle.t, cycle.now)
        status = status_sub.latest()
        if status is not None:
            gate.on_status(status.arms_enable, status.fault, now)
        if control is None:  # motors disabled
            waiting = gate.waiting_for(now)
            if waiting:
                rt.set_health("fault" if gate.fault else ("warn" if faulted_before else "ok"), waiting)
                continue
            try:
                if faulted_before:
                    motors.clear_errors()
                motors.enable()
                q, dq, tau = motors.state_arrays()
                now, now_wall_ns = mono_s(), stamp_ns()  # enabling takes a while: this cycle starts now
            except MotorFault as exc:
                faulted_before = True
                on_fault(rt, gate, role, exc)
                emulator_gone(device)
                continue
            if role == "leader":
                control = leader_control(cfg, model)
                control.start(now)
            else:
                control = follower_control(cfg, model)
                control.start(now, q)
            drill = drill or FaultDrill(arm.fault, device.emulator, now)
            gate.on_enabled(mono_s())  # its rate is measured from here, not over the enable itself
            rt.log.info("%s enabled on %s", role, device.where)
            (rt.log.warning if bus_load.warn else rt.log.info)("%s: %s", role, bus_report)
        try:
            drill.poll(now)
            if role == "leader":
                if status is not None:
                    control.on_status(status.mode, status.feedback_enabled, now)
                cmd = torque_sub.latest()
                if cmd is not None:
                    control.on_torque_command(cmd.tau, cmd.header.stamp_ns, cmd.feedback_on, now, cmd.step)
                wire, _ = control.compute(now, stamp_ns(), q, dq)
                motors.send_torques(wire)
                own = ("ok", control.reason)
            else:
                cmd = command_sub.latest()
                if cmd is not None:
                    control.on_command(cmd.q, now)
                commands = control.compute(now, q, dq)
                wire = np.array([c.t for c in commands])
                motors.send_mit(commands)
                own = ("warn", "no command: holding position") if control.holding else ("ok", "")
            rt.set_health(*worst_health(gate.loop_health(now), bus_health, own))
            q, dq, tau = motors.state_arrays()
        except MotorFault as exc:  # the bus has disabled every motor
            control, faulted_before = None, True
            gate.on_disabled()
            on_fault(rt, gate, role, exc)
            emulator_gone(device)
            continue
        if cycle.index % publish_every == 0:
            # Stamped with the cycle's instant, the time its law computed tau_cmd with (the
            # frames go out right after): a stamp taken now would move with the bus exchange's
            # length, and a rate read off the states would not be the one the law keeps.
            state_pub.put(JointState(role=role, q=q, dq=dq, tau=tau, tau_cmd=wire,
                                     motor_state=[m.state for m in motors.motors], enabled=True,
                                     feedback_step=control.cmd_step if role == "leader" else -1),
                          stamp=now_wall_ns)
    # Stopping (SIGTERM, or the supervisor died: PR_SET_PDEATHSIG sends SIGTERM to the arms).
    # Leader: feedback fades out while gravity compensation holds, then gravity ramps out, and
    # only then are the motors disabled (open_arm's exit): no step in what the hand feels.
    if role == "leader" and control is not None:
        control.stop(mono_s())
        try:
            while not control.stopped(mono_s()):
                wire, _ = control.compute(mono_s(), stamp_ns(), q, dq)
                motors.send_torques(wire)
                q, dq, tau = motors.state_arrays()
                rt.heartbeat()
                time.sleep(1.0 / arm.loop_hz)
        except MotorFault as exc:
            rt.log.error("%s: %s while stopping; motors disabled", role, exc)


def emulator_gone(device) -> None:
    """An arm emulated in another process whose process has ended cannot come back by a fault
    clear: this arm process ends too (BusOpenError), and the supervisor restarts it with a
    fresh emulator. The fault stays latched until the operator clears it."""
    child = device.emulator_process
    if child is not None and child.exited() is not None:
        raise BusOpenError(f"the emulated arm's process (pid {child.pid}) ended with code {child.exited()}")


def on_fault(rt: ProcessRuntime, gate: EnableGate, role: str, exc: MotorFault) -> None:
    gate.on_fault(str(exc))
    rt.set_health("fault", str(exc))  # the supervisor names the process
    rt.heartbeat(force=True)
    rt.log.error("%s: %s; motors disabled until the operator clears the fault "
                 "(`hapticworld fault clear`)", role, exc)


if __name__ == "__main__":
    sys.exit(main())
