"""`hapticworld train judge` and `hapticworld eval judge`: the success judge (judge.py) trained
on physics frames (judge_data.py) and scored on held-out physics frames and on the world
model's own frames for the same commands.

Training: the episodes are split by episode (`val_fraction` of them validate, never train);
each batch is half success frames, half not (the classes are unbalanced: a `wipe` episode is
mostly not done), augmented (a shift of up to 2 px, brightness and contrast, a blur of random
strength — the world model's frames are softer than the renders — and pixel noise); binary
cross-entropy, AdamW. A progress bar on stderr; `<out>/judge.pt` every `checkpoint_every`
steps and at the end (with the validation figures), `<out>/judge.json` and
`<out>/judge_curves.png`. `resume=<out>/judge.pt` continues its step, optimiser, history and
random state to `steps` in all; `ship()` writes a copy without the optimiser.

Evaluation (`evaluate_judge`):
- physics: the judge's verdict on every frame of held-out episodes against `success()`;
- model: the task's world model rolled out open-loop over each of those episodes from its
  first W-1 frames and their commands, on the episode's own commands (as `hapticworld eval`
  rolls whole episodes out, never re-anchored); the judge's verdict on each predicted frame
  against physics's `success()` at the same step — what a success inside the model means.
Both report accuracy and each class's recall, by scenario too.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from hw_core.policy.judge import (Figures, JudgeConfig, SuccessJudge, first_held, load_judge, resize_frames, save_judge,
                                  small)
from hw_core.policy.judge_data import JudgeFrames, model_frames


class JudgeTrainingError(RuntimeError):
    pass


@dataclass
class JudgeTrainConfig:
    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    checkpoint_every: int = 500
    val_fraction: float = 0.15
    augment: bool = True
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def split_episodes(data: JudgeFrames, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the training and validation episodes (every k-th episode validates)."""
    episodes = np.unique(data.episode)
    n_val = int(round(len(episodes) * val_fraction)) if len(episodes) > 1 else 0
    val_eps = episodes[np.linspace(0, len(episodes) - 1, n_val).round().astype(int)] if n_val else episodes[:0]
    is_val = np.isin(data.episode, val_eps)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """x (B, C, S, S) in [-1, 1] → the same, shifted, re-lit, blurred and noised per frame (all
    C channels alike but the noise: a frame and its episode's first keep their registration)."""
    b, _, s, _ = x.shape
    padded = F.pad(x, (2, 2, 2, 2), mode="replicate")                        # (B, 3, S+4, S+4)
    dx, dy = (torch.randint(0, 5, (b,), generator=gen) for _ in range(2))
    x = torch.stack([padded[i, :, dy[i]:dy[i] + s, dx[i]:dx[i] + s] for i in range(b)])
    gain = 1.0 + 0.3 * (torch.rand(b, 1, 1, 1, generator=gen) - 0.5)
    bias = 0.2 * (torch.rand(b, 1, 1, 1, generator=gen) - 0.5)
    x = x * gain + bias
    blur = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), 3, stride=1)
    mix = torch.rand(b, 1, 1, 1, generator=gen) * (torch.rand(b, 1, 1, 1, generator=gen) < 0.5)
    x = x + mix * (blur - x)
    x = x + 0.08 * torch.rand(b, 1, 1, 1, generator=gen) * torch.randn(x.shape, generator=gen)
    return x.clamp(-1.0, 1.0)


def probabilities_of(judge: SuccessJudge, data: JudgeFrames, rows: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """p(success) of `frames` standing for these rows of `data`: each read with its episode's
    first physics frame and target where the judge asks for them (as a trial inside the model
    gives them: its window starts from the physics scene)."""
    references = data.frames[data.first_rows(rows)] if judge.cfg.reference else None
    targets = data.row_targets(rows) if judge.cfg.objects > 1 else None
    return judge.probabilities(frames, references, targets)


def figures_of(judge: SuccessJudge, data: JudgeFrames, rows: np.ndarray | None = None,
               frames: np.ndarray | None = None) -> dict:
    """The judge's figures on these rows of `data` (all by default); `frames` (len(rows), …)
    replace the data's frames (the model's), the truth staying physics's."""
    rows = np.arange(len(data)) if rows is None else np.asarray(rows)
    frames = data.frames[rows] if frames is None else frames
    p = probabilities_of(judge, data, rows, frames) if len(rows) else np.zeros(0)
    verdict = p >= judge.cfg.threshold
    truth = data.labels[rows]
    by_scenario = {}
    for name in sorted(set(data.scenarios[data.episode[rows]])):
        mask = data.scenarios[data.episode[rows]] == name
        by_scenario[str(name)] = Figures.of(truth[mask], verdict[mask]).as_dict()
    # As a trial inside the model reads it: an episode succeeds where the judge has passed
    # `hold_frames` frames in a row, and truly succeeded where success() held at any of the same steps.
    # A set with other views of its frames (with_model_view, with_model_rollouts: appended after
    # the physics rows) holds an episode's step more than once; each view is a trial of its own.
    count: dict = {}
    view = np.zeros(len(rows), np.int64)                 # 0: the first occurrence of (episode, step)
    for i, key in enumerate(zip(data.episode[rows].tolist(), data.step[rows].tolist())):
        view[i] = count.get(key, 0)
        count[key] = view[i] + 1
    episodes = np.unique(data.episode[rows])
    trials = sorted({(int(e), int(v)) for e, v in zip(data.episode[rows], view)})
    truly, judged = np.zeros(len(trials), bool), np.zeros(len(trials), bool)
    for i, (e, v) in enumerate(trials):
        mine = np.flatnonzero((data.episode[rows] == e) & (view == v))
        mine = mine[np.argsort(data.step[rows][mine], kind="stable")]
        truly[i] = truth[mine].any()
        judged[i] = first_held(p[mine], judge.cfg.threshold, judge.cfg.hold_frames) is not None
    as_trials = Figures.of(truly, judged).as_dict()
    as_trials["judged_successes"] = int(judged.sum())
    return Figures.of(truth, verdict, episodes=int(len(episodes)), by_scenario=by_scenario,
                      as_trials=as_trials).as_dict()


def train_judge(data: JudgeFrames, out_dir: Path | str, cfg: JudgeConfig | None = None,
                train_cfg: JudgeTrainConfig | None = None, resume: Path | str | None = None,
                device: str = "cpu", data_info: dict | None = None, log: Callable[[str], None] = print,
                progress: bool = True) -> Path:
    """Train (or resume) on `data` and return the checkpoint's path."""
    from hw_core.model.device import resolve_device
    from hw_core.model.progress import ProgressBar, plot_learning_curves

    dev = resolve_device(device)
    out_dir = Path(out_dir)
    train_cfg = train_cfg or JudgeTrainConfig()
    blob = None
    if resume is not None:
        judge, blob = load_judge(resume, dev)
        cfg = judge.cfg
        saved = JudgeTrainConfig(**blob.get("train", {}))
        saved.steps = train_cfg.steps                  # only the total may change on a resume
        train_cfg = saved
    else:
        cfg = cfg or small(data.task)
        judge = SuccessJudge(cfg).to(dev)
    if cfg.task != data.task:
        raise JudgeTrainingError(f"the judge is for task {cfg.task!r}, the frames are of {data.task!r}")
    if data.object_labels.shape[1] != cfg.objects:
        raise JudgeTrainingError(f"the judge gives {cfg.objects} object logits, the {data.task} frames label "
                                 f"{data.object_labels.shape[1]} objects (judge.small({data.task!r}) has the "
                                 f"task's inputs, judge.TASK_INPUTS)")
    frames = resize_frames(data.frames, cfg.image_size)
    first_rows = data.first_rows(np.arange(len(data)))              # each row's episode's first frame
    train_rows, val_rows = split_episodes(data, train_cfg.val_fraction)
    pos, neg = (train_rows[data.labels[train_rows] == v] for v in (True, False))
    if not len(pos) or not len(neg):
        raise JudgeTrainingError(f"the training frames hold {len(pos)} success and {len(neg)} other frames: "
                                 f"a judge needs both (for {data.task!r} no scripted solution reaches success "
                                 f"yet, see hw_core/policy/judge_data.py scenarios_for)")
    params = sum(p.numel() for p in judge.parameters())
    log(f"judge {cfg.name} for {cfg.task}: {params:,} parameters; {len(train_rows)} training frames "
        f"({len(pos)} success), {len(val_rows)} validation ({int(data.labels[val_rows].sum())} success), on {dev}")

    optimiser = torch.optim.AdamW(judge.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    gen = torch.Generator().manual_seed(train_cfg.seed)
    if blob is None:
        torch.manual_seed(train_cfg.seed)
    step, history = 0, {"step": [], "bce": [], "val_step": [], "val_error": []}
    if blob is not None:
        if "optimizer" not in blob:
            raise JudgeTrainingError(f"{resume} holds no optimiser state (a shipped judge): train afresh")
        optimiser.load_state_dict(blob["optimizer"])
        step, history = int(blob["step"]), blob.get("history", history)
        gen.set_state(blob["rng"])
        log(f"resumed from {resume} at step {step}")
    if step >= train_cfg.steps:
        raise JudgeTrainingError(f"the checkpoint is at step {step}, already ≥ --steps {train_cfg.steps}")

    path = out_dir / "judge.pt"
    info = {"task": data.task, "run_seed": data.run_seed, "episodes": int(len(data.seeds)), "frames": len(data),
            "success_frames": int(data.labels.sum()), "train_frames": int(len(train_rows)),
            "val_frames": int(len(val_rows)), **(data_info or {})}

    def checkpoint() -> dict:
        figures = figures_of(judge, data, val_rows, frames[val_rows]) if len(val_rows) else {}
        history["val_step"].append(step)
        history["val_error"].append(1.0 - figures.get("accuracy", float("nan")))
        save_judge(path, judge, train=train_cfg.to_dict(), optimizer=optimiser.state_dict(), step=step,
                   history=history, rng=gen.get_state(), data=info, figures={"validation": figures})
        return figures

    half = max(1, train_cfg.batch_size // 2)
    bar = ProgressBar(train_cfg.steps, start=step) if progress else None
    judge.train()
    started, running = time.monotonic(), None
    while step < train_cfg.steps:
        idx = np.concatenate([pos[torch.randint(len(pos), (half,), generator=gen).numpy()],
                              neg[torch.randint(len(neg), (half,), generator=gen).numpy()]])
        # (B, 3, S, S), or (B, 6, S, S) beside each frame's episode's first
        x = judge.inputs(frames[idx], frames[first_rows[idx]] if cfg.reference else None)
        if train_cfg.augment:
            x = augment(x, gen)                            # the same shift for the frame and the first
        y = torch.from_numpy(data.object_labels[idx].astype(np.float32))              # (B, objects)
        loss = F.binary_cross_entropy_with_logits(judge(x.to(dev)), y.to(dev))
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        step += 1
        value = loss.item()
        running = value if running is None else 0.9 * running + 0.1 * value
        if step % 10 == 0 or step == train_cfg.steps:
            history["step"].append(step)
            history["bce"].append(value)
        if bar:
            bar.update(step, {"bce": running}, force=step == train_cfg.steps)
        if step % train_cfg.checkpoint_every == 0 and step < train_cfg.steps:
            checkpoint()
    if bar:
        bar.close()
    figures = checkpoint()
    log(f"step {step}: train bce {running:.4f}; validation {_line(figures)}; "
        f"{time.monotonic() - started:.0f} s; saved {path}")
    try:
        plot_learning_curves(history, out_dir / "judge_curves.png", f"judge {cfg.name} ({cfg.task}): {step} steps")
    except Exception as exc:  # noqa: BLE001 - a plot is not worth a failed training
        log(f"note: no learning-curve plot ({exc})")
    (out_dir / "judge.json").write_text(json.dumps(
        {"step": step, "config": cfg.to_dict(), "train": train_cfg.to_dict(), "data": info,
         "figures": {"validation": figures}}, indent=2))
    return path


def ship(checkpoint: Path | str, out: Path | str, hold_frames: int | None = None) -> Path:
    """A copy of a judge checkpoint to ship: without what only a resume needs (optimiser, rng),
    its weights stored as float16 (half the size; load_judge runs them in float32).
    `hold_frames`: the episode rule to ship it with (JudgeConfig.hold_frames), chosen on the
    development set after training; None keeps the checkpoint's."""
    judge, blob = load_judge(checkpoint)
    if hold_frames is not None:
        if int(hold_frames) < 1:
            raise JudgeTrainingError(f"hold frames must be ≥ 1, not {hold_frames}")
        judge.cfg.hold_frames = int(hold_frames)
    keep = {k: v for k, v in blob.items() if k not in ("format", "version", "config", "model", "optimizer", "rng")}
    return save_judge(out, judge, half=True, **keep)


def _line(f: dict) -> str:
    if not f:
        return "none"
    return (f"accuracy {f['accuracy']:.3f}, recall success {f['recall_success']:.3f} "
            f"({f['success_frames']} frames), not success {f['recall_not_success']:.3f} ({f['not_success_frames']})")


# ----------------------------------------------------------------------------- evaluation
def hold_figures(trials: list[dict], holds, threshold: float = 0.5) -> list[dict]:
    """How a judge's verdicts on trials inside the model agree with the physics replay of the
    same commands, for each episode rule (`hold` frames in a row, judge.first_held), read off
    trials that kept every frame's p(success) (`eval policy --world learned --full-rollouts`:
    `judge_p`, `replay_success`). Balanced accuracy (the mean of the two recalls) is what to
    choose a hold by: replayed successes are rare for some policies, and plain agreement then
    favours a judge that never passes."""
    kept = [t for t in trials if t.get("judge_p") is not None and t.get("replay_success") is not None]
    if not kept:
        raise JudgeTrainingError("no trial holds judge_p and replay_success: run `hapticworld eval policy --world "
                                 "learned --full-rollouts --json` (this version) to make them")
    truth = np.array([bool(t["replay_success"]) for t in kept])
    rows = []
    for hold in holds:
        judged = np.array([first_held(t["judge_p"], threshold, hold) is not None for t in kept])
        f = Figures.of(truth, judged).as_dict()
        rates = [r for r in (f["recall_success"], f["recall_not_success"]) if r == r]   # a class may be absent
        rows.append({"hold_frames": int(hold), "trials": len(kept), "judged_successes": int(judged.sum()),
                     "replay_successes": int(truth.sum()), "agreement": f["accuracy"],
                     "balanced_accuracy": float(np.mean(rates)), "recall_success": f["recall_success"],
                     "recall_not_success": f["recall_not_success"], "false_success": f["false_success"],
                     "missed_success": f["missed_success"]})
    return rows


def evaluate_judge(judge_path: Path | str, data: JudgeFrames, model_path: Path | str | None = None,
                   device: str = "cpu", log: Callable[[str], None] | None = None) -> dict:
    """{"physics": figures, "model": figures or None, ...} for the judge on these frames."""
    from hw_core.model.seeds import seed_role

    judge, blob = load_judge(judge_path, device)
    if judge.cfg.task != data.task:
        raise JudgeTrainingError(f"{judge_path} judges {judge.cfg.task!r}, the frames are of {data.task!r}")
    report = {"judge": str(judge_path), "judge_step": int(blob.get("step", 0)), "task": data.task,
              "seed": data.run_seed, "seed_role": seed_role(data.task, data.run_seed),
              "episodes": int(len(data.seeds)), "threshold": judge.cfg.threshold, "hold_frames": judge.cfg.hold_frames,
              "physics": figures_of(judge, data), "model": None, "model_path": None}
    if model_path is not None:
        from hw_core.model.world_model import load_world_model

        model = load_world_model(model_path)
        rows, frames = model_frames(model, data, device, log)
        report["model"] = figures_of(judge, data, rows, frames)
        report["model_path"] = str(model_path)
        report["model_step"] = int(model.step)
        # The same frames judged where physics showed them: the part of the error that is the model's.
        report["physics_same_steps"] = figures_of(judge, data, rows)
    return report
