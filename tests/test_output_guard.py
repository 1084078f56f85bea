"""The inference process's check on predictor outputs: refused, counted, named."""

import math

import numpy as np

from hw_core.predictors.output_guard import OutputGuard


def test_a_bad_torque_is_refused_naming_the_predictor_and_the_joint():
    guard = OutputGuard("learned", failing_after=3)
    assert guard.check_torque(np.zeros(8)) == ""
    tau = np.zeros(8)
    tau[4] = math.nan
    assert guard.check_torque(tau) == "predictor learned: joint5 τ̂ = nan N·m (must be finite, |τ̂| ≤ 1000)"
    tau[4], tau[7] = 0.0, 5e3
    assert "gripper τ̂ = 5000 N·m" in guard.check_torque(tau)
    assert "3 torques" in guard.check_torque([1.0, 2.0, 3.0])
    assert guard.failing and guard.bad_total == 3
    assert guard.check_torque(np.ones(8)) == "" and not guard.failing   # good again
    assert guard.bad_total == 3


def test_no_torque_is_right_only_from_a_predictor_that_predicts_none():
    """A vision-only model predicts no torque (None); a predictor that should and gives None
    is a fault, not a quiet end of the feedback."""
    guard = OutputGuard("learned")
    assert "no torque" in guard.check_torque(None) and guard.bad_total == 1
    assert guard.check_torque(None, predicts_torque=False) == "" and guard.bad_in_a_row == 0
