"""The inference process's account of Ticks that reach it late, pure.

A rig that misses deadlines with every process healthy has either a slow predictor or a
delay before the Tick is even seen; the supervisor's reason says how late the predictions
came, and this says how much of that the Tick's own trip took (and how many Ticks a stalled
loop skipped). Reported at most every `report_every_s`, so a bad minute is a dozen log lines.
"""

from __future__ import annotations


class LateTicks:
    def __init__(self, report_every_s: float = 5.0):
        self.report_every_s = report_every_s
        self.late = 0          # Ticks seen more than half a period after they were sent
        self.skipped = 0       # stale Ticks passed over for a newer one
        self.worst_ms = 0.0
        self._last_report_ns: int | None = None

    def seen(self, ticks: list, now_ns: int) -> str:
        """Account for one drain of Ticks (oldest first); a line to log when one is due."""
        newest = ticks[-1]
        self.skipped += len(ticks) - 1
        age_ms = (now_ns - newest.header.stamp_ns) / 1e6
        if age_ms > newest.period_ns / 2e6:
            self.late += 1
            self.worst_ms = max(self.worst_ms, age_ms)
        if not (self.late or self.skipped):
            return ""
        if self._last_report_ns is not None and now_ns - self._last_report_ns < self.report_every_s * 1e9:
            return ""
        line = (f"ticks reaching inference late: {self.late} seen > {newest.period_ns / 2e6:.0f} ms after "
                f"they were sent (worst {self.worst_ms:.0f} ms), {self.skipped} stale ones skipped, "
                f"up to step {newest.step}")
        self._last_report_ns, self.late, self.skipped, self.worst_ms = now_ns, 0, 0, 0.0
        return line
