"""sim_follower process: the simulated OpenArm follower (hw_core/sim) in the live pipeline.

Phase 1 without a robot: the MuJoCo scene of `[sim] task` (seed `[sim] seed`) runs in real time
toward the newest command — leader/state q (`[follower] follow = "leader"`: teleoperation) or
follower/cmd (a policy) — with OpenArm's follower gains (hw_core/sim/live.py). It publishes
follower/state (q, dq, the measured motor torque, the feed-forward sent) at
`[follower] publish_hz` and the head camera's view as JPEG on camera/<name>/image at
`[camera] fps`, so it stands in for both the follower arm and the camera. Like arm_can's
follower it holds the last command when commands stop, and says so.
"""

import sys
import time

import cv2

from hw_core import topics
from hw_core.camera import encode_jpeg
from hw_core.can.protocol import MotorState
from hw_core.clock import mono_s, stamp_ns
from hw_core.runtime import ProcessRuntime, process_args
from schemas import N_JOINTS, CompressedImage, JointState


ENABLED = [int(MotorState.ENABLED)] * N_JOINTS  # simulated motors never fault


def main(argv=None) -> int:
    cfg, _ = process_args("sim_follower", argv)
    arm, cam = cfg.follower, cfg.camera
    with ProcessRuntime("sim_follower", cfg) as rt:
        try:
            from hw_core.sim.live import LiveSimWorld

            sim = LiveSimWorld(cfg.sim.task, cfg.sim.seed, image_size=max(cam.width, cam.height))
        except Exception as exc:  # no GL backend, a broken scene: report it, do not crash-loop silently
            rt.set_health("error", f"sim_follower: cannot start the {cfg.sim.task} scene: {exc}")
            rt.heartbeat(force=True)
            rt.log.error("%s", rt.health_message)
            time.sleep(0.5)  # let the heartbeat carry the reason to the supervisor
            return 2
        state_pub = rt.transport.publisher(topics.FOLLOWER_STATE)
        image_pub = rt.transport.publisher(topics.camera_image(cam.name))
        command_topic = topics.LEADER_STATE if arm.follow == "leader" else topics.FOLLOWER_CMD
        command_sub = rt.transport.subscriber(command_topic)
        rt.log.info("sim follower: %s scene, seed %d, start pose %s", cfg.sim.task, cfg.sim.seed,
                    [round(float(v), 4) for v in sim.start_q])
        command_timeout_s = arm.command_timeout_ms / 1000
        frame_period_s = 1.0 / cam.fps
        command_at = next_frame = mono_s()
        frames = 0
        try:
            for cycle in rt.loop(arm.publish_hz):
                now, now_wall_ns = mono_s(), stamp_ns()  # the cycle's instant, as arm_can stamps its states
                cmd = command_sub.latest()
                if cmd is not None:
                    command_at = now
                state = sim.advance(now, None if cmd is None else cmd.q)
                state_pub.put(JointState(role="follower", q=state.q, dq=state.dq, tau=state.tau,
                                         tau_cmd=state.tau_cmd, motor_state=ENABLED, enabled=True),
                              stamp=now_wall_ns)
                holding = now - command_at > command_timeout_s
                rt.set_health("warn" if holding else "ok", "no command: holding position" if holding else "")
                if now >= next_frame:
                    next_frame += frame_period_s
                    if next_frame < now:  # fell behind (a stall): no burst of frames
                        next_frame = now + frame_period_s
                    bgr = cv2.cvtColor(sim.render(), cv2.COLOR_RGB2BGR)
                    image_pub.put(CompressedImage(
                        camera=cam.name, format="jpeg", width=cam.width, height=cam.height,
                        frame_index=frames, data=encode_jpeg(bgr, cam.width, cam.height, cam.jpeg_quality)))
                    frames += 1
        finally:
            rt.log.info("sim follower: %d frames, %d stalls skipped", frames, sim.stalls)
            sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
