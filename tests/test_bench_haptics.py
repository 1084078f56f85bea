"""The smoothness figures of `bench haptics`, pure: what they count and what they leave out."""

import numpy as np

from hw_core.bench.haptics import _largest_rate, _largest_step, _largest_step_share

CYCLE_NS = 2_000_000  # a 500 Hz CAN loop


def test_a_ramp_at_the_rate_limit_reads_as_the_rate_limit():
    stamps = np.arange(200) * CYCLE_NS
    feedback = np.minimum(stamps / 1e9 * 60.0, 3.0)              # 60 N·m/s up to 3 N·m
    clear = np.zeros(200, dtype=bool)
    assert abs(_largest_rate(stamps, feedback, clear, window_s=0.01) - 60.0) < 1.0
    assert abs(_largest_step(feedback, clear) - 0.12) < 1e-9       # 60 N·m/s × 2 ms
    assert abs(_largest_step_share(stamps, feedback, clear, 60.0) - 1.0) < 1e-9


def test_a_late_cycle_may_move_more_and_a_step_past_the_limit_reads_above_one():
    stamps = np.array([0, 2, 4, 8, 10]) * 1_000_000                # the third cycle came 2 ms late
    feedback = np.array([0.0, 0.12, 0.24, 0.48, 0.60])            # 60 N·m/s throughout
    clear = np.zeros(5, dtype=bool)
    assert abs(_largest_step_share(stamps, feedback, clear, 60.0) - 1.0) < 1e-9
    feedback[4] = 0.75                                            # 0.27 N·m in 2 ms: 2.25 × the limit
    assert abs(_largest_step_share(stamps, feedback, clear, 60.0) - 2.25) < 1e-9


def test_the_joint_limit_guards_fall_is_left_out_and_nothing_else():
    stamps = np.arange(100) * CYCLE_NS
    feedback = np.full(100, 1.0)
    feedback[60:] = 0.0                                           # the guard's drop to zero
    at_limit = np.zeros(100, dtype=bool)
    assert _largest_step(feedback, at_limit) == 1.0               # counted while not flagged
    at_limit[60:] = True
    assert _largest_step(feedback, at_limit) == 0.0
    assert _largest_rate(stamps, feedback, at_limit, window_s=0.01) == 0.0
    feedback[20] = 0.5                                            # a real step elsewhere still counts
    assert _largest_step(feedback, at_limit) == 0.5
