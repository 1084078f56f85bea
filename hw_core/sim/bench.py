"""Simulation benchmark: physics and world steps per second, rendered frames per second at 64
and 128 px, and the wall time to generate 100 play episodes of one task on this machine.

`bench_sim()` returns rows (name, value, unit) for hw_core.bench.report.print_report. The
100-episode figure is measured on `episodes` full episodes (written to a temporary folder, JPEG
and MCAP included) and extrapolated linearly, which the row's name and unit say; with
episodes=100 it is measured outright.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from hw_core.sim.episodes import DEFAULT_DURATION_S, episode_seed, generate_episode
from hw_core.sim.follower import STEP_S, SimWorld
from hw_core.sim.play import PlayOperator
from hw_core.sim.render import SceneRenderer

PHYSICS_STEPS_PER_WORLD_STEP = 100  # 1 kHz physics, 10 Hz world


def _world_steps_per_s(task: str, steps: int, seed: int) -> float:
    """10 Hz world steps per second under scripted play, without rendering."""
    with SimWorld(task, render=False) as world:
        obs = world.reset(seed)
        op = PlayOperator(world.task, world.ik, seed, lambda: world.task.targets(world.model, world.data))
        op.reset(obs.q)
        commands = [op.next_command() for _ in range(steps)]  # IK outside the timed part
        world.reset(seed)
        began = time.perf_counter()
        for q in commands:
            world.step(q)
        return steps / (time.perf_counter() - began)


def _frames_per_s(world: SimWorld, sizes: tuple[int, ...], frames: int) -> float:
    renderer = SceneRenderer(world.model, sizes)
    try:
        renderer.render_all(world.data)  # first frame: context warm-up
        began = time.perf_counter()
        for _ in range(frames):
            renderer.render_all(world.data)
        return frames / (time.perf_counter() - began)
    finally:
        renderer.close()


def bench_sim(task: str = "wipe", episodes: int = 3, steps: int = 100, frames: int = 100,
              seed: int = 0, duration_s: float = DEFAULT_DURATION_S) -> list[tuple[str, object, str]]:
    rows: list[tuple[str, object, str]] = [("task", task, "")]
    world_rate = _world_steps_per_s(task, steps, seed)
    rows += [("world_steps_per_s", world_rate, "10 Hz steps/s (500 Hz control, no rendering)"),
             ("physics_steps_per_s", world_rate * PHYSICS_STEPS_PER_WORLD_STEP, "1 kHz MuJoCo steps/s"),
             ("physics_real_time_factor", world_rate * STEP_S, "x real time")]
    with SimWorld(task, render=False) as world:
        world.reset(seed)
        rows += [("render_fps_64", _frames_per_s(world, (64,), frames), "frames/s (64 px)"),
                 ("render_fps_128", _frames_per_s(world, (128,), frames), "frames/s (128 px)"),
                 ("render_fps_128_and_64", _frames_per_s(world, (128, 64), frames),
                  "frame pairs/s (both, as episodes record)")]
    walls = []
    with tempfile.TemporaryDirectory() as tmp, SimWorld(task) as world:
        for index in range(episodes):
            summary = generate_episode(world, episode_seed(seed, index), Path(tmp) / f"bench_{index}.mcap",
                                       duration_s=duration_s, start_ns=0)
            walls.append(summary.wall_s)
    mean = float(np.mean(walls))
    rows += [("episode_wall_s", mean, f"s per {duration_s:.0f} s episode (mean of {episodes})"),
             ("episode_real_time_factor", duration_s / mean, "x real time")]
    if episodes >= 100:
        rows.append(("episodes_100_wall_s", float(np.sum(walls[:100])), "s (measured)"))
    else:
        rows.append(("episodes_100_wall_s_extrapolated", 100 * mean,
                     f"s (extrapolated from {episodes} measured episodes)"))
    return rows
