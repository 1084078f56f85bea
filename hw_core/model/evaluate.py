"""Evaluation on held-out episodes: torque error, contact-torque error and open-loop frame error.

    hapticworld eval DIR [--model M] [--json] [--out DIR] [--episodes held-out|val|all]
                         [--free-motion DIR] [--trunk-mean-from TRAIN_DIR] [--no-whole]

Which episodes are scored (`--episodes`, default held-out): `held-out` is every episode of DIR
the model was not trained on. A model file lists the episodes it was trained on (by content);
one written before models did is known only by its data fingerprint: when DIR is exactly its
training data, its validation split is scored, otherwise all of DIR. `val` is DIR's validation
split (chosen from the episodes' names), `all` every episode. The result names the episodes
scored and their seed roles (hw_core.model.seeds: a test set is scored once, for a card).
Without a model file, the shipped model of the episodes' task is used (hw_core.model.shipped).

Two kinds of open-loop rollout, both driven only by the recorded commands, exactly as the
learned predictor runs (rollout.WorldModelRunner):
- segments of `segment` steps (default 50, the longest horizon), each started from the W-1
  recorded frames before it: every step but the episode's first W-1 is predicted once;
- whole episodes (`whole_episode` in the result; `--no-whole` skips them): started once from
  the first W-1 frames and never re-anchored, as interaction runs.

Figures, for each:
- torque RMSE in N·m over all predicted steps and joints, and per joint;
- per-joint RMSE normalised by that joint's peak |τ| in the episode (%), averaged over
  episodes, with its mean over all 8 joints and over the 7 arm joints (the gripper apart);
  joints whose peak is below 0.01 N·m (e.g. an idle gripper) are left out of the means and
  reported as null;
- frame PSNR (dB, uint8 frames) at 1, 10 and 50 steps into the segment rollouts;
- with `--free-motion DIR` (the episodes' commands replayed in the task's scene without its
  objects, `hapticworld sim replay --without-objects`, same file names): the contact torque
  error. Contact torque = measured − free-motion torque; the prediction's contact torque =
  predicted − the same free-motion torque; its RMSE per joint, normalised by the peak |contact
  torque| of the episode (joints whose contact peak is below 0.05 N·m left out), averaged;
- a PNG of predicted against measured torque for the three joints with the largest peak
  torques of the first held-out episode.

`--trunk-mean-from TRAIN_DIR` is the ablation that shows how much of the torque the trunk
carries: the torque head reads, instead of each step's pooled mid-stack features, their mean
over rollouts of (up to 8) training episodes of TRAIN_DIR.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import torch

from hw_core.data.episode_reader import EpisodeReadError, read_episode
from hw_core.model.dataset import DatasetError, PlayDataset, episode_digests, list_episodes
from hw_core.model.device import DeviceError, resolve_device
from hw_core.model.rollout import WorldModelRunner
from hw_core.model.seeds import role_counts
from hw_core.model.world_model import ModelFileError, load_world_model
from hw_core.model.shipped import NoShippedModel, shipped_model_for
from hw_core.paths import MODELS

EPISODE_CHOICES = ("held-out", "val", "all")
HORIZONS = (1, 10, 50)
# Frame PSNR of whole-episode rollouts (never re-anchored): where a model loses the scene.
WHOLE_HORIZONS = (50, 100, 150)
JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7", "gripper")
MIN_PEAK_NM = 0.01
CONTACT_MIN_PEAK_NM = 0.05   # below it a joint's contact torque is numerical noise, not contact
ARM_JOINTS = 7               # joints 1–7; the 8th is the gripper
TRUNK_MEAN_EPISODES = 8


class EvaluationError(RuntimeError):
    pass


def psnr(predicted: np.ndarray, target: np.ndarray) -> float:
    """PSNR in dB of two uint8 images (inf when identical)."""
    mse = np.mean((predicted.astype(np.float64) - target.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * math.log10(255.0 ** 2 / mse))


def episode_tasks(data_dir: Path | str) -> set[str]:
    """The tasks the episodes of `data_dir` come from (their metadata's "task")."""
    tasks = set()
    for path in list_episodes(data_dir):
        try:
            task = read_episode(path).metadata.get("task")
        except EpisodeReadError as exc:
            raise DatasetError(str(exc)) from None
        if task:
            tasks.add(task)
    return tasks


def pick_model(data_dir: Path | str, model_path: Path | str | None) -> tuple[Path, str]:
    """(the model file, how it was chosen): the given one, or the shipped model of the task
    the episodes come from."""
    if model_path is not None:
        return Path(model_path), "given"
    tasks = episode_tasks(data_dir)
    try:
        shipped = shipped_model_for(tasks, MODELS)
    except NoShippedModel as exc:
        raise EvaluationError(f"{data_dir}: {exc}") from None
    return shipped.path, f"the shipped model of task {next(iter(tasks))!r} (models/{shipped.name})"


def choose_episodes(dataset: PlayDataset, model, data_dir: Path | str, episodes: str) -> tuple[list[str], str]:
    """(the episode names to score, why those): see the module's docstring."""
    if episodes == "all":
        return list(dataset.names), "every episode of the folder (--episodes all)"
    if episodes == "val":
        return list(dataset.val_names), "the folder's validation split (--episodes val)"
    if model.training_episodes:
        trained = set(model.training_episodes)
        digests = episode_digests(data_dir, dataset.names)
        names = [n for n in dataset.names if digests[n] not in trained]
        skipped = len(dataset.names) - len(names)
        return names, (f"every episode the model was not trained on ({skipped} of the folder's "
                       f"{len(dataset.names)} were in its training set)" if skipped else
                       "every episode of the folder (the model was trained on none of them)")
    if model.data_fingerprint == dataset.fingerprint:
        return list(dataset.val_names), "the validation split of the model's own training data"
    return list(dataset.names), ("every episode of the folder (it is not the model's training data; this "
                                 "model file does not list its training episodes)")


def roll_out(runner: WorldModelRunner, latents: torch.Tensor, frames: np.ndarray, actions: np.ndarray,
             segment: int, psnr_at: dict[int, list] | None = None,
             frames_out: np.ndarray | None = None) -> np.ndarray:
    """Open-loop rollouts of `segment` steps over one episode, each started from the W-1 recorded
    frames before it (latents (n, C, h, w) of its frames (n, H, W, 3); commands (n, 8) rad).
    Returns the predicted torque (n, 8) N·m, NaN where nothing was predicted (the first W-1
    steps, and all of it for a vision-only model); appends frame PSNRs `h` steps into each
    rollout to psnr_at[h]; writes each predicted step's frame to frames_out[k] where given."""
    n, context = len(frames), runner.context_frames
    tau_hat = np.full((n, 8), np.nan)
    for start in range(context, n, segment):
        # the commands before the context too, as far back as a frame's conditioning reaches
        first_command = max(0, start - context - runner.history)
        runner.set_context_latents(latents[start - context:start], torch.from_numpy(actions[first_command:start]))
        for h in range(1, min(segment, n - start) + 1):
            k = start + h - 1
            latent, tau = runner.step(actions[k])
            if tau is not None:
                tau_hat[k] = tau
            if frames_out is not None:
                frames_out[k] = runner.decode(latent)
            if psnr_at is not None and h in psnr_at:
                psnr_at[h].append(psnr(runner.decode(latent) if frames_out is None else frames_out[k], frames[k]))
    return tau_hat


def trunk_mean_features(runner: WorldModelRunner, dataset: PlayDataset, names: list[str]) -> torch.Tensor:
    """The mean of the pooled mid-stack features the torque head reads, over open-loop rollouts
    of these episodes: (1, C, 1, 1)."""
    pooled, dynamics = [], runner.model.dynamics
    dynamics.torque_features_hook = lambda h: pooled.append(h.mean(dim=(2, 3))) or h
    try:
        for name in names:
            ep = dataset.episode(name)
            if len(ep["frames"]) > runner.context_frames:
                roll_out(runner, runner.encode_frames(ep["frames"]), ep["frames"], ep["actions"], 50)
    finally:
        dynamics.torque_features_hook = None
    if not pooled:
        raise EvaluationError("no training episode is longer than the model's window: no trunk mean")
    return torch.cat(pooled).mean(0)[None, :, None, None]


def free_motion_replays(free_motion_dir: Path | str | None, names: list[str], data_dir: Path | str, cfg,
                        cache_dir: Path | str | None) -> PlayDataset | None:
    """The free-motion replays of these episodes (`--free-motion DIR`), or None without DIR;
    an EvaluationError naming the first episode without its replay, and how to make it."""
    if free_motion_dir is None:
        return None
    free = PlayDataset.from_directory(free_motion_dir, cfg.data, cfg.image_size, cache_dir)
    missing = [n for n in names if n not in free.names]
    if missing:
        raise EvaluationError(f"--free-motion {free_motion_dir}: no replay of {missing[0]} (and "
                              f"{len(missing) - 1} more); make them with hapticworld sim replay "
                              f"--without-objects --out {free_motion_dir} {Path(data_dir) / missing[0]}")
    return free


def evaluate(data_dir: Path | str, model_path: Path | str | None = None, *, episodes: str = "held-out",
             horizons: tuple[int, ...] = HORIZONS, segment: int | None = None,
             out_dir: Path | str | None = None, cache_dir: Path | str | None = None,
             max_episodes: int | None = None, whole_episodes: bool = True,
             free_motion_dir: Path | str | None = None, trunk_mean_from: Path | str | None = None,
             device: str | None = "cpu", bf16: bool = False, log=None) -> dict:
    """Run the evaluation; returns the figures as a JSON-ready dict (and writes the plot)."""
    if episodes not in EPISODE_CHOICES:
        raise EvaluationError(f"--episodes {episodes!r}: use {', '.join(EPISODE_CHOICES)}")
    try:
        where = resolve_device(device)
    except DeviceError as exc:
        raise EvaluationError(f"--device: {exc}") from None
    path, model_choice = pick_model(data_dir, model_path)
    model = load_world_model(path).to(where)
    if log and model_path is None:
        log(f"model: {path}, {model_choice}")
    cfg = model.cfg
    dataset = PlayDataset.from_directory(data_dir, cfg.data, cfg.image_size, cache_dir)
    names, why = choose_episodes(dataset, model, data_dir, episodes)
    if not names:
        raise EvaluationError(f"{data_dir}: nothing to score with {why}: {len(dataset.names)} episode(s), "
                              f"all of them trained on or in the training split; evaluate episodes the "
                              f"model has not seen (or --episodes all)")
    if max_episodes:
        names = names[:max_episodes]
    free = free_motion_replays(free_motion_dir, names, data_dir, cfg, cache_dir)
    context = cfg.window - 1
    segment = segment or max(horizons)
    runner = WorldModelRunner(model, bf16=bf16)
    has_torque = model.has_torque_head
    ablation = None
    if trunk_mean_from is not None:
        if not has_torque:
            raise EvaluationError("--trunk-mean-from: a vision-only model has no torque head to ablate")
        train = PlayDataset.from_directory(trunk_mean_from, cfg.data, cfg.image_size, cache_dir)
        sample = (train.train_names or train.names)[:TRUNK_MEAN_EPISODES]
        if log:
            log(f"trunk mean: pooled features over rollouts of {len(sample)} episodes of {trunk_mean_from}")
        mean = trunk_mean_features(runner, train, sample)
        model.dynamics.torque_features_hook = lambda h: mean.expand_as(h)
        ablation = {"trunk_features": "training mean", "from": str(trunk_mean_from), "episodes": len(sample)}

    segment_series, whole_series, contact_series, whole_contact = [], [], [], []
    psnr_at = {h: [] for h in horizons}
    whole_psnr_at = {h: [] for h in WHOLE_HORIZONS}
    plot_series = None
    for index, name in enumerate(names):
        ep = dataset.episode(name)
        frames, actions, torques = ep["frames"], ep["actions"], ep["torques"]
        n = len(frames)
        if n <= context:
            continue
        if log:
            log(f"evaluating {name} ({index + 1}/{len(names)}, {n} steps)")
        latents = runner.encode_frames(frames)
        tau_hat = roll_out(runner, latents, frames, actions, segment, psnr_at)
        tau_whole = roll_out(runner, latents, frames, actions, n, whole_psnr_at) if whole_episodes else None
        if has_torque:
            segment_series.append((torques, tau_hat))
            if tau_whole is not None:
                whole_series.append((torques, tau_whole))
            if free is not None:
                free_tau = free.episode(name)["torques"]
                if len(free_tau) != n:
                    raise EvaluationError(f"--free-motion: the replay of {name} has {len(free_tau)} steps, "
                                          f"the episode {n}: replay it again")
                contact_series.append((torques - free_tau, tau_hat - free_tau))
                if tau_whole is not None:
                    whole_contact.append((torques - free_tau, tau_whole - free_tau))
            if plot_series is None:
                plot_series = (name, torques, tau_hat)
    if not psnr_at[min(horizons)]:
        raise EvaluationError(f"held-out episodes are all shorter than the model's window ({cfg.window} steps)")

    result = {
        "model": str(path),
        "model_choice": model_choice,
        "model_config": cfg.name,
        "model_step": model.step,
        "device": str(where),
        "bf16": bf16,
        "torque_head": has_torque,
        "torque_head_reads_command": bool(cfg.dynamics.torque_reads_action) if has_torque else None,
        "torque_head_reads_command_features": bool(cfg.dynamics.torque_reads_command_features) if has_torque else None,
        "data_matches_training": model.data_fingerprint == dataset.fingerprint,
        "episodes": len(names),
        "episode_split": episodes,
        "episode_choice": why,
        "episode_names": list(names),
        "seed_roles": role_counts(names),
        "ablation": ablation,
        "rollout_segment_steps": segment,
        "steps_predicted": int(sum((~np.isnan(p[:, 0])).sum() for _, p in segment_series)),
        "psnr_db": {str(h): (float(np.mean(v)) if v else None) for h, v in psnr_at.items()},
        "psnr_samples": {str(h): len(v) for h, v in psnr_at.items()},
    }
    if has_torque:
        result.update(torque_figures(segment_series))
        if contact_series:
            result["contact"] = torque_figures(contact_series, CONTACT_MIN_PEAK_NM)
        if whole_series:
            result["whole_episode"] = torque_figures(whole_series)
            if whole_contact:
                result["whole_episode"]["contact"] = torque_figures(whole_contact, CONTACT_MIN_PEAK_NM)
    if whole_episodes:
        result.setdefault("whole_episode", {}).update({
            "psnr_db": {str(h): (float(np.mean(v)) if v else None) for h, v in whole_psnr_at.items()},
            "psnr_samples": {str(h): len(v) for h, v in whole_psnr_at.items()}})
    if plot_series is not None:
        out = Path(out_dir) if out_dir is not None else Path("runs") / "eval"
        result["plot"] = str(plot_torques(*plot_series, cfg.data.rate_hz,
                                          out / f"torque_{Path(plot_series[0]).stem}.png"))
    return result


def torque_figures(series: list[tuple[np.ndarray, np.ndarray]], min_peak_nm: float = MIN_PEAK_NM) -> dict:
    """The torque figures of (measured, predicted) episode pairs, each (n, 8) N·m, predicted
    NaN on the steps not predicted: RMSE over every predicted step and joint, per joint, and
    per joint normalised by the joint's peak |τ| in the episode (all its steps), averaged over
    episodes (null for a joint whose peak is always below min_peak_nm), with the mean over all
    joints and over the 7 arm joints. {} if nothing predicted."""
    squared_error, steps, nrmse_rows = np.zeros(8), 0, []
    for measured, predicted in series:
        rows = ~np.isnan(predicted[:, 0])
        if not rows.any():
            continue
        error = predicted[rows] - measured[rows]
        squared_error += (error ** 2).sum(0)
        steps += int(rows.sum())
        rmse = np.sqrt((error ** 2).mean(0))
        peak = np.abs(measured).max(0)
        nrmse_rows.append(np.where(peak >= min_peak_nm, rmse / np.maximum(peak, 1e-12), np.nan))
    if not steps:
        return {}
    with warnings.catch_warnings():   # a joint with no peak in any episode is NaN, said below
        warnings.simplefilter("ignore", RuntimeWarning)
        nrmse = np.nanmean(np.array(nrmse_rows), axis=0) * 100
    return {
        "torque_rmse_nm": float(np.sqrt(squared_error.sum() / (steps * 8))),
        "torque_rmse_per_joint_nm": [float(v) for v in np.sqrt(squared_error / steps)],
        "torque_nrmse_per_joint_pct": [None if np.isnan(v) else float(v) for v in nrmse],
        "torque_nrmse_mean_pct": _mean(nrmse),
        "torque_nrmse_arm_mean_pct": _mean(nrmse[:ARM_JOINTS]),
    }


def _mean(values: np.ndarray) -> float | None:
    """The mean of the values that are not NaN (None if all are)."""
    return float(np.nanmean(values)) if np.any(~np.isnan(values)) else None


def plot_torques(name: str, measured: np.ndarray, predicted: np.ndarray, rate_hz: float, path: Path) -> Path:
    """Predicted against measured torque for the three joints with the largest peak |τ|."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    joints = np.argsort(-np.abs(measured).max(0))[:3]
    time_s = np.arange(len(measured)) / rate_hz
    fig, axes = plt.subplots(len(joints), 1, figsize=(8, 2.2 * len(joints)), sharex=True, dpi=100)
    for ax, j in zip(np.atleast_1d(axes), joints):
        ax.plot(time_s, measured[:, j], color="black", linewidth=1.2, label="measured")
        ax.plot(time_s, predicted[:, j], color="tab:red", linewidth=1.0, label="predicted")
        ax.set_ylabel(f"{JOINT_NAMES[j]} [N·m]")
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[0].set_title(f"{name}: predicted vs measured torque")
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def format_report(result: dict) -> str:
    """The readable table `hapticworld eval` prints."""
    roles = ", ".join(f"{count} {role}" for role, count in result["seed_roles"].items() if count)
    lines = [f"world model {result['model']} ({result['model_config']}, step {result['model_step']})",
             f"  model                  {result['model_choice']}",
             f"  episodes scored        {result['episodes']}: {result['episode_choice']}, "
             f"open-loop rollouts of {result['rollout_segment_steps']} steps",
             f"  seed roles             {roles} (hw_core/model/seeds.py)",
             f"                         {', '.join(result['episode_names'])}"]
    if result["seed_roles"].get("test"):
        lines.append("  note: test-set episodes: score them once per shipped model, for its card; decide nothing on them")
    if result.get("ablation"):
        lines.append(f"  ablation               the torque head reads the trunk's {result['ablation']['trunk_features']} "
                     f"({result['ablation']['episodes']} episodes of {result['ablation']['from']})")
    if not result["data_matches_training"]:
        lines.append("  note: this data differs from the model's training data (fingerprint)")
    if "torque_rmse_nm" in result:
        lines.extend(_torque_lines(result, f"{result['rollout_segment_steps']}-step rollouts"))
        if "contact" in result:
            lines.extend(_torque_lines(result["contact"], "contact torque (measured − free motion)"))
        whole = result.get("whole_episode")
        if whole and "torque_rmse_nm" in whole:
            lines.extend(_torque_lines(whole, "whole episodes, never re-anchored"))
            if "contact" in whole:
                lines.extend(_torque_lines(whole["contact"], "whole episodes, contact torque"))
    else:
        lines.append("  torque: none (a vision-only model)")
    for h, value in result["psnr_db"].items():
        shown = f"{value:.2f} dB" if value is not None else "n/a (episodes too short)"
        lines.append(f"  frame PSNR at {h:>2} steps {shown}  ({result['psnr_samples'][h]} rollouts)")
    whole = result.get("whole_episode", {})
    for h, value in whole.get("psnr_db", {}).items():
        shown = f"{value:.2f} dB" if value is not None else "n/a (episodes too short)"
        lines.append(f"  frame PSNR at {h:>3} steps of whole episodes {shown}  ({whole['psnr_samples'][h]} episodes)")
    if "plot" in result:
        lines.append(f"  plot                   {result['plot']}")
    return "\n".join(lines)


def _torque_lines(figures: dict, title: str) -> list[str]:
    def pct(value):
        return f"{value:.2f} %" if value is not None else "n/a"

    lines = [f"  {title}:",
             f"    torque RMSE            {figures['torque_rmse_nm']:.3f} N·m   (paper: 0.26–0.38)",
             f"    RMSE/peak, mean        {pct(figures['torque_nrmse_mean_pct'])} over 8 joints, "
             f"{pct(figures['torque_nrmse_arm_mean_pct'])} over the 7 arm joints (paper: 3.5–4.8; target ≤ 5)",
             "    joint     RMSE [N·m]  RMSE/peak [%]"]
    for name, rmse, value in zip(JOINT_NAMES, figures["torque_rmse_per_joint_nm"],
                                 figures["torque_nrmse_per_joint_pct"]):
        lines.append(f"    {name:<8}  {rmse:10.3f}  " + (f"{value:8.2f}" if value is not None else "     n/a"))
    return lines


__all__ = ["EPISODE_CHOICES", "DatasetError", "EvaluationError", "ModelFileError", "evaluate", "format_report", "psnr",
           "free_motion_replays", "roll_out", "torque_figures", "trunk_mean_features"]
