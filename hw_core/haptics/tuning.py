"""How well a filter turns 10 Hz torque targets into a stream at the haptics rate, pure.

The truth a renderer should follow between two targets is the straight line from one to the
next (τ̂_k is the torque at step k); at any moment it only knows the targets so far. So a
filter is scored by replaying recorded targets through it at the haptics rate and comparing
its output with that line: lag (a low-pass, a zero-order hold) and overshoot (a filter that
extrapolates too eagerly) both cost. `tune_kalman` picks the Kalman filter's noise figures that
score best on recorded predictions; `step_response` gives the curves of docs/haptics.md.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from hw_core.haptics.filters import KalmanTorqueFilter, LowPassFilter, TorqueFilter


def replay(torque_filter: TorqueFilter, targets: np.ndarray, period_s: float, rate_hz: float) -> np.ndarray:
    """The filter's output at `rate_hz` while `targets` (K, 8) arrive one per `period_s`:
    (K·n, 8), n = substeps per period. Row j·n + i is i+1 substeps after target j."""
    substeps = max(1, round(period_s * rate_hz))
    dt = period_s / substeps
    torque_filter.reset(targets[0])
    out = np.empty((len(targets) * substeps, targets.shape[1]))
    for k, target in enumerate(targets):
        torque_filter.measure(target)
        for i in range(substeps):
            out[k * substeps + i] = torque_filter.step(dt)
    return out


def interpolated_truth(targets: np.ndarray, substeps: int) -> np.ndarray:
    """The straight line from each target to the next, at the substeps of `replay`."""
    fraction = (np.arange(substeps) + 1) / substeps
    nxt = np.vstack([targets[1:], targets[-1:]])
    return (targets[:, None, :] + fraction[None, :, None] * (nxt - targets)[:, None, :]).reshape(-1, targets.shape[1])


def tracking_rmse(torque_filter: TorqueFilter, targets: np.ndarray, period_s: float, rate_hz: float) -> np.ndarray:
    """(8,) RMSE of the filter's stream against the interpolated truth, N·m per joint."""
    substeps = max(1, round(period_s * rate_hz))
    out = replay(torque_filter, targets, period_s, rate_hz)
    truth = interpolated_truth(targets, substeps)
    return np.sqrt(np.mean((out - truth) ** 2, axis=0))


def tune_kalman(episodes: list[np.ndarray], period_s: float, rate_hz: float,
                process_vars=(10, 30, 100, 300, 1000, 3000, 10000),
                measurement_vars=(0.0003, 0.001, 0.003, 0.01, 0.03, 0.1, 0.3)) -> list[tuple]:
    """[(mean RMSE over joints and episodes, process_var, measurement_var)], best first."""
    scores = []
    for q, r in itertools.product(process_vars, measurement_vars):
        rmse = [tracking_rmse(KalmanTorqueFilter(q, r, hold_after_s=1.5 * period_s), e, period_s, rate_hz)
                for e in episodes]
        scores.append((float(np.mean(rmse)), q, r))
    return sorted(scores)


def tune_lowpass(episodes: list[np.ndarray], period_s: float, rate_hz: float,
                 cutoffs_hz=(1, 2, 3, 4, 6, 8, 12, 16, 24)) -> list[tuple]:
    """[(mean RMSE, cutoff_hz)], best first (the cutoff must stay under half the rate)."""
    scores = []
    for fc in cutoffs_hz:
        if fc >= rate_hz / 2:
            continue
        rmse = [tracking_rmse(LowPassFilter(fc), e, period_s, rate_hz) for e in episodes]
        scores.append((float(np.mean(rmse)), fc))
    return sorted(scores)


def step_response(torque_filter: TorqueFilter, period_s: float, rate_hz: float, step_at: int = 3,
                  steps: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """(t in s from the step's target, output of joint 1) for targets 0 … 0, 1 … 1."""
    targets = np.zeros((steps, 8))
    targets[step_at:] = 1.0
    out = replay(torque_filter, targets, period_s, rate_hz)[:, 0]
    substeps = max(1, round(period_s * rate_hz))
    t = (np.arange(len(out)) + 1) / substeps * period_s - step_at * period_s
    return t, out


def step_figures(t: np.ndarray, out: np.ndarray) -> dict:
    """Delay to 20 % / 90 % of the step (ms) and overshoot (fraction of the step)."""
    after = t >= 0
    def first(level):
        hit = np.nonzero(after & (out >= level))[0]
        return float(t[hit[0]] * 1000) if len(hit) else math.inf
    return {"to_20_percent_ms": first(0.2), "to_90_percent_ms": first(0.9),
            "overshoot": float(max(0.0, out[after].max() - 1.0))}


def plot_step_responses(filters: dict[str, TorqueFilter], path, period_s: float = 0.1, rate_hz: float = 200.0) -> None:
    """One figure: each filter's response to a 1 N·m step of the 10 Hz targets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=120)
    targets_t = np.arange(-0.3, 0.7, period_s)
    ax.step(targets_t, (targets_t >= -1e-9).astype(float), where="post", color="0.6", label="10 Hz targets")
    for name, torque_filter in filters.items():
        t, out = step_response(torque_filter, period_s, rate_hz)
        figures = step_figures(t, out)
        ax.plot(t, out, label=f"{name}: 90 % at {figures['to_90_percent_ms']:.0f} ms, "
                              f"overshoot {figures['overshoot'] * 100:.0f} %")
    ax.set_xlim(-0.3, 0.6)
    ax.set_xlabel("time from the step's target (s)")
    ax.set_ylabel("rendered torque (of the step)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
