"""When an arm may enable its motors, pure: only when the rig can feed it, never by itself
after a fault.

An arm process opens its bus and runs its loop with the motors disabled. It enables them when
- the supervisor's newest status is fresh and gives the arms permission (`arms_enable`: every
  process is up and no fault is latched), and
- its own loop has held its rate for `steady_s` (no cycle late by more than `late_limit_s`,
  5 periods by default: a Python loop on a busy machine jitters by a period or two, but a
  starved one stalls for tens of ms), so that the motors' command timeout is not hit while
  the machine is still busy starting the others.
After a motor fault the arm stays disabled: first until the supervisor shows the fault latched
(so it cannot be missed), then until the operator has cleared it and permission is given again.
"""

from __future__ import annotations

import math


class EnableGate:
    def __init__(self, period_s: float, status_timeout_s: float, steady_s: float = 0.5,
                 late_limit_s: float | None = None):
        self.late_limit_s = 5 * period_s if late_limit_s is None else late_limit_s
        self.status_timeout_s = status_timeout_s
        self.steady_s = steady_s
        self.steady_since: float | None = None
        self.permission = False
        self.latched_upstream = ""       # the fault the supervisor shows as latched
        self.status_at = -math.inf
        self.fault = ""                  # this arm's own fault, until the supervisor latched it

    def on_cycle(self, scheduled: float, now: float) -> None:
        if now - scheduled > self.late_limit_s or self.steady_since is None:
            self.steady_since = now

    def on_status(self, arms_enable: bool, fault: str, now: float) -> None:
        self.permission, self.latched_upstream, self.status_at = arms_enable, fault, now
        if fault:
            self.fault = ""              # the supervisor holds it now; it decides when it is clear

    def on_fault(self, message: str) -> None:
        self.fault = message

    def waiting_for(self, now: float) -> str:
        """"" if the motors may be enabled now, else what the arm is waiting for."""
        if self.fault:
            return f"motors disabled after a fault ({self.fault}); waiting for the supervisor to latch it"
        if now - self.status_at > self.status_timeout_s:
            return "waiting for the supervisor"
        if self.latched_upstream:
            return "motors disabled: fault latched; clear it with `hapticworld fault clear`"
        if not self.permission:
            return "waiting for the rig to come up"
        if self.steady_since is None or now - self.steady_since < self.steady_s:
            return "waiting for the loop to hold its rate"
        return ""
