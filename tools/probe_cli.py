"""`hapticworld eval probe TASK`: the probes of a world model (hw_core/model/probe.py).

    hapticworld eval probe TASK [--model M] [--baseline B] [--json] [--out DIR] [--cache DIR] [--regenerate]
                                [--device cpu|cuda|auto] [--bf16]

TASK: kettlebell, microwave, box_pivot or wipe. The probe episodes are generated once into
--cache (default runs/probe/TASK) and reused; the plot goes to --out (default: the cache).

`eval` takes a folder of episodes as its first argument, so `probe` is not an argparse
subcommand of it: `attach_probe(eval_parser)` (called where tools/model_cli.py builds `eval`)
hands the arguments after `eval probe` to this parser. (A folder literally named `probe` is
still `hapticworld eval ./probe`.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

PROBE_TASKS = ("kettlebell", "microwave", "box_pivot", "wipe")  # hw_core.sim.probes.PROBES (not imported: fast --help)


def _error(message: str) -> int:
    print(f"hapticworld eval probe: error: {message}", file=sys.stderr)
    return 2


def cmd_probe(args) -> int:
    if args.task not in PROBE_TASKS:
        return _error(f"no probes for task {args.task!r}; choose one of {', '.join(PROBE_TASKS)}")
    for flag, path in (("--model", args.model), ("--baseline", args.baseline)):
        if path is not None and not (flag == "--model" and str(path) == "none") and not Path(path).is_file():
            return _error(f"{flag} {path}: no such file")
    from hw_core.model.evaluate import EvaluationError
    from hw_core.model.probe import format_probes, run_probes
    from hw_core.model.world_model import ModelFileError

    log = None if args.json else (lambda message: print(message, file=sys.stderr, flush=True))
    try:
        result = run_probes(args.task, args.model, args.baseline, cache_dir=args.cache, out_dir=args.out,
                            regenerate=args.regenerate, log=log, device=args.device, bf16=args.bf16)
    except (EvaluationError, ModelFileError) as exc:
        return _error(str(exc))
    print(json.dumps(result) if args.json else format_probes(result))
    return 0


def build_probe_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hapticworld eval probe", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Probes: the same commands in scenes that differ in one thing; the predicted resistance "
                    "(torque beyond free motion, as force at the tool) must follow the physics.\n\n" + __doc__)
    parser.add_argument("task", metavar="TASK", help=f"one of {', '.join(PROBE_TASKS)}")
    parser.add_argument("--model", type=Path, metavar="M",
                        help="model file (default: the shipped model whose card names TASK; none: physics only)")
    parser.add_argument("--baseline", type=Path, metavar="B",
                        help="a saved commands-only baseline (hapticworld baseline --save B)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--out", type=Path, metavar="DIR", help="where the plot goes (default: the cache folder)")
    parser.add_argument("--cache", type=Path, metavar="DIR",
                        help="where the probe episodes are kept (default runs/probe/TASK)")
    parser.add_argument("--regenerate", action="store_true", help="make the probe episodes again")
    parser.add_argument("--device", default="cpu", help="where the model runs: cpu (default), cuda, cuda:N or auto")
    parser.add_argument("--bf16", action="store_true", help="bf16 autocast for the model's stack")
    parser.set_defaults(func=cmd_probe)
    return parser


def attach_probe(eval_parser: argparse.ArgumentParser) -> None:
    """Make `eval probe …` parse with the probe parser, every other `eval …` as before."""
    probe = build_probe_parser()
    parse_eval = eval_parser.parse_known_args

    def parse_known_args(args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        if args and args[0] == "probe":
            return probe.parse_known_args(args[1:], namespace)
        return parse_eval(args, namespace)

    eval_parser.parse_known_args = parse_known_args
    eval_parser.usage = "hapticworld eval DIR [options]  |  hapticworld eval probe TASK [options]"
    eval_parser.epilog = ((eval_parser.epilog or "") +
                          "probes: hapticworld eval probe TASK [--model M] [--baseline B] [--json] [--out DIR] "
                          "(see hapticworld eval probe --help)")
