"""The follower arm's control law, pure: MIT-mode PD tracking of the commanded positions.

Each motor gets p_ref = the commanded position (clipped to the joint limits and moved at most
`max_speed`·dt per cycle: the velocity guard, with dt bounded so that a stalled loop or a
burst of commands after one never moves the arm further in one cycle), kp/kd = OpenArm's follower gains (ramped in
over `ramp_s`), t_ff = g(q) if gravity feed-forward is on. When commands stop for longer
than `command_timeout_s` the arm holds where it is and says so; before the first command it
holds the position it was enabled at.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from hw_core.can.protocol import MitCommand


@dataclass
class FollowerGains:
    kp: np.ndarray                    # (8,) N·m/rad
    kd: np.ndarray                    # (8,) N·m·s/rad
    max_speed: np.ndarray             # (8,) rad/s, how fast p_ref may move
    lower: np.ndarray
    upper: np.ndarray
    command_timeout_s: float = 0.2
    ramp_s: float = 0.5
    max_dt_s: float = 0.01            # a longer cycle (a stall) counts as this long


class FollowerControl:
    def __init__(self, gains: FollowerGains, gravity: Callable[[np.ndarray], np.ndarray] | None = None):
        self.gains = gains
        self.gravity = gravity
        self.q_cmd: np.ndarray | None = None
        self.cmd_arrival = -np.inf
        self.p_ref: np.ndarray | None = None
        self.hold: np.ndarray | None = None
        self.enabled_at: float | None = None
        self.last_time: float | None = None
        self.holding = True

    def start(self, now: float, q: np.ndarray) -> None:
        self.enabled_at, self.last_time = now, now
        self.p_ref = np.array(q, dtype=float)
        self.hold = self.p_ref.copy()

    def on_command(self, q_cmd, now: float) -> None:
        q_cmd = np.asarray(q_cmd, dtype=float)
        if q_cmd.shape == (8,) and np.all(np.isfinite(q_cmd)):
            self.q_cmd, self.cmd_arrival = q_cmd, now

    def compute(self, now: float, q: np.ndarray, dq: np.ndarray) -> list[MitCommand]:
        g = self.gains
        dt = min(max(0.0, now - self.last_time), g.max_dt_s) if self.last_time is not None else 0.0
        self.last_time = now
        fresh = self.q_cmd is not None and now - self.cmd_arrival <= g.command_timeout_s
        if fresh:
            target = self.q_cmd
            self.holding = False
        else:
            if not self.holding:  # commands just stopped: hold where the arm is now
                self.hold = np.array(q, dtype=float)
            self.holding = True
            target = self.hold
        target = np.clip(target, g.lower, g.upper)
        step = g.max_speed * dt
        self.p_ref = self.p_ref + np.clip(target - self.p_ref, -step, step)
        r = min(1.0, (now - self.enabled_at) / g.ramp_s) if g.ramp_s > 0 else 1.0
        t_ff = self.gravity(np.asarray(q)) if self.gravity is not None else np.zeros(8)
        return [MitCommand(p=float(self.p_ref[i]), v=0.0, kp=float(r * g.kp[i]),
                           kd=float(g.kd[i]), t=float(r * t_ff[i])) for i in range(8)]
