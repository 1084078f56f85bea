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
| tau_hat          | (n,8) float32   | Prediction.tau_hat, the predicted torque (NaN: a vision-only|
|                  |                 | model predicts none)                                        |
| tau_render       | (n,8) float32   | the last `/leader/torque_cmd` rendering step k (its `step`) |
| feedback_on      | (n,) bool       | that TorqueCommand's feedback_on (felt by the operator)     |
| feedback_enabled | (n,) bool       | `/supervisor/status` feedback switch as of the step         |
| mode             | (n,) str        | `/supervisor/status` mode as of the step                    |

and, per episode, the success label (the last EpisodeEvent success / fail; "" if none) and
every episode event with its time. NaN marks a value the recording lacks (no leader state
yet, no TorqueCommand for that step).

Formats (docs/demos.md): `npz` (one compressed .npz per episode and an index.json) and
`lerobot` (LeRobot dataset format v3.0, hw_core/data/lerobot_format.py, with the predicted
frames embedded as PNG).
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
LEROBOT_ROBOT_TYPE = "openarm_v10_in_model"  # frames and torques predicted by the world model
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
    instruction: str = ""             # what the operator was told ("push the red kettlebell"; "" if not logged)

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
    instruction: str = ""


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
    # Left out: a prediction whose frame record is missing (the tail of a crashed file), and one
    # made before the predictor took the episode's latest start or reset (in flight when the
    # logger opened the file: it belongs to what came before). Logs from before predictions
    # said when their predictor was reset (no field, or 0: unknown) keep every prediction.
    resets = [(t, body["header"]["stamp_ns"]) for t, body in _messages(ep, EVENT_TOPIC)
              if body["kind"] in ("start", "reset")]
    reset_times = [t for t, _ in resets]

    def stale(t: int, p: dict) -> bool:
        i = _as_of(reset_times, t)
        return i >= 0 and 0 < p.get("reset_stamp_ns", 0) < resets[i][1]

    return [(t, p) for t, p in _messages(ep, PREDICTION_TOPIC)
            if p["header"]["stamp_ns"] in frames and not stale(t, p)]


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
        # A vision-only model predicts no torque (Prediction v3; earlier recordings always did).
        rows["tau_hat"].append(p["tau_hat"] if p.get("torque_predicted", True) else nan)
        rows["tau_render"].append(render["tau"] if render else nan)
        rows["feedback_on"].append(bool(render and render["feedback_on"]))
        rows["feedback_enabled"].append(bool(s >= 0 and statuses[s][1]["feedback_enabled"]))
        rows["mode"].append(statuses[s][1]["mode"] if s >= 0 else "")
    return Demonstration(
        episode_id=_episode_id(ep), task=ep.metadata.get("task", ""), source=str(ep.path),
        label=label, events=events, instruction=ep.metadata.get("instruction", ""), **_typed_arrays(rows))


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
        events=[e["kind"] for e in events], instruction=ep.metadata.get("instruction", ""))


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
    return {"episode_id": d.episode_id, "task": d.task, "instruction": d.instruction, "source": d.source,
            "label": d.label, "events": d.events, "steps": d.steps}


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
            label=meta["label"], events=meta["events"], instruction=meta.get("instruction", ""), **arrays))
    return demos


# ---- LeRobot dataset format v3.0 (hw_core/data/lerobot_format.py)
def _lerobot_features(height: int, width: int) -> dict:
    from hw_core.data import lerobot_format as v3

    joints = lambda unit: v3.vector("float32", list(JOINT_NAMES), unit)  # noqa: E731
    return {
        IMAGE_KEY: v3.image(height, width),
        "observation.state": joints("rad"),
        "observation.effort": joints("N*m"),
        "action": joints("rad"),
        "observation.torque_rendered": joints("N*m"),
        "observation.feedback_on": v3.scalar("bool"),
        "observation.feedback_enabled": v3.scalar("bool"),
        "observation.mode": v3.scalar("string"),
        "episode_label": v3.scalar("int8"),
        "world_step": v3.scalar("int64"),
        "log_time_s": v3.scalar("float64"),
        "next.done": v3.scalar("bool"),
    }


def _label_code(label: str) -> int:
    return {"success": 1, "fail": 0}.get(label, -1)


def _lerobot_episode(d: Demonstration):
    from hw_core.data import lerobot_format as v3

    n = d.steps
    columns = {LEROBOT_COLUMNS[f]: getattr(d, f) for f in ARRAY_FIELDS if f != "frame"}
    columns["episode_label"] = np.full(n, _label_code(d.label), dtype=np.int8)
    columns["next.done"] = np.arange(n) == n - 1
    meta = {"hapticworld/episode_id": d.episode_id, "hapticworld/source": d.source,
            "hapticworld/label": d.label, "hapticworld/events": json.dumps(d.events),
            "hapticworld/feedback_on_fraction": d.feedback_on_fraction,
            "hapticworld/task": d.task, "hapticworld/instruction": d.instruction}
    # LeRobot conditions a policy on the episode's task string: the instruction where one was
    # logged ("push the red kettlebell"), else the task's name.
    return v3.Episode(task=d.instruction or d.task, columns=columns, images={IMAGE_KEY: d.frame}, meta=meta)


def _export_lerobot(demos: list[Demonstration], out: Path, fps: float) -> None:
    from hw_core.data import lerobot_format as v3

    height, width = demos[0].frame.shape[1:3]
    for d in demos:
        if d.frame.shape[1:3] != (height, width):
            raise DemoError(f"{d.source}: frames of {d.frame.shape[2]}x{d.frame.shape[1]}, "
                            f"others {width}x{height}; a LeRobot dataset has one image size")
    try:
        v3.write_dataset(out, (_lerobot_episode(d) for d in demos), fps=fps,
                         features=_lerobot_features(height, width), robot_type=LEROBOT_ROBOT_TYPE)
    except v3.LeRobotFormatError as exc:
        raise DemoError(f"{out}: {exc}") from None


def _read_lerobot(out: Path) -> list[Demonstration]:
    from hw_core.data import lerobot_format as v3

    try:
        dataset = v3.read_dataset(out)
        if IMAGE_KEY not in dataset.features:
            raise DemoError(f"{out}: a LeRobot dataset without {IMAGE_KEY}: not an export of "
                            f"demonstrations (play data, or another robot's recording?)")
        keys = [IMAGE_KEY, *(LEROBOT_COLUMNS[f] for f in ARRAY_FIELDS if f != "frame")]
        demos = []
        for entry in dataset.episodes:
            table = dataset.frames(entry, keys)
            rows = {"frame": [_decode_rgb(dataset.image_bytes(c), str(out)) for c in table[IMAGE_KEY]],
                    **{f: table[LEROBOT_COLUMNS[f]] for f in ARRAY_FIELDS if f != "frame"}}
            demos.append(Demonstration(
                episode_id=entry["hapticworld/episode_id"], task=entry.get("hapticworld/task", entry["tasks"][0]),
                source=entry["hapticworld/source"], label=entry["hapticworld/label"],
                events=json.loads(entry["hapticworld/events"]),
                instruction=entry.get("hapticworld/instruction", ""), **_typed_arrays(rows)))
    except v3.LeRobotFormatError as exc:
        raise DemoError(str(exc)) from None
    return demos
