"""Demonstrations: episodes recorded inside the model → a training set for policies.

A demonstration is one MCAP episode (the logger writes one file between EpisodeEvent start
and stop). It becomes one row per 10 Hz world step k, i.e. per `/world/prediction`:

| field            | shape, type     | from                                                        |
|------------------|-----------------|-------------------------------------------------------------|
| step             | (n,) int64      | Prediction.step (the rig's world step k)                    |
| t_s              | (n,) float64    | its log time, s after the first step's                      |
| frame            | (n,H,W,3) uint8 | the predicted frame, RGB (`/world/prediction/frame`)        |
| command          | (n,8) float32   | commanded joint positions: the newest `/leader/state` q     |
|                  |                 | logged at or before the prediction (`/follower/cmd` if no   |
|                  |                 | leader, e.g. a policy drove)                                |
| state            | (n,8) float32   | Prediction.action: the configuration the step was made for  |
| tau_hat          | (n,8) float32   | Prediction.tau_hat, the predicted torque                    |
| tau_render       | (n,8) float32   | the last `/leader/torque_cmd` rendering step k (its `step`) |
| feedback_on      | (n,) bool       | that TorqueCommand's feedback_on (felt by the operator)     |
| feedback_enabled | (n,) bool       | `/supervisor/status` feedback switch as of the step         |
| mode             | (n,) str        | `/supervisor/status` mode as of the step                    |

and, per episode, the success label (the last EpisodeEvent success / fail; "" if none) and
every episode event with its time. NaN marks a value the recording lacks (no leader state
yet, no TorqueCommand for that step).

Formats (docs/demos.md): `npz` (one compressed .npz per episode and an index.json) and
`lerobot` (LeRobot v2-style: meta/info.json, meta/episodes.jsonl, meta/tasks.jsonl,
meta/stats.json, data/chunk-000/episode_000000.parquet with the JPEG frames embedded).
`read_export` reads either back into the same `Demonstration`s.
"""

from __future__ import annotations

import base64
import bisect
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hw_core.camera import CameraError, decode_image
from hw_core.data.episode_reader import Episode, EpisodeReadError, read_episode
from schemas import JOINT_NAMES, N_JOINTS

PREDICTION_TOPIC = "/world/prediction"
FRAME_TOPIC = "/world/prediction/frame"
COMMAND_TOPICS = ("/leader/state", "/follower/cmd")
TORQUE_TOPIC = "/leader/torque_cmd"
STATUS_TOPIC = "/supervisor/status"
EVENT_TOPIC = "/episode/event"
LABELS = ("success", "fail")
FORMATS = ("npz", "lerobot")
NPZ_FORMAT = "hapticworld-demos-npz"
LEROBOT_CHUNK_SIZE = 1000
IMAGE_KEY = "observation.images.prediction"
# Demonstration field → LeRobot column (LeRobot's own names where the meaning matches).
LEROBOT_COLUMNS = {
    "command": "action",
    "state": "observation.state",
    "tau_hat": "observation.effort",
    "tau_render": "observation.torque_rendered",
    "feedback_on": "observation.feedback_on",
    "feedback_enabled": "observation.feedback_enabled",
    "mode": "observation.mode",
    "step": "world_step",
    "t_s": "log_time_s",
}
JOINT_FIELDS = ("command", "state", "tau_hat", "tau_render")


class DemoError(Exception):
    """A demonstration or an export that cannot be read or written; says which and why."""


@dataclass
class Demonstration:
    episode_id: str
    task: str
    source: str                       # the MCAP file it came from
    label: str                        # "success", "fail" or "" (unlabelled)
    events: list[dict]                # {"t_s", "kind", "note", "source"} in log order
    step: np.ndarray
    t_s: np.ndarray
    frame: np.ndarray
    command: np.ndarray
    state: np.ndarray
    tau_hat: np.ndarray
    tau_render: np.ndarray
    feedback_on: np.ndarray
    feedback_enabled: np.ndarray
    mode: np.ndarray

    @property
    def steps(self) -> int:
        return len(self.step)

    @property
    def feedback_on_fraction(self) -> float:
        return float(np.mean(self.feedback_on)) if self.steps else 0.0


ARRAY_FIELDS = ("step", "t_s", "frame", "command", "state", "tau_hat", "tau_render",
                "feedback_on", "feedback_enabled", "mode")


@dataclass
class DemoSummary:
    """What `demos list` shows of one episode (read without decoding frames)."""

    path: str
    episode_id: str
    task: str
    duration_s: float
    steps: int
    label: str
    feedback_on_fraction: float
    complete: bool
    events: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- finding episodes
def find_episodes(directory: Path) -> list[Path]:
    """Every .mcap under `directory`; a damaged file whose `.recovered.mcap` lies beside it
    is left out (the recovered copy stands for it)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DemoError(f"{directory} is not a directory")
    paths = sorted(directory.rglob("*.mcap"))
    present = set(paths)
    return [p for p in paths if p.with_suffix(".recovered.mcap") not in present]


def is_demonstration(ep: Episode) -> bool:
    return PREDICTION_TOPIC in ep.topics()


# ----------------------------------------------------------------------------- reading MCAP
def _episode_id(ep: Episode) -> str:
    return ep.metadata.get("episode") or ep.path.name.removesuffix(".mcap")


def _messages(ep: Episode, topic: str) -> list[tuple[int, dict]]:
    return list(ep.messages(topic)) if topic in ep.topics() else []


def _as_of(times: list[int], t: int) -> int:
    """Index of the newest time at or before t, or -1."""
    return bisect.bisect_right(times, t) - 1


def _events(ep: Episode, t0_ns: int) -> tuple[str, list[dict]]:
    label, events = "", []
    for t, body in _messages(ep, EVENT_TOPIC):
        events.append({"t_s": (t - t0_ns) / 1e9, "kind": body["kind"], "note": body["note"],
                       "source": body["header"]["source"]})
        if body["kind"] in LABELS:
            label = body["kind"]  # the last mark wins: an operator may correct a mistake
    return label, events


def _rendered_by_step(ep: Episode) -> dict[int, dict]:
    last: dict[int, dict] = {}
    for _, body in _messages(ep, TORQUE_TOPIC):
        last[body["step"]] = body  # log order: the last TorqueCommand of each step stays
    return last


def _frames_by_stamp(ep: Episode) -> dict[int, str]:
    """Prediction stamp → its frame (base64), paired by the stamp both records carry."""
    return {body["timestamp"]["sec"] * 10**9 + body["timestamp"]["nsec"]: body["data"]
            for _, body in _messages(ep, FRAME_TOPIC)}


def _predictions(ep: Episode, frames: dict[int, str]) -> list[tuple[int, dict]]:
    # A prediction whose frame record is missing (the tail of a crashed file) is left out.
    return [(t, p) for t, p in _messages(ep, PREDICTION_TOPIC) if p["header"]["stamp_ns"] in frames]


def _decode_rgb(data: bytes, where: str) -> np.ndarray:
    try:
        return np.ascontiguousarray(decode_image(data)[:, :, ::-1])  # OpenCV decodes to BGR
    except CameraError as exc:
        raise DemoError(f"{where}: a predicted frame does not decode ({exc})") from None


def read_demonstration(path: Path | str) -> Demonstration:
    """One recorded episode → its Demonstration (per world step, see the module docstring)."""
    path = Path(path)
    try:
        ep = read_episode(path)
        if not is_demonstration(ep):
            raise DemoError(f"{path}: not a demonstration (no {PREDICTION_TOPIC}: nothing was predicted)")
        return _demonstration(ep)
    except (EpisodeReadError, KeyError) as exc:
        raise DemoError(f"{path}: {exc}") from None


def _demonstration(ep: Episode) -> Demonstration:
    frames = _frames_by_stamp(ep)
    predictions = _predictions(ep, frames)
    if not predictions:
        raise DemoError(f"{ep.path}: no prediction with its frame")
    t0 = predictions[0][0]
    label, events = _events(ep, t0)
    commands = next((m for m in (_messages(ep, topic) for topic in COMMAND_TOPICS) if m), [])
    command_times = [t for t, _ in commands]
    statuses = _messages(ep, STATUS_TOPIC)
    status_times = [t for t, _ in statuses]
    rendered = _rendered_by_step(ep)
    nan = [float("nan")] * N_JOINTS

    rows = {name: [] for name in ARRAY_FIELDS}
    shape = None
    for t, p in predictions:
        image = _decode_rgb(base64.b64decode(frames[p["header"]["stamp_ns"]]), f"{ep.path} step {p['step']}")
        if shape is None:
            shape = image.shape
        elif image.shape != shape:
            raise DemoError(f"{ep.path}: frame size changes from {shape} to {image.shape} "
                            f"at step {p['step']}; one demonstration has one frame size")
        i = _as_of(command_times, t)
        s = _as_of(status_times, t)
        render = rendered.get(p["step"])
        rows["step"].append(p["step"])
        rows["t_s"].append((t - t0) / 1e9)
        rows["frame"].append(image)
        rows["command"].append(commands[i][1]["q"] if i >= 0 else nan)
        rows["state"].append(p["action"])
        rows["tau_hat"].append(p["tau_hat"])
        rows["tau_render"].append(render["tau"] if render else nan)
        rows["feedback_on"].append(bool(render and render["feedback_on"]))
        rows["feedback_enabled"].append(bool(s >= 0 and statuses[s][1]["feedback_enabled"]))
        rows["mode"].append(statuses[s][1]["mode"] if s >= 0 else "")
    return Demonstration(
        episode_id=_episode_id(ep), task=ep.metadata.get("task", ""), source=str(ep.path),
        label=label, events=events, **_typed_arrays(rows))


def _typed_arrays(rows: dict[str, list]) -> dict[str, np.ndarray]:
    """The one place the field types are fixed, so every format reads back identical arrays."""
    return {
        "step": np.asarray(rows["step"], dtype=np.int64),
        "t_s": np.asarray(rows["t_s"], dtype=np.float64),
        "frame": np.asarray(rows["frame"], dtype=np.uint8),
        **{name: np.asarray(rows[name], dtype=np.float32).reshape(-1, N_JOINTS) for name in JOINT_FIELDS},
        "feedback_on": np.asarray(rows["feedback_on"], dtype=bool),
        "feedback_enabled": np.asarray(rows["feedback_enabled"], dtype=bool),
        "mode": np.asarray(rows["mode"], dtype=str),
    }


def summarize(path: Path | str) -> DemoSummary:
    """`demos list`'s row of one episode: no frame is decoded."""
    path = Path(path)
    try:
        ep = read_episode(path)
        if not is_demonstration(ep):
            raise DemoError(f"{path}: not a demonstration (no {PREDICTION_TOPIC})")
        predictions = _predictions(ep, _frames_by_stamp(ep))
        rendered = _rendered_by_step(ep)
        label, events = _events(ep, predictions[0][0] if predictions else 0)
    except (EpisodeReadError, KeyError) as exc:
        raise DemoError(f"{path}: {exc}") from None
    felt = [bool(rendered.get(p["step"], {}).get("feedback_on", False)) for _, p in predictions]
    return DemoSummary(
        path=str(path), episode_id=_episode_id(ep), task=ep.metadata.get("task", ""),
        duration_s=ep.duration_s, steps=len(predictions), label=label,
        feedback_on_fraction=float(np.mean(felt)) if felt else 0.0, complete=ep.complete,
        events=[e["kind"] for e in events])


# ----------------------------------------------------------------------------- export
def export(demos: list[Demonstration], out: Path, fmt: str, fps: float = 10.0) -> Path:
    """Write `demos` to `out` in `fmt` ("npz" or "lerobot"); returns `out`."""
    if fmt not in FORMATS:
        raise DemoError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    if not demos:
        raise DemoError("no demonstrations to export")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if fmt == "npz":
            _export_npz(demos, out)
        else:
            _export_lerobot(demos, out, fps)
    except OSError as exc:
        raise DemoError(f"cannot write the export to {out}: {exc.strerror or exc}") from None
    return out


def read_export(out: Path) -> list[Demonstration]:
    """An export directory (either format, told apart by its files) → its Demonstrations."""
    out = Path(out)
    try:
        if (out / "index.json").exists():
            return _read_npz(out)
        if (out / "meta" / "info.json").exists():
            return _read_lerobot(out)
    except (OSError, KeyError, ValueError) as exc:
        raise DemoError(f"{out}: cannot read the export ({type(exc).__name__}: {exc})") from None
    raise DemoError(f"{out}: neither an npz export (index.json) nor a LeRobot dataset (meta/info.json)")


def _episode_meta(d: Demonstration) -> dict:
    return {"episode_id": d.episode_id, "task": d.task, "source": d.source, "label": d.label,
            "events": d.events, "steps": d.steps}


# ---- npz: one compressed file per episode, self-describing, and an index
def _export_npz(demos: list[Demonstration], out: Path) -> None:
    index = {"format": NPZ_FORMAT, "version": 1, "joints": list(JOINT_NAMES),
             "fields": list(ARRAY_FIELDS), "episodes": []}
    for i, d in enumerate(demos):
        name = f"episode_{i:06d}.npz"
        meta = _episode_meta(d)
        np.savez_compressed(out / name, meta=np.array(json.dumps(meta)),
                            **{f: getattr(d, f) for f in ARRAY_FIELDS})
        index["episodes"].append({"file": name, **meta})
    (out / "index.json").write_text(json.dumps(index, indent=2))


def _read_npz(out: Path) -> list[Demonstration]:
    index = json.loads((out / "index.json").read_text())
    if index.get("format") != NPZ_FORMAT:
        raise ValueError(f"index.json is not a {NPZ_FORMAT} index")
    demos = []
    for entry in index["episodes"]:
        with np.load(out / entry["file"], allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {f: z[f] for f in ARRAY_FIELDS}
        demos.append(Demonstration(
            episode_id=meta["episode_id"], task=meta["task"], source=meta["source"],
            label=meta["label"], events=meta["events"], **arrays))
    return demos


# ---- LeRobot v2-style dataset
def _lerobot_features(height: int, width: int) -> dict:
    joints = {"dtype": "float32", "shape": [N_JOINTS], "names": list(JOINT_NAMES)}
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}  # noqa: E731
    return {
        IMAGE_KEY: {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channel"]},
        "action": joints,
        "observation.state": joints,
        "observation.effort": joints,
        "observation.torque_rendered": joints,
        "observation.feedback_on": scalar("bool"),
        "observation.feedback_enabled": scalar("bool"),
        "observation.mode": scalar("string"),
        "episode_label": scalar("int8"),
        "world_step": scalar("int64"),
        "log_time_s": scalar("float64"),
        "timestamp": scalar("float32"),
        "frame_index": scalar("int64"),
        "episode_index": scalar("int64"),
        "index": scalar("int64"),
        "task_index": scalar("int64"),
        "next.done": scalar("bool"),
    }


def _hf_features(features: dict) -> dict:
    """The Hugging Face `datasets` feature description LeRobot's loader reads from a
    parquet file's metadata (so that the image column decodes as an image)."""
    hf = {}
    for name, f in features.items():
        if f["dtype"] == "image":
            hf[name] = {"_type": "Image"}
        elif f["shape"] == [1]:
            hf[name] = {"_type": "Value", "dtype": f["dtype"]}
        else:
            hf[name] = {"_type": "Sequence", "feature": {"_type": "Value", "dtype": f["dtype"]},
                        "length": f["shape"][0]}
    return {"info": {"features": hf}}


def _label_code(label: str) -> int:
    return {"success": 1, "fail": 0}.get(label, -1)


def _export_lerobot(demos: list[Demonstration], out: Path, fps: float) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    height, width = demos[0].frame.shape[1:3]
    for d in demos:
        if d.frame.shape[1:3] != (height, width):
            raise DemoError(f"{d.source}: frames of {d.frame.shape[2]}x{d.frame.shape[1]}, "
                            f"others {width}x{height}; a LeRobot dataset has one image size")
    features = _lerobot_features(height, width)
    schema_meta = {b"huggingface": json.dumps(_hf_features(features)).encode()}
    tasks = sorted({d.task for d in demos})
    meta = out / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    joint_list = pa.list_(pa.float32(), N_JOINTS)
    episodes_lines, index_start = [], 0
    for i, d in enumerate(demos):
        n = d.steps
        path = out / _lerobot_data_path(i)
        path.parent.mkdir(parents=True, exist_ok=True)
        columns = {
            IMAGE_KEY: pa.array([{"bytes": _png(f), "path": None} for f in d.frame],
                                type=pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
            **{LEROBOT_COLUMNS[f]: pa.array(list(getattr(d, f)), type=joint_list) for f in JOINT_FIELDS},
            "observation.feedback_on": pa.array(d.feedback_on, type=pa.bool_()),
            "observation.feedback_enabled": pa.array(d.feedback_enabled, type=pa.bool_()),
            "observation.mode": pa.array(d.mode.tolist(), type=pa.string()),
            "episode_label": pa.array(np.full(n, _label_code(d.label), dtype=np.int8)),
            "world_step": pa.array(d.step, type=pa.int64()),
            "log_time_s": pa.array(d.t_s, type=pa.float64()),
            # LeRobot expects frames 1/fps apart; the measured times are in log_time_s.
            "timestamp": pa.array(np.arange(n, dtype=np.float32) / np.float32(fps)),
            "frame_index": pa.array(np.arange(n, dtype=np.int64)),
            "episode_index": pa.array(np.full(n, i, dtype=np.int64)),
            "index": pa.array(np.arange(index_start, index_start + n, dtype=np.int64)),
            "task_index": pa.array(np.full(n, tasks.index(d.task), dtype=np.int64)),
            "next.done": pa.array(np.arange(n) == n - 1),
        }
        table = pa.table(columns).replace_schema_metadata(schema_meta)
        pq.write_table(table, path)
        index_start += n
        episodes_lines.append({"episode_index": i, "tasks": [d.task], "length": n,
                               "hapticworld": _episode_meta(d)})
    total_frames = index_start
    info = {
        "codebase_version": "v2.0",
        "robot_type": "openarm_v10_in_model",
        "total_episodes": len(demos),
        "total_frames": total_frames,
        "total_tasks": len(tasks),
        "total_videos": 0,
        "total_chunks": (len(demos) - 1) // LEROBOT_CHUNK_SIZE + 1,
        "chunks_size": LEROBOT_CHUNK_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{len(demos)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": None,
        "features": features,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=2))
    _write_jsonl(meta / "episodes.jsonl", episodes_lines)
    _write_jsonl(meta / "tasks.jsonl", [{"task_index": k, "task": t} for k, t in enumerate(tasks)])
    (meta / "stats.json").write_text(json.dumps(_stats(demos), indent=2))


def _png(frame: np.ndarray) -> bytes:
    """A frame as PNG: lossless, so the dataset reads back exactly what was exported."""
    import cv2

    ok, data = cv2.imencode(".png", np.ascontiguousarray(frame[:, :, ::-1]))
    if not ok:
        raise DemoError("cannot encode a frame as PNG")
    return data.tobytes()


def _lerobot_data_path(episode_index: int) -> str:
    chunk = episode_index // LEROBOT_CHUNK_SIZE
    return f"data/chunk-{chunk:03d}/episode_{episode_index:06d}.parquet"


def _write_jsonl(path: Path, rows: list[dict]) -> None:
    path.write_text("".join(json.dumps(row) + "\n" for row in rows))


def _stats(demos: list[Demonstration]) -> dict:
    """LeRobot's normalisation statistics: per feature mean, std, min, max (NaN ignored);
    images per channel, on a 0..1 scale, shaped (3, 1, 1)."""
    stats = {}
    for f in JOINT_FIELDS:
        values = np.concatenate([getattr(d, f) for d in demos]).astype(np.float64)
        stats[LEROBOT_COLUMNS[f]] = {k: fn(values, axis=0).tolist() for k, fn in
                                     (("mean", np.nanmean), ("std", np.nanstd),
                                      ("min", np.nanmin), ("max", np.nanmax))}
    pixels = np.concatenate([d.frame.reshape(-1, 3) for d in demos]).astype(np.float64) / 255.0
    stats[IMAGE_KEY] = {k: fn(pixels, axis=0).reshape(3, 1, 1).tolist() for k, fn in
                        (("mean", np.mean), ("std", np.std), ("min", np.min), ("max", np.max))}
    return stats


def _read_lerobot(out: Path) -> list[Demonstration]:
    import pyarrow.parquet as pq

    info = json.loads((out / "meta" / "info.json").read_text())
    episodes = [json.loads(line) for line in (out / "meta" / "episodes.jsonl").read_text().splitlines() if line]
    demos = []
    for entry in episodes:
        i = entry["episode_index"]
        chunk = i // info["chunks_size"]
        path = out / info["data_path"].format(episode_chunk=chunk, episode_index=i)
        table = pq.read_table(path).to_pydict()
        meta = entry["hapticworld"]
        rows = {
            "frame": [_decode_rgb(cell["bytes"], str(path)) for cell in table[IMAGE_KEY]],
            **{f: table[LEROBOT_COLUMNS[f]] for f in ARRAY_FIELDS if f != "frame"},
        }
        demos.append(Demonstration(
            episode_id=meta["episode_id"], task=meta["task"], source=meta["source"],
            label=meta["label"], events=meta["events"], **_typed_arrays(rows)))
    return demos
