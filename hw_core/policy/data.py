"""A policy's training set: episodes → (frame, q, τ) observations and the next k commands.

What a folder (`--data DIR`) may hold, told apart by its files:
- an exported demonstration set (`hapticworld demos export`, npz or LeRobot v3.0: index.json
  or meta/info.json), read with hw_core.data.demos.read_export;
- MCAP episodes (recursively): a demonstration recorded inside a world (it has
  /world/prediction) is read with read_demonstration; a play episode (camera, /follower/cmd
  or /leader/state, /follower/state) is put on the 10 Hz grid by hw_core.model.dataset.load_episode.

Per episode, on its 10 Hz steps j:
| array  | play episode                                  | demonstration                                  |
|--------|-----------------------------------------------|------------------------------------------------|
| frame  | the head camera (BGR)                         | the predicted frame (stored RGB, turned BGR)   |
| q      | the commanded positions in force at step j    | Prediction.action: what step j was made for    |
| tau    | the measured follower torque                  | τ̂, the predicted torque                        |
| action | q (the command in force)                      | q (the command the world consumed at the step) |
The joint-position input is the commanded configuration in force (what the world stepped
toward): it exists in every world (inside the model there is no measured pose), and the
policy process and `eval policy` feed the same quantity.

Each episode's instruction (what its operator was told, Demonstration.instruction; the play
episode's logged one) becomes an input when the episodes were told more than one thing
(`instruction_vocabulary`: kettlebell's "push the red kettlebell"), as LeRobot conditions a
policy on its task string.

Training leaves out each episode's idle start (`trim_idle_start`, `TrainConfig.idle_start_rad`).
A sample is step j with its target chunk action[j+1 … j+k]; entries past the episode's end
(or NaN, where a recording lacks them) are padding, masked out of the loss. Steps whose q or
τ is not finite are not samples. Frames are stored at the policy's image size.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from hw_core.policy.config import N_JOINTS

LABEL_FILTERS = ("any", "success")


class PolicyDataError(RuntimeError):
    """No usable episodes, or one that cannot be read; says which and why."""


@dataclass
class PolicyEpisode:
    name: str
    kind: str                 # "play" or "demonstration"
    frames: np.ndarray        # (n, S, S, 3) uint8 BGR
    q: np.ndarray             # (n, 8) float32 rad
    tau: np.ndarray           # (n, 8) float32 N·m
    actions: np.ndarray       # (n, 8) float32 rad
    label: str = ""
    instruction: str = ""     # what its operator was told ("" if nothing was logged)


def _resize(frames: np.ndarray, size: int) -> np.ndarray:
    if frames.shape[1:3] == (size, size):
        return np.ascontiguousarray(frames)
    return np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])


def _from_demonstration(d, size: int, name: str) -> PolicyEpisode:
    bgr = np.ascontiguousarray(np.asarray(d.frame)[..., ::-1])        # RGB → BGR
    state = np.asarray(d.state, np.float32)
    return PolicyEpisode(name, "demonstration", _resize(bgr, size), state,
                         np.asarray(d.tau_hat, np.float32), state.copy(), d.label, d.instruction)


def load_episodes(data_dir: Path | str, image_size: int, label: str = "any", log=None) -> list[PolicyEpisode]:
    """Every usable episode of `data_dir` (see the module docstring). label "success" keeps only
    demonstrations marked success (play episodes have no label and are left out)."""
    from hw_core.data.demos import DemoError, read_demonstration, read_export
    from hw_core.data.episode_reader import EpisodeReadError, read_episode
    from hw_core.model.config import DataConfig
    from hw_core.model.dataset import DatasetError, load_episode
    from hw_core.model.seeds import episode_role

    if label not in LABEL_FILTERS:
        raise PolicyDataError(f"label must be one of {', '.join(LABEL_FILTERS)}, not {label!r}")
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise PolicyDataError(f"{data_dir} is not a directory")
    episodes: list[PolicyEpisode] = []
    if (data_dir / "index.json").exists() or (data_dir / "meta" / "info.json").exists():
        try:
            demos = read_export(data_dir)
        except DemoError as exc:
            raise PolicyDataError(str(exc)) from None
        episodes = [_from_demonstration(d, image_size, d.episode_id or f"demo_{i}") for i, d in enumerate(demos)]
    else:
        paths = sorted(p for p in data_dir.rglob("*.mcap") if not p.with_suffix(".recovered.mcap").exists())
        if not paths:
            raise PolicyDataError(f"no episodes (*.mcap) and no demonstration export in {data_dir}")
        held_out = [p.stem for p in paths if episode_role(p.stem) in ("dev", "test")]
        if held_out:
            raise PolicyDataError(f"{data_dir} holds development/test-seed episodes, which training must not see "
                                  f"(hw_core/model/seeds.py): {', '.join(held_out[:5])}"
                                  f"{' …' if len(held_out) > 5 else ''}")
        for i, path in enumerate(paths):
            if log:
                log(f"reading episode {i + 1}/{len(paths)}: {path.name}")
            name = path.relative_to(data_dir).as_posix()
            try:
                recording = read_episode(path)
                if "/world/prediction" in recording.topics():
                    episodes.append(_from_demonstration(read_demonstration(path), image_size, name))
                else:
                    ep = load_episode(path, DataConfig(), image_size)
                    a = ep["actions"].astype(np.float32)
                    episodes.append(PolicyEpisode(name, "play", ep["frames"], a, ep["torques"].astype(np.float32),
                                                  a.copy(), instruction=recording.metadata.get("instruction", "")))
            except (DemoError, DatasetError, EpisodeReadError) as exc:
                raise PolicyDataError(f"{path}: {exc}") from None
    if label == "success":
        episodes = [e for e in episodes if e.kind == "demonstration" and e.label == "success"]
    episodes = [e for e in episodes if len(e.frames) >= 2]
    if not episodes:
        raise PolicyDataError(f"{data_dir}: no episode with at least 2 steps"
                              + (" among demonstrations marked success" if label == "success" else ""))
    return episodes


IDLE_KEPT = 3   # steps of an idle start kept before the move: "from rest, start moving"


def trim_idle_start(ep: PolicyEpisode, leave_rad: float) -> PolicyEpisode:
    """`ep` without its idle start: the steps before its commands first move `leave_rad` from
    the first one (any joint), less the last IDLE_KEPT of them. An episode that never moves so
    far is kept whole; leave_rad 0 keeps every episode whole."""
    if leave_rad <= 0 or len(ep.actions) < 2:
        return ep
    away = np.abs(ep.actions - ep.actions[0]).max(axis=1) >= leave_rad
    if not away.any():
        return ep
    start = max(0, int(np.argmax(away)) - IDLE_KEPT)
    if start == 0:
        return ep
    return replace(ep, frames=ep.frames[start:], q=ep.q[start:], tau=ep.tau[start:], actions=ep.actions[start:])


def instruction_vocabulary(episodes: list[PolicyEpisode]) -> list[str]:
    """The instructions a policy trained on these episodes is told (PolicyConfig.instructions):
    their different ones, sorted, when there are two or more; else none (one instruction for
    every episode tells the policy nothing). PolicyDataError naming an episode that logged none
    when others did."""
    told = sorted({e.instruction for e in episodes if e.instruction})
    if len(told) < 2:
        return []
    untold = [e.name for e in episodes if not e.instruction]
    if untold:
        raise PolicyDataError(f"{len(untold)} episodes logged no instruction while the others were told "
                              f"{', '.join(map(repr, told))} (e.g. {untold[0]}): a policy of these must be told "
                              f"which; record them with `hapticworld demos collect`, which logs it")
    return told


class ChunkSamples:
    """All samples of a list of episodes, as arrays: sample i is row obs[i] with its chunk.

    frames (N, S, S, 3) uint8; q, tau (N, 8); chunks (N, k, 8) rad; pad (N, k) bool;
    instruction (N,) int64, the episode's index in `instructions` (0 when there are none).
    """

    def __init__(self, episodes: list[PolicyEpisode], chunk: int, instructions: list[str] = (),
                 reads_torque: bool = True):
        """`reads_torque=False` (an image-only policy): τ is not read, so it is kept as zeros and
        an episode without torques (recorded inside a vision-only model) is as good as any."""
        frames, q, tau, chunks, pad, told = [], [], [], [], [], []
        for ep in episodes:
            if instructions and ep.instruction not in instructions:
                raise PolicyDataError(f"{ep.name}: instruction {ep.instruction!r} is not one of the policy's "
                                      f"({', '.join(map(repr, instructions))})")
            if not reads_torque:
                ep = replace(ep, tau=np.zeros_like(ep.tau))
            elif len(ep.tau) and not np.isfinite(ep.tau).any():
                raise PolicyDataError(f"{ep.name}: no torque at any step (recorded inside a vision-only world "
                                      f"model?): a torque-conditioned policy cannot learn from it; train an "
                                      f"image-only policy (--image-only)")
            index = list(instructions).index(ep.instruction) if instructions else 0
            n = len(ep.frames)
            for j in range(n - 1):
                if not (np.all(np.isfinite(ep.q[j])) and np.all(np.isfinite(ep.tau[j]))):
                    continue
                target = np.repeat(ep.actions[-1:], chunk, axis=0).copy()
                take = ep.actions[j + 1: j + 1 + chunk]
                target[: len(take)] = take
                is_pad = np.arange(chunk) >= len(take)
                bad = ~np.all(np.isfinite(target), axis=1)
                is_pad |= bad
                target[bad] = 0.0
                if is_pad.all():
                    continue
                frames.append(ep.frames[j]); q.append(ep.q[j]); tau.append(ep.tau[j])
                chunks.append(target); pad.append(is_pad); told.append(index)
        self.chunk = chunk
        s = episodes[0].frames.shape[1] if episodes else 0
        self.frames = np.stack(frames) if frames else np.zeros((0, s, s, 3), np.uint8)
        self.q = np.asarray(q, np.float32).reshape(-1, N_JOINTS)
        self.tau = np.asarray(tau, np.float32).reshape(-1, N_JOINTS)
        self.chunks = np.asarray(chunks, np.float32).reshape(-1, chunk, N_JOINTS)
        self.pad = np.asarray(pad, bool).reshape(-1, chunk)
        self.instruction = np.asarray(told, np.int64)

    def __len__(self) -> int:
        return len(self.q)

    def normalisation(self) -> dict[str, np.ndarray]:
        """Per-joint mean / std of q and of τ (8,); of the chunk's offsets from q, per chunk step
        and joint (k, 8), over the real (not padded) entries."""
        delta = np.where(self.pad[..., None], np.nan, self.chunks - self.q[:, None])
        with warnings.catch_warnings():           # a chunk step padded in every sample: nan, then 0 / 1
            warnings.simplefilter("ignore", RuntimeWarning)
            delta_mean, delta_std = np.nanmean(delta, 0), np.nanstd(delta, 0)
        return {"q_mean": self.q.mean(0), "q_std": self.q.std(0),
                "tau_mean": self.tau.mean(0), "tau_std": self.tau.std(0),
                "delta_mean": np.nan_to_num(delta_mean), "delta_std": np.nan_to_num(delta_std, nan=1.0)}
