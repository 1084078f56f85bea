"""`hapticworld estop`, `hapticworld feedback on|off`, `hapticworld episode …`: operator
commands to a running rig, from any terminal on the rig's machine (or its LAN config)."""

from __future__ import annotations

import time

from hw_core import topics
from hw_core.config import ConfigError, load_task
from hw_core.transport import Transport, TransportError
from schemas import EpisodeEvent, OperatorCommand

ROUTE_WAIT_S = 1.0  # zenoh needs ~0.5 s to route a fresh session's first message


def _send(task: str, topic, msg, what: str) -> int:
    try:
        cfg = load_task(task)
    except ConfigError as exc:
        print(f"error: {exc}")
        return 2
    try:
        transport = Transport(cfg.transport, "operator")
    except TransportError as exc:
        print(f"error: {exc}")
        return 2
    try:
        status = transport.subscriber(topics.SUPERVISOR_STATUS)
        pub = transport.publisher(topic)
        deadline = time.monotonic() + 5.0
        seen = None
        while time.monotonic() < deadline and seen is None:
            seen = status.latest()
            time.sleep(0.05)
        if seen is None:
            print(f"error: no rig answers on {cfg.transport.hub} (rig {cfg.transport.rig!r}); "
                  f"is `hapticworld run {task}` running?")
            return 1
        time.sleep(ROUTE_WAIT_S)
        pub.put(msg)
        time.sleep(0.3)
        print(f"sent {what} to rig {cfg.transport.rig!r} (mode was {seen.mode})")
        return 0
    finally:
        transport.close()


def cmd_estop(args) -> int:
    action = "release_estop" if args.release else "estop"
    return _send(args.task, topics.OPERATOR_COMMAND, OperatorCommand(action=action), action)


def cmd_feedback(args) -> int:
    action = f"feedback_{args.state}"
    return _send(args.task, topics.OPERATOR_COMMAND, OperatorCommand(action=action), action)


def cmd_episode(args) -> int:
    return _send(args.task, topics.EPISODE_EVENT,
                 EpisodeEvent(kind=args.kind, episode=args.name or "", note=args.note or ""),
                 f"episode {args.kind}")


def register(sub) -> None:
    e = sub.add_parser("estop", help="e-stop a running rig (feedback off at once, latched)")
    e.add_argument("--release", action="store_true", help="release a latched e-stop")
    e.add_argument("--task", default="demo", help="the running task (for its hub and rig name)")
    e.set_defaults(func=cmd_estop)
    f = sub.add_parser("feedback", help="switch haptic feedback on or off (prediction continues)")
    f.add_argument("state", choices=["on", "off"])
    f.add_argument("--task", default="demo")
    f.set_defaults(func=cmd_feedback)
    p = sub.add_parser("episode", help="start / stop / mark success or fail / reset an episode")
    p.add_argument("kind", choices=["start", "stop", "success", "fail", "reset"])
    p.add_argument("--name", help="episode name (start)")
    p.add_argument("--note", help="a note recorded with the event")
    p.add_argument("--task", default="demo")
    p.set_defaults(func=cmd_episode)
    st = sub.add_parser("status", help="the rig's mode, once or as it changes (--follow)")
    st.add_argument("--task", default="demo")
    st.add_argument("--follow", action="store_true", help="keep printing each change (Ctrl-C stops)")
    st.add_argument("--timeout", type=float, default=5.0, help="seconds without a status before saying so")
    st.add_argument("--json", action="store_true", help="one JSON object per line")
    st.set_defaults(func=cmd_status)


def cmd_status(args) -> int:
    """Print the rig's mode as it changes (--follow), or once."""
    import json as json_module

    try:
        cfg = load_task(args.task)
        transport = Transport(cfg.transport, "status")
    except (ConfigError, TransportError) as exc:
        print(f"error: {exc}")
        return 2
    try:
        sub = transport.subscriber(topics.SUPERVISOR_STATUS)
        last = None
        deadline = time.monotonic() + args.timeout
        while True:
            status = sub.latest()
            if status is not None:
                deadline = time.monotonic() + args.timeout
                key = (status.mode, status.reason)
                if key != last:
                    last = key
                    if args.json:
                        print(json_module.dumps(status.to_json()), flush=True)
                    else:
                        print(f"{status.mode} misses={status.deadline_misses} {status.reason}", flush=True)
                if not args.follow:
                    return 0
            elif time.monotonic() > deadline:
                print(f"error: no status from rig {cfg.transport.rig!r} for {args.timeout:g} s", flush=True)
                if not args.follow:
                    return 1
                deadline = time.monotonic() + args.timeout
            time.sleep(0.02)
    except KeyboardInterrupt:
        return 0
    finally:
        transport.close()
