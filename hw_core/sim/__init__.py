"""The simulated world: MuJoCo scenes of the OpenArm v10 right arm with a task, a follower, a
scripted play operator, play-data episodes and a benchmark.

    from hw_core.sim.follower import SimWorld        # reset(seed), step(q_cmd), success()
    from hw_core.sim.play import PlayOperator        # scripted task-free play at 10 Hz
    from hw_core.sim.episodes import generate_episode
    from hw_core.sim.live import LiveSimWorld        # a SimWorld kept level with the wall clock (sim_follower)

Importing this package chooses MuJoCo's offscreen GL backend before mujoco is imported
anywhere below it: MUJOCO_GL as set by the user, else EGL when libEGL loads, else OSMesa.
"""

from hw_core.sim.gl import configure_gl

configure_gl()
