"""The leader arm's control law, pure: what torque goes on the wire this CAN cycle.

    τ_wire = clamp_wire( ramp · ( g(q) + w · clamp_fb(τ_fb) ) )

- g(q): the leader's own gravity compensation (always on while enabled);
- τ_fb: the newest TorqueCommand from haptics; its weight w is 1 while it is fresh, fades
  linearly to 0 between half the staleness limit and the limit (a command older than the
  limit is never applied), and is 0 unless the supervisor's newest status allows feedback
  (RUN or DEGRADED, which haptics fades itself), the status is fresh, the command says
  feedback_on, and no joint moves faster than its velocity guard;
- joint-limit guard: feedback that would push a joint further past its limit is dropped;
- ramp: 0 → 1 over `ramp_s` after enabling and back to 0 before disabling, so the operator
  never feels a step;
- clamp_fb / clamp_wire: the task's per-joint feedback clamp and the wire clamp, last.
Every input is distrusted: non-finite values become 0 before the clamps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from hw_core.haptics.render import clamp

FEEDBACK_MODES = ("RUN", "DEGRADED")


@dataclass
class LeaderLimits:
    feedback_clamp_nm: np.ndarray     # (8,) the task's torque_clamp_nm
    wire_clamp_nm: np.ndarray         # (8,) total torque on the wire
    staleness_s: float                # TorqueCommand age limit
    status_timeout_s: float           # SystemStatus age limit
    velocity_limit: np.ndarray        # (8,) rad/s
    lower: np.ndarray                 # (8,) rad
    upper: np.ndarray                 # (8,) rad
    ramp_s: float = 0.5


class LeaderControl:
    def __init__(self, gravity: Callable[[np.ndarray], np.ndarray], limits: LeaderLimits,
                 gravity_compensation: bool = True):
        self.gravity = gravity
        self.limits = limits
        self.gravity_compensation = gravity_compensation
        self.tau_cmd = np.zeros(8)
        self.cmd_arrival = -np.inf       # monotonic s
        self.cmd_stamp_ns = 0
        self.cmd_feedback_on = False
        self.cmd_step = -1
        self.mode = "STARTING"
        self.status_feedback = False
        self.status_arrival = -np.inf
        self.enabled_at: float | None = None
        self.stopping_at: float | None = None
        self.reason = ""                 # why feedback is off right now (for the heartbeat)

    # ---- inputs
    def on_torque_command(self, tau, stamp_ns: int, feedback_on: bool, now: float, step: int = -1) -> None:
        self.cmd_step = step
        tau = np.asarray(tau, dtype=float)
        self.tau_cmd = np.where(np.isfinite(tau), tau, 0.0) if tau.shape == (8,) else np.zeros(8)
        self.cmd_stamp_ns, self.cmd_feedback_on, self.cmd_arrival = stamp_ns, feedback_on, now

    def on_status(self, mode: str, feedback_enabled: bool, now: float) -> None:
        self.mode, self.status_feedback, self.status_arrival = mode, feedback_enabled, now

    def start(self, now: float) -> None:
        self.enabled_at, self.stopping_at = now, None

    def stop(self, now: float) -> None:
        """Begin the ramp down; `stopped(now)` says when it is safe to disable."""
        if self.stopping_at is None:
            self.stopping_at = now

    def stopped(self, now: float) -> bool:
        return self.stopping_at is not None and now - self.stopping_at >= self.limits.ramp_s

    # ---- the law
    def ramp(self, now: float) -> float:
        if self.enabled_at is None:
            return 0.0
        up = min(1.0, (now - self.enabled_at) / self.limits.ramp_s) if self.limits.ramp_s > 0 else 1.0
        if self.stopping_at is None:
            return up
        down = 1.0 - (now - self.stopping_at) / self.limits.ramp_s if self.limits.ramp_s > 0 else 0.0
        return max(0.0, min(up, down))

    def feedback_weight(self, now: float, now_wall_ns: int, dq: np.ndarray) -> float:
        lim = self.limits
        age = max(now - self.cmd_arrival, abs(now_wall_ns - self.cmd_stamp_ns) / 1e9)
        if not age < lim.staleness_s:
            self.reason = "torque command stale"
            return 0.0
        if now - self.status_arrival > lim.status_timeout_s:
            self.reason = "no supervisor status"
            return 0.0
        if self.mode not in FEEDBACK_MODES or not self.status_feedback or not self.cmd_feedback_on:
            self.reason = f"feedback off (mode {self.mode})"
            return 0.0
        if np.any(~np.isfinite(dq)) or np.any(np.abs(dq) > lim.velocity_limit):
            self.reason = "velocity guard"
            return 0.0
        self.reason = ""
        half = lim.staleness_s / 2
        return 1.0 if age <= half else max(0.0, (lim.staleness_s - age) / half)

    def compute(self, now: float, now_wall_ns: int, q: np.ndarray, dq: np.ndarray):
        """(τ_wire, τ_feedback) for this cycle, both (8,) N·m."""
        lim = self.limits
        q = np.where(np.isfinite(q), q, 0.0)
        feedback = self.feedback_weight(now, now_wall_ns, dq) * clamp(self.tau_cmd, lim.feedback_clamp_nm)
        # Joint-limit guard: never push a joint further out of its range.
        feedback = np.where((q > lim.upper) & (feedback > 0), 0.0, feedback)
        feedback = np.where((q < lim.lower) & (feedback < 0), 0.0, feedback)
        gravity = self.gravity(q) if self.gravity_compensation else np.zeros(8)
        r = self.ramp(now)
        wire = clamp(r * (gravity + feedback), lim.wire_clamp_nm)
        return wire, r * feedback
