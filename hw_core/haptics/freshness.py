"""Which predictions haptics may render, pure: never one out of order, late or old.

A prediction is refused (and counted, with the reason) when
- its step is not newer than the newest one accepted (out of order, or a duplicate);
- its step is more than one behind the newest Tick seen (late by step: the world has moved on;
  the Tick's own clock is the supervisor's, so this holds with inference on another host),
  or ahead of it (no such step has begun: a step from the future would shut out every real one);
- its header stamp is older than one world step plus the staleness limit (late by stamp: it
  waited in a queue or a link).
What is accepted still expires in the renderer (HapticRenderer.target_hold_s / target_fade_s).
"""

from __future__ import annotations

from collections import Counter


class PredictionGate:
    def __init__(self, period_s: float, staleness_s: float):
        self.max_age_ns = int((period_s + staleness_s) * 1e9)
        self.newest_step = -1          # the newest prediction accepted
        self.newest_tick = -1          # the newest Tick seen
        self.refused: Counter[str] = Counter()

    def on_tick(self, step: int) -> None:
        self.newest_tick = max(self.newest_tick, step)

    def accept(self, step: int, stamp_ns: int, now_wall_ns: int) -> str:
        """"" if the prediction may be rendered, else why not (also counted in `refused`)."""
        if step <= self.newest_step:
            reason = "out of order"
        elif self.newest_tick >= 0 and step < self.newest_tick - 1:
            reason = "late by step"
        elif self.newest_tick >= 0 and step > self.newest_tick:
            reason = "ahead of the world step"
        elif now_wall_ns - stamp_ns > self.max_age_ns:
            reason = "late by stamp"
        else:
            self.newest_step = step
            return ""
        self.refused[reason] += 1
        return reason
