"""Haptics process: world torques → smooth, clamped TorqueCommands (≥ 200 Hz).

What is rendered is chosen by `[haptics] source`:
- "prediction" (phase 2): each Prediction's τ̂ (10 Hz), with g at the commanded
  configuration the prediction was made for;
- "follower" (phase 1, bilateral teleoperation): the newest follower/state's measured τ
  (~100 Hz), with g at the follower's measured configuration.
Either way τ_render = −gain ⊙ (τ − g(q)) (sign convention in hw_core/haptics/render.py),
filtered (Kalman or low-pass), faded out when feedback is off or the mode is DEGRADED, cut at
once in SAFE / ESTOP or without a fresh supervisor status, rate-limited, clamped.
A prediction out of order, late by step or by stamp is never rendered (hw_core/haptics/
freshness.py); a target expires one world step plus the staleness limit after it came (the
follower's state: after the staleness limit), so a hung source fades out within that.
TorqueCommands keep streaming with feedback off, so prediction and logging go on.
"""

import sys

import numpy as np

from hw_core import topics
from hw_core.clock import mono_s, stamp_ns
from hw_core.haptics.filters import make_filter
from hw_core.haptics.freshness import PredictionGate
from hw_core.haptics.render import HapticRenderer
from hw_core.robot.model import RobotModel
from hw_core.runtime import ProcessRuntime, process_args, request_realtime
from schemas import TorqueCommand


def main(argv=None) -> int:
    cfg, _ = process_args("haptics", argv)
    h = cfg.haptics
    from_follower = h.source == "follower"
    model = RobotModel.load(cfg.robot.mount)
    # Without a fresh target for 1.5 input periods the Kalman filter holds instead of extrapolating.
    input_period_s = 1.0 / cfg.follower.publish_hz if from_follower else cfg.period_s
    staleness_s = cfg.safety.staleness_ms / 1000
    renderer = HapticRenderer(
        model.gravity,
        make_filter(h.filter, h.lowpass_cutoff_hz, h.kalman_process_var, h.kalman_measurement_var,
                    hold_after_s=1.5 * input_period_s),
        gain=np.array(h.gain), clamp_nm=np.array(cfg.safety.torque_clamp_nm),
        rate_limit_nm_per_s=h.rate_limit_nm_per_s, fade_s=h.fade_s,
        # A prediction holds for one world step, then fades out by the staleness limit.
        target_hold_s=staleness_s if from_follower else cfg.period_s,
        target_fade_s=staleness_s,
        max_dt_s=2.0 / h.rate_hz)
    gate = PredictionGate(cfg.period_s, staleness_s)
    status_timeout = cfg.safety.status_timeout_ms / 1000
    with ProcessRuntime("haptics", cfg) as rt:
        if from_follower:
            follower = rt.transport.subscriber(topics.FOLLOWER_STATE, keep_all=False)
        else:
            predictions = rt.transport.subscriber(topics.WORLD_PREDICTION, keep_all=True)
            ticks = rt.transport.subscriber(topics.WORLD_TICK, keep_all=True)
        status_sub = rt.transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
        pub = rt.transport.publisher(topics.LEADER_TORQUE_CMD)
        refused = request_realtime(h.realtime_priority)
        if refused:
            rt.log.warning("[haptics] realtime_priority: %s", refused)
        mode, feedback_enabled, status_at = "STARTING", False, -np.inf
        last, refusal_logged_at = mono_s(), -np.inf
        told_no_torque = False
        for cycle in rt.loop(h.rate_hz):
            now = mono_s()
            dt, last = now - last, now
            status = status_sub.latest()
            if status is not None:
                mode, feedback_enabled, status_at = status.mode, status.feedback_enabled, now
            if from_follower:
                state = follower.latest()
                if state is not None:
                    renderer.on_follower_state(np.array(state.tau), np.array(state.q),
                                               age_s=(stamp_ns() - state.header.stamp_ns) / 1e9)
            else:
                for tick in ticks.drain():
                    gate.on_tick(tick.step)
                for p in predictions.drain():
                    refused = gate.accept(p.step, p.header.stamp_ns, stamp_ns())
                    if not refused and not p.torque_predicted:
                        # A vision-only model: nothing to feel (its zeros are not a torque;
                        # rendered, −(0 − g) would push the leader by its own gravity).
                        if not told_no_torque:
                            # Said where the operator sees it (the status line, the viewer's
                            # process list): with feedback on they feel nothing, by design.
                            rt.set_health("warn", f"the world predicts no torque ({p.model_id}, a vision-only "
                                                  f"model): nothing is rendered")
                            rt.log.info("the world predicts no torque (%s, a vision-only model): "
                                        "nothing is rendered", p.model_id)
                            told_no_torque = True
                        continue
                    if refused:
                        if now - refusal_logged_at >= 1.0:  # a flood of them must not flood the log
                            refusal_logged_at = now
                            rt.log.warning("prediction %d not rendered: %s (refused so far: %s)",
                                           p.step, refused, dict(gate.refused))
                        continue
                    # g at the commanded configuration the prediction was made for.
                    renderer.on_prediction(p.step, np.array(p.tau_hat), np.array(p.action),
                                           age_s=(stamp_ns() - p.header.stamp_ns) / 1e9)
            fresh = now - status_at <= status_timeout
            cut = not fresh or mode in ("SAFE", "ESTOP", "STARTING")
            allowed = fresh and mode == "RUN" and feedback_enabled
            tau = renderer.step(dt, allowed, cut=cut)
            pub.put(TorqueCommand(tau=tau, step=max(-1, renderer.last_step),
                                  feedback_on=bool(renderer.weight > 0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
