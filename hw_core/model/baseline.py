"""The commands-only torque baseline: what the leader's commands alone tell about the torque.

    hapticworld baseline --data TRAIN_DIR --eval HELDOUT_DIR [--history 8] [--frames F] [--steps 6000] [--json] [--save FILE]
    hapticworld baseline --load FILE --eval HELDOUT_DIR [--json]            (score a saved baseline)
    hapticworld baseline … --frames F [--image-size S] [--on-model-frames M [--segment 50] [--no-whole]]

An MLP from a step's command features — the world model's own (dynamics.command_features:
the command and its rates over the history−1 steps before it) — to the follower's 8 torques,
trained on the training split of TRAIN_DIR and scored with `eval`'s torque figures on the
steps of HELDOUT_DIR that `eval` predicts (all but each episode's first W−1). The world model
also sees the frames, and so whether a contact is happening; the gap between its figures and
these is what the frames add. A control to read any torque figure against, and the quickest
way to see how much command history a task's torque needs.

`--save FILE` keeps the trained MLP (`CommandBaseline`: weights, normalisation, history), so
the probes (`hapticworld eval probe --baseline FILE`) can run the very control that was scored.

`--frames 2` is the other reference: the same MLP that also reads the two *recorded* frames
before each step through a small CNN (the newest two of the context frames a world model has
when it makes that step). It is not a world model — it is re-anchored on the real frames at
every step — but it says how much of the torque the frames at this resolution tell beyond the
commands: the most a torque readout from the scene could gain if the model's own frames were
perfect. `--on-model-frames M` scores it on M's own rolled-out frames instead.

`--scene-state F` is the third: the commands beside the simulator's recorded state at the F
steps before each step (hw_core/model/scene_state.py: every object's pose, the task's values,
contact, the follower's q and dq), exact every step: what exact knowledge of the scene gives
a predictor of this size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from hw_core.model.blocks import mlp
from hw_core.model.config import ModelConfig, TrainConfig, get_config
from hw_core.model.dataset import PlayDataset
from hw_core.model.evaluate import CONTACT_MIN_PEAK_NM, EvaluationError, free_motion_replays, torque_figures
from hw_core.model.progress import ProgressBar
from hw_core.model.scene_state import SCENE_PARTS, SceneLayout, check_parts, layout_of, read_states, state_matrix, state_stack
from hw_core.model.seeds import held_out_names
from hw_core.model.dynamics import command_features
from hw_core.model.train import episode_command_features, learning_rate_factor
from hw_core.model.world_model import ModelFileError

BASELINE_FORMAT = "hapticworld.command_baseline/1"


class CommandBaseline(nn.Module):
    """The trained commands-only MLP with what it needs to run on raw commands: the
    normalisation of its training set and its command history."""

    def __init__(self, history: int, hidden: int, rate_hz: float, norm_stats: dict | None = None, frames: int = 0,
                 image_size: int = 0, scene_steps: int = 0, scene_layout: SceneLayout | None = None):
        super().__init__()
        self.history, self.hidden, self.rate_hz, self.frames = history, hidden, rate_hz, frames
        self.scene_steps, self.scene_layout = (scene_steps, scene_layout) if scene_steps else (0, None)
        scene_width = scene_layout.width if self.scene_steps else 0
        self.image_size = image_size if frames else 0   # the frames' size it was trained on
        # With frames: the F recorded frames before the step, stacked (3F channels), to a 4×4×64
        # map whatever the image size, flattened beside the command features.
        self.frame_encoder = None
        if frames:
            self.frame_encoder = nn.Sequential(
                nn.Conv2d(3 * frames, 32, 4, 2, 1), nn.SiLU(), nn.Conv2d(32, 64, 4, 2, 1), nn.SiLU(),
                nn.Conv2d(64, 64, 4, 2, 1), nn.SiLU(), nn.AdaptiveAvgPool2d(4), nn.Flatten())
        self.net = mlp([8 * history + (FRAME_FEATURES if frames else 0) + self.scene_steps * scene_width,
                        hidden, hidden, 8])
        for key in ("action_mean", "action_std", "tau_mean", "tau_std"):
            value = torch.zeros(8) if norm_stats is None else torch.as_tensor(np.asarray(norm_stats[key]), dtype=torch.float32)
            self.register_buffer(key, value.clone())
        # the scene state's per-column normalisation (its training rows'); empty without one
        self.register_buffer("scene_mean", torch.zeros(scene_width))
        self.register_buffer("scene_std", torch.ones(scene_width))

    @property
    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def forward(self, command_features: torch.Tensor, images: torch.Tensor | None = None,
                scene: torch.Tensor | None = None) -> torch.Tensor:
        """command_features (N, 8·history); images (N, 3·frames, S, S) in [0, 1]; scene
        (N, scene_steps·D) from scene_input → normalised τ (N, 8)."""
        parts = [command_features]
        if self.frame_encoder is not None:
            parts.insert(0, self.frame_encoder(images))
        if self.scene_steps:
            parts.append(scene)
        return self.net(torch.cat(parts, dim=1))

    def scene_input(self, states: torch.Tensor, rows: torch.Tensor, episode_starts: torch.Tensor) -> torch.Tensor:
        """Raw scene states (N, D) → the normalised states before each row (len(rows), scene_steps·D)."""
        before = state_stack(states, rows, episode_starts, self.scene_steps)   # the rows read, not all N
        return (before - self.scene_mean.repeat(self.scene_steps)) / self.scene_std.repeat(self.scene_steps)

    @torch.no_grad()
    def predict(self, actions: np.ndarray, frames: np.ndarray | None = None, start: int = 0,
                scene: np.ndarray | None = None) -> np.ndarray:
        """One episode's commanded positions (n, 8) rad → its torques (n, 8) N·m, each step
        from its own command history (the episode at rest before its first command) and, for a
        baseline that reads frames, the episode's recorded frames (n, S, S, 3) BGR uint8; for
        one that reads the scene, its recorded scene states (n, D) (scene_state.state_matrix).
        With `start`, only steps start… are predicted (those before are NaN)."""
        a = (torch.as_tensor(np.asarray(actions, np.float32)) - self.action_mean) / self.action_std
        x = command_features(a, self.history, self.rate_hz)
        if self.scene_steps:
            if scene is None or len(scene) != len(actions):
                raise ValueError(f"this baseline reads the scene state of the {self.scene_steps} steps before each "
                                 f"step: give the episode's states ({len(actions)})")
            rows = torch.arange(len(actions))
            s = self.scene_input(torch.as_tensor(np.asarray(scene, np.float32)), rows, torch.zeros_like(rows))
            tau = self.newton_metres(self(x, scene=s))
            tau[:start] = np.nan
            return tau
        if self.frame_encoder is None:
            return self.newton_metres(self(x))
        if frames is None or len(frames) != len(actions):
            raise ValueError(f"this baseline reads the {self.frames} recorded frames before each step: give the "
                             f"episode's frames ({len(actions)}), not {None if frames is None else len(frames)}")
        if self.image_size and frames.shape[1:3] != (self.image_size, self.image_size):
            raise ValueError(f"this baseline reads {self.image_size}-px frames, not {frames.shape[1]}-px ones")
        pixels = torch.from_numpy(np.ascontiguousarray(frames))
        rows = torch.arange(start, len(actions))
        out = [self(x[chunk], frame_stack(pixels, chunk, torch.zeros_like(chunk), self.frames))
               for chunk in rows.split(512)]
        tau = np.full((len(actions), 8), np.nan)
        if out:
            tau[start:] = self.newton_metres(torch.cat(out))
        return tau

    def newton_metres(self, normalised: torch.Tensor) -> np.ndarray:
        """The net's normalised torques (N, 8) → N·m, float64."""
        return (normalised * self.tau_std + self.tau_mean).numpy().astype(np.float64)


FRAME_FEATURES = 64 * 4 * 4


def frame_stack(pixels: torch.Tensor, rows: torch.Tensor, episode_starts: torch.Tensor, frames: int) -> torch.Tensor:
    """The `frames` frames before each row, oldest first, never before its episode's first
    (repeated there, as a world model's context is at an episode's start): pixels (N, S, S, 3)
    uint8 → (len(rows), 3·frames, S, S) float in [0, 1]."""
    before = [torch.maximum(rows - k, episode_starts) for k in range(frames, 0, -1)]
    return torch.cat([pixels[i].permute(0, 3, 1, 2) for i in before], dim=1).float() / 255


def save_baseline(baseline: CommandBaseline, path: Path | str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": BASELINE_FORMAT, "history": baseline.history, "hidden": baseline.hidden,
                "rate_hz": baseline.rate_hz, "frames": baseline.frames, "image_size": baseline.image_size,
                "scene_steps": baseline.scene_steps,
                "scene_layout": baseline.scene_layout.as_dict() if baseline.scene_layout else None,
                "state_dict": baseline.state_dict()}, tmp)
    tmp.replace(path)
    return path


def load_baseline(path: Path | str) -> CommandBaseline:
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"baseline file {path} does not exist (make one: hapticworld baseline --data DIR "
                             f"--eval DIR --save {path})")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a bad file: name the file
        raise ModelFileError(f"baseline file {path} cannot be read: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != BASELINE_FORMAT:
        raise ModelFileError(f"{path} is not a HapticWorld commands-only baseline file")
    layout = payload.get("scene_layout")   # files before --scene-state read none
    baseline = CommandBaseline(int(payload["history"]), int(payload["hidden"]), float(payload["rate_hz"]),
                               frames=int(payload.get("frames", 0)),   # files before --frames read none
                               image_size=int(payload.get("image_size", 0)),
                               scene_steps=int(payload.get("scene_steps", 0)),
                               scene_layout=None if layout is None else SceneLayout.from_dict(layout))
    state = payload["state_dict"]
    for key in ("scene_mean", "scene_std"):   # older files have no scene buffers
        state.setdefault(key, getattr(baseline, key))
    baseline.load_state_dict(state)
    return baseline.eval()


def command_features_of(dataset: PlayDataset, norm, history: int) -> torch.Tensor:
    """Every row's command features (N, 8·history), normalised as the training set's."""
    actions = torch.from_numpy((dataset.actions - norm.action_mean) / norm.action_std).float()
    return episode_command_features(actions, dataset, history)


def command_baseline(train_dir: Path | str, eval_dir: Path | str, *, history: int = 8, steps: int = 6000,
                     hidden: int = 256, batch_size: int = 256, lr: float = 1e-3,
                     final_lr_fraction: float = 0.02, episodes: str = "all",
                     cfg: ModelConfig | None = None, cache_dir: Path | str | None = None, seed: int = 0,
                     show_progress: bool = True, save: Path | str | None = None,
                     free_motion_dir: Path | str | None = None, load: Path | str | None = None,
                     frames: int = 0, on_model_frames: Path | str | None = None, segment: int = 50,
                     whole_episodes: bool = True, image_size: int | None = None, scene_state: int = 0,
                     scene_parts: tuple[str, ...] | None = None) -> dict:
    """Fit the baseline on TRAIN_DIR's training split, score it on EVAL_DIR; the figures as a
    dict (and the trained baseline in `save`, if given). With `load`, no training: the saved
    baseline is scored (train_dir is then not read)."""
    if history < 1 or steps < 1 or batch_size < 1:
        raise EvaluationError(f"--history {history}, --steps {steps} and --batch-size {batch_size} must all be ≥ 1")
    if not 0 <= frames <= 8:
        raise EvaluationError(f"--frames {frames}: the recorded frames read before each step, 0 (commands only) to 8")
    if segment < 1:
        raise EvaluationError(f"--segment {segment}: the steps of each rollout on the model's frames, ≥ 1")
    if not 0 <= scene_state <= 8:
        raise EvaluationError(f"--scene-state {scene_state}: the recorded scene states read before each step, "
                              f"0 (none) to 8")
    if scene_parts is not None and not scene_state:
        raise EvaluationError(f"--scene-parts {','.join(scene_parts)}: which scene columns --scene-state F reads; "
                              f"give --scene-state F")
    scene_parts = check_parts(tuple(scene_parts)) if scene_parts is not None else SCENE_PARTS
    if scene_state and frames:
        raise EvaluationError(f"--frames {frames} and --scene-state {scene_state}: one reference at a time")
    if episodes not in ("val", "all"):
        raise EvaluationError(f"--episodes {episodes!r}: use val or all")
    loaded = None if load is None else load_baseline(load)
    if on_model_frames is not None and (scene_state if loaded is None else loaded.scene_steps):
        raise EvaluationError("--on-model-frames scores a baseline that reads frames; this one reads the scene "
                              "state, which a world model does not make")
    world = None
    if on_model_frames is not None:
        # Checked before any data is read or a baseline trained: what it needs to score at the end.
        if not (frames if loaded is None else loaded.frames):
            raise EvaluationError("--on-model-frames scores a baseline that reads frames: train it with --frames F "
                                  "(or --load one that was)")
        from hw_core.model.world_model import load_world_model
        world = load_world_model(on_model_frames).eval()
        cfg = cfg or world.cfg   # the frames the model makes, at its size
    cfg = cfg or get_config("tiny")  # only its data layout: topics, rate, window (and the frames' size)
    size = frames_size(cfg, image_size, None if loaded is None else loaded.image_size, on_model_frames, load)
    if image_size is not None and not (frames if loaded is None else loaded.frames):
        raise EvaluationError(f"--image-size {image_size}: the size of the frames a baseline reads; this one reads "
                              f"none (give --frames F)")
    if load is None and train_dir is None:
        raise EvaluationError("give --data TRAIN_DIR to train the baseline, or --load FILE to score a saved one")
    held = PlayDataset.from_directory(eval_dir, cfg.data, size, cache_dir)
    names = held.val_names if episodes == "val" else held.names
    if not names:
        raise EvaluationError(f"{eval_dir}: no held-out episodes; use --episodes all")
    free = free_motion_replays(free_motion_dir, names, eval_dir, cfg, cache_dir)
    held_scene = None
    if loaded is not None:
        baseline = loaded
        if baseline.scene_steps:
            held_scene = state_matrix(read_states(eval_dir, held, baseline.scene_layout.parts), baseline.scene_layout)
        figures = score_baseline(baseline, held, names, free, cfg.window - 1, held_scene)
        if on_model_frames is not None:
            figures["on_model_frames"] = score_on_model_frames(baseline, world, on_model_frames, held, names, free,
                                                               segment, whole_episodes, show_progress)
        return {"baseline": _kind(baseline.frames, baseline.scene_steps), "frames": baseline.frames,
                "scene_state": baseline.scene_steps, "history": baseline.history,
                "scene_parts": list(baseline.scene_layout.parts) if baseline.scene_layout else None,
                "hidden": baseline.hidden,
                "parameters": baseline.parameter_count, "loaded": str(load), "data": str(eval_dir),
                "episodes": len(names), "episode_split": episodes, **figures}
    train = PlayDataset.from_directory(train_dir, cfg.data, size, cache_dir)
    held_out = held_out_names(train.names)
    if held_out:
        raise EvaluationError(f"--data {train_dir}: {len(held_out)} episode(s) of development or test seeds, e.g. "
                              f"{held_out[0]}: a control must not train on them either (seed roles: "
                              f"hw_core/model/seeds.py); train on a folder of training seeds only")
    scene = None
    if scene_state:
        train_states = read_states(train_dir, train, scene_parts)
        layout = layout_of(train_states, scene_parts)
        scene = (scene_state, layout, state_matrix(train_states, layout))
        held_scene = state_matrix(read_states(eval_dir, held, scene_parts), layout)
    baseline = fit_baseline(train, history=history, hidden=hidden, steps=steps, batch_size=batch_size, lr=lr,
                            final_lr_fraction=final_lr_fraction, seed=seed, frames=frames, scene=scene,
                            show_progress=show_progress)
    figures = score_baseline(baseline, held, names, free, cfg.window - 1, held_scene)
    if on_model_frames is not None:
        figures["on_model_frames"] = score_on_model_frames(baseline, world, on_model_frames, held, names, free,
                                                           segment, whole_episodes, show_progress)
    if save is not None:
        save_baseline(baseline, save)
    return {"baseline": _kind(frames, scene_state), "frames": frames, "scene_state": scene_state,
            "scene_parts": list(baseline.scene_layout.parts) if baseline.scene_layout else None,
            "history": history, "hidden": hidden,
            "parameters": baseline.parameter_count,
            "saved": None if save is None else str(save), "steps": steps, "train_data": str(train_dir),
            "train_episodes": len(train.train_names), "data": str(eval_dir), "episodes": len(names),
            "episode_split": episodes, **figures}


def frames_size(cfg: ModelConfig, asked: int | None, loaded: int | None, model: Path | str | None,
                load: Path | str | None) -> int:
    """The size the episodes' frames are read at: --image-size, else a loaded frames baseline's,
    else the model's (--on-model-frames) or the default layout's; a clash is an error naming both."""
    if asked is not None and asked < 8:
        raise EvaluationError(f"--image-size {asked}: frames of at least 8 px")
    wanted = [(asked, "--image-size"), (loaded or None, f"{load}'s frames"),
              (cfg.image_size if model is not None else None, f"{model}'s frames")]
    sizes = [(v, what) for v, what in wanted if v is not None]
    if len({v for v, _ in sizes}) > 1:
        raise EvaluationError("the frames' sizes disagree: " + ", ".join(f"{what} {v} px" for v, what in sizes))
    return sizes[0][0] if sizes else cfg.image_size


def fit_baseline(train: PlayDataset, *, history: int = 8, hidden: int = 256, steps: int = 6000,
                 batch_size: int = 256, lr: float = 1e-3, final_lr_fraction: float = 0.02, seed: int = 0,
                 frames: int = 0, scene: tuple[int, SceneLayout, np.ndarray] | None = None,
                 show_progress: bool = False) -> CommandBaseline:
    """The baseline fitted on the training split of a play set (its normalisation too). With
    `scene` = (steps, layout, the set's state matrix (N, layout.width)), it also reads the
    recorded scene states of the `steps` steps before each row."""
    norm = train.normalisation()
    rows = torch.from_numpy(train.rows("train"))
    x = command_features_of(train, norm, history)
    y = torch.from_numpy((train.torques - norm.tau_mean) / norm.tau_std).float()

    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    scene_steps, layout, states = scene if scene else (0, None, None)
    baseline = CommandBaseline(history, hidden, train.data_cfg.rate_hz, norm.as_dict(), frames=frames,
                               image_size=train.frames.shape[1], scene_steps=scene_steps, scene_layout=layout)
    pixels = torch.from_numpy(train.frames) if frames else None
    episode_starts = torch.from_numpy(np.repeat(train.starts, train.lengths))   # each row's episode's first row
    if scene_steps:
        states = torch.from_numpy(states)
        baseline.scene_mean.copy_(states[rows].mean(0))
        std = states[rows].std(0)
        # a column that never moves in training (a mark's orientation) is left unscaled, not blown up
        baseline.scene_std.copy_(torch.where(std > 1e-3, std, torch.ones_like(std)))
    optimizer = torch.optim.AdamW(baseline.parameters(), lr=lr, weight_decay=1e-4)
    # Annealed as the world model's final runs are, so that the control is as well trained.
    schedule = TrainConfig(lr=lr, warmup_steps=1, final_lr_fraction=final_lr_fraction)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, learning_rate_factor(schedule, 0, steps))
    progress = ProgressBar(steps) if show_progress else None
    running, count = 0.0, 0
    for step in range(1, steps + 1):
        batch = rows[torch.randint(0, len(rows), (batch_size,), generator=generator)]
        images = frame_stack(pixels, batch, episode_starts[batch], frames) if frames else None
        scene_in = baseline.scene_input(states, batch, episode_starts[batch]) if scene_steps else None
        loss = nn.functional.mse_loss(baseline(x[batch], images, scene_in), y[batch])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        running, count = running + float(loss.detach()), count + 1
        if progress and (step % 100 == 0 or step == steps):
            progress.update(step, {"tau": running / count}, force=step == steps)
            running, count = 0.0, 0
    if progress:
        progress.close()

    return baseline.eval()


def score_baseline(baseline: CommandBaseline, held: PlayDataset, names: list[str], free: PlayDataset | None,
                   context: int, scene: np.ndarray | None = None) -> dict:
    """`eval`'s torque figures (and contact figures, with free-motion replays) of the baseline
    on these episodes, over the steps `eval` predicts (all but each episode's first `context`).
    `scene`: the held set's scene states (N, D), for a baseline that reads them."""
    series, contact = [], []
    for name in names:
        k = held.episode_index(name)
        rows_k = slice(held.starts[k], held.starts[k] + held.lengths[k])
        tau_hat = baseline.predict(held.actions[rows_k], held.frames[rows_k] if baseline.frames else None,
                                   scene=None if scene is None else scene[rows_k])
        tau_hat[:context] = np.nan  # the steps `eval` does not predict either
        series.append((held.torques[rows_k], tau_hat))
        if free is not None:
            free_tau = free.episode(name)["torques"]
            contact.append((held.torques[rows_k] - free_tau, tau_hat - free_tau))
    figures = torque_figures(series)
    if not figures:
        raise EvaluationError(f"every held-out episode is shorter than {context + 1} steps")
    if contact:
        figures["contact"] = torque_figures(contact, CONTACT_MIN_PEAK_NM)
    return figures


def score_on_model_frames(baseline: CommandBaseline, model, model_path: Path | str, held: PlayDataset,
                          names: list[str], free: PlayDataset | None, segment: int, whole_episodes: bool = True,
                          show_progress: bool = False) -> dict:
    """The frames baseline reading a world model's own frames instead of the recorded ones: the
    model rolled out as `eval` rolls it (segments of `segment` steps from the W-1 recorded frames
    before each, and whole episodes from the first W-1), each step's torque read off the frames
    before it, recorded before the rollout's start and the model's own after. Against the same
    baseline on the recorded frames, how much of what the frames tell about the torque the
    model's frames keep. Figures as score_baseline's, for "segments" and "whole_episodes"."""
    from hw_core.model.evaluate import roll_out
    from hw_core.model.rollout import WorldModelRunner

    if not baseline.frames:
        raise EvaluationError("--on-model-frames scores a baseline that reads frames: train it with --frames F "
                              "(or --load one that was)")
    if model.cfg.image_size != baseline.image_size:
        raise EvaluationError(f"{model_path} makes {model.cfg.image_size}-px frames, the baseline reads "
                              f"{baseline.image_size}-px ones: train the baseline with --on-model-frames {model_path}")
    runner = WorldModelRunner(model)
    context = runner.context_frames
    kinds = {"segments": segment} | ({"whole_episodes": None} if whole_episodes else {})
    series = {kind: ([], []) for kind in kinds}
    progress = ProgressBar(len(names)) if show_progress else None
    with torch.inference_mode():
        for index, name in enumerate(names):
            ep = held.episode(name)
            frames, actions, n = ep["frames"], ep["actions"], len(ep["frames"])
            if n <= context:
                continue
            latents = runner.encode_frames(frames)
            for kind, length in kinds.items():
                length = length or n
                own = frames.copy()
                roll_out(runner, latents, frames, actions, length, frames_out=own)
                tau_hat = np.full((n, 8), np.nan)
                for start in range(context, n, length):
                    end = min(start + length, n)
                    seen = np.concatenate([frames[:start], own[start:end]])   # recorded before the rollout
                    tau_hat[start:end] = baseline.predict(actions[:end], seen, start=start)[start:end]
                series[kind][0].append((ep["torques"], tau_hat))
                if free is not None:
                    free_tau = free.episode(name)["torques"]
                    series[kind][1].append((ep["torques"] - free_tau, tau_hat - free_tau))
            if progress:
                progress.update(index + 1, {})
    if progress:
        progress.close()
    out = {"model": str(model_path), "segment": segment}
    for kind, (torque, contact) in series.items():
        out[kind] = torque_figures(torque)
        if contact:
            out[kind]["contact"] = torque_figures(contact, CONTACT_MIN_PEAK_NM)
    return out


def _kind(frames: int, scene_steps: int = 0) -> str:
    if scene_steps:
        return f"commands and {scene_steps} recorded scene states"
    return f"commands and {frames} recorded frames" if frames else "commands"


def format_baseline(result: dict) -> str:
    trained = (f"loaded from {result['loaded']}" if "loaded" in result else
               f"{result['steps']} steps, {result['train_episodes']} training episodes of {result['train_data']}")
    what = (f"commands + {result['frames']} recorded frames before each step (re-anchored every step: a reference, "
            f"not a world model)" if result.get("frames") else
            f"commands + the simulator's scene state ({' and '.join(result.get('scene_parts') or ['objects', 'arm'])}) "
            f"at the {result['scene_state']} steps before each step (exact every step: what exact knowledge of the "
            f"scene gives)" if result.get("scene_state") else "commands-only")
    lines = [f"{what} MLP (history {result['history']}, {trained})",
             f"  held-out episodes      {result['episodes']} ({result['episode_split']}) of {result['data']}",
             f"  torque RMSE            {result['torque_rmse_nm']:.3f} N·m",
             f"  normalised RMSE (mean) {result['torque_nrmse_mean_pct']:.2f} % over 8 joints, "
             f"{result['torque_nrmse_arm_mean_pct']:.2f} % over the 7 arm joints",
             "  RMSE/peak per joint [%] " + " ".join("n/a" if v is None else f"{v:.2f}"
                                                   for v in result["torque_nrmse_per_joint_pct"])]
    for kind, figures in (result.get("on_model_frames") or {}).items():
        if isinstance(figures, dict) and figures:
            lines.append(f"  on {result['on_model_frames']['model']}'s own frames, {kind.replace('_', ' ')}: "
                         f"{figures['torque_nrmse_arm_mean_pct']:.2f} % over the 7 arm joints, "
                         f"RMSE {figures['torque_rmse_nm']:.3f} N·m")
    if "contact" in result:
        c = result["contact"]
        arm = c["torque_nrmse_arm_mean_pct"]
        lines.append(f"  contact torque         RMSE {c['torque_rmse_nm']:.3f} N·m, RMSE/peak over the arm joints "
                     + ("n/a" if arm is None else f"{arm:.2f} %"))
    return "\n".join(lines)


__all__ = ["CommandBaseline", "command_baseline", "fit_baseline", "frame_stack", "score_baseline", "command_features_of",
           "format_baseline", "load_baseline",
           "save_baseline"]
