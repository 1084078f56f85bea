"""Inference process: on every Tick, one predictor step from the newest command.

The action is the newest leader state (teleoperation inside the model) or, when a policy
drives, the newest follower command; before either arrives, the predictor's own start.
A bad output (non-finite or out-of-bound torque, a step that raised) is refused, logged with
the predictor and the joint, and counted; it is a missed deadline, and a predictor that keeps
at it reports an error (the rig goes SAFE) until it produces good outputs again.
"""

import sys
import time

import numpy as np

from hw_core import topics
from hw_core.clock import mono_s, stamp_ns
from hw_core.late_ticks import LateTicks
from hw_core.predictors import PredictorError, make_predictor
from hw_core.predictors.output_guard import OutputGuard
from hw_core.runtime import ProcessRuntime, process_args
from schemas import N_JOINTS, Prediction


def main(argv=None) -> int:
    cfg, _ = process_args("inference", argv)
    with ProcessRuntime("inference", cfg) as rt:
        try:
            predictor = make_predictor(cfg)
        except PredictorError as exc:
            rt.set_health("error", str(exc))
            rt.heartbeat(force=True)
            rt.log.error("%s", exc)
            time.sleep(0.5)  # let the heartbeat carry the reason to the supervisor
            return 2
        ticks = rt.transport.subscriber(topics.WORLD_TICK, keep_all=True)
        leader = rt.transport.subscriber(topics.LEADER_STATE)
        policy = rt.transport.subscriber(topics.FOLLOWER_CMD)
        events = rt.transport.subscriber(topics.EPISODE_EVENT)
        pub = rt.transport.publisher(topics.WORLD_PREDICTION)
        # Before a command arrives, hold the predictor's own start pose (the physics world's
        # arm would otherwise be driven to q = 0 and thrash while the leader comes up).
        start = getattr(predictor, "start_q", None)
        action = np.array(start, dtype=float) if start is not None else np.zeros(N_JOINTS)
        # A new predictor is as good as one reset now: a start it missed came before it was
        # made, and one it takes later replaces this (demos tell stale predictions by it).
        action_stamp_ns, reset_stamp_ns = 0, stamp_ns()
        guard = OutputGuard(predictor.name)
        late_ticks = LateTicks()
        rt.log.info("predictor %s (%s) ready", predictor.name, predictor.model_id)
        # Poll fast so that a Tick is answered within ~2 ms of its arrival.
        for cycle in rt.loop(500.0):
            for event in events.drain():
                if event.kind in ("reset", "start"):
                    predictor.reset()
                    reset_stamp_ns = event.header.stamp_ns
            newest = leader.latest() or policy.latest()
            if newest is not None:
                action, action_stamp_ns = np.asarray(newest.q), newest.header.stamp_ns
            tick_list = ticks.drain()
            if not tick_list:
                continue
            tick = tick_list[-1]  # a late process skips stale ticks rather than queue up
            if note := late_ticks.seen(tick_list, stamp_ns()):
                rt.log.warning("%s", note)
            t0 = mono_s()
            try:
                out = predictor.step(action)
                refused = guard.check_torque(out.tau, predictor.predicts_torque)
                if not refused:
                    used = action if out.action is None else out.action
                    prediction = Prediction(
                        step=tick.step, frame_format=out.frame_format, width=out.width,
                        height=out.height, frame=out.frame, action=used,
                        tau_hat=np.zeros(N_JOINTS) if out.tau is None else out.tau,
                        torque_predicted=out.tau is not None,
                        action_stamp_ns=action_stamp_ns, latency_ms=(mono_s() - t0) * 1000.0,
                        predictor=predictor.name, model_id=predictor.model_id, reset_stamp_ns=reset_stamp_ns)
            except Exception as exc:  # noqa: BLE001 - whatever a predictor does, the process stays up
                refused = guard.bad(f"step raised {type(exc).__name__}: {exc}")
            if refused:
                rt.log.error("step %d not published: %s (%d bad in a row, %d in all)",
                             tick.step, refused, guard.bad_in_a_row, guard.bad_total)
                if guard.failing:
                    rt.set_health("error", f"{refused} ({guard.bad_in_a_row} bad outputs in a row)")
                continue
            if rt.health_state == "error":  # good outputs again
                rt.set_health("ok")
            pub.put(prediction)
    return 0


if __name__ == "__main__":
    sys.exit(main())
