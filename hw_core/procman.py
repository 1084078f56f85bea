"""Child processes of the supervisor: start, watch, restart with backoff, stop.

Children get PR_SET_PDEATHSIG, so even a SIGKILLed supervisor leaves no orphan: SIGKILL for
most, SIGTERM for the arms, which then fade their feedback out and ramp down while their
gravity compensation holds, before disabling (their stop is bounded: about fade + ramp). A
clean stop sends SIGTERM, waits, then SIGKILLs whatever is left.

The processes that can wait (the logger buffers, the viewer is for eyes at 10 Hz) run at a
lower CPU priority, so that on a small machine the CAN loops and the model's step get the
cores first when all want them at once.
"""

from __future__ import annotations

import ctypes
import functools
import os
import signal
import subprocess
import sys
from collections import deque
from pathlib import Path

from hw_core.clock import mono_s

PR_SET_PDEATHSIG = 1
BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
STABLE_AFTER_S = 10.0  # a child up this long has its backoff reset


# Niceness increments by process name (0 for the others).
PROCESS_NICE = {"logger": 5, "viewer": 10}
# What a child gets when the supervisor dies (SIGKILL for the others).
PARENT_DEATH_SIGNAL = {"leader": signal.SIGTERM, "follower": signal.SIGTERM}


def _child_setup(nice: int, parent_death_signal: int, parent_pid: int) -> None:
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, parent_death_signal)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os.kill(os.getpid(), parent_death_signal)
    if nice:
        os.nice(nice)


class Child:
    def __init__(self, name: str, argv: list[str], log_path: Path):
        self.name = name
        self.nice = PROCESS_NICE.get(name, 0)
        self.argv = argv
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self.started_at = 0.0
        self.next_start = 0.0
        self.last_exit: int | None = None
        self._failures = 0

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL,
                                     preexec_fn=functools.partial(
                                         _child_setup, self.nice,
                                         PARENT_DEATH_SIGNAL.get(self.name, signal.SIGKILL), os.getpid()))
        log.close()
        self.started_at = mono_s()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def poll(self, now: float) -> str | None:
        """Restart a child that exited; returns a line to report, or None."""
        if self.proc is None:
            if now >= self.next_start:
                self.start()
                if self.restarts:
                    return f"{self.name}: restarted (restart {self.restarts})"
            return None
        code = self.proc.poll()
        if code is None:
            if now - self.started_at > STABLE_AFTER_S:
                self._failures = 0
            return None
        self.last_exit = code
        self.proc = None
        delay = BACKOFF_S[min(self._failures, len(BACKOFF_S) - 1)]
        self._failures += 1
        self.restarts += 1
        self.next_start = now + delay
        tail = self.log_tail()
        return f"{self.name}: exited with code {code}; restarting in {delay:.1f} s" + (f"\n    {tail}" if tail else "")

    def log_tail(self, lines: int = 3) -> str:
        try:
            with open(self.log_path, "rb") as f:
                last = deque(f, maxlen=lines)
        except OSError:
            return ""
        return "\n    ".join(line.decode(errors="replace").rstrip() for line in last)

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(2.0)
        self.proc = None


# Process names of a task config → (module of processes/, extra arguments).
PROCESS_MODULES = {
    "leader": ("arm_can", ["--role", "leader"]),
    "follower": ("arm_can", ["--role", "follower"]),
}


def process_argv(name: str, config_path: Path, run_dir: Path) -> list[str]:
    module, extra = PROCESS_MODULES.get(name, (name, []))
    return [sys.executable, "-m", f"processes.{module}", *extra, "--config", str(config_path),
            "--run-dir", str(run_dir)]


def stop_all(children: list[Child], timeout_s: float = 5.0) -> None:
    """SIGTERM every child at once, then wait for each (SIGKILL past the timeout)."""
    for child in children:
        if child.running:
            child.proc.send_signal(signal.SIGTERM)
    deadline = mono_s() + timeout_s
    for child in children:
        if child.proc is None:
            continue
        try:
            child.proc.wait(max(0.0, deadline - mono_s()))
        except subprocess.TimeoutExpired:
            child.proc.kill()
            child.proc.wait(2.0)
        child.proc = None
