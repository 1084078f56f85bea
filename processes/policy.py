"""Policy process: a trained policy drives the world in place of the operator, at 10 Hz.

On every Tick k it reads the newest observation of the world it is in — `[policy] source`:
- "prediction" (inside the learned model, or the physics predictor): world/prediction k's
  frame, its τ̂ and the configuration it was made for (Prediction.action); it waits for
  prediction k until half a period before tick k's deadline, then acts on the newest it has;
- "follower" (the sim follower, phase 1 without a model): the newest camera frame, the
  measured torque of follower/state, and the configuration it last commanded (before its
  first command, the follower's measured q) —
and publishes the next commanded joint positions on follower/cmd, where inference (or the
sim follower, `[follower] follow = "command"`) takes them instead of a leader's. The command
is the temporally ensembled chunk of the policy (hw_core/policy/runner.py), each joint within
its limits and at most `[policy] max_step_rad` from the previous command, validated as a
JointCommand before it goes out.

Only in RUN with a fresh status: in any other mode (STARTING, DEGRADED, SAFE, ESTOP), or
without a status, it publishes nothing — the world holds the last command — and forgets its
chunks, so it starts afresh from what it sees when RUN comes back. A command that goes out
after tick k's deadline is counted late (in the heartbeat's message, warn while it happens).
"""

import sys
import time

import numpy as np

from hw_core import topics
from hw_core.camera import CameraError, decode_image
from hw_core.clock import mono_s, stamp_ns
from hw_core.runtime import ProcessRuntime, process_args
from schemas import JointCommand, SchemaError


def main(argv=None) -> int:
    cfg, _ = process_args("policy", argv)
    p = cfg.policy
    world = "inference" in cfg.rig.processes or cfg.inference.remote
    source = p.source if p.source != "auto" else ("prediction" if world else "follower")
    # torch loads for seconds on a busy machine: before the liveliness token, so that the
    # heartbeat is never late once the supervisor sees this process alive.
    import torch

    from hw_core.data.scene_start import rig_instruction
    from hw_core.policy.runner import PolicyRunner
    from hw_core.robot.model import RobotModel

    with ProcessRuntime("policy", cfg) as rt:
        problem = f"cannot load {p.checkpoint}"
        try:
            torch.set_num_threads(p.threads)
            limits = RobotModel.load(cfg.robot.mount).limits
            runner = PolicyRunner(cfg.resolve(p.checkpoint), device=p.device, lower=limits.lower,
                                  upper=limits.upper, max_step_rad=p.max_step_rad)
            problem = f"{p.checkpoint} is not told what to do ([task] instruction)"
            runner.instruct(rig_instruction(cfg))       # which kettlebell, for a policy trained on several
        except Exception as exc:  # noqa: BLE001 - a missing or broken policy is reported, not a crash loop
            rt.set_health("error", f"policy: {problem}: {exc}")
            rt.heartbeat(force=True)
            rt.log.error("%s", rt.health_message)
            time.sleep(0.5)  # let the heartbeat carry the reason to the supervisor
            return 2
        ticks = rt.transport.subscriber(topics.WORLD_TICK, keep_all=True)
        status_sub = rt.transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
        events = rt.transport.subscriber(topics.EPISODE_EVENT)
        if source == "prediction":
            predictions = rt.transport.subscriber(topics.WORLD_PREDICTION, keep_all=False)
        else:
            images = rt.transport.subscriber(topics.camera_image(cfg.camera.name), keep_all=False)
            follower = rt.transport.subscriber(topics.FOLLOWER_STATE)
        pub = rt.transport.publisher(topics.FOLLOWER_CMD)
        rt.log.info("policy %s (%s, %s), reading %s%s", runner.name, runner.cfg.name,
                    "image only" if runner.cfg.image_only else "frame + q + torques", source,
                    f", told {runner.instruction!r}" if runner.cfg.instructions else "")

        status_timeout_s = cfg.safety.status_timeout_ms / 1000
        mode, status_at = "STARTING", -np.inf
        frame = q = tau = None
        obs_step = -1                      # the world step of the newest observation (predictions)
        follower_q = None
        refused_no_torque = False          # a torque-reading policy in a world that predicts none
        pending = None                     # the Tick waiting for its command
        driving = False
        sent = late = stale = bad = 0
        for cycle in rt.loop(200.0):
            now = mono_s()
            status = status_sub.latest()
            if status is not None:
                mode, status_at = status.mode, now
            for event in events.drain():
                if event.kind in ("start", "reset"):
                    runner.reset()
            # The newest observation of the world.
            try:
                if source == "prediction":
                    pred = predictions.latest()
                    if pred is not None and not (pred.torque_predicted or runner.cfg.image_only):
                        frame = q = tau = None     # nothing older may drive it either
                        if not refused_no_torque:
                            rt.set_health("error", f"the world predicts no torque ({pred.model_id}, a vision-only "
                                                   f"model) and {runner.name} reads torques: run an image-only policy")
                            rt.log.error("the world predicts no torque: %s does not drive", runner.name)
                            refused_no_torque = True
                    elif pred is not None:  # an image-only policy reads no torque: the zeros are not read
                        frame, q, tau, obs_step = (decode_image(pred.frame), np.array(pred.action),
                                                   np.array(pred.tau_hat), pred.step)
                else:
                    image = images.latest()
                    if image is not None:
                        frame = decode_image(image.data)
                    state = follower.latest()
                    if state is not None:
                        tau, follower_q = np.array(state.tau), np.array(state.q)
                    q = runner.previous if runner.previous is not None else follower_q
            except CameraError as exc:
                bad += 1
                rt.log.warning("an observation's frame does not decode (%s); %d so far", exc, bad)
            tick_list = ticks.drain()
            if tick_list:
                pending = tick_list[-1]    # a late process skips stale ticks rather than queue up
            if not (mode == "RUN" and now - status_at <= status_timeout_s):
                if driving:
                    rt.log.info("holding: mode %s (%d commands sent, %d late)", mode, sent, late)
                    runner.reset()
                    driving = False
                pending = None
                continue
            if pending is None or frame is None or q is None or tau is None:
                continue
            if source == "prediction" and obs_step < pending.step:
                # Wait for this step's prediction until half a period before the deadline.
                if stamp_ns() < pending.deadline_ns - pending.period_ns // 2:
                    continue
                stale += 1
            try:
                command = JointCommand(q=runner.step(frame, q, tau))
            except (SchemaError, ValueError) as exc:  # not finite, out of the message's bounds
                bad += 1
                rt.log.error("step %d: no command (%s); %d refused so far", pending.step, exc, bad)
                pending = None
                continue
            pub.put(command)
            sent += 1
            driving = True
            is_late = stamp_ns() > pending.deadline_ns
            late += is_late
            if is_late or stale:
                rt.set_health("warn" if is_late else "ok",
                              f"{late} of {sent} commands after their tick's deadline, "
                              f"{stale} on an older observation")
            elif rt.health_state != "ok":
                rt.set_health("ok")
            pending = None
    return 0


if __name__ == "__main__":
    sys.exit(main())
