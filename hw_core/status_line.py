"""The supervisor's live status line: rewritten in place on a terminal, a line every few
seconds otherwise (logs, CI). Notes (restarts, operator actions) print on their own line."""

from __future__ import annotations

import sys

from schemas import SystemStatus

PLAIN_EVERY_S = 2.0


def format_status(elapsed_s: float, s: SystemStatus) -> str:
    down = [n for n, a in zip(s.process_names, s.process_alive) if not a]
    line = (f"[{elapsed_s:7.1f}s] {s.mode:<8} tick {s.tick_rate_hz:4.1f} Hz  "
            f"misses {s.deadline_misses} ({s.consecutive_misses} in a row)  "
            f"latency p50 {s.latency_p50_ms:5.1f} ms p99 {s.latency_p99_ms:5.1f} ms  "
            f"feedback {'on' if s.feedback_enabled else 'off'}")
    if down:
        line += f"  down: {','.join(down)}"
    if s.reason:
        line += f"  | {s.reason}"
    return line


class StatusLine:
    def __init__(self, stream=None):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self._last_plain = -PLAIN_EVERY_S
        self._width = 0

    def show(self, elapsed_s: float, status: SystemStatus) -> None:
        line = format_status(elapsed_s, status)
        if self.tty:
            pad = max(0, self._width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        elif elapsed_s - self._last_plain >= PLAIN_EVERY_S:
            self._last_plain = elapsed_s
            self.stream.write(line + "\n")
        self.stream.flush()

    def note(self, text: str) -> None:
        if self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
        self.stream.write(text + "\n")
        self.stream.flush()

    def finish(self, text: str) -> None:
        self.note(text)
