"""Supervisor: starts the rig's processes, drives the 10 Hz world step, enforces the policy.

It sleeps until the next thing that is due — the next Tick, the earliest prediction deadline,
the next housekeeping cycle (200 Hz) — or until a prediction or an operator command arrives,
so a tick goes out on its due time, a deadline is judged when it passes and an e-stop is acted
on when it comes, not on the next 5 ms cycle (issue 18: tick jitter p99 3.8 ms from the cycle's
phase). Each wake:
  publish Tick(k) when step k is due → note Predictions as they arrive → settle passed
  deadlines → read heartbeats, liveliness and operator commands → restart crashed children
  → publish SystemStatus (at once when the mode, the fault or the arms' permission changes,
  else at the status rate) and print the status line.
The mode rules live in hw_core/supervision.py.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path

from hw_core import topics
from hw_core.clock import mono_s, stamp_ns
from hw_core.config import TaskConfig, save_resolved
from hw_core.procman import Child, process_argv, stop_all
from hw_core.runtime import ProcessRuntime, Wakeup, freeze_heap, request_realtime
from hw_core.status_line import StatusLine
from hw_core.supervision import RateMeter, Supervision
from hw_core.viewer import viewer_url
from schemas import EpisodeEvent, Heartbeat, OperatorCommand, Prediction, SystemStatus, Tick

CYCLE_S = 1.0 / 200.0  # housekeeping: heartbeats, liveliness, children, status


def system_status(sup: Supervision, names: list[str], mode: str, reason: str, step: int,
                  tick_rate_hz: float, feedback_enabled: bool, arms_enable: bool) -> SystemStatus:
    return SystemStatus(
        mode=mode, reason=reason[:1024], step=step, tick_rate_hz=tick_rate_hz,
        deadline_misses=sup.deadline_misses, consecutive_misses=sup.consecutive_misses,
        latency_p50_ms=sup.latency_p50_ms, latency_p99_ms=sup.latency_p99_ms,
        feedback_enabled=feedback_enabled, process_names=names,
        process_alive=[sup.health[n].alive for n in names],
        process_restarts=[sup.health[n].restarts for n in names],
        fault=sup.fault[:1024], arms_enable=arms_enable)


def run(cfg: TaskConfig, run_dir: Path, duration_s: float | None = None) -> int:
    resolved = run_dir / "config.json"
    save_resolved(cfg, resolved)
    children = [Child(n, process_argv(n, resolved, run_dir), run_dir / "logs" / f"{n}.log")
                for n in cfg.rig.processes]
    # Remote inference is watched like a child (liveliness, heartbeat) but not started here.
    names = list(cfg.rig.processes) + (["inference"] if cfg.inference.remote else [])
    status_line = StatusLine()
    with ProcessRuntime("supervisor", cfg, is_hub=True) as rt:
        t = rt.transport
        tick_pub = t.publisher(topics.WORLD_TICK)
        status_pub = t.publisher(topics.SUPERVISOR_STATUS)
        event_pub = t.publisher(topics.EPISODE_EVENT)
        heartbeats = t.raw_subscriber(topics.ALL_HEARTBEATS)
        alive = t.liveliness_watch()
        # What must be acted on when it comes, not on the next cycle: taken on zenoh's thread
        # (a prediction with its arrival time), then the loop is woken.
        wakeup = Wakeup()
        arrivals: deque[tuple[int, float]] = deque()   # (step, mono s) of each prediction
        commands: deque[OperatorCommand] = deque()

        def on_prediction(p: Prediction) -> None:
            arrivals.append((p.step, mono_s()))
            wakeup.set()

        def on_command(command: OperatorCommand) -> None:
            commands.append(command)
            wakeup.set()

        t.on_message(topics.WORLD_PREDICTION, on_prediction)
        t.on_message(topics.OPERATOR_COMMAND, on_command)

        start = mono_s()
        sup = Supervision(cfg.safety, required=names, started_at=start, period_s=cfg.period_s,
                          expects_predictions="inference" in names)
        if cfg.transport.lan_listen:
            status_line.note(f"LAN: inference hosts {', '.join(cfg.transport.inference_hosts)} "
                             f"may connect on {', '.join(cfg.transport.lan_listen)} (TLS)")
        feedback_enabled = cfg.feedback.enabled
        for child in children:
            child.start()
        refused = request_realtime(cfg.rig.realtime_priority)
        if refused:
            status_line.note(refused)
        status_line.note(f"run {cfg.task.name}: {', '.join(names)}; logs in {run_dir / 'logs'}")
        if "viewer" in names:
            status_line.note(f"operator view: {viewer_url(cfg.viewer.host, cfg.viewer.port, cfg.viewer.token)} "
                             f"(open it in a browser)")

        freeze_heap()  # setup is done: no full collection over it stalls a Tick
        step, next_tick, next_cycle = 0, start, start
        tick_rate = RateMeter(window_s=2.0)
        status_period, next_status = 1.0 / cfg.rig.status_rate_hz, start
        last_published = None
        while not rt.stop_requested:
            wakeup.sleep_until(min(next_tick, sup.next_deadline(), next_cycle))
            now = mono_s()
            if now >= next_cycle:
                next_cycle += CYCLE_S
                if next_cycle <= now:  # the machine stalled us: no burst of catch-up cycles
                    next_cycle = now + CYCLE_S
            rt.heartbeat()
            if duration_s is not None and now - start >= duration_s:
                break
            if now >= next_tick:
                tick_pub.put(Tick(step=step, deadline_ns=stamp_ns() + int(cfg.period_s * 1e9),
                                  period_ns=int(cfg.period_s * 1e9)))
                sup.tick_published(step, now)
                tick_rate.add(now)
                step += 1
                next_tick += cfg.period_s
                if next_tick < now:  # we fell behind (machine stalled): do not burst
                    next_tick = now + cfg.period_s
            # Settled as of before the drain: a prediction that comes in between is judged on
            # the next pass, with its own arrival time, not counted a miss now.
            settle_at = mono_s()
            while arrivals:
                sup.prediction_arrived(*arrivals.popleft())
            sup.check_deadlines(settle_at)
            for _, hb in heartbeats.drain():
                if isinstance(hb, Heartbeat):
                    sup.heartbeat(hb.process, hb.state, hb.message, now)
            sup.set_alive(alive.snapshot())
            while commands:
                command = commands.popleft()
                note = f"operator: {command.action}"
                if command.action == "estop":
                    sup.estop = True
                elif command.action == "release_estop":
                    sup.estop = False
                elif command.action == "fault_clear":
                    cleared = sup.clear_fault()
                    note += f" ({cleared})" if cleared else " (no fault was latched)"
                else:
                    feedback_enabled = command.action == "feedback_on"
                status_line.note(note)
            for child in children:
                report = child.poll(now)
                if report:
                    status_line.note(report)
                sup.health[child.name].restarts = child.restarts

            mode, reason = sup.mode(now)
            arms_enable = sup.arms_enable(now)
            changed = (mode, sup.fault, arms_enable, feedback_enabled) != last_published
            if changed or now >= next_status:
                next_status = now + status_period
                last_published = (mode, sup.fault, arms_enable, feedback_enabled)
                status = system_status(sup, names, mode, reason, step, tick_rate.rate_hz,
                                       feedback_enabled, arms_enable)
                status_pub.put(status)
                status_line.show(now - start, status)

        # Clean shutdown: SAFE first (feedback off everywhere), then the children.
        mode, _ = sup.mode(mono_s())
        status_pub.put(system_status(sup, names, "SAFE", "supervisor stopping", step, 0.0,
                                     feedback_enabled=False, arms_enable=False))
        event_pub.put(EpisodeEvent(kind="stop", episode="", note="supervisor stopping"))
        rt.heartbeat(force=True)
        time.sleep(0.3)  # let the logger record the stop before it is told to exit
        stop_all(children)
        status_line.finish(f"stopped after {mono_s() - start:.1f} s: {step} ticks, "
                           f"{sup.deadline_misses} deadline misses, last mode {mode}")
    return 0


def main(argv=None) -> int:
    """`python -m processes.supervisor --config CFG --run-dir DIR [--duration S]`: started as
    every process is (benchmarks in hw_core/bench do this; hw_core must not import tools/).
    People run `hapticworld run <task>`."""
    import argparse

    from hw_core.runtime import process_args

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--duration", type=float, default=None, metavar="S")
    ours, rest = parser.parse_known_args(argv)
    cfg, args = process_args("supervisor", rest)
    run_dir = args.run_dir.resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run(cfg, run_dir, duration_s=ours.duration)


if __name__ == "__main__":
    sys.exit(main())
