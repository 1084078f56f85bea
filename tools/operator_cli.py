"""`hapticworld estop`, `feedback on|off`, `fault clear`, `episode …`, `status`: operator
commands to a running rig, from any terminal on the rig's machine (or its LAN config).

An order (e-stop, release, feedback, fault clear) is repeated until the rig's status shows it
took effect, and the command says so; without that confirmation within a few seconds it fails
with the mode and reason the rig last reported."""

from __future__ import annotations

import time

from hw_core import topics
from hw_core.config import ConfigError, load_task
from hw_core.transport import Transport, TransportError
from schemas import EpisodeEvent, OperatorCommand, SchemaError

RIG_WAIT_S = 5.0      # for the rig's first status
CONFIRM_WAIT_S = 3.0  # for the rig to show that an order took effect


def _connect(task: str):
    """(cfg, transport, status subscriber, first status) or an exit code, having said why."""
    try:
        cfg = load_task(task)
        transport = Transport(cfg.transport, "operator")
    except (ConfigError, TransportError) as exc:
        print(f"error: {exc}")
        return 2
    status = transport.subscriber(topics.SUPERVISOR_STATUS)
    seen = _wait(status.latest, RIG_WAIT_S)
    if seen is None:
        transport.close()
        print(f"error: no rig answers on {cfg.transport.hub} (rig {cfg.transport.rig!r}); "
              f"is `hapticworld run {task}` running?")
        return 1
    return cfg, transport, status, seen


def _wait(probe, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(0.01)


def _order(task: str, action: str, done, what_done: str) -> int:
    """Send an operator command until the rig's status shows it took effect (`done(status)`),
    or fail after CONFIRM_WAIT_S. Only for orders that may be repeated (all of them are)."""
    connected = _connect(task)
    if isinstance(connected, int):
        return connected
    cfg, transport, status, seen = connected
    try:
        pub = transport.publisher(topics.OPERATOR_COMMAND)
        sent_at = time.monotonic()
        deadline = sent_at + CONFIRM_WAIT_S
        last = seen
        while time.monotonic() < deadline:
            pub.put(OperatorCommand(action=action))  # repeated: a fresh route may lose the first
            reply = _wait(status.latest, 0.05)
            last = reply or last
            if reply is not None and done(reply):
                print(f"{action}: {what_done} (rig {cfg.transport.rig!r}, "
                      f"{(time.monotonic() - sent_at) * 1000:.0f} ms)")
                return 0
        print(f"error: sent {action} for {CONFIRM_WAIT_S:g} s but rig {cfg.transport.rig!r} did not "
              f"confirm it (mode {last.mode}: {last.reason or 'no reason given'})")
        return 1
    finally:
        transport.close()


def cmd_estop(args) -> int:
    if args.release:
        return _order(args.task, "release_estop", lambda s: s.mode != "ESTOP", "e-stop released")
    return _order(args.task, "estop", lambda s: s.mode == "ESTOP", "the rig is in ESTOP")


def cmd_feedback(args) -> int:
    on = args.state == "on"
    return _order(args.task, f"feedback_{args.state}", lambda s: s.feedback_enabled == on,
                  f"feedback {args.state}")


def cmd_fault(args) -> int:
    return _order(args.task, "fault_clear", lambda s: not s.fault, "no fault latched; the arms may enable")


def cmd_episode(args) -> int:
    try:
        event = EpisodeEvent(kind=args.kind, episode=args.name or "", note=args.note or "")
    except SchemaError as exc:
        print(f"error: --name / --note: {exc}")
        return 2
    connected = _connect(args.task)
    if isinstance(connected, int):
        return connected
    cfg, transport, _, seen = connected
    try:
        pub = transport.publisher(topics.EPISODE_EVENT)
        if not _wait(lambda: pub.has_subscribers, CONFIRM_WAIT_S):
            print(f"error: nothing on rig {cfg.transport.rig!r} listens for episode events "
                  f"(is its logger running?)")
            return 1
        # Not repeated: an episode event is not idempotent.
        pub.put(event)
        print(f"sent episode {args.kind} to rig {cfg.transport.rig!r} (mode was {seen.mode})")
        return 0
    finally:
        transport.close()


def register(sub) -> None:
    e = sub.add_parser("estop", help="e-stop a running rig (feedback off at once, latched)")
    e.add_argument("--release", action="store_true", help="release a latched e-stop")
    e.add_argument("--task", default="demo", help="the running task (for its hub and rig name)")
    e.set_defaults(func=cmd_estop)
    f = sub.add_parser("feedback", help="switch haptic feedback on or off (prediction continues)")
    f.add_argument("state", choices=["on", "off"])
    f.add_argument("--task", default="demo")
    f.set_defaults(func=cmd_feedback)
    fc = sub.add_parser("fault", help="clear a latched motor fault (the arms then enable again)")
    fc.add_argument("action", choices=["clear"])
    fc.add_argument("--task", default="demo")
    fc.set_defaults(func=cmd_fault)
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
                key = (status.mode, status.reason, status.fault)
                if key != last:
                    last = key
                    if args.json:
                        print(json_module.dumps(status.to_json()), flush=True)
                    else:
                        fault = f" fault: {status.fault}" if status.fault else ""
                        print(f"{status.mode} misses={status.deadline_misses} {status.reason}{fault}", flush=True)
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
