"""The operator page's live channels: messages of the rig → JSON-ready dicts, and the newest
value of each for every open page.

Only the newest value of a channel is kept: a slow or backgrounded tab skips frames instead
of queueing them, so no page can slow the viewer, let alone the rig.
"""

from __future__ import annotations

import base64
import json
import threading

from schemas import JOINT_NAMES, EpisodeEvent, Prediction, SystemStatus, TorqueCommand

# Channels in the order a new page receives them (its config first: the joints and clamps).
CHANNELS = ("config", "status", "episode", "prediction", "torque")


def page_config(cfg) -> dict:
    """What the page needs once: the joints, their clamps, the world rate, which rig."""
    return {
        "task": cfg.task.name,
        "rig": cfg.transport.rig,
        "rate_hz": cfg.rig.rate_hz,
        "joints": list(JOINT_NAMES),
        "clamp_nm": list(cfg.safety.torque_clamp_nm),
        "processes": list(cfg.rig.processes),
        "driver": driver(cfg),
    }


def driver(cfg) -> str:
    """Who commands the world: the operator at the leader, or a policy (which one)."""
    if "policy" in cfg.rig.processes:
        return f"the policy {cfg.policy.checkpoint}"
    if "leader" in cfg.rig.processes:
        hand = cfg.leader.hand.script if cfg.leader.device == "emulated" else ""
        return f"the operator at the leader{f' (emulated hand: {hand})' if hand else ''}"
    return "nobody (no leader or policy in this rig)"


def prediction_view(p: Prediction) -> dict:
    frame = base64.b64encode(p.frame).decode("ascii")
    return {
        "step": p.step,
        "frame": f"data:image/{p.frame_format};base64,{frame}",
        "width": p.width,
        "height": p.height,
        "tau_hat": list(p.tau_hat) if p.torque_predicted else None,   # None: a vision-only model
        "latency_ms": p.latency_ms,
        "predictor": p.predictor,
        "model_id": p.model_id,
        "stamp_ns": p.header.stamp_ns,
    }


def torque_view(cmd: TorqueCommand) -> dict:
    return {"tau": list(cmd.tau), "step": cmd.step, "feedback_on": cmd.feedback_on,
            "stamp_ns": cmd.header.stamp_ns}


def status_view(s: SystemStatus) -> dict:
    return {
        "mode": s.mode,
        "reason": s.reason,
        "step": s.step,
        "tick_rate_hz": s.tick_rate_hz,
        "deadline_misses": s.deadline_misses,
        "consecutive_misses": s.consecutive_misses,
        "latency_p50_ms": s.latency_p50_ms,
        "latency_p99_ms": s.latency_p99_ms,
        "feedback_enabled": s.feedback_enabled,
        "fault": s.fault,
        "arms_enable": s.arms_enable,
        "processes": [{"name": n, "alive": a, "restarts": r} for n, a, r in
                      zip(s.process_names, s.process_alive, s.process_restarts)],
    }


class EpisodeTracker:
    """The episode as the viewer has seen it on `episode/event`: recording or not, its name,
    its label. Until the first event the viewer can only assume the logger's autostart."""

    def __init__(self, recording: bool):
        self.recording = recording
        self.episode = ""
        self.label = ""          # "success", "fail" or "" (unlabelled)
        self.last_event = ""
        self.last_source = ""
        self.events_seen = 0

    def on_event(self, e: EpisodeEvent) -> None:
        self.events_seen += 1
        self.last_event, self.last_source = e.kind, e.header.source
        if e.kind == "start":
            self.recording, self.episode, self.label = True, e.episode, ""
        elif e.kind == "stop":
            self.recording = False
        elif e.kind in ("success", "fail"):
            self.label = e.kind

    def view(self) -> dict:
        return {"recording": self.recording, "episode": self.episode, "label": self.label,
                "last_event": self.last_event, "last_source": self.last_source,
                "events_seen": self.events_seen}


class LiveChannels:
    """The newest JSON text of each channel, with a version number pages wait on."""

    def __init__(self):
        self._cond = threading.Condition()
        self._version = 0
        self._latest: dict[str, tuple[int, str]] = {}  # channel → (version, JSON text)
        self.closed = False

    def publish(self, channel: str, view: dict) -> None:
        text = json.dumps(view, separators=(",", ":"))  # once, however many pages are open
        with self._cond:
            self._version += 1
            self._latest[channel] = (self._version, text)
            self._cond.notify_all()

    def changes_since(self, version: int, timeout_s: float) -> tuple[int, list[tuple[str, str]]]:
        """Wait up to `timeout_s` for a channel newer than `version`; returns the current
        version and (channel, JSON text) of every channel that changed, in CHANNELS order."""
        with self._cond:
            self._cond.wait_for(lambda: self._version > version or self.closed, timeout_s)
            changed = [(name, text) for name, (v, text) in self._latest.items() if v > version]
            changed.sort(key=lambda item: CHANNELS.index(item[0]) if item[0] in CHANNELS else len(CHANNELS))
            return self._version, changed

    def snapshot(self) -> dict:
        """Every channel's newest value, decoded (GET /api/state)."""
        with self._cond:
            channels = {name: json.loads(text) for name, (_, text) in self._latest.items()}
            return {"version": self._version, "channels": channels}

    def close(self) -> None:
        """Wake every waiting page so that its stream ends (the viewer is stopping)."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()
