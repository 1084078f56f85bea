"""The one clock of the project.

- `stamp_ns()`: wall-clock time for message headers and MCAP log times (comparable across
  machines that run NTP/PTP).
- `mono_ns()` / `mono_s()`: monotonic time for loop timing, deadlines inside one process and
  staleness by arrival time (immune to wall-clock steps).
"""

import time


def stamp_ns() -> int:
    return time.time_ns()


def mono_ns() -> int:
    return time.monotonic_ns()


def mono_s() -> float:
    return time.monotonic()


def sleep_until_mono(t_s: float) -> None:
    """Sleep until monotonic time `t_s` (returns at once if it has passed)."""
    delay = t_s - time.monotonic()
    if delay > 0:
        time.sleep(delay)
