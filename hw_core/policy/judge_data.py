"""Frames for the success judge: rollouts in the physics world, each frame labelled by the
task's own `success()` at that step.

Success frames are rare in random play (`wipe` needs all ten marks erased), so the rollouts
are chosen to reach and pass it, and to show many frames just short of it:

| scenario | what runs | frames |
|---|---|---|
| `solve` | a scripted solution: strokes pressed firmly through a mark still there, until every mark is gone; then play goes on | a full board emptying stroke by stroke, then done boards |
| `pre_erased` | the task's success geometry: at reset some marks (all of them in a third of the episodes) are erased as the pad would erase them (`erase_marks`), then play | boards with one to a few marks left, done boards, under every arm pose play makes |
| `play` | the play operator alone (a fifth of `wipe`'s episodes; the only scenario of tasks without a scripted solution here) | what the world model was trained on: full boards, rarely done |

`microwave` has its own two: `solve` (a play operator whose only motion, while the door is
short of open, is a grasp and a pull to 55–95°, then a release; then play goes on) and
`pre_opened` (the door set at reset to an angle drawn from 0–97°, at rest, then play: its
spring swings it shut, through the success angle, unless play catches it). `box_pivot` has
`solve` (the play operator's full pivot, closed loop on the box's tilt, again while the box is
not up) and `pre_upright` (the box stood upright at reset in front of the lip — not quite where
a pivot leaves it, beyond the lip and leaning on it: the box_pivot judge's card — then play,
which pushes it over now and then). `kettlebell` has `solve` (a play push of the target 7–12 cm
from a random side, again while it has not moved 5 cm; then play goes on) beside play, whose
pushes move every kettlebell now and then. Its frames carry a label per kettlebell too
(`object_labels`: has it moved 5 cm, `Task.object_successes`) and each episode its target:
its judge gives one logit per kettlebell and reads each frame beside the episode's first.

Episode i of a run with `seed` starts from `episode_seed(seed, i)` (as `sim play`), its
scenario drawn from the same seed, so a seed's frames are the same every time, and the seed's
role (hw_core/model/seeds.py) says what they may be used for. Frames are what the world model
sees of physics: the head camera's 128×128 render, JPEG (quality 85, as the camera process and
the play episodes), decoded and resized to the model's size (BGR), as the model's data loader
does (hw_core/model/dataset.py). Each frame's command is kept too (the command issued at that
step, as in a play episode), so that the world model can be rolled out on the same commands
(judge_train.py's model-frame figures).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import mujoco
import numpy as np

from hw_core.sim.episodes import JPEG_QUALITY  # the camera's, as everything the sim records

SCENARIOS = ("solve", "pre_erased", "pre_opened", "pre_upright", "play")
STEPS = {name: 200 for name in SCENARIOS}    # 20 s each at 10 Hz
RENDER_SIZE = 128                                          # what the camera records
DATA_VERSION = 3                                           # bump when the frames change (2: microwave and box_pivot scenarios;
                                                           # 3: kettlebell's, labels per object, targets)


class JudgeDataError(RuntimeError):
    pass


def camera_view(rgb: np.ndarray, size: int) -> np.ndarray:
    """A rendered head-camera frame (RGB uint8) as the world model sees it: BGR, JPEG at the
    camera's quality, decoded and resized to `size`."""
    from hw_core.camera import encode_jpeg
    from hw_core.model.dataset import decode_frame

    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    return decode_frame(encode_jpeg(bgr, bgr.shape[1], bgr.shape[0], JPEG_QUALITY), size)


def scenarios_for(task: str) -> dict[str, float]:
    """{scenario: probability} for a task: a solution where one is scripted, play otherwise."""
    if task == "wipe":
        return {"solve": 0.4, "pre_erased": 0.4, "play": 0.2}
    if task == "microwave":
        return {"solve": 0.4, "pre_opened": 0.3, "play": 0.3}
    if task == "box_pivot":
        return {"solve": 0.4, "pre_upright": 0.3, "play": 0.3}
    if task == "kettlebell":
        return {"solve": 0.5, "play": 0.5}
    return {"play": 1.0}


# ----------------------------------------------------------------------------- wipe
def erase_marks(world, marks) -> None:
    """Erase these marks of a `wipe` world as the pad erases them (WipeTask.on_control_tick):
    flagged erased and sunk into the board, out of sight."""
    from hw_core.sim.tasks.wipe import BOARD_HALF_M, HIDE_DEPTH_M

    task = world.task
    for i in marks:
        task.erased[i] = True
        world.model.geom_pos[task._marks[i]][2] = BOARD_HALF_M[2] - HIDE_DEPTH_M
    mujoco.mj_forward(world.model, world.data)


def wipe_solver(world, seed: int):
    """A play operator whose only motion, while marks are left, is a firm stroke through one
    of them (its centre under the pad's path); once the board is clean it plays as usual."""
    from hw_core.sim.play import PlayOperator

    class WipeSolver(PlayOperator):
        def menu(self):
            if self.targets_fn()["erased"].all():
                return super().menu()
            return {"solve_stroke": (1.0, self.solve_stroke)}

        def solve_stroke(self):
            t = self.targets_fn()
            left = t["marks_xy"][~t["erased"]]
            aim = left[int(self.rng.integers(len(left)))]
            start, end = self._stroke(float(self.rng.uniform(0.08, 0.14)), aim)
            return self.motions.wipe(self.tip, start, end, t["surface_z"], float(self.rng.uniform(0.015, 0.025)),
                                     float(self.rng.uniform(0.06, 0.1)))

    op = WipeSolver(world.task, world.ik, seed, lambda: world.task.targets(world.model, world.data))
    op.reset(world.joint_state()[0])
    return op


# ----------------------------------------------------------------------------- microwave
def microwave_solver(world, seed: int):
    """A play operator whose only motion, while the door is short of open, is to grasp the
    handle and pull the door to 55–95° (the play motion's grasp and arc), hold, let go; once
    the door is open it plays as usual (the spring swings it shut again)."""
    from hw_core.sim.play import PlayOperator
    from hw_core.sim.tasks.microwave import handle_position

    class MicrowaveSolver(PlayOperator):
        def menu(self):
            if self.task.success(world.model, world.data):
                return super().menu()
            return {"solve_pull": (1.0, self.solve_pull)}

        def solve_pull(self):
            t = self.targets_fn()
            approach, open_rad = self._approach(), self._open_rad()
            error = self.rng.normal(0.0, 0.002, 3)
            handle = handle_position(t["hinge"], t["yaw"], t["door_angle_rad"]) + error
            out = self.motions.grasp(self.tip, handle, approach, close_rad=0.0, open_rad=open_rad)
            goal, speed = np.radians(self.rng.uniform(55.0, 95.0)), float(self.rng.uniform(0.05, 0.12))
            out += self.motions.door_arc(t["hinge"], t["yaw"], t["door_angle_rad"], goal, speed, 0.0, error)
            out += self.motions.hold(out[-1].tip, int(self.rng.integers(5, 30)), 0.0)
            return out + self.motions.release(out[-1].tip, approach, open_rad)

    op = MicrowaveSolver(world.task, world.ik, seed, lambda: world.task.targets(world.model, world.data))
    op.reset(world.joint_state()[0])
    return op


def open_door(world, angle_rad: float) -> None:
    """Set a `microwave` world's door at this angle, at rest (the success geometry)."""
    task = world.task
    task.place(world.model, world.data, task.hinge, task.yaw, door_angle_rad=float(angle_rad))
    mujoco.mj_forward(world.model, world.data)


# ----------------------------------------------------------------------------- box_pivot
def box_solver(world, seed: int):
    """A play operator whose only motion, while the box is not up, is the full pivot (play's
    closed-loop push, stopped past the balance); once it stands it plays as usual."""
    from hw_core.sim.play import PlayOperator

    class BoxSolver(PlayOperator):
        def menu(self):
            if self.task.success(world.model, world.data):
                return super().menu()
            return {"solve_pivot": (1.0, lambda: self.play_pivot(full=True))}

    op = BoxSolver(world.task, world.ik, seed, lambda: world.task.targets(world.model, world.data))
    op.reset(world.joint_state()[0])
    return op


def stand_box(world) -> None:
    """Stand a `box_pivot` world's box upright, at rest, in front of the lip (a success pose,
    though a pivot leaves the box beyond the lip, leaning on it)."""
    from hw_core.sim.tasks.base import set_free_pose
    from hw_core.sim.tasks.box_pivot import BOX_HALF_M

    task = world.task
    hx, _, hz = BOX_HALF_M
    u = task.push_direction
    centre = task.pivot - u * hz + np.array([0.0, 0.0, hx + 0.001])
    half = np.sqrt(0.5)   # the long axis (x) turned up: -90 deg about the box's y, after the yaw
    yaw = np.array([np.cos(task.yaw / 2), 0.0, 0.0, np.sin(task.yaw / 2)])
    pitch = np.array([half, 0.0, -half, 0.0])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, yaw, pitch)
    set_free_pose(world.model, world.data, "box", centre, quat)
    world.data.qvel[:] = 0.0
    mujoco.mj_forward(world.model, world.data)


# ----------------------------------------------------------------------------- kettlebell
def kettlebell_solver(world, seed: int):
    """A play operator whose only motion, while the target has not moved 5 cm, is a push
    through it from a random side, 7–12 cm on; once it has, it plays as usual."""
    from hw_core.sim.play import PlayOperator

    class KettlebellSolver(PlayOperator):
        def menu(self):
            if self.task.success(world.model, world.data):
                return super().menu()
            return {"solve_push": (1.0, self.solve_push)}

        def solve_push(self):
            t = self.targets_fn()
            bell = t["kettlebells"][t["target_index"]]
            angle = self.rng.uniform(-np.pi, np.pi)
            d = np.array([np.cos(angle), np.sin(angle), 0.0])
            contact = bell["centre"] - d * bell["radius"]
            return self.motions.push(self.tip, contact, d, float(self.rng.uniform(0.07, 0.12)),
                                     speed=float(self.rng.uniform(0.05, 0.12)))

    op = KettlebellSolver(world.task, world.ik, seed, lambda: world.task.targets(world.model, world.data))
    op.reset(world.joint_state()[0])
    return op


# ----------------------------------------------------------------------------- the frames
@dataclass
class JudgeFrames:
    """Frames of several episodes, concatenated; episode e's rows are where `episode == e`."""

    frames: np.ndarray          # (N, S, S, 3) uint8 BGR
    labels: np.ndarray          # (N,) bool, success() at that step
    episode: np.ndarray         # (N,) int, index into seeds / scenarios
    step: np.ndarray            # (N,) int, the step within its episode
    commands: np.ndarray        # (N, 8) float32 rad, the command issued at that step
    seeds: np.ndarray           # (E,) int, each episode's scene seed
    scenarios: np.ndarray       # (E,) str
    task: str = "wipe"
    run_seed: int = 0           # the --seed the episodes were drawn from
    object_labels: np.ndarray | None = None   # (N, objects) bool, Task.object_successes (None: labels)
    targets: np.ndarray | None = None         # (E,) int, each episode's Task.target_object (None: 0)

    def __post_init__(self):
        if self.object_labels is None:
            self.object_labels = np.asarray(self.labels, bool)[:, None]
        if self.targets is None:
            self.targets = np.zeros(len(self.seeds), np.int64)

    def __len__(self) -> int:
        return len(self.labels)

    def episode_rows(self, e: int) -> np.ndarray:
        return np.flatnonzero(self.episode == e)

    def first_rows(self, rows: np.ndarray) -> np.ndarray:
        """For each row, the row of its episode's first frame (what a judge with `reference`
        reads beside it)."""
        episodes, first = np.unique(self.episode, return_index=True)
        return first[np.searchsorted(episodes, self.episode[np.asarray(rows, int)])].astype(np.int64)

    def row_targets(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) each row's episode's target."""
        return np.asarray(self.targets, np.int64)[self.episode[np.asarray(rows, int)]]

    def save(self, path: Path | str) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, frames=self.frames, labels=self.labels, episode=self.episode, step=self.step,
                            commands=self.commands, seeds=self.seeds, scenarios=self.scenarios,
                            task=np.array(self.task), run_seed=np.array(self.run_seed),
                            object_labels=self.object_labels, targets=self.targets,
                            version=np.array(DATA_VERSION))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path | str) -> "JudgeFrames":
        with np.load(path, allow_pickle=False) as z:
            version = int(z["version"])
            if version != DATA_VERSION:
                raise JudgeDataError(f"{path}: judge frames version {version}, this code makes {DATA_VERSION}: "
                                     f"delete the file and `hapticworld train judge` makes them again")
            return cls(frames=z["frames"], labels=z["labels"], episode=z["episode"], step=z["step"],
                       commands=z["commands"], seeds=z["seeds"], scenarios=z["scenarios"],
                       task=str(z["task"]), run_seed=int(z["run_seed"]), object_labels=z["object_labels"],
                       targets=z["targets"])


def rollout(world, seed: int, scenario: str, size: int, steps: int | None = None):
    """One episode in a SimWorld (rendering RENDER_SIZE): frames (n, size, size, 3), labels (n,),
    commands (n, 8), object labels (n, objects), and the episode's target object."""
    from hw_core.sim.play import operator_for

    obs = world.reset(seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1603]))
    if scenario == "pre_erased":
        from hw_core.sim.tasks.wipe import NUM_MARKS

        count = NUM_MARKS if rng.random() < 1 / 3 else int(rng.integers(NUM_MARKS - 4, NUM_MARKS))
        erase_marks(world, rng.choice(NUM_MARKS, size=count, replace=False))
        obs = obs._replace(frames={RENDER_SIZE: world.render(RENDER_SIZE)})
    elif scenario == "pre_opened":
        from hw_core.sim.tasks.microwave import DOOR_MAX_RAD

        open_door(world, rng.uniform(0.0, DOOR_MAX_RAD - 0.05))
        obs = obs._replace(frames={RENDER_SIZE: world.render(RENDER_SIZE)})
    elif scenario == "pre_upright":
        stand_box(world)
        obs = obs._replace(frames={RENDER_SIZE: world.render(RENDER_SIZE)})
    solvers = {"wipe": wipe_solver, "microwave": microwave_solver, "box_pivot": box_solver,
               "kettlebell": kettlebell_solver}
    operator = solvers[world.task.name](world, seed) if scenario == "solve" else operator_for(world, seed)
    n = steps or STEPS[scenario]
    frames, labels, commands = np.zeros((n, size, size, 3), np.uint8), np.zeros(n, bool), np.zeros((n, 8), np.float32)
    objects = []
    for k in range(n):
        frames[k] = camera_view(obs.frames[RENDER_SIZE], size)
        labels[k] = world.success()
        objects.append(world.task.object_successes(world.model, world.data))
        commands[k] = operator.next_command()
        obs = world.step(commands[k])
    return frames, labels, commands, np.array(objects, bool), world.task.target_object


def generate_frames(task: str, seed: int, episodes: int, size: int = 64, steps: int | None = None,
                    log: Callable[[str], None] | None = None) -> JudgeFrames:
    """`episodes` rollouts from `seed` (see the module docstring). `steps` overrides each
    scenario's length (tests)."""
    from hw_core.sim.episodes import episode_seed
    from hw_core.sim.follower import SimWorld

    choices = scenarios_for(task)
    names, weights = list(choices), np.array(list(choices.values()))
    parts, seeds, scenarios = [], [], []
    began = time.monotonic()
    with SimWorld(task, image_sizes=(RENDER_SIZE,)) as world:
        for e in range(episodes):
            s = episode_seed(seed, e)
            pick = np.random.default_rng(np.random.SeedSequence([int(seed), e, 1604])).random()
            scenario = names[int(np.searchsorted(np.cumsum(weights) / weights.sum(), pick, side="right"))]
            frames, labels, commands, objects, target = rollout(world, s, scenario, size, steps)
            parts.append((frames, labels, commands, objects, target))
            seeds.append(s)
            scenarios.append(scenario)
            if log:
                log(f"judge frames {task} seed {seed}: episode {e + 1}/{episodes} {scenario}: {len(labels)} frames, "
                    f"{int(labels.sum())} success ({time.monotonic() - began:.0f} s)")
    lengths = [len(p[1]) for p in parts]
    return JudgeFrames(frames=np.concatenate([p[0] for p in parts]), labels=np.concatenate([p[1] for p in parts]),
                       episode=np.repeat(np.arange(episodes), lengths),
                       step=np.concatenate([np.arange(n) for n in lengths]),
                       commands=np.concatenate([p[2] for p in parts]), seeds=np.array(seeds, np.int64),
                       scenarios=np.array(scenarios), task=task, run_seed=int(seed),
                       object_labels=np.concatenate([p[3] for p in parts]),
                       targets=np.array([p[4] for p in parts], np.int64))


def cached_frames(task: str, seed: int, episodes: int, size: int, cache_dir: Path | str,
                  log: Callable[[str], None] | None = None) -> JudgeFrames:
    """The frames of (task, seed, episodes, size) from `cache_dir`, made once."""
    path = Path(cache_dir) / f"{task}_s{seed}_n{episodes}_{size}px_v{DATA_VERSION}.npz"
    if path.is_file():
        if log:
            log(f"judge frames: {path} (cached)")
        return JudgeFrames.load(path)
    data = generate_frames(task, seed, episodes, size, log=log)
    data.save(path)
    if log:
        log(f"judge frames: wrote {path}")
    return data



def through_autoencoder(frames: np.ndarray, model_path: Path | str, batch: int = 64,
                        log: Callable[[str], None] | None = None) -> np.ndarray:
    """The frames (N, S, S, 3) BGR as a world model's autoencoder reconstructs them (encode,
    then its decoder from the fixed noise WorldModelRunner.decode uses): what the model's
    frames can show of a physics frame at best. A judge trained on these too learns what is
    left of a task's signs in the model's frames (`wipe`'s marks: faint smudges in `tiny`'s)."""
    import torch

    from hw_core.model.dataset import tensor_layout_to_frames
    from hw_core.model.rollout import WorldModelRunner
    from hw_core.model.world_model import load_world_model
    from hw_core.policy.judge import resize_frames

    model = load_world_model(model_path)
    runner = WorldModelRunner(model)
    frames = resize_frames(frames, model.cfg.image_size)
    out = np.zeros_like(frames)
    began = time.monotonic()
    with torch.inference_mode():
        for i in range(0, len(frames), batch):
            latents = runner.encode_frames(frames[i:i + batch])                    # (B, C, h, w)
            noise = runner._decoder_noise.expand(len(latents), -1, -1, -1)
            images = model.autoencoder.decode(latents, noise=noise)                 # (B, 3, S, S)
            out[i:i + batch] = tensor_layout_to_frames(images.float().cpu().numpy())
    if log:
        log(f"judge frames: {len(frames)} through {model_path}'s autoencoder ({time.monotonic() - began:.0f} s)")
    return out


def model_frames(model, data: JudgeFrames, device: str = "cpu",
                 log: Callable[[str], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The world model rolled out over every episode of `data` on its commands (see the module
    docstring): (rows (M,), predicted frames (M, S, S, 3) BGR) for each episode's steps after
    its first W-1."""
    from hw_core.model.rollout import WorldModelRunner
    from hw_core.policy.judge import resize_frames

    runner = WorldModelRunner(model.to(device).eval())
    size, context = model.cfg.image_size, runner.context_frames
    rows_out, frames_out = [], []
    began = time.monotonic()
    for e in np.unique(data.episode):
        rows = data.episode_rows(int(e))
        if len(rows) <= context:
            continue
        frames, commands = resize_frames(data.frames[rows], size), data.commands[rows]
        runner.set_context(frames[:context], commands[:context])
        for k in range(context, len(rows)):
            frame, _ = runner.step_frame(commands[k])
            frames_out.append(frame)
        rows_out.append(rows[context:])
        if log:
            log(f"model rollout: episode {int(e) + 1}/{len(data.seeds)} ({time.monotonic() - began:.0f} s)")
    if not rows_out:
        return np.zeros(0, int), np.zeros((0, size, size, 3), np.uint8)
    return np.concatenate(rows_out), np.stack(frames_out)


def _with_frames(data: JudgeFrames, rows: np.ndarray, frames: np.ndarray) -> JudgeFrames:
    """`data` and, after it, `frames` as other views of its rows `rows` (their labels, episodes
    and commands: a validation episode stays one in every view, and an episode's first row,
    what a reference judge reads beside a frame, stays its physics frame)."""
    if frames.shape[1:] != data.frames.shape[1:]:
        raise JudgeDataError(f"the world model makes {frames.shape[1]}-px frames, the judge's are "
                             f"{data.frames.shape[1]} px: --image-size must be the model's")
    both = lambda a: np.concatenate([a, a[rows]])  # noqa: E731
    return JudgeFrames(frames=np.concatenate([data.frames, frames]), labels=both(data.labels),
                       episode=both(data.episode), step=both(data.step), commands=both(data.commands),
                       seeds=data.seeds, scenarios=data.scenarios, task=data.task, run_seed=data.run_seed,
                       object_labels=both(data.object_labels), targets=data.targets)


def with_model_view(data: JudgeFrames, model_path: Path | str, log: Callable[[str], None] | None = None) -> JudgeFrames:
    """The frames and, after them, the same frames through the model's autoencoder."""
    return _with_frames(data, np.arange(len(data)), through_autoencoder(data.frames, model_path, log=log))


def with_model_rollouts(data: JudgeFrames, model_path: Path | str, cache_dir: Path | str | None = None,
                        device: str = "cpu", log: Callable[[str], None] | None = None) -> JudgeFrames:
    """The frames and, after them, the world model's own frames for the same commands: each
    episode rolled out open-loop from its first W-1 frames, as inside the model (and as `eval
    judge` scores a judge), each predicted frame labelled by physics's `success()` at its step.
    A judge trained on these learns what the model's frames show of success, including what
    they show only indirectly (the arm's pose where the model has lost the object). The
    rollouts are kept in `cache_dir`, named by the model file's and the episodes' content, so a
    resumed or repeated training skips them."""
    import hashlib

    from hw_core.model.world_model import load_world_model, read_checkpoint

    model_path = Path(model_path)
    if not model_path.is_file():
        raise JudgeDataError(f"{model_path}: no such world model file (--model-rollouts names a model.pt)")
    size = int(read_checkpoint(model_path)["config"]["autoencoder"]["image_size"])
    if size != data.frames.shape[1]:
        raise JudgeDataError(f"{model_path} makes {size}-px frames, the judge's are {data.frames.shape[1]} px: "
                             f"--image-size must be the model's")
    key = hashlib.sha256(model_path.read_bytes())
    for array in (data.commands, data.seeds, data.episode):        # the episodes rolled out, not only their names
        key.update(np.ascontiguousarray(array).tobytes())
    digest = key.hexdigest()[:12]
    cached = (Path(cache_dir) / f"{data.task}_s{data.run_seed}_n{len(data.seeds)}_{data.frames.shape[1]}px"
              f"_v{DATA_VERSION}_rollouts_{digest}.npz") if cache_dir is not None else None
    if cached is not None and cached.is_file():
        with np.load(cached, allow_pickle=False) as z:
            rows, frames = z["rows"], z["frames"]
        if len(rows) != len(frames) or (len(rows) and (rows.min() < 0 or rows.max() >= len(data))):
            raise JudgeDataError(f"{cached}: rollouts that do not fit these frames: delete the file to make them again")
        if log:
            log(f"judge frames: {cached} (cached rollouts of {model_path})")
    else:
        rows, frames = model_frames(load_world_model(model_path), data, device, log)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_name(cached.name + ".tmp.npz")
            np.savez_compressed(tmp, rows=rows, frames=frames)
            tmp.replace(cached)
            if log:
                log(f"judge frames: wrote {cached}")
    return _with_frames(data, rows, frames)
