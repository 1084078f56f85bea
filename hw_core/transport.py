"""Zenoh transport: the only module of the project that touches zenoh.

- `zenoh_config(TransportConfig)`: how a process joins the rig (the config itself is plain
  data in hw_core/transport_config.py, re-exported here). The default binds 127.0.0.1 only,
  with multicast scouting off; every process listens on an ephemeral loopback port and
  connects to the rig's hub endpoint (held by the supervisor), and gossip lets peers link
  directly. A LAN setup names its endpoints (and TLS) in its config file. `local_link`
  picks loopback TCP (zenoh's default or its low-latency transport) or Unix sockets for the
  links between this machine's processes.
- `Transport`: one zenoh session per process, with typed publishers/subscribers over
  `schemas/`. Malformed payloads are dropped, counted per topic and logged once per
  interval, never raised into the caller.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import socket
import threading
from pathlib import Path
from typing import Iterator

import zenoh

from hw_core.clock import mono_s, stamp_ns
from hw_core.topics import ALIVE_PREFIX, QoS, Topic, topic_for
from hw_core.transport_config import (  # noqa: F401 (re-exported)
    DEFAULT_HUB, LOCAL_LINKS, UNIXSOCK_DIR, TlsConfig, TransportConfig, TransportConfigError,
)
from schemas import Header, Message, SchemaError
from schemas.base import MAX_U63

log = logging.getLogger("hw.transport")

DROP_LOG_INTERVAL_S = 5.0
FIFO_CAPACITY = 4096  # lossless subscribers: ~40 s of a 100 Hz topic before backpressure
SHM_POOL_BYTES = 16 * 1024 * 1024  # a process's shared-memory pool (shared_memory_min_bytes > 0)

_socket_numbers = itertools.count()  # one Unix socket per session, several sessions per process


def unixsock_hub_path(config: TransportConfig) -> str:
    """The hub's Unix socket when `local_link = "unixsock"`: one per rig name."""
    return f"{UNIXSOCK_DIR}/{config.rig}/hub.sock"


def _unixsock_session_path(config: TransportConfig) -> str:
    return f"{UNIXSOCK_DIR}/{config.rig}/{os.getpid()}-{next(_socket_numbers)}.sock"


def _prepare_unixsock_dir(config: TransportConfig, is_hub: bool) -> None:
    """Make the rig's socket folder (this user's only: no other user can link), and, on the
    hub, remove a hub socket left by a killed hub; a live one is another rig's (an error,
    as a TCP hub port in use is)."""
    folder = Path(unixsock_hub_path(config)).parent
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    hub_path = unixsock_hub_path(config)
    if not is_hub or not os.path.exists(hub_path):
        return
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        try:
            probe.connect(hub_path)
        except (ConnectionRefusedError, FileNotFoundError):
            os.unlink(hub_path)  # nobody listens: left by a hub that died
            return
    raise TransportError(f"[transport] local_link: {hub_path} is in use: is another rig named "
                         f"{config.rig!r} running? (set [transport] rig)")


def zenoh_config(config: TransportConfig, is_hub: bool = False) -> zenoh.Config:
    """The zenoh session config of a process joining the rig `config` describes."""
    cfg = zenoh.Config()
    # The hub is a router: it routes between the rig's processes and LAN hosts, and is
    # where the access-control policy is enforced.
    cfg.insert_json5("mode", json.dumps("router" if is_hub else config.mode))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    listen = [] if config.mode == "client" and not is_hub else list(config.listen)
    connect = list(config.connect)
    hub = config.hub
    if config.local_link == "unixsock" and config.mode != "client":
        hub_socket = f"unixsock-stream/{unixsock_hub_path(config)}"
        if is_hub:
            listen.append(hub_socket)  # beside the TCP hub endpoint, which keeps its meaning
        else:
            # Its own socket in place of the loopback TCP ones (gossip links peers through
            # it); TLS endpoints stay as they are.
            listen = [f"unixsock-stream/{_unixsock_session_path(config)}"] + [
                e for e in listen if e.startswith("tls/")]
            hub = hub_socket if config.hub else ""
    if is_hub:
        listen = [config.hub] + [e for e in listen if not e.endswith(":0")] + list(config.lan_listen)
        if config.lan_listen:
            from hw_core.lan.acl import rig_access_control

            cfg.insert_json5("access_control", json.dumps(
                rig_access_control(config.rig, config.inference_hosts)))
    elif hub:
        connect = [hub] + connect
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    # On the rig, keep retrying the hub instead of failing when a process starts first;
    # a LAN client fails at once (a wrong address is reported), then reconnects on its own.
    cfg.insert_json5("connect/exit_on_failure", json.dumps(config.mode == "client" and not is_hub))
    if config.local_link == "tcp-lowlatency":
        # zenoh's low-latency transport cannot keep priorities, so QoS must be off for it.
        cfg.insert_json5("transport/unicast/lowlatency", "true")
        cfg.insert_json5("transport/unicast/qos/enabled", "false")
        # Without this, two peers learning of each other by gossip both dial at once, and in
        # the low-latency transport that race left 7 of 15 pairs started together without a
        # route for 30 s (0 of 33 with it): only the peer with the greater id dials.
        cfg.insert_json5("scouting/gossip/autoconnect_strategy",
                         json.dumps({"peer": {"to_router": "always", "to_peer": "greater-zid"}}))
    cfg.insert_json5("transport/link/tx/lease", str(config.lease_ms))
    cfg.insert_json5("transport/link/tx/keep_alive", "4")
    if config.tls is not None:
        tls = {
            "root_ca_certificate": config.tls.root_ca_certificate,
            "listen_private_key": config.tls.private_key,
            "listen_certificate": config.tls.certificate,
            "connect_private_key": config.tls.private_key,
            "connect_certificate": config.tls.certificate,
            "enable_mtls": True,
        }
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    return cfg


class DropCounter:
    """Malformed payloads per topic, logged at most once per interval."""

    def __init__(self, interval_s: float = DROP_LOG_INTERVAL_S):
        self.counts: dict[str, int] = {}
        self._interval_s = interval_s
        self._last_log = 0.0
        self._lock = threading.Lock()

    def add(self, topic: str, error: Exception) -> None:
        with self._lock:
            self.counts[topic] = self.counts.get(topic, 0) + 1
            now = mono_s()
            if now - self._last_log >= self._interval_s:
                self._last_log = now
                log.warning("dropped malformed messages %s (latest on %s: %s)",
                            dict(self.counts), topic, error)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class Publisher:
    """Publishes one topic's messages, filling the header (seq, source, stamp)."""

    def __init__(self, transport: "Transport", topic: Topic):
        self.topic = topic
        self._source = Header.SPECS["source"].check("header.source", transport.source)  # once: every header carries it
        self._seq = 0
        self._transport = transport
        lossless = topic.qos is QoS.LOSSLESS
        self._pub = transport.session.declare_publisher(
            transport.key(topic.name),
            congestion_control=zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP,
            express=not lossless,
            priority=zenoh.Priority.DATA if lossless else zenoh.Priority.REAL_TIME,
        )

    def put(self, msg: Message, stamp: "int | None" = None) -> Message:
        """Publish `msg` under this publisher's next header, stamped now, or at `stamp` (wall
        ns: the instant the message describes, e.g. a CAN cycle's, taken earlier)."""
        if not isinstance(msg, self.topic.msg_type):
            raise TypeError(f"{self.topic.name} carries {self.topic.msg_type.__name__}, "
                            f"not {type(msg).__name__}")
        if stamp is None:
            stamp = stamp_ns()
        elif isinstance(stamp, bool) or not isinstance(stamp, int) or not 0 <= stamp <= MAX_U63:
            raise ValueError(f"stamp: {stamp!r} is not a wall-clock time in ns")
        self._seq += 1
        msg = msg.with_header(Header.of_checked(self._seq, self._source, stamp))
        self._pub.put(self._transport.wire_payload(msg.encode()))
        return msg

    @property
    def has_subscribers(self) -> bool:
        """Whether a route to at least one subscriber is established (a fresh session needs
        ~0.5 s before its first message reaches anyone)."""
        return bool(self._pub.matching_status.matching)

    def put_raw(self, payload: bytes) -> None:
        """Publish bytes as they are (tests and fault injection only)."""
        self._pub.put(payload)

    def close(self) -> None:
        self._pub.undeclare()


class Subscriber:
    """Typed subscriber. `latest()` for control paths, `drain()` for every message."""

    def __init__(self, transport: "Transport", topic: Topic, keep_all: bool | None = None):
        self.topic = topic
        self._drops = transport.drops
        keep_all = topic.qos is QoS.LOSSLESS if keep_all is None else keep_all
        handler = zenoh.handlers.FifoChannel(FIFO_CAPACITY) if keep_all else zenoh.handlers.RingChannel(1)
        self._sub = transport.session.declare_subscriber(transport.key(topic.name), handler)
        self.received = 0

    def _decode(self, sample) -> Message | None:
        try:
            msg = self.topic.msg_type.decode(sample.payload.to_bytes())
        except SchemaError as exc:
            self._drops.add(self.topic.name, exc)
            return None
        self.received += 1
        return msg

    def drain(self, limit: int = 100_000) -> list[Message]:
        """Every valid message received since the last call (oldest first)."""
        out = []
        for _ in range(limit):
            sample = self._sub.try_recv()
            if sample is None:
                break
            msg = self._decode(sample)
            if msg is not None:
                out.append(msg)
        return out

    def latest(self) -> Message | None:
        """The newest valid message received since the last call, or None."""
        msgs = self.drain()
        return msgs[-1] if msgs else None

    def recv(self, timeout_s: float) -> Message | None:
        """Wait up to `timeout_s` for one valid message."""
        deadline = mono_s() + timeout_s
        while True:
            msgs = self.drain(limit=1)
            if msgs:
                return msgs[0]
            if mono_s() >= deadline:
                return None
            threading.Event().wait(0.002)

    def close(self) -> None:
        self._sub.undeclare()


class RawSubscriber:
    """Every payload on a wildcard family, typed by its concrete topic (the logger's input).

    Yields (relative topic, message); payloads that do not decode as their topic's type are
    counted and dropped."""

    def __init__(self, transport: "Transport", pattern: str):
        self._prefix_len = len(transport.key(""))
        self._drops = transport.drops
        self._sub = transport.session.declare_subscriber(
            transport.key(pattern), zenoh.handlers.FifoChannel(FIFO_CAPACITY))

    def drain(self, limit: int = 100_000) -> Iterator[tuple[str, Message]]:
        for _ in range(limit):
            sample = self._sub.try_recv()
            if sample is None:
                return
            name = str(sample.key_expr)[self._prefix_len:]
            topic = topic_for(name)
            if topic is None:
                self._drops.add(name, SchemaError("unknown topic"))
                continue
            try:
                yield name, topic.msg_type.decode(sample.payload.to_bytes())
            except SchemaError as exc:
                self._drops.add(name, exc)

    def close(self) -> None:
        self._sub.undeclare()


class LivelinessWatch:
    """Which processes hold a liveliness token `hw/<rig>/alive/<process>`, right now."""

    def __init__(self, transport: "Transport"):
        self._prefix = transport.key(f"{ALIVE_PREFIX}/")
        self.alive: set[str] = set()
        self._lock = threading.Lock()
        self._sub = transport.session.liveliness().declare_subscriber(
            transport.key(f"{ALIVE_PREFIX}/*"), self._on_sample, history=True)

    def _on_sample(self, sample) -> None:
        name = str(sample.key_expr)[len(self._prefix):]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def snapshot(self) -> set[str]:
        with self._lock:
            return set(self.alive)

    def close(self) -> None:
        self._sub.undeclare()


class Transport:
    """One process's zenoh session on a rig."""

    def __init__(self, config: TransportConfig, source: str, is_hub: bool = False):
        self.config = config
        self.source = source
        self.drops = DropCounter()
        if config.tls is not None:
            for key in ("root_ca_certificate", "certificate", "private_key"):
                path = getattr(config.tls, key)
                if not Path(path).is_file():
                    raise TransportError(f"[transport.tls] {key}: no such file {path} "
                                         f"(make one with `hapticworld certs`)")
        if config.local_link == "unixsock" and config.mode != "client":
            _prepare_unixsock_dir(config, is_hub)
        try:
            self.session = zenoh.open(zenoh_config(config, is_hub=is_hub))
        except zenoh.ZError as exc:
            if is_hub:
                where = ", ".join([config.hub] + config.lan_listen)
                hint = "is another rig using that port, or is the address not on this machine?"
            elif config.mode == "client":
                where = ", ".join(config.connect)
                hint = ("is the rig running, is the address right, and do both hosts hold "
                        "certificates from the same lab CA?")
            else:
                where, hint = ", ".join(config.listen), "set [transport] listen"
            raise TransportError(f"cannot open the zenoh session on {where}: {exc} ({hint})") from None
        self._closables: list = []
        self._shm_provider = None
        if config.shared_memory_min_bytes > 0:
            self._shm_provider = zenoh.shm.ShmProvider.default_backend(SHM_POOL_BYTES)

    def wire_payload(self, payload: bytes):
        """`payload` as it goes on the wire: copied into a shared-memory buffer when it is at
        least `shared_memory_min_bytes` long (zenoh sends only its descriptor to a peer on this
        machine), else as it is; also as it is when the pool is full (readers hold buffers)."""
        if self._shm_provider is None or len(payload) < self.config.shared_memory_min_bytes:
            return payload
        try:
            buffer = self._shm_provider.alloc(len(payload), zenoh.shm.GarbageCollect())
        except zenoh.ZError:
            return payload
        buffer[0:len(payload)] = payload
        return buffer

    def key(self, name: str) -> str:
        return f"hw/{self.config.rig}/{name}"

    def publisher(self, topic: Topic) -> Publisher:
        pub = Publisher(self, topic)
        self._closables.append(pub)
        return pub

    def subscriber(self, topic: Topic, keep_all: bool | None = None) -> Subscriber:
        sub = Subscriber(self, topic, keep_all)
        self._closables.append(sub)
        return sub

    def on_message(self, topic: Topic, callback) -> None:
        """Call `callback(msg)` on zenoh's thread for each valid message. The callback must
        not block (it stalls this session's reception); use it for timing-critical paths."""

        def handler(sample):
            try:
                msg = topic.msg_type.decode(sample.payload.to_bytes())
            except SchemaError as exc:
                self.drops.add(topic.name, exc)
                return
            callback(msg)

        self._closables.append(self.session.declare_subscriber(self.key(topic.name), handler))

    def raw_subscriber(self, pattern: str) -> RawSubscriber:
        sub = RawSubscriber(self, pattern)
        self._closables.append(sub)
        return sub

    def liveliness_token(self, process: str):
        token = self.session.liveliness().declare_token(self.key(f"{ALIVE_PREFIX}/{process}"))
        self._closables.append(token)
        return token

    def liveliness_watch(self) -> LivelinessWatch:
        watch = LivelinessWatch(self)
        self._closables.append(watch)
        return watch

    def close(self) -> None:
        for item in reversed(self._closables):
            try:
                item.undeclare() if hasattr(item, "undeclare") else item.close()
            except Exception:  # closing twice or after the session died: nothing to free
                pass
        self._closables.clear()
        self.session.close()
        if self.config.local_link == "unixsock":
            try:  # zenoh removes its socket files; the rig's folder goes with the last one
                os.rmdir(Path(unixsock_hub_path(self.config)).parent)
            except OSError:
                pass


class TransportError(RuntimeError):
    pass
