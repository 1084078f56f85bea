"""The four task scenes: `wipe`, `box_pivot`, `kettlebell`, `microwave` (one file each)."""

from hw_core.sim.tasks.base import Task, ToolUse
from hw_core.sim.tasks.box_pivot import BoxPivotTask
from hw_core.sim.tasks.kettlebell import KettlebellTask
from hw_core.sim.tasks.microwave import MicrowaveTask
from hw_core.sim.tasks.wipe import WipeTask

TASKS = {"wipe": WipeTask, "box_pivot": BoxPivotTask, "kettlebell": KettlebellTask,
         "microwave": MicrowaveTask}
TASK_NAMES = tuple(TASKS)


def make_task(name: str) -> Task:
    """A fresh task by name; ValueError naming the known tasks otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown sim task {name!r}; choose one of {', '.join(TASK_NAMES)}")
    return TASKS[name]()


__all__ = ["BoxPivotTask", "KettlebellTask", "MicrowaveTask", "TASKS", "TASK_NAMES", "Task", "ToolUse", "WipeTask", "make_task"]
