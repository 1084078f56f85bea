"""The inference process's check on every predictor output, pure: a bad one is refused and
counted, never published and never a crash.

Bad: a torque that is not finite or lies outside the message bound (|τ| ≤ 1000 N·m, far past
any OpenArm motor), the wrong number of joints, or a step that raised. A refused step is a
missed deadline for the supervisor (no Prediction arrives). `failing` turns true once
`failing_after` outputs in a row were bad: the process then reports an error, which puts the
rig in SAFE until good outputs return.
"""

from __future__ import annotations

import math

import numpy as np

from schemas import JOINT_NAMES, N_JOINTS
from schemas.messages import TAU


class OutputGuard:
    def __init__(self, predictor: str, failing_after: int = 5):
        self.predictor = predictor
        self.failing_after = failing_after
        self.bad_total = 0
        self.bad_in_a_row = 0

    def check_torque(self, tau, predicts_torque: bool = True) -> str:
        """"" if `tau` may be published, else what is wrong with it (naming the joint). None is
        right only from a predictor that predicts no torque (a vision-only model), published as
        no torque; from one that should, it is a fault, not a quiet end of the feedback."""
        bound = TAU.item.hi
        if tau is None:
            if predicts_torque:
                return self.bad("no torque, from a predictor that predicts torque")
            self.bad_in_a_row = 0
            return ""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (N_JOINTS,):
            return self.bad(f"{tau.size} torques, expected {N_JOINTS}")
        for joint, value in zip(JOINT_NAMES, tau):
            if not math.isfinite(value) or abs(value) > bound:
                return self.bad(f"{joint} τ̂ = {value:g} N·m (must be finite, |τ̂| ≤ {bound:g})")
        self.bad_in_a_row = 0
        return ""

    def bad(self, what: str) -> str:
        self.bad_total += 1
        self.bad_in_a_row += 1
        return f"predictor {self.predictor}: {what}"

    @property
    def failing(self) -> bool:
        return self.bad_in_a_row >= self.failing_after
