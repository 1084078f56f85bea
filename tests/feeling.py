"""What the feeling operators' tests share (tests/test_feeling_*.py): the operator run straight
against the simulated task, feeling what the leader would render of the follower's measured
torque (−gain·(τ − g), clamped as the demonstrations' rigs)."""

import numpy as np

GAIN = 0.5
CLAMP = np.array([6.0, 6.0, 4.0, 4.0, 1.5, 1.5, 1.5, 1.0])


def rendered(world, step) -> np.ndarray:
    """What the leader renders of a follower step, as the demonstrations' rig: −gain·(τ − g), clamped."""
    return np.clip(-GAIN * (step.tau - world.ik.model.gravity(step.q)), -CLAMP, CLAMP)


def drive(world, seed: int, op, feedback_on: bool, limit_s: float = 20.0, watch=None) -> list[str]:
    """The operator's pose commands the follower at 10 Hz (the hand called at 100 Hz between);
    it feels the rendered follower torque with feedback on, nothing with it off; `watch(world)`
    after every step. Runs until the operator is done or `limit_s`; returns the phases seen."""
    world.reset(seed)
    q, felt, phases = world.joint_state()[0], np.zeros(8), []
    for k in range(int(limit_s * 10)):
        for j in range(10):
            target, _ = op(k * 0.1 + j * 0.01, q, felt if feedback_on else np.zeros(8))
        step = world.step(target, render=False)
        q = step.q
        felt = rendered(world, step)
        if watch is not None:
            watch(world)
        if not phases or phases[-1] != op.phase:
            phases.append(op.phase)
        if op.phase == "done":
            break
    return phases
