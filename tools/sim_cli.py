"""`hapticworld sim ...`: the simulated OpenArm world (MuJoCo).

    hapticworld sim play --task wipe --episodes N --seed S --out DIR [--duration 20]

generates N episodes of scripted task-free play (~20 s each at 10 Hz, faster than real time)
as MCAP files in the format of a real phase-1 recording: DIR/<task>_s<S>_e<index>.mcap.
The same task, seed and index give the same episode. A progress bar goes to stderr.

    hapticworld sim replay EPISODE.mcap... --out DIR [--without-objects | --rearranged [--rearrange-version V]]

replays each simulated episode's recorded commands in its own scene from its seed (with
--without-objects: the scene without the task's objects, the free-motion torque; with
--rearranged: among the objects moved after the reset, so that the same commands meet
another scene) and writes DIR/<episode file name>, on the original's clock
(hw_core/sim/replay.py).

    hapticworld sim context --task wipe --seed 0 --out FILE.mcap [--duration 2]

writes one context episode for the learned predictor ([inference.learned] context_episode):
the scene reset from the seed itself, so the arm starts where the physics predictor with that
seed starts it (a task config's `home`), and held there for --duration seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

USAGE_ERROR = 2
TASK_NAMES = ("wipe", "box_pivot", "kettlebell", "microwave")  # hw_core.sim.tasks.TASK_NAMES (not imported: fast --help)
PLAY_VERSIONS, PLAY_VERSION = (1, 2), 2  # hw_core.sim.play's (not imported: fast --help; a test holds them equal)
REARRANGE_VERSIONS, REARRANGE_VERSION = (1, 2), 2  # hw_core.sim.tasks.base's, likewise


class ProgressBar:
    """One line on stderr, rewritten in place on a terminal; a line per episode otherwise."""

    def __init__(self, total: int, stream=None, width: int = 30):
        self.total, self.width = total, width
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.began = time.perf_counter()

    def show(self, done: int, note: str = "") -> None:
        elapsed = time.perf_counter() - self.began
        eta = elapsed / done * (self.total - done) if done else 0.0
        filled = int(self.width * done / max(1, self.total))
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {done}/{self.total} episodes "
                f"{elapsed:6.1f} s, eta {eta:6.1f} s {note}")
        if self.tty:
            self.stream.write("\r" + line)
            if done == self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def play_command(args) -> int:
    if args.episodes < 1:
        print("hapticworld sim play: error: --episodes must be >= 1", file=sys.stderr)
        return USAGE_ERROR
    if not 0.1 <= args.duration <= 3600:
        print("hapticworld sim play: error: --duration must be in [0.1, 3600] s", file=sys.stderr)
        return USAGE_ERROR
    from hw_core.sim.episodes import episode_name, episode_seed, generate_episode
    from hw_core.sim.follower import SimWorld
    from schemas.base import SchemaError

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [episode_name(args.task, args.seed, args.first_index + i) for i in range(args.episodes)]
    taken = [n for n in names if (out / f"{n}.mcap").exists()]
    if taken:
        print(f"hapticworld sim play: error: {out / taken[0]}.mcap exists (episodes are never overwritten; "
              f"choose another --out, --seed or --first-index)", file=sys.stderr)
        return USAGE_ERROR
    began = time.perf_counter()
    bar = ProgressBar(args.episodes)
    bar.show(0)
    successes, contact = 0, 0.0
    with SimWorld(args.task) as world:
        for i, name in enumerate(names):
            index = args.first_index + i
            try:
                summary = generate_episode(world, episode_seed(args.seed, index), out / f"{name}.mcap",
                                           duration_s=args.duration, episode=name, play_version=args.play_version)
            except SchemaError as exc:
                # Every recorded value is checked against its message's range: one out of it is
                # a state the simulation should never reach (an object that fell through the floor).
                print(f"\nhapticworld sim play: error: episode {name} recorded a value outside its message's "
                      f"range ({exc}): the simulation left its valid states, a bug; please report it with this "
                      f"command. Not written; the {i} episode(s) before it are in {out} (--first-index {index + 1} "
                      f"goes on after it)", file=sys.stderr)
                return 1
            successes += summary.success
            contact += summary.contact_fraction
            bar.show(i + 1, f"({name}: {summary.wall_s:.1f} s, {'success' if summary.success else 'no success'})")
    wall = time.perf_counter() - began
    simulated = args.episodes * args.duration
    print(f"wrote {args.episodes} {args.task} episodes to {out}: {simulated:.0f} s of play in {wall:.1f} s "
          f"({simulated / wall:.1f}x real time), contact {100 * contact / args.episodes:.0f} % of steps, "
          f"{successes} ended in success")
    return 0


def context_command(args) -> int:
    if not 1.0 <= args.duration <= 60:
        print("hapticworld sim context: error: --duration must be in [1, 60] s (the learned predictor "
              "reads the first 9 steps at 10 Hz)", file=sys.stderr)
        return USAGE_ERROR
    out = Path(args.out)
    if out.suffix != ".mcap":
        print(f"hapticworld sim context: error: --out {out}: give a file name ending in .mcap", file=sys.stderr)
        return USAGE_ERROR
    if out.exists():
        print(f"hapticworld sim context: error: {out} exists (episodes are never overwritten)", file=sys.stderr)
        return USAGE_ERROR
    import numpy as np

    from hw_core.sim.episodes import generate_context_episode
    from hw_core.sim.follower import SimWorld

    out.parent.mkdir(parents=True, exist_ok=True)
    with SimWorld(args.task) as world:
        summary = generate_context_episode(world, args.seed, out, duration_s=args.duration)
        start = np.round(world.reset(args.seed).q, 4).tolist()
    print(f"wrote {out}: {summary.task} seed {args.seed}, {summary.steps} steps holding the start pose "
          f"{start} ({out.stat().st_size / 1000:.0f} kB, {summary.wall_s:.1f} s)")
    return 0


def replay_command(args) -> int:
    from hw_core.sim.replay import (FREE_MOTION, REARRANGED, WITH_OBJECTS, ReplayError, check_replayable,
                                    read_recorded, replay_episode, world_for)

    out = Path(args.out)
    if args.without_objects and args.rearranged:
        print("hapticworld sim replay: error: --without-objects and --rearranged exclude each other "
              "(choose one scene)", file=sys.stderr)
        return USAGE_ERROR
    if args.rearrange_version is not None and not args.rearranged:
        print("hapticworld sim replay: error: --rearrange-version says how a --rearranged replay moves the "
              "objects; add --rearranged or drop it", file=sys.stderr)
        return USAGE_ERROR
    rearrange_version = REARRANGE_VERSION if args.rearrange_version is None else args.rearrange_version
    sources = [Path(p) for p in args.episodes]
    names = [s.name for s in sources]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        print(f"hapticworld sim replay: error: {', '.join(twice[:3])} given from more than one folder: a replay "
              f"keeps its episode's file name, so replay each folder into its own --out", file=sys.stderr)
        return USAGE_ERROR
    for source in sources:
        if not source.is_file():
            print(f"hapticworld sim replay: error: {source}: no such episode file", file=sys.stderr)
            return USAGE_ERROR
        target = out / source.name
        if target.exists():
            print(f"hapticworld sim replay: error: {target} exists (episodes are never overwritten; choose "
                  f"another --out)", file=sys.stderr)
            return USAGE_ERROR
        if target.resolve() == source.resolve():
            print(f"hapticworld sim replay: error: --out {out} is the episode's own folder", file=sys.stderr)
            return USAGE_ERROR
        try:
            check_replayable(source)    # before any is written: a probe or non-sim episode stops none half-way
        except ReplayError as exc:
            print(f"hapticworld sim replay: error: {exc}", file=sys.stderr)
            return USAGE_ERROR
    mode = FREE_MOTION if args.without_objects else REARRANGED if args.rearranged else WITH_OBJECTS
    said = {FREE_MOTION: "free motion (objects left out)", REARRANGED: "among the objects rearranged",
            WITH_OBJECTS: "with the objects"}[mode]
    bar = ProgressBar(len(sources))
    bar.show(0)
    worlds = {}
    try:
        for i, source in enumerate(sources):
            recorded = read_recorded(source)
            key = (recorded.task, json.dumps(recorded.settings, sort_keys=True))
            if key not in worlds:
                worlds[key] = world_for(recorded, mode, rearrange_version)
            summary = replay_episode(recorded, out / source.name, mode, world=worlds[key],
                                     rearrange_version=rearrange_version)
            bar.show(i + 1, f"({source.name}: {summary.steps} steps, {said}, torque vs the episode replayed: "
                            f"RMS {summary.torque_difference_rms_nm:.3g} N·m, max {summary.torque_difference_max_nm:.3g} N·m)")
    except (ReplayError, ValueError) as exc:
        print(f"hapticworld sim replay: error: {exc}", file=sys.stderr)
        return USAGE_ERROR
    finally:
        for world in worlds.values():
            world.close()
    print(f"replayed {len(sources)} episode(s) {said} into {out}")
    return 0


def register(subparsers) -> None:
    sim = subparsers.add_parser("sim", help="the simulated OpenArm world (MuJoCo): play data, replays")
    sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    play = sub.add_parser("play", help="generate scripted play episodes (MCAP)", description=__doc__,
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    play.add_argument("--task", choices=TASK_NAMES, required=True)
    play.add_argument("--episodes", type=int, default=1, metavar="N")
    play.add_argument("--seed", type=int, default=0, metavar="S")
    play.add_argument("--out", required=True, metavar="DIR")
    play.add_argument("--duration", type=float, default=20.0, metavar="SECONDS", help="per episode (default 20)")
    play.add_argument("--first-index", type=int, default=0, metavar="I",
                      help="index of the first episode (to extend a run)")
    play.add_argument("--play-version", type=int, choices=PLAY_VERSIONS, default=PLAY_VERSION, metavar="V",
                      help=f"the scripted play's version (default {PLAY_VERSION}; 1: the play of data made "
                           f"before pushes beside objects were added, as models/tiny4's training data)")
    play.set_defaults(func=play_command)
    replay = sub.add_parser("replay", help="replay episodes' commands in their scene, or without its objects "
                                           "(the free-motion torque)", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_argument("episodes", nargs="+", metavar="EPISODE.mcap", help="simulated episodes (sim play)")
    replay.add_argument("--out", required=True, metavar="DIR", help="where the replays go (same file names)")
    replay.add_argument("--without-objects", action="store_true",
                        help="leave the task's objects out: the free-motion replay (contact torque = "
                             "measured − its torque)")
    replay.add_argument("--rearranged", action="store_true",
                        help="move the task's objects after the reset (the board or box aside, the kettlebells "
                             "swapped round, the microwave back past the fingers): the same commands in another scene")
    replay.add_argument("--rearrange-version", type=int, choices=REARRANGE_VERSIONS, default=None, metavar="V",
                        help=f"with --rearranged: how the objects move (default {REARRANGE_VERSION}; 1: every object "
                             f"out of the way, as models/tiny4r's data; 2: also half of the boxes beside the push's "
                             f"path and half of the microwave doors held open where the closed door stood)")
    replay.set_defaults(func=replay_command)
    context = sub.add_parser("context", help="a context episode for the learned predictor: the arm held where "
                                             "the seed starts it (the physics predictor's start pose)",
                             description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    context.add_argument("--task", choices=TASK_NAMES, required=True)
    context.add_argument("--seed", type=int, default=0, metavar="S", help="as [inference.physics] seed (default 0)")
    context.add_argument("--out", required=True, metavar="FILE.mcap")
    context.add_argument("--duration", type=float, default=2.0, metavar="SECONDS", help="default 2")
    context.set_defaults(func=context_command)
