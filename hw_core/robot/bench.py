"""Micro-benchmark of the robot model, for `hapticworld bench`."""

from __future__ import annotations

import time

import numpy as np


def bench_gravity(n: int = 2000, seed: int = 0) -> dict:
    """Mean time per call [us] of g(q), forward dynamics (ABA) and one 2 ms plant step
    (the step includes one g(q) call for the gravity-compensating motor torque).

    Configurations are random inside the joint limits; the plant step uses the default plant
    (friction, stops, rotor inertia) with no external source.
    """
    from hw_core.robot.model import RobotModel
    from hw_core.robot.plant import PinocchioArmPlant

    n = max(1, int(n))
    model = RobotModel.load()
    rng = np.random.default_rng(seed)
    qs = rng.uniform(model.limits.lower, model.limits.upper, size=(n, 8))
    dqs = rng.uniform(-1.0, 1.0, size=(n, 8))  # rad/s
    taus = rng.uniform(-1.0, 1.0, size=(n, 8))  # N*m

    start = time.perf_counter()
    for q in qs:
        model.gravity(q)
    gravity_s = time.perf_counter() - start

    start = time.perf_counter()
    for q, dq, tau in zip(qs, dqs, taus):
        model.forward_dynamics(q, dq, tau)
    forward_s = time.perf_counter() - start

    plant = PinocchioArmPlant()
    n_steps = max(1, n // 10)  # a step is ~10x a g(q) call
    start = time.perf_counter()
    for _ in range(n_steps):
        plant.step(model.gravity(plant.q), 0.002)
    step_s = time.perf_counter() - start

    return {
        "n": n,
        "gravity_us": gravity_s / n * 1e6,
        "forward_dynamics_us": forward_s / n * 1e6,
        "plant_step_2ms_us": step_s / n_steps * 1e6,
        "plant_substeps_per_2ms": int(np.ceil(0.002 / plant.max_substep_s - 1e-9)),
    }
