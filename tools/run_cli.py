"""`hapticworld run <task>`: start the supervisor for a task."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

from hw_core.config import ConfigError, load_task


def parse_overrides(pairs: list[str]) -> dict:
    """`--set section.key=value` (value in TOML syntax; a bare word is a string)."""
    out = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {pair!r}: expected section.key=value")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out


def cmd_run(args) -> int:
    from processes import supervisor

    overrides = parse_overrides(args.set or [])
    stamp = time.strftime("%Y%m%d-%H%M%S")
    try:
        cfg = load_task(args.task, overrides)
    except ConfigError as exc:
        print(f"error: {exc}")
        return 2
    run_dir = Path(args.out) if args.out else Path(cfg.logger.out) / f"{cfg.task.name}_{stamp}"
    run_dir = run_dir.resolve()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: cannot create the run directory {run_dir}: {exc.strerror} (choose another --out)")
        return 2
    print(f"run directory (config, logs, episodes): {run_dir}")
    return supervisor.run(cfg, run_dir, duration_s=args.duration)


def register(sub) -> None:
    p = sub.add_parser("run", help="run a task: start the supervisor and the rig's processes",
                       description="Run a task from configs/tasks/<task>.toml (or a .toml path).")
    p.add_argument("task", help="task name (configs/tasks/<task>.toml) or path to a .toml")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop cleanly after S seconds (default: until Ctrl-C)")
    p.add_argument("--out", default=None, metavar="DIR", help="write episodes and logs under DIR")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config key, e.g. --set transport.hub=tcp/127.0.0.1:7500")
    p.set_defaults(func=cmd_run)
