"""What the operator page may send: `{"command": NAME}` (and an optional `"note"` for episode
events), validated into the message the viewer process publishes.

Episode commands become an EpisodeEvent (logger, supervisor, inference read them); the
others an OperatorCommand to the supervisor. Anything else is a CommandError, which the
server answers with 400 and the error's text.
"""

from __future__ import annotations

import json

from schemas import EpisodeEvent, Message, OperatorCommand, SchemaError

EPISODE_COMMANDS = ("start", "stop", "success", "fail", "reset")
OPERATOR_COMMANDS = ("estop", "release_estop", "feedback_on", "feedback_off", "fault_clear")
COMMANDS = EPISODE_COMMANDS + OPERATOR_COMMANDS
MAX_BODY_BYTES = 4096  # a command is a few dozen bytes; anything larger is not from the page


class CommandError(ValueError):
    """A POST body that is not a valid command; the message says what to fix."""


def parse_command(body: bytes) -> Message:
    """A POST body → EpisodeEvent or OperatorCommand, or CommandError."""
    if len(body) > MAX_BODY_BYTES:
        raise CommandError(f"body is {len(body)} bytes; a command is at most {MAX_BODY_BYTES}")
    try:
        data = json.loads(body)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f'body is not JSON ({exc}); send {{"command": "start"}}') from None
    if not isinstance(data, dict):
        raise CommandError('body must be a JSON object, e.g. {"command": "start"}')
    unknown = sorted(set(data) - {"command", "note"})
    if unknown:
        raise CommandError(f"unknown keys {unknown}; a command has \"command\" and optionally \"note\"")
    command = data.get("command")
    if command not in COMMANDS:
        raise CommandError(f"command {command!r} is not one of {list(COMMANDS)}")
    note = data.get("note", "")
    if not isinstance(note, str):
        raise CommandError(f"note must be a string, got {type(note).__name__}")
    try:
        if command in EPISODE_COMMANDS:
            return EpisodeEvent(kind=command, episode="", note=note)
        if note:
            raise CommandError(f"{command} takes no note (only episode commands do)")
        return OperatorCommand(action=command)
    except SchemaError as exc:
        raise CommandError(str(exc)) from None


def describe(msg: Message) -> str:
    """A short name of a parsed command, for replies and logs."""
    if isinstance(msg, EpisodeEvent):
        return f"episode {msg.kind}"
    return msg.action
