"""A LeRobot v3.0 dataset recorded by LeRobot's OpenArm follower → HapticWorld play episodes.

LeRobot's `openarm_follower` names its 8 motors joint_1 … joint_7, gripper and records, for
each, `{motor}.pos` (degrees), `{motor}.vel` (degrees/s) and `{motor}.torque` (N·m), packed
into the vectors `observation.state` (measured) and `action` (commanded) whose `names` list
them, plus one `observation.images.<camera>` per camera (PNG frames in the parquet, or AV1
videos under videos/). The bimanual `bi_openarm_follower` prefixes them `left_` / `right_`.

Each LeRobot episode becomes one MCAP file in the format `hapticworld sim play` writes
(hw_core/sim/episodes.py), one message per topic per world step (10 Hz):

    /camera/head/image     the chosen camera (`camera`; default one named head, else the first)
    /camera/<name>/image   every other camera
    /follower/state        q = observation {motor}.pos in rad, dq = .vel in rad/s, tau = .torque
    /follower/cmd          q = action {motor}.pos in rad

Joints are matched by name (LeRobot's joint_1 is joint1; the gripper is the gripper), not by
position in the vector. Step k is at k·100 ms from the episode's first frame and holds the
newest LeRobot frame at or before it (hw_core/data/resample.py), so a 30 fps recording keeps
every third frame. A dataset without torques or without a camera is refused: the world model
learns both.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hw_core.data import lerobot_format as v3
from hw_core.data import resample
from hw_core.data.arm_scene import ArmScene
from hw_core.data.episode_writer import EpisodeWriteError, EpisodeWriter
from hw_core.version import software_version
from schemas import JOINT_NAMES, CompressedImage, Header, JointCommand, JointState, SchemaError
from schemas.logform import log_records

WORLD_HZ = 10.0
HEAD_TOPIC = "/camera/head/image"
STATE_TOPIC = "/follower/state"
COMMAND_TOPIC = "/follower/cmd"
STATE_FEATURE = "observation.state"
ACTION_FEATURE = "action"
IMAGE_PREFIX = "observation.images."
ARMS = ("left", "right")
JPEG_QUALITY = 90           # frames decoded from a video are stored as JPEG
START_NS = 946_684_800 * 10**9  # every imported episode starts at 2000-01-01 00:00 UTC (LeRobot keeps no wall time)
PNG_MAGIC = b"\x89PNG"
TIME_TOLERANCE_NS = 1_000_000  # LeRobot's timestamps are float32 seconds: a frame 1 ms late is on time


class LeRobotImportError(Exception):
    """A dataset that cannot become play episodes; the message says what to fix."""


def lerobot_motor(joint: str) -> str:
    """HapticWorld's joint name → LeRobot OpenArm's motor name (joint1 → joint_1)."""
    return re.sub(r"^joint(\d)$", r"joint_\1", joint)


@dataclass
class Mapping:
    """Where each of the 8 joints' values sit in the dataset's vectors."""

    prefix: str                           # "" or "left_" / "right_"
    pos: list[int]                        # indices into observation.state
    vel: list[int] | None                 # None: the dataset has no velocities (dq from positions)
    torque: list[int]
    command: list[int]                    # indices into action
    cameras: list[str]                    # image/video feature keys, the head camera first
    camera_names: dict[str, str] = field(default_factory=dict)  # feature key → HapticWorld camera name


@dataclass
class ImportSummary:
    paths: list[Path]
    steps: int
    fps: float
    cameras: dict[str, str]               # LeRobot camera → HapticWorld camera


def _names(features: dict, key: str) -> list[str]:
    feature = features.get(key)
    if feature is None:
        return []
    names = feature.get("names")
    if isinstance(names, dict):           # some datasets keep {"motors": [...]}
        names = next(iter(names.values()), [])
    return list(names or [])


def _prefix(names: list[str], arm: str | None) -> str:
    if arm is not None:
        if arm not in ARMS:
            raise LeRobotImportError(f"--arm must be one of {', '.join(ARMS)}, not {arm!r}")
        return f"{arm}_"
    if "joint_1.pos" in names:
        return ""
    if any(f"{a}_joint_1.pos" in names for a in ARMS):
        raise LeRobotImportError("a bimanual dataset (left_… and right_… motors): pass --arm left or "
                                 "--arm right to import one arm")
    return ""


def _indices(names: list[str], prefix: str, quantity: str) -> tuple[list[int], list[str]]:
    """Positions of the 8 joints' `{motor}.{quantity}` in `names`, and the names missing."""
    wanted = [f"{prefix}{lerobot_motor(j)}.{quantity}" for j in JOINT_NAMES]
    return [names.index(w) for w in wanted if w in names], [w for w in wanted if w not in names]


def map_features(dataset: v3.Dataset, *, camera: str | None = None, arm: str | None = None) -> Mapping:
    """Check that the dataset has what play data needs and find it by name."""
    where = dataset.root
    features = dataset.features
    state = _names(features, STATE_FEATURE)
    if not state:
        raise LeRobotImportError(f"{where}: no {STATE_FEATURE} with named values; a LeRobot OpenArm follower "
                                 f"dataset lists its motors there (joint_1.pos, …, gripper.torque)")
    prefix = _prefix(state, arm)
    pos, missing = _indices(state, prefix, "pos")
    if missing:
        raise LeRobotImportError(f"{where}: {STATE_FEATURE} has no {', '.join(missing)}; expected LeRobot "
                                 f"OpenArm follower names ({prefix}joint_1.pos … {prefix}gripper.pos)")
    torque, missing = _indices(state, prefix, "torque")
    if missing:
        raise LeRobotImportError(
            f"{where}: no joint torques ({STATE_FEATURE} lacks {', '.join(missing)}). HapticWorld learns "
            f"the follower's torques, so it needs a recording with LeRobot's OpenArm follower, which "
            f"records {{motor}}.torque for its 8 motors")
    vel, missing_vel = _indices(state, prefix, "vel")
    action = _names(features, ACTION_FEATURE)
    command, missing = _indices(action, prefix, "pos")
    if missing:
        raise LeRobotImportError(f"{where}: {ACTION_FEATURE} has no {', '.join(missing)}: the commanded "
                                 f"positions (LeRobot's OpenArm follower names them {prefix}joint_1.pos …)")
    images = [k for k, f in features.items() if k.startswith(IMAGE_PREFIX) and f["dtype"] in ("image", "video")]
    if not images:
        raise LeRobotImportError(
            f"{where}: no camera (no {IMAGE_PREFIX}<camera> feature). HapticWorld's world model predicts "
            f"the camera frame, so it needs a recording with at least one camera")
    short = {k: k.removeprefix(IMAGE_PREFIX) for k in images}
    if camera is not None:
        head = next((k for k in images if short[k] == camera), None)
        if head is None:
            raise LeRobotImportError(f"{where}: no camera {camera!r}; its cameras: {', '.join(short.values())}")
    else:
        head = next((k for k in images if short[k] == "head"), images[0])
    ordered = [head] + [k for k in images if k != head]
    names = {head: "head"}
    for k in ordered[1:]:
        name = re.sub(r"[^A-Za-z0-9_-]", "_", short[k])
        names[k] = name if name != "head" else "head_lerobot"
    return Mapping(prefix=prefix, pos=pos, vel=vel if not missing_vel else None, torque=torque,
                   command=command, cameras=ordered, camera_names=names)


# ----------------------------------------------------------------------------- frames
class _Videos:
    """The dataset's video files, each read forward from where the last episode stopped
    (episodes follow each other in a file), so a file is decoded once, not once per episode."""

    def __init__(self):
        self._open: dict[Path, list] = {}   # path → [cv2.VideoCapture, index of the next frame]

    def frames(self, path: Path, indices: list[int], episode_index: int) -> dict[int, np.ndarray]:
        import cv2

        state = self._open.get(path)
        if state is None or min(indices) < state[1]:
            if state is not None:
                state[0].release()
            capture = cv2.VideoCapture(str(path))
            if not capture.isOpened():
                raise LeRobotImportError(f"{path}: cannot open the video (is it there? AV1 or H.264 in mp4?)")
            state = self._open[path] = [capture, 0]
        needed, got = set(indices), {}
        while state[1] <= max(indices):
            ok, bgr = state[0].read()
            if not ok:
                raise LeRobotImportError(f"{path}: the video ends at frame {state[1]}, before frame "
                                         f"{max(indices)} of episode {episode_index}")
            if state[1] in needed:
                got[state[1]] = bgr
            state[1] += 1
        return got

    def close(self) -> None:
        for capture, _ in self._open.values():
            capture.release()
        self._open.clear()


def _encoded_frames(dataset: v3.Dataset, episode: dict, key: str, rows: list[int], timestamps: list[float],
                    videos: _Videos) -> list[tuple[str, bytes, int, int]]:
    """(format, bytes, width, height) of the frames `rows` of one camera: image bytes as they
    are, video frames as JPEG."""
    if dataset.features[key]["dtype"] == "image":
        cells = dataset.frames(episode, [key])[key]
        out = []
        for i in rows:
            data = dataset.image_bytes(cells[i])
            rgb = v3.decode_png(data)
            out.append(("png" if data.startswith(PNG_MAGIC) else "jpeg", data, rgb.shape[1], rgb.shape[0]))
        return out
    from hw_core.camera import encode_jpeg

    try:
        path = dataset.root / dataset.info["video_path"].format(
            video_key=key, chunk_index=episode[f"videos/{key}/chunk_index"],
            file_index=episode[f"videos/{key}/file_index"])
        start = float(episode[f"videos/{key}/from_timestamp"])
    except (AttributeError, KeyError) as exc:
        raise LeRobotImportError(f"{dataset.root}: camera {key} is a video but the metadata does not say "
                                 f"where ({exc})") from None
    # The episode's frame i is at from_timestamp + its timestamp in the file.
    wanted = [int(round((start + timestamps[i]) * dataset.fps)) for i in rows]
    frames = videos.frames(path, wanted, episode["episode_index"])
    return [("jpeg", encode_jpeg(frames[i], frames[i].shape[1], frames[i].shape[0], JPEG_QUALITY),
             frames[i].shape[1], frames[i].shape[0]) for i in wanted]


# ----------------------------------------------------------------------------- import
def _column(values: list, where: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if not np.isfinite(array).all():
        raise LeRobotImportError(f"{where}: holds NaN or infinite values")
    return array


def import_episode(dataset: v3.Dataset, episode: dict, mapping: Mapping, path: Path, task: str | None,
                   videos: _Videos) -> int:
    """Write one LeRobot episode as a play episode at `path`; returns its world steps."""
    index = episode["episode_index"]
    where = f"{dataset.root} episode {index}"
    table = dataset.frames(episode, ["timestamp", STATE_FEATURE, ACTION_FEATURE])
    t_s = _column(table["timestamp"], where + " timestamp")
    if len(t_s) == 0:
        raise LeRobotImportError(f"{where}: no frames")
    state = _column(table[STATE_FEATURE], where + f" {STATE_FEATURE}")
    action = _column(table[ACTION_FEATURE], where + f" {ACTION_FEATURE}")
    q = np.radians(state[:, mapping.pos])
    if mapping.vel is not None:
        dq = np.radians(state[:, mapping.vel])
    elif len(t_s) > 1:
        dq = np.gradient(q, t_s, axis=0)
    else:
        dq = np.zeros_like(q)
    tau = state[:, mapping.torque]
    q_cmd = np.radians(action[:, mapping.command])
    times_ns = np.round(t_s * 1e9).astype(np.int64)
    grid = resample.grid([int(times_ns[0])], [int(times_ns[-1]) + TIME_TOLERANCE_NS], WORLD_HZ)
    rows = resample.hold(times_ns, grid, TIME_TOLERANCE_NS)
    cameras = {key: _encoded_frames(dataset, episode, key, rows.tolist(), t_s.tolist(), videos)
               for key in mapping.cameras}
    lerobot_task = (episode.get("tasks") or [""])[0]
    metadata = {
        "task": task or episode.get("hapticworld/task") or lerobot_task,
        "instruction": episode.get("hapticworld/instruction", ""), "episode": path.stem, "seed": "", "software_version": software_version(),
        "started_ns": str(START_NS), "source": "lerobot", "predictor": "", "model_id": "",
        "config": json.dumps({"lerobot": {
            "dataset": str(dataset.root), "episode_index": index, "fps": dataset.fps, "task": lerobot_task,
            "robot_type": dataset.info.get("robot_type"), "arm": mapping.prefix.rstrip("_") or None,
            "cameras": {k.removeprefix(IMAGE_PREFIX): n for k, n in mapping.camera_names.items()},
            "velocity": "recorded" if mapping.vel is not None else "differentiated",
            "rate_hz": WORLD_HZ}}),
    }
    _write(path, metadata, grid, rows, mapping, cameras, q, dq, tau, q_cmd)
    return len(grid)


def _write(path: Path, metadata: dict, grid: np.ndarray, rows: np.ndarray, mapping: Mapping, cameras: dict,
           q: np.ndarray, dq: np.ndarray, tau: np.ndarray, q_cmd: np.ndarray) -> None:
    """One message per topic per world step k, logged at START_NS + k·100 ms. A failure
    removes the file it created: never half an episode."""
    writer = EpisodeWriter(path, metadata)  # refuses a file that exists
    try:
        # Foxglove's 3D panel: the robot description, and the follower's links per state (the
        # OpenArm body mount, as LeRobot's OpenArm follower is).
        scene = ArmScene()
        writer.write(scene.description_record(), log_time_ns=START_NS, publish_time_ns=START_NS)
        _write_steps(writer, grid, rows, mapping, cameras, q, dq, tau, q_cmd, scene)
        writer.close()
    except BaseException:
        writer.close()
        path.unlink(missing_ok=True)
        raise


def _write_steps(writer: EpisodeWriter, grid, rows, mapping: Mapping, cameras: dict, q, dq, tau, q_cmd,
                 scene: ArmScene) -> None:
    """Step k holds LeRobot frame rows[k]: every camera, the joint state (and its links'
    transforms), the command."""
    for k, (t_grid, row) in enumerate(zip(grid, rows)):
        t = START_NS + int(t_grid - grid[0])
        records = []
        for key in mapping.cameras:
            name = mapping.camera_names[key]
            fmt, data, w, h = cameras[key][k]
            records += log_records(f"/camera/{name}/image", CompressedImage(
                camera=name, format=fmt, width=w, height=h, frame_index=k, data=data,
                header=Header(seq=k, source="camera", stamp_ns=t)))
        state = JointState(
            role="follower", q=q[row].tolist(), dq=dq[row].tolist(), tau=tau[row].tolist(),
            tau_cmd=[0.0] * 8, motor_state=[1] * 8, enabled=True,
            header=Header(seq=k, source="follower", stamp_ns=t))
        records += log_records(STATE_TOPIC, state) + scene.records_for(state)
        records += log_records(COMMAND_TOPIC, JointCommand(
            q=q_cmd[row].tolist(), header=Header(seq=k, source="leader", stamp_ns=t)))
        for record in records:
            writer.write(record, log_time_ns=t, publish_time_ns=t)


def import_lerobot(root: Path | str, out: Path | str, *, camera: str | None = None, arm: str | None = None,
                   task: str | None = None, name: str | None = None) -> ImportSummary:
    """Every episode of the LeRobot dataset at `root` → `out`/<name>_e<index>.mcap."""
    try:
        dataset = v3.read_dataset(root)
    except v3.LeRobotFormatError as exc:
        raise LeRobotImportError(str(exc)) from None
    if dataset.fps < WORLD_HZ:
        raise LeRobotImportError(f"{dataset.root}: recorded at {dataset.fps:g} fps, below the world step "
                                 f"({WORLD_HZ:g} Hz); record at {WORLD_HZ:g} fps or more")
    mapping = map_features(dataset, camera=camera, arm=arm)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = re.sub(r"[^A-Za-z0-9_-]", "_", name or dataset.root.resolve().name) or "lerobot"
    paths, steps = [], 0
    videos = _Videos()
    try:
        for episode in dataset.episodes:
            path = out / f"{stem}_e{episode['episode_index']:04d}.mcap"
            if path.exists():
                raise LeRobotImportError(f"{path} already exists; an episode is never overwritten "
                                         f"(choose another --out)")
            try:
                steps += import_episode(dataset, episode, mapping, path, task, videos)
            except SchemaError as exc:
                raise LeRobotImportError(f"{dataset.root} episode {episode['episode_index']}: a value out of "
                                         f"range for a joint state ({exc}); are the positions in degrees?") from None
            except v3.LeRobotFormatError as exc:
                raise LeRobotImportError(f"{dataset.root} episode {episode['episode_index']}: {exc}") from None
            except EpisodeWriteError as exc:
                raise LeRobotImportError(f"cannot write {path}: {exc.short}") from None
            paths.append(path)
    finally:
        videos.close()
    return ImportSummary(paths=paths, steps=steps, fps=dataset.fps,
                         cameras={k.removeprefix(IMAGE_PREFIX): n for k, n in mapping.camera_names.items()})
