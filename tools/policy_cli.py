"""`hapticworld train policy …` and `hapticworld eval policy …`: the ACT policy (hw_core/policy).

    hapticworld train policy --data DIR --out DIR [--steps N] [--resume CKPT] [--image-only] [--device D]
                             [--config small|tiny] [--batch-size B] [--lr LR] [--label any|success]
                             [--action-mode delta|absolute] [--shift-px P] [--instruction-film]
    hapticworld eval policy [--policy CKPT] --world physics|learned --task T [--trials 20] [--seed S] [--json]
                            [--model M.pt] [--judge J.pt]
    hapticworld train judge --task T [--out DIR] [--seed S] [--episodes N] [--steps N] [--resume CKPT]
    hapticworld eval policy-tables DIR [--plots DIR] [--json]     Q3 / Q4 from saved eval policy --json runs
    hapticworld eval judge --task T [--judge J.pt] [--seed S] [--episodes N] [--model M.pt | --no-model] [--json]
    hapticworld eval judge-hold FILE|DIR ... [--holds 1,2,3] [--json]   the judge's episode rule against the replays

The success judge (`train judge`, `eval judge`: hw_core/policy/judge*.py) is what says
"success" inside the learned world. `train` and `eval` are the world model's parsers (tools/model_cli.py), whose first argument is
a stage or a folder; as `eval probe` does (tools/probe_cli.py), `register` hands the arguments
after `train policy|judge` / `eval policy|judge` to the parsers here.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _error(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def cmd_train_policy(args) -> int:
    prog = "hapticworld train policy"
    from hw_core.model.device import DeviceError
    from hw_core.policy.checkpoint import PolicyFileError
    from hw_core.policy.config import PolicyConfigError, TrainConfig, get_policy_config
    from hw_core.policy.data import PolicyDataError
    from hw_core.policy.train import PolicyTrainingError, train_policy

    if args.resume and (args.image_only or args.config or args.action_mode or args.shift_px is not None
                        or args.instruction_film):
        return _error(prog, "--image-only, --config, --action-mode, --shift-px and --instruction-film come from "
                            "the checkpoint on --resume")
    if args.shift_px is not None and not 0 <= args.shift_px <= 8:
        return _error(prog, f"--shift-px must be within [0, 8] pixels, not {args.shift_px}")
    train_cfg = TrainConfig()
    for key in ("steps", "batch_size", "lr", "checkpoint_every", "shift_px"):
        if getattr(args, key) is not None:
            setattr(train_cfg, key, getattr(args, key))
    if train_cfg.steps < 1 or train_cfg.batch_size < 1 or train_cfg.checkpoint_every < 1:
        return _error(prog, "--steps, --batch-size and --checkpoint-every must be ≥ 1")
    if args.threads is not None:
        import torch

        torch.set_num_threads(max(1, args.threads))
    try:
        overrides = {"image_only": args.image_only, "instruction_film": args.instruction_film,
                     **({"action_mode": args.action_mode} if args.action_mode else {})}
        cfg = None if args.resume else get_policy_config(args.config or "small", **overrides)
        out = args.out or Path("runs/policy") / ((cfg.name if cfg else "resumed") + ("_image_only" if args.image_only else ""))
        path = train_policy(args.data, out, cfg, train_cfg, resume=args.resume, device=args.device,
                            label=args.label, log=lambda m: print(m, file=sys.stderr, flush=True))
        if args.ship:
            from hw_core.policy.checkpoint import ship_policy

            print(f"shipped copy (no optimiser state, float16 weights): {ship_policy(path, args.ship)}",
                  file=sys.stderr, flush=True)
    except (PolicyConfigError, PolicyDataError, PolicyTrainingError, PolicyFileError, DeviceError) as exc:
        return _error(prog, str(exc))
    return 0


def cmd_eval_policy(args) -> int:
    prog = "hapticworld eval policy"
    from hw_core.policy.checkpoint import PolicyFileError
    from hw_core.policy.evaluate import PolicyEvalError, evaluate_policy, learned_world_files
    from hw_core.policy.judge import JudgeFileError

    from hw_core.policy.checkpoint import shipped_policy_path

    if args.full_rollouts and args.world != "learned":
        return _error(prog, "--full-rollouts is for --world learned (a physics trial ends at its own success())")
    if args.policy is None:
        args.policy = shipped_policy_path(args.task)
        if not args.policy.is_file():
            return _error(prog, f"no shipped policy for task {args.task!r} ({args.policy}): name one with "
                                f"--policy CKPT (hapticworld train policy writes <out>/policy.pt)")
    successes = trials = replayed = 0
    try:
        if args.world == "learned":      # resolved once: the trials run them, the summary names them
            args.model, args.judge = learned_world_files(args.task, args.model, args.judge)
        for result in evaluate_policy(args.policy, args.task, world=args.world, trials=args.trials,
                                      seed=args.seed, max_steps=args.max_steps, device=args.device,
                                      threads=args.threads, model=args.model, judge=args.judge,
                                      full_rollouts=args.full_rollouts):
            trials += 1
            successes += result.success
            replayed += bool(result.replay_success)
            if args.json:
                print(json.dumps(result.as_dict()), flush=True)
            else:
                outcome = (f"success at step {result.success_step} ({result.success_step / 10:.1f} s)"
                           if result.success else f"fail ({result.steps} steps)")
                replay = ("" if result.replay_success is None else
                          f"  its commands in physics: {'success' if result.replay_success else 'fail'}")
                told = f" ({result.instruction})" if result.instruction else ""
                print(f"trial {result.trial + 1}/{args.trials} seed {result.seed}{told}: {outcome}{replay}  "
                      f"[{result.wall_s:.1f} s]", flush=True)
    except (PolicyEvalError, PolicyFileError, JudgeFileError) as exc:
        return _error(prog, str(exc))
    summary = {"summary": True, "task": args.task, "world": args.world, "policy": str(args.policy),
               "seed": args.seed, "max_steps": args.max_steps, "trials": trials, "successes": successes,
               "success_rate": successes / trials if trials else 0.0}
    if args.world == "learned":
        summary["replay_successes"] = replayed   # the in-model commands replayed in physics
        summary["full_rollouts"] = args.full_rollouts
        summary["model"], summary["judge"] = str(args.model), str(args.judge)
    print(json.dumps(summary) if args.json else
          f"{args.task} in {args.world}: {successes}/{trials} successes (seed {args.seed})"
          + (f"; their commands in physics: {replayed}/{trials}" if args.world == "learned" else ""), flush=True)
    return 0


def build_train_parser() -> argparse.ArgumentParser:
    from hw_core.policy.config import ACTION_MODES

    p = argparse.ArgumentParser(prog="hapticworld train policy",
                                description="train the ACT policy (docs/policies.md) on a folder of episodes")
    p.add_argument("--data", required=True, type=Path, metavar="DIR",
                   help="play or demonstration episodes (*.mcap), or a `demos export` folder (npz or LeRobot)")
    p.add_argument("--out", type=Path, metavar="DIR", help="where policy.pt goes (default runs/policy/<config>)")
    p.add_argument("--steps", type=int, metavar="N", help="optimiser steps in all (default 20000)")
    p.add_argument("--resume", type=Path, metavar="CKPT", help="continue from a policy.pt to --steps in all")
    p.add_argument("--image-only", action="store_true", help="the image-only variant: no torque input")
    p.add_argument("--instruction-film", action="store_true",
                   help="for episodes told different things: the instruction also FiLMs the image encoder")
    p.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    p.add_argument("--config", choices=("small", "tiny"), help="model size (default small)")
    p.add_argument("--action-mode", choices=ACTION_MODES,
                   help="what the policy predicts: each command's offset from the command in force (delta, "
                        "the default) or the commands themselves (absolute, the first shipped policies')")
    p.add_argument("--batch-size", type=int, metavar="B")
    p.add_argument("--lr", type=float, metavar="LR")
    p.add_argument("--checkpoint-every", type=int, metavar="N")
    p.add_argument("--shift-px", type=int, metavar="P", help="shift each training frame by up to P pixels each "
                                                            "way (augmentation; default 0: none)")
    p.add_argument("--threads", type=int, metavar="N", help="torch threads (default: torch's own)")
    p.add_argument("--ship", type=Path, metavar="FILE", help="also write a copy to ship (no optimiser state, "
                                                             "float16 weights), e.g. models/policies/<task>/policy.pt")
    p.add_argument("--label", choices=("any", "success"), default="any",
                   help="success: only demonstrations marked success (default any)")
    p.set_defaults(func=cmd_train_policy)
    return p


def build_eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hapticworld eval policy",
                                description="trials of a policy from seeded starts, judged by the task's success")
    p.add_argument("--policy", type=Path, metavar="CKPT",
                   help="a policy.pt (default: the task's shipped one, models/policies/<task>/policy.pt)")
    p.add_argument("--world", choices=("physics", "learned"), default="physics")
    p.add_argument("--task", required=True, choices=("wipe", "box_pivot", "kettlebell", "microwave"))
    p.add_argument("--trials", type=int, default=20, metavar="N", help="default 20")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="the trials' starts are drawn from it")
    p.add_argument("--max-steps", type=int, default=200, metavar="N", help="rollout cap (default and most: 200 = 20 s)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, metavar="N", help="torch threads for the policy (default 1)")
    p.add_argument("--full-rollouts", action="store_true",
                   help="--world learned: run every trial to the cap (the judge's first success is still the "
                        "verdict), so that the replay of its commands in physics covers the whole rollout")
    p.add_argument("--json", action="store_true", help="one JSON line per trial, then a summary line")
    p.add_argument("--model", type=Path, metavar="M.pt", help="--world learned: the world model (default: the "
                                                            "task's shipped one, models/*/README.md)")
    p.add_argument("--judge", type=Path, metavar="J.pt", help="--world learned: the success judge (default "
                                                            "models/judges/<task>/judge.pt, or judge_<model>.pt "
                                                            "where one is shipped for the world model)")
    p.set_defaults(func=cmd_eval_policy)
    return p


# ----------------------------------------------------------------------------- the success judge
def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(max(1, threads))


def cmd_train_judge(args) -> int:
    prog = "hapticworld train judge"
    from hw_core.model.device import DeviceError
    from hw_core.model.seeds import seed_role
    from hw_core.policy.judge import CONFIGS, JudgeFileError
    from hw_core.model.world_model import ModelFileError
    from hw_core.policy.judge_data import JudgeDataError, cached_frames, with_model_rollouts, with_model_view
    from hw_core.policy.judge_train import JudgeTrainConfig, JudgeTrainingError, ship, train_judge

    role = seed_role(args.task, args.seed)
    if role != "train":
        return _error(prog, f"seed {args.seed} is a {role} seed of {args.task!r} (hw_core/model/seeds.py): a judge "
                            f"trains on training seeds only; score it on this one with hapticworld eval judge")
    if args.resume and args.config:
        return _error(prog, "--config comes from the checkpoint on --resume")
    train_cfg = JudgeTrainConfig()
    for key in ("steps", "batch_size", "lr", "checkpoint_every"):
        if getattr(args, key) is not None:
            setattr(train_cfg, key, getattr(args, key))
    if train_cfg.steps < 1 or train_cfg.batch_size < 2 or train_cfg.checkpoint_every < 1 or args.episodes < 2:
        return _error(prog, "--steps and --checkpoint-every must be ≥ 1, --batch-size and --episodes ≥ 2")
    if args.hold_frames is not None and (args.hold_frames < 1 or not args.ship):
        return _error(prog, "--hold-frames K (≥ 1) goes with --ship FILE: the shipped copy's episode rule")
    _set_threads(args.threads)
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    out = args.out or Path("runs/judge") / args.task
    try:
        cfg = None if args.resume else CONFIGS[args.config or "small"](task=args.task, image_size=args.image_size)
        data = cached_frames(args.task, args.seed, args.episodes, args.image_size, args.cache, log=log)
        if args.model_view:
            data = with_model_view(data, args.model_view, log=log)
        elif args.model_rollouts:
            from hw_core.model.device import resolve_device

            data = with_model_rollouts(data, args.model_rollouts, args.cache, resolve_device(args.device), log=log)
        path = train_judge(data, out, cfg, train_cfg, resume=args.resume, device=args.device, log=log,
                           data_info={"seed_role": role, "command": " ".join(sys.argv[1:]),
                                      "model_view": str(args.model_view) if args.model_view else None,
                                      "model_rollouts": str(args.model_rollouts) if args.model_rollouts else None})
        if args.ship:
            log(f"shipped copy (no optimiser state): {ship(path, args.ship, args.hold_frames)}")
    except (JudgeDataError, JudgeTrainingError, JudgeFileError, DeviceError, ModelFileError) as exc:
        return _error(prog, str(exc))
    return 0


def _figure_line(name: str, f: dict | None) -> str:
    if not f:
        return f"{name}: none"
    return (f"{name}: accuracy {f['accuracy']:.3f} on {f['frames']} frames; recall success {f['recall_success']:.3f} "
            f"({f['success_frames'] - f['missed_success']}/{f['success_frames']}), "
            f"not success {f['recall_not_success']:.3f} "
            f"({f['not_success_frames'] - f['false_success']}/{f['not_success_frames']})")


def cmd_eval_judge(args) -> int:
    prog = "hapticworld eval judge"
    from hw_core.model.shipped import NoShippedModel, shipped_model_for
    from hw_core.model.world_model import ModelFileError
    from hw_core.policy.judge import JudgeFileError, missing_judge_message, read_judge, shipped_judge_path
    from hw_core.policy.judge_data import JudgeDataError, cached_frames
    from hw_core.policy.judge_train import JudgeTrainingError, evaluate_judge

    model = None
    if not args.no_model:
        try:
            model = args.model or shipped_model_for({args.task}).path
        except NoShippedModel as exc:
            return _error(prog, f"{exc}; or --no-model for the physics frames alone")
    judge = args.judge or shipped_judge_path(args.task, model)     # the judge of that model's frames, if shipped
    if not Path(judge).is_file():
        return _error(prog, missing_judge_message(args.task, judge))
    _set_threads(args.threads)
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    try:
        size = int(read_judge(judge)["config"]["image_size"])
        if model is not None:
            from hw_core.model.world_model import read_checkpoint

            size = int(read_checkpoint(model)["config"]["autoencoder"]["image_size"])
        data = cached_frames(args.task, args.seed, args.episodes, size, args.cache, log=log)
        report = evaluate_judge(judge, data, model, device=args.device, log=log)
    except (JudgeDataError, JudgeTrainingError, JudgeFileError, ModelFileError, KeyError) as exc:
        return _error(prog, str(exc))
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"judge {report['judge']} (step {report['judge_step']}) on {args.task}, seed {args.seed} "
          f"({report['seed_role']} seed), {report['episodes']} episodes, threshold {report['threshold']}")
    rows = [("physics frames", report["physics"])]
    if report["model"] is not None:
        rows += [(f"model frames ({report['model_path']})", report["model"]),
                 ("physics frames of the same steps", report["physics_same_steps"])]
    for name, figures in rows:
        print("  " + _figure_line(name, figures))
        t = figures["as_trials"]
        print(f"    as trials (an episode succeeds once {report['hold_frames']} frame(s) in a row are judged done): "
              f"judged {t['judged_successes']} of "
              f"{t['frames']} episodes, truly {t['success_frames']}; agreement {t['accuracy']:.3f} "
              f"({t['false_success']} false successes, {t['missed_success']} missed)")
        for scenario, f in figures["by_scenario"].items():
            print("    " + _figure_line(scenario, f))
    if report["seed_role"] == "test":
        print("  (test seed: these figures are for a card, scored once; they decide nothing)")
    return 0


def cmd_judge_hold(args) -> int:
    prog = "hapticworld eval judge-hold"
    from hw_core.policy.judge_train import JudgeTrainingError, hold_figures
    from hw_core.policy.tables import PolicyTableError, read_cell

    files = [f for path in args.paths for f in (sorted(path.rglob("*.jsonl")) if path.is_dir() else [path])]
    missing = [str(f) for f in files if not f.is_file()]
    if missing or not files:
        return _error(prog, f"no such trial file: {', '.join(missing) or ' '.join(map(str, args.paths))} "
                            f"(`eval policy --world learned --full-rollouts --json` writes them)")
    try:
        cells = [c for c in (read_cell(f) for f in files) if c.world == "learned"]
    except PolicyTableError as exc:
        return _error(prog, str(exc))
    tasks = sorted({c.task for c in cells})
    if len(tasks) > 1:
        return _error(prog, f"trials of several tasks ({', '.join(tasks)}): a hold is one task's judge's; name one "
                            f"task's cells")
    # A trial that stopped at the judge's verdict kept no frames after it: a longer hold would
    # read it as a failure.
    stopped = [str(c.path) for c in cells if not all(t.get("full_rollout") for t in c.rows)]
    if stopped:
        return _error(prog, f"{', '.join(stopped)}: trials not run to the cap; run them with --full-rollouts")
    trials = [t for c in cells for t in c.rows]
    try:
        holds = sorted({int(h) for h in args.holds.split(",")})
        if holds[0] < 1:
            raise ValueError
    except ValueError:
        return _error(prog, f"--holds {args.holds!r}: a comma-separated list of whole numbers ≥ 1")
    try:
        rows = hold_figures(trials, holds, args.threshold)
    except JudgeTrainingError as exc:
        return _error(prog, str(exc))
    best = max(rows, key=lambda r: (r["balanced_accuracy"], -r["hold_frames"]))
    if args.json:
        finite = [{k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()} for r in rows]
        print(json.dumps({"files": [str(f) for f in files], "task": tasks[0], "threshold": args.threshold,
                          "holds": finite, "best_hold_frames": best["hold_frames"]}, allow_nan=False))
        return 0
    print(f"{rows[0]['trials']} trials inside the model from {len(cells)} cells, {rows[0]['replay_successes']} "
          f"succeeding when their commands are replayed in physics; threshold {args.threshold}")
    for r in rows:
        print(f"  hold {r['hold_frames']:3d}: balanced accuracy {r['balanced_accuracy']:.3f}, agreement "
              f"{r['agreement']:.3f}; judged {r['judged_successes']} ({r['false_success']} false, "
              f"{r['missed_success']} missed)")
    print(f"best: hold {best['hold_frames']} (the shortest of the best balanced accuracy); ship it with "
          f"`train judge ... --ship FILE --hold-frames {best['hold_frames']}` or judge_train.ship(..., hold_frames=K)")
    return 0


def build_judge_hold_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hapticworld eval judge-hold",
                                description="a judge's episode rule (frames in a row judged done) against the "
                                            "physics replay, from saved trials inside the model (docs/policies.md)")
    p.add_argument("paths", type=Path, nargs="+", metavar="FILE|DIR",
                   help="eval policy --world learned --full-rollouts --json outputs, or folders of them")
    p.add_argument("--holds", default="1,2,3,5,8,10,15,20,25,30,40,50", metavar="K,K,...")
    p.add_argument("--threshold", type=float, default=0.5, metavar="P")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_judge_hold)
    return p


def build_train_judge_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hapticworld train judge",
                                description="train the success judge (a frame classifier) on physics frames "
                                            "labelled by the task's success() (docs/policies.md)")
    p.add_argument("--task", required=True, choices=("wipe", "box_pivot", "kettlebell", "microwave"))
    p.add_argument("--out", type=Path, metavar="DIR", help="where judge.pt goes (default runs/judge/<task>)")
    p.add_argument("--seed", type=int, default=1, metavar="S", help="the episodes' training seed (default 1)")
    p.add_argument("--episodes", type=int, default=40, metavar="N", help="physics episodes to make (default 40)")
    p.add_argument("--image-size", type=int, default=64, metavar="PX", help="the world model's frame size (default 64)")
    p.add_argument("--steps", type=int, metavar="N", help="optimiser steps in all (default 3000)")
    p.add_argument("--resume", type=Path, metavar="CKPT", help="continue from a judge.pt to --steps in all")
    p.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    p.add_argument("--config", choices=("small", "tiny"), help="judge size (default small)")
    p.add_argument("--batch-size", type=int, metavar="B")
    p.add_argument("--lr", type=float, metavar="LR")
    p.add_argument("--checkpoint-every", type=int, metavar="N")
    p.add_argument("--threads", type=int, metavar="N", help="torch threads (default: torch's own)")
    p.add_argument("--cache", type=Path, default=Path("runs/judge/frames"), metavar="DIR",
                   help="where the generated frames are kept (default runs/judge/frames)")
    views = p.add_mutually_exclusive_group()
    views.add_argument("--model-view", type=Path, metavar="M.pt", help="also train on every frame as this world "
                                                                     "model's autoencoder reconstructs it")
    views.add_argument("--model-rollouts", type=Path, metavar="M.pt",
                       help="also train on this world model's own frames for the same commands (each episode "
                            "rolled out open-loop from its first frames, as inside the model), labelled by "
                            "physics; the rollouts are kept in --cache")
    p.add_argument("--ship", type=Path, metavar="FILE", help="also write a copy without the optimiser state")
    p.add_argument("--hold-frames", type=int, metavar="K", help="with --ship: an episode succeeds once K frames "
                                                               "in a row are judged done (default 1)")
    p.set_defaults(func=cmd_train_judge)
    return p


def build_eval_judge_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hapticworld eval judge",
                                description="the success judge's accuracy and per-class recall on held-out "
                                            "physics frames and on the world model's frames of the same commands")
    p.add_argument("--task", required=True, choices=("wipe", "box_pivot", "kettlebell", "microwave"))
    p.add_argument("--judge", type=Path, metavar="J.pt", help="default models/judges/<task>/judge.pt")
    p.add_argument("--seed", type=int, default=900, metavar="S", help="the episodes' seed (default 900, development)")
    p.add_argument("--episodes", type=int, default=10, metavar="N", help="physics episodes (default 10)")
    p.add_argument("--model", type=Path, metavar="M.pt", help="the world model (default: the task's shipped one)")
    p.add_argument("--no-model", action="store_true", help="physics frames only")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, metavar="N", help="torch threads (default 1)")
    p.add_argument("--cache", type=Path, default=Path("runs/judge/frames"), metavar="DIR")
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=cmd_eval_judge)
    return p


# The rows of the paper's policy tables: the file names' configurations, as docs/policies.md words them.
TABLE_LABELS = {
    "fb_on": "torque-conditioned, in-model demos with feedback",
    "fb_off": "torque-conditioned, in-model demos without feedback",
    "image_only": "image-only, demos inside the vision-only model tiny4v (all of them; in-model cell inside it)",
    "image_only_fb_off": "image-only, in-model demos without feedback (for the vision-only model's)",
    "physics": "torque-conditioned, demos in physics (upper bound)",
}


def cmd_policy_tables(args) -> int:
    prog = "hapticworld eval policy-tables"
    from hw_core.policy.tables import PolicyTableError, plot_task, q3_table, q4_table, read_cells

    try:
        cells = read_cells(args.dir)
        # The paper's rows in its order (TABLE_LABELS), then any other configuration by name.
        rank = {name: i for i, name in enumerate(TABLE_LABELS)}
        cells = {task: dict(sorted(rows.items(), key=lambda item: (rank.get(item[0], len(rank)), item[0])))
                 for task, rows in cells.items()}
        tables = {"q3": q3_table(cells, TABLE_LABELS), "q4": q4_table(cells, TABLE_LABELS)}
    except (PolicyTableError, OSError) as exc:
        return _error(prog, str(exc))
    plots = [str(plot_task(task, configurations, Path(args.plots) / f"policies_{task}.png", TABLE_LABELS))
             for task, configurations in cells.items()] if args.plots else []
    if args.json:
        print(json.dumps({task: {c: {w: {"successes": cell.successes, "trials": cell.trials, "seed": cell.seed,
                                         "replay_successes": cell.replay_successes}
                                     for w, cell in worlds.items()} for c, worlds in configurations.items()}
                          for task, configurations in cells.items()} | {"plots": plots}))
    else:
        print("Q3: success in physics\n\n" + tables["q3"] + "\n\nQ4: inside the model against physics\n\n"
              + tables["q4"] + "".join(f"\n\nplot: {p}" for p in plots))
    return 0


def build_policy_tables_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hapticworld eval policy-tables",
                                description="The Q3 and Q4 tables (and one plot per task) from saved `eval policy "
                                            "--json` runs, DIR/<task>/<configuration>.<physics|learned>.jsonl "
                                            "(hw_core/policy/tables.py; configurations: " + ", ".join(TABLE_LABELS) + ")")
    p.add_argument("dir", type=Path, metavar="DIR")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write policies_<task>.png here")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_policy_tables)
    return p


def _attach(parser: argparse.ArgumentParser, word: str, sub_parser: argparse.ArgumentParser) -> None:
    parse = parser.parse_known_args

    def parse_known_args(args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        if args and args[0] == word:
            return sub_parser.parse_known_args(args[1:], namespace)
        return parse(args, namespace)

    parser.parse_known_args = parse_known_args
    parser.epilog = (parser.epilog or "") + f" {word}: see hapticworld {parser.prog.split()[-1]} {word} --help"


def register(sub) -> None:
    """Attach `policy` and `judge` to the `train` and `eval` parsers tools/model_cli.py made."""
    if "train" in sub.choices:
        _attach(sub.choices["train"], "policy", build_train_parser())
        _attach(sub.choices["train"], "judge", build_train_judge_parser())
    if "eval" in sub.choices:
        _attach(sub.choices["eval"], "policy", build_eval_parser())
        _attach(sub.choices["eval"], "judge", build_eval_judge_parser())
        _attach(sub.choices["eval"], "policy-tables", build_policy_tables_parser())
        _attach(sub.choices["eval"], "judge-hold", build_judge_hold_parser())
