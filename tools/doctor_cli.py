"""`hapticworld doctor`: does this machine have what a task needs? Each gap with its fix.

    hapticworld doctor [--task NAME] [--set KEY=VALUE …] [--json]

Exit 0 when the task can run here, 1 when something it needs is missing (named in the last
line, or in "missing" with --json), 2 for a task config that does not load.
"""

from __future__ import annotations

import json
import sys

from hw_core.config import ConfigError, load_task
from hw_core.doctor import format_report, report, run_checks
from tools.run_cli import parse_overrides


def cmd_doctor(args) -> int:
    try:
        cfg = load_task(args.task, parse_overrides(args.set or []))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result = report(args.task, run_checks(cfg))
    print(json.dumps(result) if args.json else format_report(result))
    return 0 if result["can_run"] else 1


def register(sub) -> None:
    p = sub.add_parser("doctor", help="check this machine for what a task needs (CAN, GPU/torch, MuJoCo GL, "
                                      "Chromium, ports, certificates) and say how to fix each gap")
    p.add_argument("--task", default="demo", metavar="NAME",
                   help="a task name (configs/tasks/NAME.toml) or a .toml path (default demo)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config key as `hapticworld run` does, e.g. --set transport.hub=tcp/127.0.0.1:7500")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_doctor)
