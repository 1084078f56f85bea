"""arm_can process: one arm's CAN loop, role leader or follower, real or emulated by config.

leader:   ≥ 500 Hz; torque = own gravity compensation + the newest TorqueCommand (faded when
          stale, off unless the supervisor allows feedback), clamped right before the wire;
          publishes leader/state (q, dq, measured τ, wire τ) at ≥ 100 Hz.
follower: PD tracking of leader/state (phase 1) or follower/cmd (a policy) with OpenArm's
          follower gains; holds position and says so when commands stop; publishes
          follower/state with the measured torque.
Both ramp torque in after enabling and out before disabling; any motor fault disables the
arm and is reported (heartbeat error → supervisor SAFE) with the motor and the code.
"""

import argparse
import sys
import time

import numpy as np

from hw_core import topics
from hw_core.arm.device import FaultDrill, open_arm
from hw_core.arm.follower import FollowerControl, FollowerGains
from hw_core.arm.leader import LeaderControl, LeaderLimits
from hw_core.can.bus import BusOpenError
from hw_core.can.motor import MotorFault
from hw_core.clock import mono_s, stamp_ns
from hw_core.robot.model import RobotModel
from hw_core.runtime import ProcessRuntime, process_args
from schemas import JointState


def leader_control(cfg, model) -> LeaderControl:
    s, arm = cfg.safety, cfg.leader
    return LeaderControl(model.gravity, LeaderLimits(
        feedback_clamp_nm=np.array(s.torque_clamp_nm), wire_clamp_nm=np.array(s.wire_clamp_nm),
        staleness_s=s.staleness_ms / 1000, status_timeout_s=s.status_timeout_ms / 1000,
        velocity_limit=np.array(arm.velocity_limit_rad_s), lower=model.limits.lower,
        upper=model.limits.upper, ramp_s=arm.ramp_s), gravity_compensation=arm.gravity_compensation)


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
    cfg, _ = process_args(role, rest)
    arm = getattr(cfg, role)
    model = RobotModel.load(cfg.robot.mount)
    with ProcessRuntime(role, cfg) as rt:
        state_pub = rt.transport.publisher(topics.LEADER_STATE if role == "leader" else topics.FOLLOWER_STATE)
        status_sub = rt.transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
        torque_sub = rt.transport.subscriber(topics.LEADER_TORQUE_CMD)
        command_sub = rt.transport.subscriber(topics.LEADER_STATE if arm.follow == "leader" else topics.FOLLOWER_CMD)
        try:
            with open_arm(role, arm, cfg.robot.mount) as device:
                motors = device.motors
                motors.enable()
                q, dq, tau = motors.state_arrays()
                now = mono_s()
                drill = FaultDrill(arm.fault, device.emulator, now)
                if role == "leader":
                    control = leader_control(cfg, model)
                    control.start(now)
                else:
                    control = follower_control(cfg, model)
                    control.start(now, q)
                rt.log.info("%s enabled on %s:%s (%s)", role, arm.interface,
                            arm.channel or "private", arm.device)
                publish_every = max(1, round(arm.loop_hz / arm.publish_hz))
                wire = np.zeros(8)
                for cycle in rt.loop(arm.loop_hz):
                    now = mono_s()
                    drill.poll(now)
                    status = status_sub.latest()
                    if role == "leader":
                        if status is not None:
                            control.on_status(status.mode, status.feedback_enabled, now)
                        cmd = torque_sub.latest()
                        if cmd is not None:
                            control.on_torque_command(cmd.tau, cmd.header.stamp_ns, cmd.feedback_on, now, cmd.step)
                        wire, _ = control.compute(now, stamp_ns(), q, dq)
                        motors.send_torques(wire)
                        rt.set_health("ok", control.reason if control.reason else "")
                    else:
                        cmd = command_sub.latest()
                        if cmd is not None:
                            control.on_command(cmd.q, now)
                        commands = control.compute(now, q, dq)
                        wire = np.array([c.t for c in commands])
                        motors.send_mit(commands)
                        rt.set_health("warn" if control.holding else "ok",
                                      "no command: holding position" if control.holding else "")
                    q, dq, tau = motors.state_arrays()
                    if cycle.index % publish_every == 0:
                        state_pub.put(JointState(role=role, q=q, dq=dq, tau=tau, tau_cmd=wire,
                                                 motor_state=[m.state for m in motors.motors],
                                                 enabled=True,
                                                 feedback_step=control.cmd_step if role == "leader" else -1))
                # Ramp down before the motors are disabled (leader: no step in what the hand feels).
                if role == "leader":
                    control.stop(mono_s())
                    while not control.stopped(mono_s()):
                        wire, _ = control.compute(mono_s(), stamp_ns(), q, dq)
                        motors.send_torques(wire)
                        q, dq, tau = motors.state_arrays()
                        rt.heartbeat()
                        time.sleep(1.0 / arm.loop_hz)
        except (MotorFault, BusOpenError) as exc:
            rt.set_health("error", f"{role}: {exc}")
            rt.heartbeat(force=True)
            rt.log.error("%s: %s; motors disabled", role, exc)
            return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
