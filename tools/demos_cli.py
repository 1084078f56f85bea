"""`hapticworld demos …`: recorded demonstrations (one MCAP episode each) → a policy training set.

    hapticworld demos list DIR [--json]
    hapticworld demos export DIR --format npz|lerobot --out OUT [--label success|fail|any] [--force]
                             [--kind auto|demos|play]
    hapticworld demos collect --task wipe|microwave|box_pivot|kettlebell --feedback on|off --episodes N --seed S --out DIR [--judge FILE]
                              [--world learned|physics]
    hapticworld demos summary DIR [DIR …]      the Q2 table of the collect.jsonl files under DIRs

`--kind play` (or `auto` on a folder without demonstrations) exports play data (measured joint
states, commands and camera images) as a LeRobot dataset; `demos` the demonstrations.

The layout of the exports is in docs/demos.md; the logic in hw_core/data/demos.py. `collect`
records demonstrations by the feeling operator through the rig, one episode per seed
(hw_core/policy/demo_collection.py; docs/policies.md, Q2).
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from hw_core.data.demos import FORMATS, DemoError, find_episodes, read_demonstration, summarize
from hw_core.policy.demo_collection import COLLECT_CONFIGS


def register(subparsers) -> None:
    demos = subparsers.add_parser(
        "demos", help="list recorded demonstrations and export them as a training set",
        description="Demonstrations recorded inside the model (one MCAP episode each): list them, "
                    "export them as npz or as a LeRobot dataset (docs/demos.md).")
    commands = demos.add_subparsers(dest="demos_command", required=True, metavar="COMMAND")

    ls = commands.add_parser("list", help="episode, duration, steps, success label, feedback-on fraction")
    ls.add_argument("dir", type=Path, metavar="DIR", help="a run directory or any folder of .mcap episodes")
    ls.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    ls.set_defaults(func=list_command)

    ex = commands.add_parser("export", help="write the demonstrations of DIR as a training set")
    ex.add_argument("dir", type=Path, metavar="DIR", help="a run directory or any folder of .mcap episodes")
    ex.add_argument("--format", required=True, choices=FORMATS, help="npz files or a LeRobot dataset (format v3.0)")
    ex.add_argument("--out", required=True, type=Path, metavar="OUT", help="the export's directory")
    ex.add_argument("--label", choices=("any", "success", "fail", "labelled"), default="any",
                    help="export only episodes with this success label (default: all)")
    ex.add_argument("--fps", type=float, default=10.0, help="the world-step rate (LeRobot's fps)")
    ex.add_argument("--force", action="store_true", help="write into an OUT that is not empty")
    ex.add_argument("--kind", choices=("auto", "demos", "play"), default="auto",
                    help="demos: the demonstrations of DIR; play: its play data (LeRobot format only); "
                         "auto (default): demos if DIR holds any, else play")
    ex.set_defaults(func=export_command)

    co = commands.add_parser("collect", help="record demonstrations by the feeling operator through the rig, "
                                             "one episode per seed, judged by the success judge")
    co.add_argument("--task", required=True, choices=tuple(COLLECT_CONFIGS),
                    help="the task (its rig: configs/tasks/<task>_demos.toml)")
    co.add_argument("--feedback", required=True, choices=("on", "off"), help="haptic feedback during collection")
    co.add_argument("--world", choices=("learned", "physics"), default="learned",
                    help="inside the task's world model (default), or in the MuJoCo scene itself: the "
                         "physics predictor in its place (demonstrations 'on the robot')")
    co.add_argument("--episodes", type=int, default=5, metavar="N", help="episodes, one per seed (default 5)")
    co.add_argument("--seed", type=int, default=100, metavar="S", help="seeds S, S+1, … (training seeds; default 100)")
    co.add_argument("--out", required=True, type=Path, metavar="DIR", help="the rigs' run directories and collect.jsonl")
    co.add_argument("--judge", type=Path, metavar="FILE", help="the success judge (default: the task's shipped one)")
    co.add_argument("--model", type=Path, metavar="M.pt",
                    help="the learned world: this world model instead of the rig config's (e.g. a vision-only "
                         "one, `train dynamics --no-torque-head`: it predicts no torque, so nothing is felt)")
    co.add_argument("--contexts", type=Path, default=Path("runs/contexts"), metavar="DIR",
                    help="where the seeds' context episodes are made (default runs/contexts)")
    co.add_argument("--hub", default=None, metavar="ENDPOINT", help="the rig's zenoh hub (default tcp/127.0.0.1:7561)")
    co.set_defaults(func=collect_command)

    su = commands.add_parser("summary", help="the Q2 table (per condition) of the collect.jsonl files under DIRs")
    su.add_argument("dirs", nargs="+", type=Path, metavar="DIR")
    su.add_argument("--json", action="store_true", help="the summary as JSON")
    su.add_argument("--judge", type=Path, metavar="FILE",
                    help="judge the recorded predicted frames again with this judge (default: the verdicts logged)")
    su.add_argument("--contexts", type=Path, default=Path("runs/contexts"), metavar="DIR",
                    help="the seeds' context episodes, for a judge that reads each episode's start "
                         "(kettlebell's; default runs/contexts, as collect)")
    su.set_defaults(func=summary_command)


def _fail(what: str, error: Exception) -> int:
    print(f"hapticworld demos {what}: error: {error}", file=sys.stderr)
    return 1


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def list_command(args) -> int:
    try:
        paths = find_episodes(args.dir)
    except DemoError as exc:
        return _fail("list", exc)
    rows = []
    for path in paths:
        try:
            rows.append(summarize(path))
        except DemoError as exc:
            _note(f"skipped {exc}")
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=2))
        return 0
    if not rows:
        print(f"no demonstrations under {args.dir} (episodes with /world/prediction)")
        return 0
    width = max(len("episode"), *(len(r.episode_id) for r in rows))
    told = any(r.instruction for r in rows)
    print(f"{'episode':<{width}}  {'duration':>9}  {'steps':>6}  {'label':<8}  {'feedback on':>11}"
          + ("  instruction" if told else ""))
    for r in rows:
        flag = "" if r.complete else "  (incomplete: hapticworld mcap recover)"
        print(f"{r.episode_id:<{width}}  {r.duration_s:8.1f}s  {r.steps:6d}  {r.label or '-':<8}  "
              f"{r.feedback_on_fraction:10.0%}" + (f"  {r.instruction or '-'}" if told else "") + flag)
    labelled = sum(1 for r in rows if r.label)
    print(f"{len(rows)} demonstrations, {sum(r.steps for r in rows)} steps, {labelled} labelled")
    return 0


def _wanted(label: str, choice: str) -> bool:
    return choice == "any" or (choice == "labelled" and bool(label)) or label == choice


def export_command(args) -> int:
    from hw_core.data.demos import export

    if args.out.exists() and any(args.out.iterdir()) and not args.force:
        return _fail("export", DemoError(f"{args.out} is not empty; choose another --out or pass --force"))
    try:
        paths = find_episodes(args.dir)
    except DemoError as exc:
        return _fail("export", exc)
    kind = args.kind if args.kind != "auto" else _kind_of(paths)
    if kind == "play":
        return _export_play(args, paths)
    demos = []
    for path in paths:
        try:
            demo = read_demonstration(path)
        except DemoError as exc:
            _note(f"skipped {exc}")
            continue
        if _wanted(demo.label, args.label):
            demos.append(demo)
    if not demos:
        return _fail("export", DemoError(f"no demonstrations under {args.dir} match --label {args.label}"))
    try:
        export(demos, args.out, args.format, fps=args.fps)
    except DemoError as exc:
        return _fail("export", exc)
    steps = sum(d.steps for d in demos)
    print(f"exported {len(demos)} demonstrations ({steps} steps) as {args.format} to {args.out}")
    return 0


def _kind_of(paths: list[Path]) -> str:
    """demos if any episode holds predictions, else play."""
    from hw_core.data.demos import is_demonstration
    from hw_core.data.episode_reader import EpisodeReadError, read_episode

    for path in paths:
        try:
            if is_demonstration(read_episode(path)):
                return "demos"
        except EpisodeReadError:
            continue
    return "play"


def _export_play(args, paths: list[Path]) -> int:
    from hw_core.data.episode_reader import EpisodeReadError, read_episode
    from hw_core.data.play_export import PlayExportError, export_play, is_play

    if args.format != "lerobot":
        return _fail("export", DemoError(f"play data exports as --format lerobot only (npz holds "
                                         f"demonstrations, and {args.dir} has none)"))
    if args.label != "any":
        return _fail("export", DemoError("--label selects demonstrations; play data has no success label"))
    play = []
    for path in paths:
        try:
            if is_play(read_episode(path)):
                play.append(path)
            else:
                _note(f"skipped {path}: no /follower/state (not play data)")
        except EpisodeReadError as exc:
            _note(f"skipped {exc}")
    if not play:
        return _fail("export", DemoError(f"no play episodes (with /follower/state) under {args.dir}"))
    try:
        info = export_play(play, args.out, fps=args.fps)
    except PlayExportError as exc:
        return _fail("export", exc)
    cams = [k.removeprefix("observation.images.") for k, f in info["features"].items() if f["dtype"] == "image"]
    print(f"exported {info['total_episodes']} play episodes ({info['total_frames']} frames at {info['fps']:g} Hz, "
          f"cameras {', '.join(cams)}) as a LeRobot v3.0 dataset to {args.out}")
    return 0


def collect_command(args) -> int:
    from hw_core.policy import demo_collection as dc
    from hw_core.policy.judge import JudgeFileError, load_judge, missing_judge_message, shipped_judge_path

    if not 1 <= args.episodes <= 1000:
        print("hapticworld demos collect: error: --episodes must be in 1 … 1000", file=sys.stderr)
        return 2
    seeds = dc.episode_seeds(args.seed, args.episodes)
    held_out = dc.held_out_seeds(args.task, seeds)
    if held_out:
        print(f"hapticworld demos collect: error: seeds {held_out} are development or test seeds "
              f"(hw_core/model/seeds.py): demonstrations are training data; choose another --seed", file=sys.stderr)
        return 2
    if args.model is not None:
        if args.world != "learned":
            print(f"hapticworld demos collect: error: --model is the learned world's model; "
                  f"--world {args.world} has none", file=sys.stderr)
            return 2
        if not args.model.is_file():
            print(f"hapticworld demos collect: error: --model {args.model}: no such file "
                  f"(a world model's model.pt, e.g. models/tiny4/model.pt)", file=sys.stderr)
            return 2
    judge_path = args.judge or shipped_judge_path(args.task, getattr(args, "model", None))
    if not Path(judge_path).is_file():
        print(f"hapticworld demos collect: error: {missing_judge_message(args.task, judge_path)}", file=sys.stderr)
        return 2
    try:
        judge, _ = load_judge(judge_path)
    except JudgeFileError as exc:
        return _fail("collect", exc)
    if judge.cfg.task != args.task:
        print(f"hapticworld demos collect: error: {judge_path} judges {judge.cfg.task!r}, not {args.task!r}: "
              f"pass the {args.task} judge (models/judges/{args.task}/judge.pt)", file=sys.stderr)
        return 2
    import torch

    torch.set_num_threads(1)  # the rig needs the cores more than the judge's batch does
    args.out.mkdir(parents=True, exist_ok=True)
    feedback_on = args.feedback == "on"
    log = args.out / "collect.jsonl"
    print(f"collecting {args.episodes} {args.task} demonstrations in the {args.world} world"
          f"{f' of {args.model}' if args.model else ''}, feedback {args.feedback}, seeds "
          f"{seeds[0]}…{seeds[-1]}, judge {judge_path}; one line per episode, JSON in {log}", flush=True)
    attempts = []
    for seed in seeds:
        try:
            attempt = dc.collect_episode(args.task, seed, feedback_on, args.out, judge, args.contexts,
                                         hub=args.hub or dc.DEFAULT_HUB, world=args.world, model=args.model)
        except KeyboardInterrupt:
            print("interrupted: the figures below are of the episodes done", flush=True)
            break
        if attempt.valid and attempt.actions:  # after the rig has stopped: it needs no core now
            attempt.physics_success, attempt.physics_marks_left = dc.replay_in_physics(args.task, seed, attempt.actions)
        attempts.append(attempt)
        print(attempt.line(), flush=True)
        with log.open("a") as f:
            f.write(json.dumps(attempt.as_dict()) + "\n")
    summary = dc.summarize(attempts)
    print(json.dumps(summary), flush=True)
    return 0


def summary_command(args) -> int:
    from hw_core.policy import demo_collection as dc

    attempts = dc.read_attempts(args.dirs)
    if not attempts:
        print(f"hapticworld demos summary: error: no collect.jsonl under {', '.join(map(str, args.dirs))}",
              file=sys.stderr)
        return 1
    if args.judge:
        from hw_core.policy.judge import load_judge

        judge, _ = load_judge(args.judge)
        attempts = [dc.rejudge(a, judge, args.contexts) for a in attempts]
    summary = dc.summarize(attempts)
    print(json.dumps(summary) if args.json else dc.summary_table(summary))
    return 0
