"""`hapticworld train …` and `hapticworld eval …`: the world model's training and evaluation.

    hapticworld train autoencoder --config tiny --data DIR [--out DIR] [--steps N] [--resume CKPT]
    hapticworld train dynamics    --config tiny --data DIR [--autoencoder CKPT] [--no-torque-head]
    hapticworld train dynamics    --data DIR --init models/tiny/model.pt     (fine-tune a model)
    hapticworld train dynamics    --data DIR --init M --head-only [--torque-hidden W]  (refit its torque head)
    hapticworld train head        --data DIR --init M --out DIR [--episodes 240]  (fit the head on the model's rollouts)
    hapticworld eval DIR [--model M] [--json] [--out DIR] [--episodes held-out|val|all]
    hapticworld baseline --data TRAIN_DIR --eval DIR [--history 8] [--frames F [--image-size S] [--on-model-frames M]]
                         [--scene-state F [--scene-parts objects,arm]]
                         [--json] [--save FILE]                                 (commands-only torque, frames reference)

Several GPUs (or CPU processes): `torchrun --nproc-per-node N -m tools.cli train dynamics …`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def cmd_train(args) -> int:
    from hw_core.model.config import ModelConfigError, get_config
    from hw_core.model.dataset import DatasetError
    from hw_core.model.train import TrainingError, run_training
    from hw_core.model.world_model import ModelFileError

    if args.stage == "head":
        return cmd_train_head(args)
    try:
        cfg = get_config(args.config)
        run_training(args.stage, cfg, args.data, out_dir=args.out, steps=args.steps, resume=args.resume,
                     autoencoder=args.autoencoder, init=args.init, batch_size=args.batch_size, lr=args.lr,
                     final_lr_fraction=args.final_lr_fraction,
                     torque_head=not args.no_torque_head, head_reads_command=args.head_reads_command,
                     head_reads_command_features=args.head_reads_command_features,
                     torque_hidden=args.torque_hidden, head_only=args.head_only,
                     own_context_frames=args.own_context, own_context_fraction=args.own_context_fraction,
                     ema_decay=args.ema_decay, cache_dir=args.cache_dir, device=args.device,
                     keep_checkpoints=args.keep_checkpoints)
    except (ModelConfigError, DatasetError, TrainingError, ModelFileError) as exc:
        return _error(str(exc))
    return 0


def cmd_train_head(args) -> int:
    from hw_core.model.dataset import DatasetError
    from hw_core.model.head_on_rollouts import HeadFitError, fit_head_on_rollouts
    from hw_core.model.world_model import ModelFileError

    if args.init is None or args.out is None:
        return _error("train head fits the torque head of a trained model on its own rollouts: give the model "
                      "with --init M and where the fitted one goes with --out DIR")
    if args.ema_decay is not None:
        return _error("--ema-decay is for `train dynamics`; `train head` fits the head alone, without a weight average")
    if args.keep_checkpoints is not None:
        return _error("--keep-checkpoints is for `train dynamics`; `train head` writes one model.pt")
    try:
        fit_head_on_rollouts(args.init, args.data, args.out, episodes=args.episodes, segment=args.segment,
                             steps=args.steps or 3000, batch_size=args.batch_size or 256, lr=args.lr or 3e-4,
                             cache_dir=args.cache_dir, log=lambda message: print(message, file=sys.stderr, flush=True))
    except (DatasetError, HeadFitError, ModelFileError) as exc:
        return _error(str(exc))
    return 0


def cmd_eval(args) -> int:
    from hw_core.model.dataset import DatasetError
    from hw_core.model.evaluate import EvaluationError, evaluate, format_report
    from hw_core.model.world_model import ModelFileError

    log = None if args.json else (lambda message: print(message, file=sys.stderr, flush=True))
    try:
        result = evaluate(args.data, args.model, episodes=args.episodes, out_dir=args.out,
                          cache_dir=args.cache_dir, segment=args.segment, max_episodes=args.max_episodes,
                          whole_episodes=not args.no_whole, free_motion_dir=args.free_motion,
                          trunk_mean_from=args.trunk_mean_from, device=args.device, bf16=args.bf16, log=log)
    except (DatasetError, EvaluationError, ModelFileError) as exc:
        return _error(str(exc))
    print(json.dumps(result) if args.json else format_report(result))
    return 0


def cmd_baseline(args) -> int:
    from hw_core.model.baseline import command_baseline, format_baseline
    from hw_core.model.dataset import DatasetError
    from hw_core.model.evaluate import EvaluationError
    from hw_core.model.config import ModelConfigError
    from hw_core.model.world_model import ModelFileError

    # How to train one means nothing to a loaded baseline, and how to roll a model out nothing without one.
    training = {"--history": args.history, "--steps": args.steps, "--hidden": args.hidden,
                "--batch-size": args.batch_size, "--frames": args.frames, "--scene-state": args.scene_state,
                "--scene-parts": args.scene_parts}
    rolling = {"--segment": args.segment, "--whole/--no-whole": args.whole}   # None: not given
    if args.load is not None and any(v is not None for v in training.values()):
        given = [k for k, v in training.items() if v is not None]
        return _error(f"{', '.join(given)}: how to train a baseline; --load {args.load} scores a trained one as it is")
    if args.on_model_frames is None and any(v is not None for v in rolling.values()):
        given = [k for k, v in rolling.items() if v is not None]
        return _error(f"{', '.join(given)}: how to roll a world model out, for --on-model-frames M only")
    # only what was given: command_baseline's own defaults for the rest
    given = {"history": args.history, "steps": args.steps, "hidden": args.hidden, "batch_size": args.batch_size,
             "frames": args.frames, "segment": args.segment, "whole_episodes": args.whole,
             "scene_state": args.scene_state, "scene_parts": args.scene_parts}
    try:
        result = command_baseline(args.data, args.eval, episodes=args.episodes, cache_dir=args.cache_dir,
                                  save=args.save, free_motion_dir=args.free_motion, load=args.load,  # progress on stderr
                                  on_model_frames=args.on_model_frames, image_size=args.image_size,
                                  **{k: v for k, v in given.items() if v is not None})
    except (DatasetError, EvaluationError, ModelFileError, ModelConfigError) as exc:
        return _error(str(exc))
    print(json.dumps(result) if args.json else format_baseline(result))
    return 0


def register(sub) -> None:
    train = sub.add_parser("train", help="train the world model: stage 1 autoencoder, stage 2 dynamics + torque head")
    train.add_argument("stage", choices=("autoencoder", "dynamics", "head"),
                       help="autoencoder, dynamics, or head: the torque head of --init M fitted on M's own "
                            "open-loop rollouts (hw_core/model/head_on_rollouts.py)")
    train.add_argument("--config", default="tiny", help="tiny, iws, or a .json model config (default tiny)")
    train.add_argument("--data", required=True, type=Path, metavar="DIR", help="folder of play episodes (*.mcap)")
    train.add_argument("--out", type=Path, metavar="DIR", help="where checkpoints go (default runs/model/<config>)")
    train.add_argument("--steps", type=int, metavar="N", help="optimiser steps in all (default: the config's)")
    train.add_argument("--resume", type=Path, metavar="CKPT", help="continue from <out>/<stage>.pt")
    train.add_argument("--autoencoder", type=Path, metavar="CKPT",
                       help="stage-1 checkpoint for the dynamics (default <out>/autoencoder.pt)")
    train.add_argument("--init", type=Path, metavar="M",
                       help="dynamics only: start from this model file's weights and normalisation "
                            "(fine-tuning, e.g. models/tiny/model.pt on new recordings); a fresh optimiser")
    train.add_argument("--no-torque-head", action="store_true", help="train the vision-only variant (with --init M: from M's trunk, its head dropped)")
    train.add_argument("--head-reads-command", action=argparse.BooleanOptionalAction, default=None,
                       help="dynamics: the torque head also reads the command embedding (issue 14's variant "
                            "(b)); --no-head-reads-command the paper's head (default: the config's, or the "
                            "--init model's)")
    train.add_argument("--head-reads-command-features", action=argparse.BooleanOptionalAction, default=None,
                       help="dynamics: the torque head also reads the command features themselves (what the "
                            "commands-only baseline reads); a new or --init run (with --init, a new head)")
    train.add_argument("--torque-hidden", type=int, metavar="W",
                       help="dynamics: the torque head's hidden width (a new or --init run; with --init a new "
                            "head of that width, the rest from the model)")
    train.add_argument("--head-only", action="store_true",
                       help="dynamics, with --init: train only the torque head, on the frozen trunk (a readout "
                            "refit: the trunk's forward pass, no backward through it)")
    train.add_argument("--own-context", type=int, metavar="K",
                       help="dynamics: in a fraction of the training windows the newest K context frames are the "
                            "model's own rollout from the recorded frames before them, as at run time (default 0: "
                            "recorded context only; a resumed run keeps its own unless given)")
    train.add_argument("--own-context-fraction", type=float, metavar="F",
                       help="dynamics: the fraction of training windows whose context is partly rolled out "
                            "(default 0.5)")
    train.add_argument("--keep-checkpoints", type=int, metavar="N",
                       help="dynamics: keep only the newest N model_<step>.pt files in --out (default: every "
                            "one, so that each checkpoint can be scored afterwards)")
    train.add_argument("--ema-decay", type=float, metavar="D",
                       help="dynamics: keep an exponential moving average of the weights with this decay "
                            "and write it as model.pt (default 0: the weights as trained; a resumed run keeps "
                            "its own unless given). The decay ramps up as min(D, (1+n)/(10+n)) over the first "
                            "updates n: ~0.99 (the last ~100 steps) at 1 000, D=0.999 only after ~9 000")
    train.add_argument("--episodes", type=int, default=240, metavar="N",
                       help="head: training episodes rolled out (spread over the folder; default 240)")
    train.add_argument("--segment", type=int, default=50, metavar="N",
                       help="head: open-loop rollout length, as eval's (default 50)")
    train.add_argument("--batch-size", type=int, metavar="B", help="per process (default: the config's)")
    train.add_argument("--lr", type=float, metavar="LR", help="learning rate after warm-up (default: the config's; "
                                                              "also replaces a resumed run's)")
    train.add_argument("--final-lr-fraction", type=float, metavar="F",
                       help="anneal: the learning rate falls along a half cosine to F·LR at this run's last "
                            "step (default 1: constant after warm-up)")
    train.add_argument("--device", help="cpu, cuda or cuda:N (default: the GPU if there is one)")
    train.add_argument("--cache-dir", type=Path, metavar="DIR",
                       help="dataset cache (default $HAPTICWORLD_CACHE or ~/.cache/hapticworld)")
    train.set_defaults(func=cmd_train)

    ev = sub.add_parser("eval", help="torque RMSE and open-loop frame PSNR of a world model on held-out episodes")
    ev.add_argument("data", type=Path, metavar="DIR", help="folder of play episodes (*.mcap)")
    ev.add_argument("--model", type=Path, metavar="M",
                    help="model file (default: the shipped model, models/<name>/, whose card lists the "
                         "task named in the episodes' metadata)")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.add_argument("--out", type=Path, metavar="DIR", help="where plots go (default runs/eval)")
    ev.add_argument("--episodes", choices=("held-out", "val", "all"), default="held-out",
                    help="held-out (default): every episode of DIR the model was not trained on (for a "
                         "model file that does not list them: DIR's validation split if DIR is its "
                         "training data, else all of DIR); val: DIR's validation split; all: every episode")
    ev.add_argument("--segment", type=int, metavar="N", help="open-loop rollout length (default 50)")
    ev.add_argument("--max-episodes", type=int, metavar="N")
    ev.add_argument("--no-whole", action="store_true",
                    help="skip the whole-episode rollouts (from the first context, never re-anchored)")
    ev.add_argument("--free-motion", type=Path, metavar="DIR",
                    help="the episodes' free-motion replays (hapticworld sim replay --without-objects, same "
                         "file names): adds the contact-torque error")
    ev.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    ev.add_argument("--bf16", action="store_true", help="bf16 autocast for the model's stack")
    ev.add_argument("--trunk-mean-from", type=Path, metavar="TRAIN_DIR",
                    help="ablation: the torque head reads the trunk features' mean over training episodes")
    ev.add_argument("--cache-dir", type=Path, metavar="DIR")
    ev.set_defaults(func=cmd_eval)
    from tools.probe_cli import attach_probe  # `eval probe TASK` (tools/probe_cli.py)
    attach_probe(ev)

    base = sub.add_parser("baseline", help="commands-only torque baseline: an MLP from the command history "
                                           "to the torque, scored as eval scores a world model")
    base.add_argument("--data", type=Path, metavar="DIR", help="training episodes (*.mcap)")
    base.add_argument("--load", type=Path, metavar="FILE", help="score this saved baseline instead of training one")
    base.add_argument("--eval", required=True, type=Path, metavar="DIR", help="held-out episodes (*.mcap)")
    base.add_argument("--history", type=int, metavar="N", help="commands per step's features (default 8)")
    base.add_argument("--steps", type=int, metavar="N", help="optimiser steps (default 6000)")
    base.add_argument("--hidden", type=int, metavar="W", help="MLP width (default 256)")
    base.add_argument("--batch-size", type=int, metavar="N", help="rows per optimiser step (default 256)")
    base.add_argument("--frames", type=int, metavar="F",
                      help="also read the F recorded frames before each step through a small CNN (default 0: "
                           "commands only): what the frames tell beyond the commands, re-anchored every step")
    base.add_argument("--scene-state", type=int, metavar="F",
                      help="also read the simulator's recorded scene (object poses, task values, contact, the "
                           "follower's q and dq) at the F steps before each step (default 0): what exact "
                           "knowledge of the scene gives")
    base.add_argument("--scene-parts", type=lambda v: tuple(v.split(",")), metavar="PARTS",
                      help="with --scene-state: objects (poses, task values, contact), arm (the follower's q, dq) "
                           "or objects,arm (default)")
    base.add_argument("--image-size", type=int, metavar="S",
                      help="with --frames: read the episodes' frames at S px (default 64, or M's with --on-model-frames)")
    base.add_argument("--on-model-frames", type=Path, metavar="M",
                      help="also score the frames baseline on world model M's own rolled-out frames (as eval "
                           "rolls it out): how much of what the frames tell the model's frames keep")
    base.add_argument("--segment", type=int, metavar="N",
                      help="with --on-model-frames: steps per rollout segment (default 50)")
    base.add_argument("--whole", action=argparse.BooleanOptionalAction,
                      help="with --on-model-frames: also whole episodes, never re-anchored (default: yes)")
    base.add_argument("--save", type=Path, metavar="FILE", help="keep the trained baseline (for eval probe --baseline)")
    base.add_argument("--free-motion", type=Path, metavar="DIR",
                      help="the --eval episodes' free-motion replays (as for eval): adds the contact-torque error")
    base.add_argument("--episodes", choices=("val", "all"), default="all",
                      help="every episode of the --eval folder (default) or its held-out split")
    base.add_argument("--json", action="store_true", help="print one JSON object")
    base.add_argument("--cache-dir", type=Path, metavar="DIR")
    base.set_defaults(func=cmd_baseline)
