"""A progress bar on stderr and learning curves as PNG (matplotlib, Agg backend)."""

from __future__ import annotations

import sys
import time
from pathlib import Path


def _duration(seconds: float) -> str:
    seconds = int(max(0, seconds))
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class ProgressBar:
    """`[#####.....] 1200/5000 loss 0.0123 dyn 0.0100 tau 0.0023 | 8.1 it/s ETA 0:07:49`.

    On a terminal the line is redrawn in place (at most 5 times a second); into a file or a
    pipe a full line is written every `line_every_s` seconds, so logs stay readable.
    """

    def __init__(self, total: int, start: int = 0, stream=None, width: int = 24, line_every_s: float = 10.0):
        self.total, self.start = total, start
        self.stream = stream or sys.stderr
        self.width = width
        self.interactive = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.line_every_s = 0.2 if self.interactive else line_every_s
        self.started = time.monotonic()
        self.last_shown = -1e9

    def update(self, step: int, losses: dict[str, float], force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_shown < self.line_every_s:
            return
        self.last_shown = now
        done = step - self.start
        rate = done / max(now - self.started, 1e-9)
        eta = (self.total - step) / rate if rate > 0 else 0.0
        filled = int(self.width * step / max(self.total, 1))
        bar = "#" * filled + "." * (self.width - filled)
        figures = " ".join(f"{k} {v:.4f}" for k, v in losses.items())
        line = f"[{bar}] {step}/{self.total} {figures} | {rate:.2f} it/s ETA {_duration(eta)}"
        if self.interactive:
            self.stream.write("\r" + line + "\x1b[K")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.interactive:
            self.stream.write("\n")
            self.stream.flush()


def plot_learning_curves(history: dict[str, list], path: Path | str, title: str) -> Path:
    """history: {"step": [...], "<loss name>": [...], "val_step": [...], "val_<name>": [...]}
    → one PNG, losses on a log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    steps = history.get("step", [])
    for key, values in history.items():
        if key in ("step", "val_step") or key.startswith("val_") or not values:
            continue
        ax.plot(steps, values, label=f"train {key}", linewidth=1)
    for key, values in history.items():
        if key.startswith("val_") and key != "val_step" and values:
            ax.plot(history["val_step"], values, "o--", label=f"val {key[4:]}", markersize=3)
    ax.set_xlabel("step")
    ax.set_ylabel("loss (MSE)")
    if any(v > 0 for key, vals in history.items() if key not in ("step", "val_step") for v in vals):
        ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
