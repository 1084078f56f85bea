"""Play episodes (a directory of MCAP files) → the world model's training set, cached.

Per episode, on a 10 Hz grid from the latest first message to the earliest last message of
the three streams, each stream's newest message at or before the grid time (zero-order hold,
as the replay predictor does):
- frames: the image topic, decoded, resized to the config's resolution if needed (BGR uint8);
- actions: the commanded joint positions `q` of `/follower/cmd` (fallback `/leader/state`);
  the action of frame j is the command in force at frame j's time;
- torques: the measured follower torques `tau` of `/follower/state`.

Windows are `window` consecutive grid steps of one episode. The split into training and
validation episodes is fixed by the episodes' file names (a hash of the name without its
folder), so it never changes when episodes are added or the directory is copied, and a play
episode and its replays (which keep its file name) fall on the same side. The per-joint mean/std of actions and torques come from
the training episodes and are stored with the model.

The cache is one .npz per data fingerprint (the episodes' names and contents, the topics, the
grid and the resolution): any change to the data makes a new cache, never a stale one.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from hw_core.data.episode_reader import EpisodeReadError, read_episode
from hw_core.model.config import N_JOINTS, DataConfig

CACHE_VERSION = 1


class DatasetError(RuntimeError):
    """No usable episodes, or an episode lacking a topic the dataset needs."""


def default_cache_dir() -> Path:
    return Path(os.environ.get("HAPTICWORLD_CACHE", Path.home() / ".cache" / "hapticworld")) / "datasets"


# ----------------------------------------------------------------------------- episodes
def list_episodes(data_dir: Path | str) -> list[Path]:
    """Every *.mcap under `data_dir` (recursively: the logger writes <task>_<time>/ folders)."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise DatasetError(f"data directory {data_dir} does not exist")
    paths = sorted(p for p in data_dir.rglob("*.mcap") if p.is_file())
    if not paths:
        raise DatasetError(f"no episodes (*.mcap) in {data_dir}: record play data first "
                           f"(or point --data at the folder that holds them)")
    return paths


def episode_name(path: Path, data_dir: Path) -> str:
    return path.relative_to(data_dir).as_posix()


def data_fingerprint(paths: list[Path], data_dir: Path, data_cfg: DataConfig, image_size: int) -> str:
    """A hash of what the training set is made of: names and bytes of the episodes, and the
    settings that turn them into arrays."""
    digest = hashlib.sha256()
    # Only what changes the arrays (the split, window and normalisation floors do not).
    settings = {k: v for k, v in asdict(data_cfg).items()
                if k in ("image_topic", "action_topic", "action_fallback_topic", "torque_topic", "rate_hz")}
    digest.update(json.dumps({"version": CACHE_VERSION, "image_size": image_size, **settings},
                             sort_keys=True).encode())
    for path in paths:
        digest.update(episode_name(path, data_dir).encode() + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()[:32]


def file_digest(path: Path) -> str:
    """A file's identity whatever its folder or name: a hash of its bytes (16 hex digits)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def episode_digest(path: Path) -> str:
    """An episode file's identity (file_digest). A model records those of its training
    episodes, so that `eval` never scores one of them."""
    return file_digest(path)


def episode_digests(data_dir: Path | str, names: list[str] | None = None) -> dict[str, str]:
    """{episode name: episode_digest} of the episodes of `data_dir` (only `names` if given)."""
    data_dir = Path(data_dir)
    paths = {episode_name(path, data_dir): path for path in list_episodes(data_dir)}
    return {name: episode_digest(paths[name]) for name in (names if names is not None else paths)}


VALIDATION_SPLIT = "by file name"   # what training checkpoints record (the rule before 2026-12-24: by path)


def _split_hash(name: str) -> str:
    """What decides an episode's side: its file name without the folder, so the copies of one
    episode (a play episode and its replays, `sim replay` keeps the file name) fall together."""
    return hashlib.sha1(Path(name).name.encode()).hexdigest()


def is_validation(name: str, val_fraction: float) -> bool:
    """Fixed by the file name: the first 8 hex digits of its SHA-1 as a number in [0, 1)."""
    return int(_split_hash(name)[:8], 16) / 16**8 < val_fraction


def split_names(names: list[str], val_fraction: float) -> tuple[list[str], list[str]]:
    """(train, validation) episode names. With two or more file names both sides get at least
    one (the lowest-hash file name is moved to validation, or the highest back to training,
    each with every copy of it)."""
    val = [n for n in names if is_validation(n, val_fraction)]
    hashes = sorted({_split_hash(n) for n in names})
    if len(hashes) >= 2 and val_fraction > 0:
        if not val:
            val = [n for n in names if _split_hash(n) == hashes[0]]
        if len(val) == len(names):
            val = [n for n in val if _split_hash(n) != hashes[-1]]
    train = [n for n in names if n not in val]
    return train, val


def grid_indices(times: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the newest message at or before each grid time."""
    return np.searchsorted(times, grid, side="right") - 1


def resize_frame(frame: np.ndarray, size: int) -> np.ndarray:
    """BGR uint8 (H, W, 3) → (size, size, 3)."""
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.shape[0] != size or frame.shape[1] != size:
        frame = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
    return frame


def decode_frame(data: bytes, size: int) -> np.ndarray:
    frame = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if frame is None:
        raise DatasetError("an image does not decode")
    return resize_frame(frame, size)


def _vectors(messages, field: str, path: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    times, rows = [], []
    for log_time, body in messages:
        value = body.get(field)
        if not isinstance(value, list) or len(value) != N_JOINTS:
            raise DatasetError(f"{path}: {topic}: field {field!r} is not a list of {N_JOINTS} numbers")
        times.append(log_time)
        rows.append(value)
    return np.asarray(times, np.int64), np.asarray(rows, np.float32).reshape(-1, N_JOINTS)


def load_episode(path: Path, data_cfg: DataConfig, image_size: int) -> dict[str, np.ndarray]:
    """One episode on the grid: frames (N, S, S, 3) uint8, actions (N, 8), torques (N, 8),
    times_ns (N,). N may be 0 (streams that never overlap)."""
    try:
        episode = read_episode(path)
        topics = episode.topics()
        for needed in (data_cfg.image_topic, data_cfg.torque_topic):
            if needed not in topics:
                raise DatasetError(f"{path}: no topic {needed} (topics: {', '.join(sorted(topics))})")
        action_topic = data_cfg.action_topic
        if action_topic not in topics:
            action_topic = data_cfg.action_fallback_topic
        if action_topic not in topics:
            raise DatasetError(f"{path}: neither {data_cfg.action_topic} nor {data_cfg.action_fallback_topic} "
                               f"(the commanded joint positions) is recorded")
        images = list(episode.images(data_cfg.image_topic))
        action_times, actions = _vectors(episode.messages(action_topic), "q", path, action_topic)
        torque_times, torques = _vectors(episode.messages(data_cfg.torque_topic), "tau", path, data_cfg.torque_topic)
    except EpisodeReadError as exc:
        raise DatasetError(str(exc)) from None
    empty = {"frames": np.zeros((0, image_size, image_size, 3), np.uint8),
             "actions": np.zeros((0, N_JOINTS), np.float32), "torques": np.zeros((0, N_JOINTS), np.float32),
             "times_ns": np.zeros(0, np.int64)}
    if not images or not len(action_times) or not len(torque_times):
        return empty
    image_times = np.asarray([t for t, _, _ in images], np.int64)
    start = max(image_times[0], action_times[0], torque_times[0])
    end = min(image_times[-1], action_times[-1], torque_times[-1])
    if end < start:
        return empty
    period_ns = int(round(1e9 / data_cfg.rate_hz))
    grid = np.arange(start, end + 1, period_ns, dtype=np.int64)
    image_index = grid_indices(image_times, grid)
    try:
        frames = np.stack([decode_frame(images[i][2], image_size) for i in image_index])
    except DatasetError as exc:
        raise DatasetError(f"{path}: {exc}") from None
    return {"frames": frames,
            "actions": actions[grid_indices(action_times, grid)],
            "torques": torques[grid_indices(torque_times, grid)],
            "times_ns": grid}


# ----------------------------------------------------------------------------- dataset
@dataclass
class Normalisation:
    action_mean: np.ndarray
    action_std: np.ndarray
    tau_mean: np.ndarray
    tau_std: np.ndarray

    def as_dict(self) -> dict[str, np.ndarray]:
        return asdict(self)


class PlayDataset:
    """All episodes of a directory on the grid, concatenated; windows never cross episodes.

    frames (N, S, S, 3) uint8 BGR; actions, torques (N, 8) float32 (rad, N·m);
    episode k occupies rows starts[k] : starts[k] + lengths[k].
    """

    def __init__(self, names, frames, actions, torques, lengths, fingerprint: str, data_cfg: DataConfig):
        self.names = list(names)
        self.frames = frames
        self.actions = actions
        self.torques = torques
        self.lengths = np.asarray(lengths, np.int64)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        self.fingerprint = fingerprint
        self.data_cfg = data_cfg
        self.train_names, self.val_names = split_names(self.names, data_cfg.val_fraction)
        self.from_cache = False

    def __repr__(self) -> str:
        return (f"PlayDataset({len(self.names)} episodes, {len(self.frames)} steps, "
                f"train {len(self.train_names)} / val {len(self.val_names)}, fingerprint {self.fingerprint[:12]})")

    # ------------------------------------------------------------------ building
    @classmethod
    def from_directory(cls, data_dir: Path | str, data_cfg: DataConfig, image_size: int,
                       cache_dir: Path | str | None = None, log=None) -> PlayDataset:
        data_dir = Path(data_dir)
        paths = list_episodes(data_dir)
        fingerprint = data_fingerprint(paths, data_dir, data_cfg, image_size)
        cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        cache_path = cache_dir / f"play-{fingerprint}.npz"
        if cache_path.exists():
            try:
                dataset = cls.load_cache(cache_path, data_cfg)
                if dataset.fingerprint == fingerprint:
                    dataset.from_cache = True
                    return dataset
            except (OSError, ValueError, KeyError):
                pass  # a damaged cache is rebuilt below
        names, parts = [], []
        for i, path in enumerate(paths):
            if log:
                log(f"reading episode {i + 1}/{len(paths)}: {path.name}")
            parts.append(load_episode(path, data_cfg, image_size))
            names.append(episode_name(path, data_dir))
        dataset = cls(names,
                      np.concatenate([p["frames"] for p in parts]),
                      np.concatenate([p["actions"] for p in parts]),
                      np.concatenate([p["torques"] for p in parts]),
                      [len(p["frames"]) for p in parts], fingerprint, data_cfg)
        if not len(dataset.frames):
            raise DatasetError(f"{data_dir}: no episode has images, commands and torques that overlap in time")
        try:
            dataset.save_cache(cache_path)
        except OSError as exc:  # a read-only cache folder costs time, not correctness
            print(f"warning: cannot write the dataset cache {cache_path}: {exc}", file=sys.stderr)
        return dataset

    def save_cache(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        # A name of this process's own: two trainings started side by side on the same data build
        # the same cache at once, and writing one temporary file would interleave them.
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        try:
            np.savez(tmp, frames=self.frames, actions=self.actions, torques=self.torques,
                     lengths=self.lengths, names=np.asarray(self.names, dtype=str),
                     fingerprint=np.asarray(self.fingerprint))
            tmp.replace(path)
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def load_cache(cls, path: Path, data_cfg: DataConfig) -> PlayDataset:
        with np.load(path, allow_pickle=False) as z:
            return cls([str(n) for n in z["names"]], z["frames"], z["actions"], z["torques"],
                       z["lengths"], str(z["fingerprint"]), data_cfg)

    # ------------------------------------------------------------------ access
    def episode_index(self, name: str) -> int:
        return self.names.index(name)

    def episode(self, name: str) -> dict[str, np.ndarray]:
        k = self.episode_index(name)
        rows = slice(self.starts[k], self.starts[k] + self.lengths[k])
        return {"frames": self.frames[rows], "actions": self.actions[rows], "torques": self.torques[rows]}

    def rows(self, split: str) -> np.ndarray:
        """Row indices of every step of the split's episodes ("train", "val" or "all")."""
        names = self._split(split)
        return np.concatenate([np.arange(self.starts[k], self.starts[k] + self.lengths[k])
                               for k in (self.episode_index(n) for n in names)] or [np.zeros(0, np.int64)])

    def window_starts(self, split: str, window: int) -> np.ndarray:
        """First rows of every window of `window` steps inside one episode of the split."""
        starts = []
        for name in self._split(split):
            k = self.episode_index(name)
            count = self.lengths[k] - window + 1
            if count > 0:
                starts.append(self.starts[k] + np.arange(count))
        return np.concatenate(starts) if starts else np.zeros(0, np.int64)

    def _split(self, split: str) -> list[str]:
        if split == "train":
            return self.train_names
        if split == "val":
            return self.val_names
        if split == "all":
            return self.names
        raise ValueError(f"unknown split {split!r} (train, val, all)")

    def normalisation(self) -> Normalisation:
        """Per-joint mean/std of actions and torques over the training episodes (all
        episodes when there is no training split), stds floored (DataConfig.min_*_std)."""
        rows = self.rows("train")
        if not len(rows):
            rows = np.arange(len(self.frames))
        cfg = self.data_cfg
        a, tau = self.actions[rows].astype(np.float64), self.torques[rows].astype(np.float64)
        return Normalisation(a.mean(0).astype(np.float32),
                             np.maximum(a.std(0), cfg.min_action_std).astype(np.float32),
                             tau.mean(0).astype(np.float32),
                             np.maximum(tau.std(0), cfg.min_torque_std).astype(np.float32))


def frames_to_tensor_layout(frames: np.ndarray) -> np.ndarray:
    """uint8 (..., H, W, 3) → float32 (..., 3, H, W) in [-1, 1]."""
    x = np.moveaxis(frames, -1, -3).astype(np.float32)
    return x / 127.5 - 1.0


def tensor_layout_to_frames(images: np.ndarray) -> np.ndarray:
    """float (..., 3, H, W) in [-1, 1] → uint8 (..., H, W, 3)."""
    x = np.clip((np.asarray(images) + 1.0) * 127.5 + 0.5, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.moveaxis(x, -3, -1))
