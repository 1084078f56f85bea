"""`hapticworld bench haptics`: the haptic stage on the emulated leader, as processes.

The rig runs the real `leader` (arm_can, emulated arm, CAN loop at its configured rate,
publishing every cycle for the bench) and `haptics` processes under the supervisor; this
bench stands in for inference and answers each world step's Tick with a Prediction (of that
step, as inference does) whose τ̂ on joint4 toggles by ±`step_nm` every 0.5 s. From leader/state (one per CAN cycle) it measures:
- CAN loop rate and jitter (cycle-to-cycle stamp intervals);
- latency: from a Prediction's publish stamp to the first CAN cycle whose wire torque moved
  by more than 20 % of the expected change (prediction → haptics → arm_can → frame);
- smoothness: the largest change of the feedback torque between two CAN cycles, next to the
  raw step of the 10 Hz targets, and as a share of what the rate limit allows over that
  cycle's interval; the fastest change over any 10 ms, next to the rate limit — for the Kalman
  and the low-pass filter. The states are stamped with their cycle's instant (arm_can), the
  clock the leader's law keeps its rate by. Both leave out the cycles where the leader's
  joint-limit guard acts (a joint at or past its limit: the bench's own feedback pushes joint4
  there): the guard drops feedback to zero at once by design, which is a safety fall, not the
  filter's stream; how many cycles that was is printed beside them.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from hw_core import topics
from hw_core.bench.rig import start_rig, stop_rig
from hw_core.ports import free_port
from hw_core.clock import mono_s
from hw_core.config import load_task
from hw_core.robot.model import RobotModel
from hw_core.supervision import percentile
from hw_core.transport import Transport
from schemas import Prediction

JOINT = 3  # joint4
BENCH_HOME = [-0.6564, 0.4507, 0.4398, 1.2, 0.6448, 0.1819, -0.9419, -0.3041]  # rad; joint4 mid-range


def _run_filter(filter_kind: str, duration_s: float, step_nm: float, realtime_priority: int) -> dict:
    port = free_port()
    overrides = {
        "transport.hub": f"tcp/127.0.0.1:{port}", "transport.rig": f"benchh{port}",
        "rig.processes": ["leader", "haptics"], "haptics.filter": filter_kind,
        "leader.publish_hz": 500.0, "leader.hand.script": "sine",
        # The demo's home has joint4 0.17 rad below its limit, where the bench's own feedback
        # pushes it into the joint-limit guard: sway around mid-range instead.
        "leader.hand.home": BENCH_HOME,
        # Both loops (their zenoh threads with them) SCHED_FIFO, or not (the demo's default).
        "leader.realtime_priority": realtime_priority, "haptics.realtime_priority": realtime_priority,
    }
    cfg = load_task("demo", overrides)
    model = RobotModel.load(cfg.robot.mount)
    with tempfile.TemporaryDirectory() as tmp:
        rig = start_rig(cfg, Path(tmp) / "run", duration_s=duration_s + 8)
        transport = Transport(cfg.transport, "bench")
        try:
            states = transport.subscriber(topics.LEADER_STATE, keep_all=True)
            status = transport.subscriber(topics.SUPERVISOR_STATUS)
            pub = transport.publisher(topics.WORLD_PREDICTION)
            ticks = transport.subscriber(topics.WORLD_TICK, keep_all=True)
            deadline = mono_s() + 60
            while mono_s() < deadline:  # wait for the rig to be up
                s = status.latest()
                if s is not None and s.mode == "RUN" and states.drain():
                    break
                time.sleep(0.05)
            else:
                raise RuntimeError("the leader/haptics rig did not reach RUN within 60 s")
            time.sleep(1.0)
            collected, toggles = [], []   # leader states; (stamp_ns, sign) of each toggle
            q = np.zeros(8)
            k, sign = 0, 1.0
            ticks.drain()
            start = mono_s()
            while mono_s() - start < duration_s:
                for s in states.drain():
                    collected.append(s)
                    q = np.array(s.q)
                due = ticks.drain()
                if due:
                    if k % 5 == 0:
                        sign = -sign
                    tau_hat = model.gravity(q)
                    tau_hat[JOINT] += sign * step_nm
                    msg = pub.put(Prediction(step=due[-1].step, frame_format="jpeg", width=1, height=1,
                                             frame=b"\xff", tau_hat=tau_hat, action=q,
                                             latency_ms=0.0, predictor="bench", model_id="bench"))
                    if k % 5 == 0:
                        toggles.append((msg.header.stamp_ns, sign))
                    k += 1
                time.sleep(0.0005)
            collected += states.drain()
        finally:
            transport.close()
            stop_rig(rig)
    stamps = np.array([s.header.stamp_ns for s in collected], dtype=np.int64)
    q = np.array([s.q for s in collected]).reshape(-1, 8)
    # A state's tau_cmd was computed from the previous cycle's q (the motors' answers to this
    # cycle's frames come after it is sent, and are the q published with it): its gravity part
    # is g at the previous state's q. (g at the published q reads the arm's own sway as feedback.)
    computed_at = np.vstack([q[:1], q[:-1]])
    feedback = np.array([np.array(s.tau_cmd) - model.gravity(qc) for s, qc in zip(collected, computed_at)])[:, JOINT]
    margin = 1e-3  # rad: the guard acts past the limit; the state's q may be a cycle behind
    at_limit = ((q < model.limits.lower + margin) | (q > model.limits.upper - margin)).any(axis=1)
    intervals_ms = np.diff(stamps) / 1e6
    latencies = []
    for t_ns, new_sign in toggles[1:]:
        after = np.nonzero(stamps > t_ns)[0]
        if not len(after):
            continue
        base = feedback[after[0] - 1] if after[0] > 0 else 0.0
        # Rendered feedback is −(τ̂ − g): a +step in τ̂ pushes the wire torque down.
        moved = np.nonzero(-new_sign * (feedback[after] - base) > 0.2 * step_nm)[0]
        if len(moved):
            latencies.append((stamps[after[moved[0]]] - t_ns) / 1e6)
    return {
        "loop_hz": 1000.0 / float(np.median(intervals_ms)) if len(intervals_ms) else 0.0,
        "jitter_p50_ms": percentile(list(np.abs(intervals_ms - np.median(intervals_ms))), 50),
        "jitter_p99_ms": percentile(list(np.abs(intervals_ms - np.median(intervals_ms))), 99),
        "latency_p50_ms": percentile(latencies, 50),
        "latency_p99_ms": percentile(latencies, 99),
        "largest_step_nm": _largest_step(feedback, at_limit),
        "largest_rate_nm_per_s": _largest_rate(stamps, feedback, at_limit, window_s=0.01),
        "largest_step_share": _largest_step_share(stamps, feedback, at_limit, cfg.haptics.rate_limit_nm_per_s),
        "guard_cycles": int(at_limit.sum()),
        "cycles": len(collected),
    }


def _largest_step(feedback: np.ndarray, at_limit: np.ndarray) -> float:
    """The largest change between two consecutive CAN cycles, neither at a joint limit."""
    ok = ~(at_limit[:-1] | at_limit[1:])
    steps = np.abs(np.diff(feedback))[ok]
    return float(steps.max()) if len(steps) else 0.0


def _largest_step_share(stamps_ns: np.ndarray, feedback: np.ndarray, at_limit: np.ndarray,
                        rate_nm_per_s: float, max_dt_s: float = 0.01) -> float:
    """The largest change between two consecutive CAN cycles as a share of what the rate
    limit allows over their interval (the leader's law: rate × its cycle's dt, dt bounded by
    `max_dt_s`); above 1 is a step larger than the rate limit. Cycles at a joint limit are
    left out, as in `_largest_step`."""
    if len(feedback) < 2:
        return 0.0
    ok = ~(at_limit[:-1] | at_limit[1:])
    dt = np.minimum(np.diff(stamps_ns) / 1e9, max_dt_s)
    allowed = rate_nm_per_s * np.maximum(dt, 1e-9)
    share = np.abs(np.diff(feedback)) / allowed
    return float(share[ok].max()) if ok.any() else 0.0


def _largest_rate(stamps_ns: np.ndarray, feedback: np.ndarray, at_limit: np.ndarray, window_s: float) -> float:
    """The fastest change of the feedback over any `window_s` (N·m/s): what the rate limit
    bounds. Over a window rather than cycle to cycle, since a late CAN cycle shows at once what
    the 200 Hz haptics stream moved in the meantime. Windows holding a cycle at a joint limit
    are left out."""
    if len(feedback) < 2:
        return 0.0
    t = (stamps_ns - stamps_ns[0]) / 1e9
    later = np.searchsorted(t, t + window_s)
    guarded_before = np.concatenate([[0], np.cumsum(at_limit)])   # guarded cycles in [0, i)
    ok = later < len(t)
    ok[ok] &= guarded_before[later[ok] + 1] - guarded_before[np.nonzero(ok)[0]] == 0
    span = t[later[ok]] - t[ok]
    return float(np.max(np.abs(feedback[later[ok]] - feedback[ok]) / span)) if ok.any() else 0.0


def run_haptics_bench(duration_s: float = 10.0, step_nm: float = 2.0, realtime_priority: int = 0) -> list[tuple]:
    """`realtime_priority`: both loops' SCHED_FIFO priority (0: normal scheduling, as the demo)."""
    rows = [("realtime_priority", realtime_priority, "(SCHED_FIFO of the leader's and haptics' loops; 0: normal)")]
    for kind in ("kalman", "lowpass"):
        r = _run_filter(kind, duration_s, step_nm, realtime_priority)
        rows += [
            (f"{kind}_can_loop_hz", r["loop_hz"], "Hz (median cycle interval)"),
            (f"{kind}_can_jitter_p50_ms", r["jitter_p50_ms"], "ms"),
            (f"{kind}_can_jitter_p99_ms", r["jitter_p99_ms"], "ms"),
            (f"{kind}_prediction_to_wire_p50_ms", r["latency_p50_ms"], "ms (first CAN cycle showing 20 % of the change)"),
            (f"{kind}_prediction_to_wire_p99_ms", r["latency_p99_ms"], "ms"),
            (f"{kind}_largest_step_per_cycle_nm", r["largest_step_nm"], f"N·m (raw 10 Hz target step: {2 * step_nm:g} N·m)"),
            (f"{kind}_largest_rate_nm_per_s", r["largest_rate_nm_per_s"], "N·m/s over any 10 ms (the rate limit: 60)"),
            (f"{kind}_largest_step_share", r["largest_step_share"],
             "of the rate limit × the cycle's interval (> 1: a step larger than the rate limit)"),
            (f"{kind}_guard_cycles", r["guard_cycles"], "CAN cycles at a joint limit (left out of the two above)"),
            (f"{kind}_cycles", r["cycles"], ""),
        ]
    return rows
