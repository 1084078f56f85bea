"""Process runtime: what every HapticWorld process shares.

A process is a recipe:

    with ProcessRuntime("camera", cfg) as rt:
        pub = rt.transport.publisher(topics.camera_image("head"))
        for cycle in rt.loop(rate_hz=10):
            pub.put(...)

The runtime holds the zenoh session and a liveliness token (`alive/<name>`), publishes a
heartbeat from the main loop (so a hung loop is seen as hung, not merely alive), turns
SIGTERM/SIGINT into a clean stop (the loop ends, files close, tokens are undeclared), and
runs loops on the monotonic clock, counting overruns.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from hw_core import topics
from hw_core.clock import mono_s, sleep_until_mono
from hw_core.config import ConfigError, TaskConfig, load_task
from hw_core.supervision import RateMeter
from hw_core.transport import Transport
from schemas import Heartbeat

HEARTBEAT_PERIOD_S = 0.1


@dataclass
class Cycle:
    index: int
    t: float          # monotonic time this cycle was scheduled for (s)
    now: float        # monotonic time it actually started (s)


class LoopTimer:
    """Fixed-rate schedule on the monotonic clock. A cycle that starts a whole period late
    counts as an overrun and the schedule restarts from now (no burst of catch-up cycles)."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.overruns = 0
        self.cycles = 0
        self._next = mono_s()
        self._rate = RateMeter(window_s=2.0)

    def wait(self) -> Cycle:
        sleep_until_mono(self._next)
        now = mono_s()
        scheduled = self._next
        if now - self._next > self.period:
            self.overruns += 1
            self._next = now
            scheduled = now
        self._next += self.period
        self.cycles += 1
        self._rate.add(now)
        return Cycle(self.cycles, scheduled, now)

    @property
    def rate_hz(self) -> float:
        return self._rate.rate_hz


def freeze_heap() -> None:
    """Collect once, then put every object alive now beyond the collector's reach
    (`gc.freeze`), so that a loop's later full collections walk only what it made since. A
    process's loop starts with this: a full collection over the ~30 000 objects its imports
    and setup leave (the supervisor's: 3.7 ms here) would stall the loop for that long at a
    moment nobody chose — a Tick or a CAN cycle that late."""
    gc.collect()
    gc.freeze()


def request_realtime(priority: int) -> str:
    """Run this process's loop under SCHED_FIFO at `priority`: the calling thread, and zenoh's
    threads, which deliver the loop's messages (left at normal priority they wait for a core
    behind the machine's other work: `bench pipeline`'s real-time hop). zenoh names its threads
    (app-0, net-0, rx-0, tx-0, …); those it starts later, as links form, inherit the priority
    from the thread that starts them. Other threads keep theirs (numpy's BLAS workers spin
    while they wait for work: at real time they would starve the machine). Nothing the calling
    thread forks or spawns inherits it (SCHED_RESET_ON_FORK: a restarted child runs normally).
    Returns "" when done or not asked for (priority 0), else why not and how to allow it: the
    caller says so and runs on."""
    if priority <= 0:
        return ""
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling: not available on this system"
    param = os.sched_param(priority)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, param)
    except PermissionError:
        return (f"real-time scheduling (SCHED_FIFO {priority}) not permitted: timing follows the machine's "
                f"load. Allow it with `sudo setcap cap_sys_nice+ep {os.path.realpath(sys.executable)}` or an "
                f"rtprio limit in /etc/security/limits.conf, or set [rig] realtime_priority = 0 to not ask")
    except OSError as exc:
        return f"real-time scheduling (SCHED_FIFO {priority}) failed: {exc.strerror}"
    for tid in transport_threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)  # Linux: a thread's id selects that thread
        except OSError:
            pass  # the thread has ended since it was listed
    return ""


def process_threads() -> dict[int, str]:
    """This process's threads (Linux): id → name. A thread that ends while they are listed is
    left out; the others are all read."""
    threads = {}
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return threads
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                threads[int(tid)] = f.read().strip()
        except OSError:
            pass  # it has ended since the listing
    return threads


# zenoh's threads by their names' prefixes: its runtimes (app-, net-, acc-) and a link's own
# reader and writer (rx-, tx-), each numbered.
ZENOH_THREAD_PREFIXES = ("app-", "net-", "acc-", "rx-", "tx-")


def transport_threads() -> list[int]:
    """zenoh's threads: named as zenoh names them, and not as the calling thread is named (a
    thread that a zenoh callback starts takes that thread's name: it stays as it is). None at all
    if the calling thread's own name cannot be read."""
    threads = process_threads()
    own = threads.get(threading.get_native_id())
    if own is None:
        return []
    return sorted(tid for tid, name in threads.items()
                  if name != own and name.startswith(ZENOH_THREAD_PREFIXES))


class Wakeup:
    """A loop's alarm: sleep until a due time, or until `set()` (a message arrived; call it
    from a zenoh callback). Cleared as it returns, before the caller drains its inputs, so a
    message arriving while they are read wakes the next sleep at once: none is slept past."""

    def __init__(self):
        self._event = threading.Event()

    def set(self, *_) -> None:
        self._event.set()

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - mono_s()
        if delay > 0:
            self._event.wait(delay)
        self._event.clear()


class ProcessRuntime:
    def __init__(self, name: str, cfg: TaskConfig, is_hub: bool = False):
        self.name = name
        self.cfg = cfg
        self.stop_requested = False
        self.health_state = "ok"
        self.health_message = ""
        self.log = logging.getLogger(f"hw.{name}")
        self._started = mono_s()
        self._last_heartbeat = 0.0
        self._timer: LoopTimer | None = None
        self._previous_handlers = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGTERM, signal.SIGINT)
        }
        self.transport = Transport(cfg.transport, source=name, is_hub=is_hub)
        self._heartbeat_pub = self.transport.publisher(topics.heartbeat(name))
        self.transport.liveliness_token(name)

    def _on_signal(self, signum, frame) -> None:
        self.stop_requested = True

    def set_health(self, state: str, message: str = "") -> None:
        """Report ok / warn / error in the heartbeat (the supervisor shows it)."""
        if (state, message) != (self.health_state, self.health_message) and state != "ok":
            self.log.warning("%s: %s", state, message)
        self.health_state, self.health_message = state, message[:512]

    def heartbeat(self, force: bool = False) -> None:
        now = mono_s()
        if not force and now - self._last_heartbeat < HEARTBEAT_PERIOD_S:
            return
        self._last_heartbeat = now
        timer = self._timer
        self._heartbeat_pub.put(Heartbeat(
            process=self.name, pid=os.getpid(), state=self.health_state,
            message=self.health_message, loop_hz=timer.rate_hz if timer else 0.0,
            overruns=timer.overruns if timer else 0, dropped_messages=self.transport.drops.total,
            uptime_s=now - self._started,
        ))

    def loop(self, rate_hz: float) -> Iterator[Cycle]:
        """Cycles at `rate_hz` until a stop is requested; heartbeats on the way."""
        freeze_heap()  # setup is done: what it made is not the loop's to collect
        self._timer = LoopTimer(rate_hz)
        while not self.stop_requested:
            cycle = self._timer.wait()
            self.heartbeat()
            yield cycle

    @property
    def overruns(self) -> int:
        return self._timer.overruns if self._timer else 0

    def close(self) -> None:
        try:
            self.transport.close()
        finally:
            for sig, handler in self._previous_handlers.items():
                signal.signal(sig, handler)

    def __enter__(self) -> "ProcessRuntime":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def process_args(name: str, argv=None) -> tuple[TaskConfig, argparse.Namespace]:
    """The command line every process takes: a task (or resolved JSON) config and a run dir."""
    parser = argparse.ArgumentParser(prog=f"hapticworld-{name}")
    parser.add_argument("--config", required=True, help="task name, task .toml or resolved .json")
    parser.add_argument("--run-dir", default=".", help="where this run's files go")
    args = parser.parse_args(argv)
    setup_logging(name)
    try:
        cfg = load_task(args.config)
    except ConfigError as exc:
        sys.exit(f"{name}: {exc}")
    args.run_dir = Path(args.run_dir)
    return cfg, args


def setup_logging(name: str) -> None:
    logging.basicConfig(
        level=os.environ.get("HW_LOG_LEVEL", "INFO"), stream=sys.stderr,
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
    )
