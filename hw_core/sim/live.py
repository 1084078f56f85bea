"""The simulated follower in real time: a SimWorld kept level with the wall clock.

The live pipeline's `sim_follower` process (processes/sim_follower.py) calls `advance(now, q_cmd)`
every cycle (~100 Hz) with the newest command from the leader; the world runs as many of its
control ticks (2 ms) as it is behind the wall clock, toward that command (SimWorld ramps the
position target over the slice, as from a leader streaming at the cycle rate). So commands
arrive at the leader's rate and the measured torque leaves at the cycle rate, as from a real
follower.

A stall longer than `max_catch_up_s` (a loaded machine, a slow frame) is not made up in one
burst: the world skips that time, as the LoopTimer does, and the stall is counted.
"""

from __future__ import annotations

import numpy as np

from hw_core.sim.follower import SimWorld, StepResult


class LiveSimWorld:
    def __init__(self, task: str = "wipe", seed: int = 0, image_size: int = 128,
                 max_catch_up_s: float = 0.05):
        self.world = SimWorld(task, image_sizes=(int(image_size),))
        self.image_size = int(image_size)
        self.max_catch_up_s = max_catch_up_s
        self.last: StepResult = self.world.reset(seed)
        self.start_q = self.last.q.copy()     # (8,) rad: where the arm starts (a leader should too)
        self.command = self.world.q_cmd.copy()  # held until the first command arrives
        self.stalls = 0
        self._wall_start: float | None = None
        self._sim_elapsed = 0.0

    def advance(self, now: float, q_cmd: np.ndarray | None = None) -> StepResult:
        """Run the world up to wall time `now` [s, monotonic] toward q_cmd (8,) [rad]; None (no
        command yet, or commands stopped) holds the last one. Returns the newest state."""
        if q_cmd is not None:
            self.command = np.asarray(q_cmd, dtype=float)
        if self._wall_start is None:
            self._wall_start = now
        behind = (now - self._wall_start) - self._sim_elapsed
        if behind > self.max_catch_up_s:
            self.stalls += 1
            self._sim_elapsed += behind - self.max_catch_up_s
            behind = self.max_catch_up_s
        ticks = int(behind / self.world.tick_s)
        if ticks > 0:
            self.last = self.world.step(self.command, duration_s=ticks * self.world.tick_s, render=False)
            self._sim_elapsed += ticks * self.world.tick_s
        return self.last

    def render(self) -> np.ndarray:
        """The head camera's current view, (size, size, 3) uint8 RGB."""
        return self.world.render(self.image_size)

    def close(self) -> None:
        self.world.close()
