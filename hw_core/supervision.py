"""The supervisor's policy, pure (no zenoh, no processes): deadlines, health, the mode.

DESIGN.md's safety rules, in order of precedence:
- an e-stop disables feedback at once and latches (ESTOP) until released;
- a motor fault (an arm's heartbeat in state "fault") latches SAFE, naming the motor and its
  code, until the operator clears it (`clear_fault`); until then no arm may be enabled;
- a dead or hung process (liveliness lost, heartbeat late) or a process reporting an error
  → SAFE (no feedback) until it is back;
- one missed deadline holds the last target (still RUN); `degraded_after_misses` in a row
  → DEGRADED (feedback fades to zero); misses going on for `safe_after_degraded_s` → SAFE;
  `recover_after_ok` on-time predictions → RUN.
Before every required process is up and the first prediction arrived the mode is STARTING
(no feedback); past the start-up grace it is SAFE, with the reason.

`arms_enable` is the arms' permission to enable their motors: every required process is up
and no fault is latched. An arm that is enabled stays enabled (its gravity compensation holds
the arm) whatever happens to the others; the mode decides the feedback.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from hw_core.config import SafetyConfig


def percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[index]


class RateMeter:
    """Events per second over a sliding window of monotonic times."""

    def __init__(self, window_s: float = 2.0):
        self.window_s = window_s
        self._times: deque[float] = deque()

    def add(self, t: float) -> None:
        self._times.append(t)
        while self._times[-1] - self._times[0] > self.window_s:
            self._times.popleft()

    @property
    def rate_hz(self) -> float:
        w = self._times
        return (len(w) - 1) / (w[-1] - w[0]) if len(w) > 1 and w[-1] > w[0] else 0.0


@dataclass
class ProcessHealth:
    alive: bool = False                # liveliness token present
    last_heartbeat: float | None = None  # monotonic s
    state: str = "ok"                  # from the heartbeat: ok / warn / error
    message: str = ""
    restarts: int = 0


@dataclass
class Supervision:
    safety: SafetyConfig
    required: list[str]
    started_at: float
    period_s: float
    expects_predictions: bool = True  # False when the task runs no inference (phase 1)
    all_up_once: bool = False         # every required process has been healthy at least once
    estop: bool = False
    deadline_misses: int = 0
    consecutive_misses: int = 0
    ok_streak: int = 0
    degraded: bool = False
    degraded_since: float | None = None   # monotonic s when DEGRADED began
    fault: str = ""                       # the latched motor fault ("" none)
    first_prediction: bool = False
    health: dict[str, ProcessHealth] = field(default_factory=dict)
    latencies_ms: list[float] = field(default_factory=list)
    _pending: dict[int, float] = field(default_factory=dict)   # step → deadline (mono s)
    _arrived: dict[int, float] = field(default_factory=dict)   # step → arrival (mono s)
    _tick_time: dict[int, float] = field(default_factory=dict)
    _missed_tick_time: dict[int, float] = field(default_factory=dict)  # recent misses: step → tick
    late_ms: float | None = None          # how late the newest late prediction came (ms after its tick)
    late_step: int = -1                   # … and its step
    miss_streak_from: int = -1            # the first step of the current run of misses

    def __post_init__(self):
        for name in self.required:
            self.health.setdefault(name, ProcessHealth())

    # ---- the world step
    def tick_published(self, step: int, now: float) -> None:
        self._pending[step] = now + self.period_s
        self._tick_time[step] = now

    def prediction_arrived(self, step: int, now: float) -> None:
        if step in self._missed_tick_time:  # after its deadline was settled: how late it came
            late_ms = (now - self._missed_tick_time.pop(step)) * 1000.0
            self.latencies_ms.append(late_ms)   # the percentiles show the bad case too
            del self.latencies_ms[:-200]
            if step >= self.miss_streak_from:   # (a straggler of an earlier run of misses is not news)
                self.late_ms, self.late_step = late_ms, step
            return
        if step in self._pending and step not in self._arrived:
            self._arrived[step] = now
            self.latencies_ms.append((now - self._tick_time[step]) * 1000.0)
            del self.latencies_ms[:-200]
            self.first_prediction = True

    def next_deadline(self) -> float:
        """The earliest deadline not yet settled (mono s; inf with none pending): the
        supervisor wakes for it, so a miss is judged when it happens."""
        return min(self._pending.values(), default=float("inf"))

    def check_deadlines(self, now: float) -> list[int]:
        """Settle every step whose deadline has passed; returns the steps that missed."""
        missed = []
        for step in sorted(self._pending):
            deadline = self._pending[step]
            if deadline > now:
                break
            arrived = self._arrived.pop(step, None)
            del self._pending[step]
            tick_time = self._tick_time.pop(step, None)
            if arrived is not None and arrived <= deadline:
                self.consecutive_misses = 0
                self.ok_streak += 1
                if self.ok_streak >= self.safety.recover_after_ok:
                    self.degraded, self.degraded_since = False, None
            elif self.first_prediction:  # before the first prediction it is start-up, not a miss
                missed.append(step)
                if not self.consecutive_misses:
                    self.miss_streak_from = step
                if arrived is not None and tick_time is not None:   # came, but late
                    self.late_ms, self.late_step = (arrived - tick_time) * 1000.0, step
                elif tick_time is not None:                          # may yet come: say how late
                    self._missed_tick_time[step] = tick_time
                    if len(self._missed_tick_time) > 100:
                        del self._missed_tick_time[min(self._missed_tick_time)]
                self.deadline_misses += 1
                self.consecutive_misses += 1
                self.ok_streak = 0
                if self.consecutive_misses >= self.safety.degraded_after_misses and not self.degraded:
                    self.degraded, self.degraded_since = True, now
        return missed

    # ---- process health
    def heartbeat(self, process: str, state: str, message: str, now: float) -> None:
        health = self.health.setdefault(process, ProcessHealth())
        health.last_heartbeat, health.state, health.message = now, state, message
        if state == "fault" and not self.fault:
            self.fault = f"{process}: {message}"

    def clear_fault(self) -> str:
        """The operator's acknowledgement: the arms may be enabled again. Returns what was
        cleared ("" if nothing was latched)."""
        cleared, self.fault = self.fault, ""
        for health in self.health.values():
            if health.state == "fault":  # that report is answered; a new one latches again
                health.state, health.message = "warn", "fault cleared by the operator"
        return cleared

    def arms_enable(self, now: float) -> bool:
        return not self.fault and not self.unhealthy(now)

    def set_alive(self, alive: set[str]) -> None:
        for name, health in self.health.items():
            health.alive = name in alive

    def unhealthy(self, now: float) -> list[str]:
        """'name: why' for each required process that is dead, hung or in error."""
        timeout = self.safety.heartbeat_timeout_ms / 1000.0
        out = []
        for name in self.required:
            h = self.health[name]
            if not h.alive:
                last_error = f" (last error: {h.message})" if h.state == "error" and h.message else ""
                out.append(f"{name}: not running{last_error}")
            elif h.last_heartbeat is None or now - h.last_heartbeat > timeout:
                out.append(f"{name}: heartbeat late (hung?)")
            elif h.state in ("error", "fault"):
                out.append(f"{name}: {h.message or h.state}")
        return out

    # ---- the mode
    def mode(self, now: float) -> tuple[str, str]:
        if self.estop:
            return "ESTOP", "e-stop pressed"
        if self.fault:
            return "SAFE", f"fault latched: {self.fault}; clear it with `hapticworld fault clear`"
        bad = self.unhealthy(now)
        starting = now - self.started_at < self.safety.startup_grace_s
        if bad:
            return ("STARTING" if starting and not self.all_up_once else "SAFE"), "; ".join(bad)
        self.all_up_once = True
        if not self.expects_predictions:
            return "RUN", ""
        if not self.first_prediction:
            if starting:
                return "STARTING", "waiting for the first prediction"
            return "SAFE", "no prediction has arrived"
        if self.degraded:
            if now - self.degraded_since >= self.safety.safe_after_degraded_s:
                return "SAFE", (f"deadline misses for {now - self.degraded_since:.1f} s "
                                f"({self.consecutive_misses} in a row; {self.miss_account()})")
            if not self.consecutive_misses:
                return "DEGRADED", (f"recovering: {self.ok_streak} of {self.safety.recover_after_ok} "
                                    f"on-time predictions in a row")
            return "DEGRADED", f"{self.consecutive_misses} deadline misses in a row; {self.miss_account()}"
        if self.consecutive_misses:
            return "RUN", "holding the last target (one missed deadline)"
        return "RUN", ""

    def miss_account(self) -> str:
        """Late or absent, for the reason: a prediction that comes after its deadline points at
        a slow predictor or a loaded machine, none at all at a lost link or a stuck process."""
        if self.late_ms is not None and self.late_step >= self.miss_streak_from:
            return f"the latest prediction came {self.late_ms:.0f} ms after its tick (step {self.late_step})"
        return f"no prediction has arrived since step {self.miss_streak_from}"

    @property
    def latency_p50_ms(self) -> float:
        return percentile(self.latencies_ms, 50)

    @property
    def latency_p99_ms(self) -> float:
        return percentile(self.latencies_ms, 99)
