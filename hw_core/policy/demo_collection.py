"""Collecting demonstrations through the real rig, one episode per seed (issue 16's Q2 analog).

For each seed the driver makes (once) the seed's context episode (`sim context`: the scene as
the seed starts it, the arm held at its start pose), starts the task's rig on it — supervisor,
the emulated leader with the feeling operator's hand, inference with the learned model,
haptics, logger — with feedback on or off, and then does what a person at the operator view
does: once the rig is in RUN it starts the episode, watches the leader until the operator has
left home and come back (or the 20 s cap), judges the predicted frames with the success judge,
marks the episode success or fail, stops it, and stops the rig. `hapticworld demos collect` is
its command line; the pure parts (seeds, the watch, the bookkeeping) are tested without a rig.

A demonstration succeeds when the judge calls any of its predicted frames a success (as `eval
policy --world learned` ends a trial at the first such frame).

`world = "physics"` runs the same rig with the physics predictor in place of the learned model
(the seed's MuJoCo scene stepped at 10 Hz toward the leader's pose, its camera frame and the
follower's measured torque rendered on the leader): demonstrations collected "on the robot",
issue 16's upper bound. Their frames are rendered at the learned model's 64×64 (the size a
policy trained on them is evaluated at), and the physics replay of their commands is the
ground truth of their success as for the others.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hw_core.model.seeds import seed_role

# The rig config each task's demonstrations are collected with.
COLLECT_CONFIGS = {"wipe": "wipe_demos", "microwave": "microwave_demos", "box_pivot": "box_pivot_demos",
                   "kettlebell": "kettlebell_demos"}
EPISODE_CAP_S = 20.0                 # as a policy trial: 200 world steps
RUN_WAIT_S = 240.0                   # for the rig to reach RUN (a loaded machine starts slowly)
SETTLE_WAIT_S = 10.0                 # then for the leader to hold the arm at home (ArmSettled)
DEFAULT_HUB = "tcp/127.0.0.1:7561"   # not the tasks' 7447: another rig may be running there
WORLDS = ("learned", "physics")      # where the operator acts: inside the model, or in MuJoCo
PHYSICS_IMAGE_SIZE = 64              # the learned model's frame size (the policies' input)


class CollectError(RuntimeError):
    pass


# ----------------------------------------------------------------------------- pure parts
def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The scene seed of each episode: seed, seed + 1, … (the same for feedback on and off)."""
    return [int(seed) + i for i in range(int(episodes))]


def held_out_seeds(task: str, seeds) -> list[int]:
    """The seeds among these that are for development or testing: demonstrations (training data
    for policies) must not be made on them."""
    return [s for s in seeds if seed_role(task, s) != "train"]


def episode_name(task: str, feedback_on: bool, seed: int, world: str = "learned") -> str:
    where = "" if world == "learned" else f"{world}_"
    return f"{task}_demo_{where}fb{'on' if feedback_on else 'off'}_s{seed}"


def rig_overrides(context: Path, home, feedback_on: bool, hub: str, world: str = "learned",
                  task: str = "wipe", seed: int = 0, instruction: str = "", model: Path | None = None) -> dict:
    """The rig config's overrides: the seed's context for the model and the hand, the hand's
    home at the context's pose (the model's world does not jump at the first command), feedback,
    the hub, what the operator is told (logged with the episode: which kettlebell); the world
    model, where another than the config's is asked for (e.g. a vision-only one); in physics,
    the physics predictor on the seed's scene (the scene the context shows: both reset from the
    seed itself)."""
    if world not in WORLDS:
        raise CollectError(f"world {world!r}: one of {', '.join(WORLDS)}")
    if model is not None and world != "learned":
        raise CollectError(f"a world model ({model}) is for the learned world, not {world!r}")
    overrides = {"inference.learned.context_episode": str(context), "leader.hand.scene_episode": str(context),
                 "leader.hand.home": [round(float(v), 6) for v in home], "feedback.enabled": bool(feedback_on),
                 "transport.hub": hub, "task.instruction": instruction}
    if model is not None:
        overrides["inference.learned.model"] = str(model)
    if world == "physics":
        overrides |= {"inference.predictor": "physics", "inference.physics.task": task,
                      "inference.physics.seed": int(seed), "inference.physics.image_size": PHYSICS_IMAGE_SIZE}
    return overrides


def set_arguments(overrides: dict) -> list[str]:
    """The same overrides as `hapticworld run --set KEY=VALUE` arguments (values in TOML)."""
    def toml(value) -> str:
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, str):
            return json.dumps(value)  # a JSON string is a TOML basic string
        if isinstance(value, (list, tuple)):
            return "[" + ", ".join(toml(v) for v in value) + "]"
        return repr(value)

    args = []
    for key, value in overrides.items():
        args += ["--set", f"{key}={toml(value)}"]
    return args


class EpisodeWatch:
    """When an episode is over, from the leader's pose alone: the operator has left home (any
    joint `leave_rad` away), come back (every joint within `back_rad`) and stayed `back_hold_s`;
    or `cap_s` has passed. Times in s since the episode's start."""

    def __init__(self, home, cap_s: float = EPISODE_CAP_S, leave_rad: float = 0.05,
                 back_rad: float = 0.03, back_hold_s: float = 1.0):
        self.home = np.asarray(home, float)[:7]
        self.cap_s, self.leave_rad, self.back_rad, self.back_hold_s = cap_s, leave_rad, back_rad, back_hold_s
        self.started_at_home: bool | None = None   # was the first pose seen at home?
        self.left_at: float | None = None
        self.back_since: float | None = None

    def update(self, t: float, q) -> None:
        away = float(np.max(np.abs(np.asarray(q, float)[:7] - self.home)))
        if self.started_at_home is None:
            self.started_at_home = away < self.leave_rad
        if self.left_at is None:
            if away >= self.leave_rad:
                self.left_at = t
            return
        if away <= self.back_rad:
            self.back_since = t if self.back_since is None else self.back_since
        else:
            self.back_since = None

    def end_reason(self, t: float) -> str | None:
        """None while it goes on, else why it is over."""
        if self.back_since is not None and t - self.back_since >= self.back_hold_s:
            return "operator back home"
        if t >= self.cap_s:
            return "time cap"
        return None


class ArmSettled:
    """Whether the leader is ready for the episode to start: enabled, its gravity compensation
    ramped in and the arm held at home (every joint within `tol_rad`) for `hold_s`. Before the
    motors are on the hand bears the arm's weight and it sags off home; an episode started
    then sees the operator "away" at its first pose. Times in s."""

    def __init__(self, home, tol_rad: float = 0.02, hold_s: float = 0.5):
        self.home = np.asarray(home, float)[:7]
        self.tol_rad, self.hold_s = tol_rad, hold_s
        self.since: float | None = None

    def update(self, t: float, q, enabled: bool) -> bool:
        at_home = float(np.max(np.abs(np.asarray(q, float)[:7] - self.home))) <= self.tol_rad
        if not (enabled and at_home):
            self.since = None
            return False
        self.since = t if self.since is None else self.since
        return t - self.since >= self.hold_s


@dataclass
class Attempt:
    """One seed's episode and its verdict."""

    seed: int
    feedback: str                    # "on" or "off"
    episode: str
    world: str = "learned"           # where it was collected: "learned" (the model) or "physics"
    model: str = ""                  # the world model, where not the rig config's (`demos collect --model`)
    valid: bool = True               # False: the rig never let the operator try (no RUN, a late start)
    success: bool = False
    end_reason: str = ""
    first_success_s: float | None = None   # s after the start, the first frame of the judge's passing run
    frames: int = 0                  # predicted frames judged
    p_success_max: float = 0.0
    p_success_first: float = 0.0     # on the first frame (the untouched scene: should be low)
    episode_s: float = 0.0           # start to stop
    wall_s: float = 0.0              # the rig's launch to its exit (this seed's whole cost)
    modes: dict = field(default_factory=dict)   # status samples per mode during the episode
    actions: list = field(default_factory=list, repr=False)  # Prediction.action of each step (not logged)
    source_dir: str = field(default="", repr=False)   # where its collect.jsonl lies (not logged)
    deepest_mm: float | None = None  # wipe: the pad's deepest point below the board by the leader's pose
    felt_peak_nm: float = 0.0        # the largest felt torque (arm joints, beyond gravity)
    # The same demonstration in physics: its commands (the configurations the model stepped
    # with, Prediction.action) replayed in the seed's scene, judged by the task's success().
    physics_success: bool | None = None
    physics_marks_left: int | None = None
    note: str = ""

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("actions"), d.pop("source_dir")
        return d

    @property
    def condition(self) -> str:
        """The Q2 table's row: the feedback inside the model (and which model, where not the
        rig config's); "physics on|off" in physics."""
        if self.world != "learned":
            return f"{self.world} {self.feedback}"
        return f"{self.feedback} ({os.path.normpath(self.model)})" if self.model else self.feedback

    def line(self) -> str:
        verdict = "SUCCESS" if self.success else ("fail" if self.valid else "INVALID")
        first = f" first at {self.first_success_s:.1f} s" if self.first_success_s is not None else ""
        physics = "-" if self.physics_success is None else "success" if self.physics_success else "fail"
        if self.physics_marks_left is not None:
            physics += f" ({self.physics_marks_left} marks left)"
        deepest = f"deepest {self.deepest_mm:.1f} mm  " if self.deepest_mm is not None else ""
        return (f"seed {self.seed:5d}  {'' if self.world == 'learned' else self.world + '  '}"
                f"feedback {self.feedback:3s}  judge {verdict:7s}{first}  physics {physics}  "
                f"p_max {self.p_success_max:.2f} (first frame {self.p_success_first:.2f})  "
                f"{self.frames} frames  episode {self.episode_s:.1f} s  wall {self.wall_s:.0f} s  "
                f"{deepest}felt peak {self.felt_peak_nm:.2f} N·m  "
                f"[{self.end_reason}]{'  ' + self.note if self.note else ''}")


def summarize(attempts: list[Attempt]) -> dict:
    """Per condition: attempts, successes, successful demonstrations per minute (of episode
    time, and of wall time with the rig's start-up), attempts per success."""
    out = {}
    for condition in sorted({a.condition for a in attempts}):
        mine = [a for a in attempts if a.condition == condition]
        valid = [a for a in mine if a.valid]
        successes = sum(a.success for a in valid)
        physics = sum(bool(a.physics_success) for a in valid)
        episode_min = sum(a.episode_s for a in valid) / 60.0
        wall_min = sum(a.wall_s for a in mine) / 60.0
        out[condition] = {
            "attempts": len(valid), "invalid": len(mine) - len(valid), "successes": successes,
            "episode_min": round(episode_min, 3), "wall_min": round(wall_min, 3),
            "successes_per_episode_min": round(successes / episode_min, 3) if episode_min else 0.0,
            "successes_per_wall_min": round(successes / wall_min, 3) if wall_min else 0.0,
            "attempts_per_success": round(len(valid) / successes, 3) if successes else math.inf,
            "judge_void": sum(a.first_success_s is not None and a.first_success_s <= 0.5 for a in valid),
            "physics_successes": physics,
            "physics_successes_per_episode_min": round(physics / episode_min, 3) if episode_min else 0.0,
            "physics_successes_per_wall_min": round(physics / wall_min, 3) if wall_min else 0.0,
            "physics_attempts_per_success": round(len(valid) / physics, 3) if physics else math.inf,
        }
    return out


def read_attempts(directories) -> list[Attempt]:
    """Every attempt logged in the collect.jsonl files under these folders."""
    attempts = []
    for directory in directories:
        for log in sorted(Path(directory).rglob("collect.jsonl")):
            attempts += [Attempt(**json.loads(line), source_dir=str(log.parent))
                         for line in log.read_text().splitlines() if line.strip()]
    return attempts


def rejudge(attempt: Attempt, judge, contexts: Path | None = None) -> Attempt:
    """The attempt judged again by another judge, on the predicted frames its episode file
    recorded (<collect dir>/rigs/<episode>/<episode>.mcap); a judge that reads the episode's
    start (judge.JudgeScene) is told it from the seed's context episode in `contexts`."""
    from dataclasses import replace

    from hw_core.data.demos import read_demonstration
    from hw_core.policy.judge import scene_of_episode

    if not attempt.valid:
        return attempt
    demo = read_demonstration(Path(attempt.source_dir) / "rigs" / attempt.episode / f"{attempt.episode}.mcap")
    scene = None
    if judge.reads_scene:
        if contexts is None:
            raise CollectError(f"the {judge.cfg.task} judge reads each episode's start: give the context episodes")
        context = ensure_context(judge.cfg.task, attempt.seed, Path(contexts))   # made from the seed if missing
        scene = scene_of_episode(context, judge.cfg.task, judge.cfg.image_size)
    p = judge.probability(np.ascontiguousarray(demo.frame[..., ::-1]), scene)  # the judge reads BGR
    first = first_success(p, demo.t_s, judge.cfg.threshold, judge.cfg.hold_frames)
    return replace(attempt, success=first is not None, first_success_s=first, frames=len(p),
                   p_success_max=float(p.max()) if len(p) else 0.0, p_success_first=float(p[0]) if len(p) else 0.0)


def summary_table(summary: dict) -> str:
    """The Q2 table: one row per condition."""
    rows = ["| condition | attempts (invalid) | judge: successes, per episode-min, per wall-min, attempts/success "
            "| judge passed the untouched scene (≤ 0.5 s) | physics replay: successes, per episode-min, per wall-min, "
            "attempts/success |", "|---|---|---|---|---|"]
    for condition, s in summary.items():
        rows.append(f"| {condition} | {s['attempts']} ({s['invalid']}) | {s['successes']}, "
                    f"{s['successes_per_episode_min']:.2f}, {s['successes_per_wall_min']:.2f}, "
                    f"{s['attempts_per_success']:.2f} | {s['judge_void']} of {s['attempts']} | "
                    f"{s['physics_successes']}, {s['physics_successes_per_episode_min']:.2f}, "
                    f"{s['physics_successes_per_wall_min']:.2f}, {s['physics_attempts_per_success']:.2f} |")
    return "\n".join(rows)


def first_success(probabilities, times_s, threshold: float, hold: int = 1) -> float | None:
    """The time of the first frame of the first run of `hold` frames whose p(success) reaches
    the threshold (the judge's rule, judge.first_held: the run makes the success), or None.
    The run's first frame, not its last: a judge that passes the untouched scene is void
    (`judge_void`) whatever its hold."""
    from hw_core.policy.judge import first_held

    i = first_held(probabilities, threshold, hold)
    return None if i is None else float(list(times_s)[i - hold + 1])


def replay_in_physics(task: str, seed: int, actions) -> tuple[bool, int | None]:
    """(success, marks left) of these 10 Hz commands in the seed's physics scene: the ground
    truth of what the demonstration did (the judge only sees the model's frames)."""
    from hw_core.sim.follower import SimWorld
    from hw_core.sim.replay import commands_succeed

    with SimWorld(task) as world:
        succeeded = commands_succeed(world, seed, actions)
        left = world.task.marks_left() if hasattr(world.task, "marks_left") else None
    return succeeded, left


# ----------------------------------------------------------------------------- the rig
def ensure_context(task: str, seed: int, directory: Path) -> Path:
    """The seed's context episode (made once): the scene as the seed starts it."""
    path = Path(directory) / f"{task}_s{seed}_context.mcap"
    if not path.exists():
        from hw_core.sim.episodes import generate_context_episode
        from hw_core.sim.follower import SimWorld

        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.stem + ".partial.mcap")
        partial.unlink(missing_ok=True)
        with SimWorld(task) as world:
            generate_context_episode(world, seed, partial)
        os.replace(partial, path)
    return path


def hapticworld_command() -> list[str]:
    return [str(Path(sys.executable).parent / "hapticworld")]


class EpisodeMeasures:
    """Per-episode figures of what the operator did, from the leader's states: how deep the pad
    went below the board (forward kinematics of the leader's pose) and the largest felt torque."""

    def __init__(self, task: str, context: Path):
        from hw_core.robot.operators import WipeScene
        from hw_core.sim.ik import TcpIK
        from hw_core.sim.tasks.wipe import WipeTask

        self.ik = TcpIK()
        self.tip = WipeTask().tool.tip_offset
        self.surface_z = WipeScene.from_episode(context).surface_z if task == "wipe" else None
        self.deepest_m, self.felt_peak_nm, self._next_t = 0.0, 0.0, 0.0

    def update(self, t: float, q, tau) -> None:
        if t < self._next_t:  # 10 Hz is plenty
            return
        self._next_t = t + 0.1
        q = np.asarray(q, float)
        felt = np.asarray(tau, float) - self.ik.model.gravity(q)
        self.felt_peak_nm = max(self.felt_peak_nm, float(np.max(np.abs(felt[:7]))))
        if self.surface_z is not None:
            self.deepest_m = max(self.deepest_m, self.surface_z - float(self.ik.point(q, self.tip)[2]))


def _connect(transport_cfg, deadline: float):
    """A transport to the rig's hub, retried while the supervisor is still opening it."""
    from hw_core.transport import Transport, TransportError

    while True:
        try:
            return Transport(transport_cfg, "demo_driver")
        except TransportError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def _stop_rig(proc: subprocess.Popen, timeout_s: float = 40.0) -> None:
    """Ctrl-C (the supervisor stops the rig cleanly), then harder if it does not end."""
    for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        if proc.poll() is not None:
            return
        os.killpg(proc.pid, sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue


def collect_episode(task: str, seed: int, feedback_on: bool, out: Path, judge, contexts: Path,
                    hub: str = DEFAULT_HUB, cap_s: float = EPISODE_CAP_S, world: str = "learned",
                    model: Path | None = None) -> Attempt:
    """One seed's demonstration through the rig (see the module's docstring)."""
    import cv2

    from hw_core import topics
    from hw_core.config import load_task
    from hw_core.data.scene_start import read_scene_start
    from hw_core.policy.judge import scene_of_episode
    from schemas import EpisodeEvent

    launched = time.monotonic()
    name = episode_name(task, feedback_on, seed, world)
    attempt = Attempt(seed=seed, feedback="on" if feedback_on else "off", episode=name, world=world,
                      model=str(model) if model is not None else "")
    context = ensure_context(task, seed, contexts)
    start = read_scene_start(context, task)
    home = [float(v) for v in start.home]
    overrides = rig_overrides(context.resolve(), home, feedback_on, hub, world, task, seed, start.instruction,
                              None if model is None else Path(model).resolve())
    config = COLLECT_CONFIGS[task]
    cfg = load_task(config, overrides)
    rig_dir = Path(out) / "rigs" / name
    rig_dir.mkdir(parents=True, exist_ok=True)
    argv = hapticworld_command() + ["run", config, "--out", str(rig_dir), "--duration", "600"]
    argv += set_arguments(overrides)
    with open(rig_dir / "rig.log", "w") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
    transport = None
    try:
        transport = _connect(cfg.transport, time.monotonic() + 60.0)
        status_sub = transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=False)
        events = transport.publisher(topics.EPISODE_EVENT)
        status = None
        deadline = time.monotonic() + RUN_WAIT_S
        while time.monotonic() < deadline and proc.poll() is None:
            status = status_sub.latest() or status
            if status is not None and status.mode == "RUN" and events.has_subscribers:
                break
            time.sleep(0.05)
        else:
            attempt.valid = False
            attempt.end_reason = (f"the rig did not reach RUN in {RUN_WAIT_S:g} s (last mode "
                                  f"{status.mode if status else 'none'}: {status.reason if status else ''})"
                                  if proc.poll() is None else f"the rig exited with code {proc.returncode}")
            return attempt
        if status.feedback_enabled != feedback_on:
            raise CollectError(f"the rig's feedback is {status.feedback_enabled}, asked for {feedback_on}")
        predictions = transport.subscriber(topics.WORLD_PREDICTION, keep_all=True)
        leader = transport.subscriber(topics.LEADER_STATE, keep_all=True)
        settled, settled_by = ArmSettled(home), time.monotonic() + SETTLE_WAIT_S
        while not any(settled.update(time.monotonic(), state.q, state.enabled) for state in leader.drain()):
            if time.monotonic() > settled_by or proc.poll() is not None:
                attempt.valid = False
                attempt.end_reason = (f"the rig exited with code {proc.returncode}" if proc.poll() is not None else
                                      f"the leader did not hold the arm at home within {SETTLE_WAIT_S:g} s of RUN")
                return attempt
            time.sleep(0.02)
        watch = EpisodeWatch(home, cap_s=cap_s)
        measures = EpisodeMeasures(task, context)
        frames, times = [], []
        predictions.drain(), leader.drain()
        events.put(EpisodeEvent(kind="start", episode=name, note=f"seed {seed}, feedback "
                                                                f"{'on' if feedback_on else 'off'}"))
        started = time.monotonic()
        while True:
            now = time.monotonic() - started
            for state in leader.drain():
                watch.update(now, state.q)
                measures.update(now, state.q, state.tau)
            for p in predictions.drain():
                frames.append(p.frame)
                times.append(now)
                attempt.actions.append(list(p.action))
            status = status_sub.latest()
            if status is not None:
                attempt.modes[status.mode] = attempt.modes.get(status.mode, 0) + 1
            attempt.end_reason = watch.end_reason(now) or ""
            if attempt.end_reason:
                break
            time.sleep(0.02)
        images = [cv2.imdecode(np.frombuffer(f, np.uint8), cv2.IMREAD_COLOR) for f in frames]
        images = [i for i in images if i is not None]
        scene = scene_of_episode(context, task, judge.cfg.image_size) if judge.reads_scene else None
        probabilities = judge.probability(np.stack(images), scene) if images else np.zeros(0)
        attempt.frames = len(images)
        attempt.p_success_max = float(probabilities.max()) if len(probabilities) else 0.0
        attempt.p_success_first = float(probabilities[0]) if len(probabilities) else 0.0
        attempt.first_success_s = first_success(probabilities, times, judge.cfg.threshold, judge.cfg.hold_frames)
        attempt.success = attempt.first_success_s is not None
        attempt.deepest_mm = round(1000 * measures.deepest_m, 1) if measures.surface_z is not None else None
        attempt.felt_peak_nm = round(measures.felt_peak_nm, 3)
        if not watch.started_at_home:
            attempt.valid, attempt.note = False, "the operator had left home before the episode started"
        verdict = "success" if attempt.success else "fail"
        events.put(EpisodeEvent(kind=verdict, episode=name, note=f"success judge: p_max {attempt.p_success_max:.3f}"))
        time.sleep(0.3)  # the mark is logged before the stop
        events.put(EpisodeEvent(kind="stop", episode=name, note=""))
        attempt.episode_s = round(time.monotonic() - started, 2)
        time.sleep(1.0)  # the logger finishes the file
        return attempt
    finally:
        if transport is not None:
            transport.close()
        _stop_rig(proc)
        attempt.wall_s = round(time.monotonic() - launched, 1)
