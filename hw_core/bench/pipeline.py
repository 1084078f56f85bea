"""`hapticworld bench pipeline`: the rig's timing figures, measured on this machine.

1. Runs the demo rig (supervisor, camera, inference, logger) for `duration_s`.
2. Meanwhile: tick jitter from the Ticks' source stamps, and the one-way hop of a zenoh
   publish→receive between two processes (half the ping→pong round trip with an echo
   process) for each local link of HOP_LINKS and each kind of message the rig sends, next to
   a plain UDP round trip of the same bytes to the same echo process, as a ratio. The links
   are measured interleaved, under the rig's load, each through a hub of its own. Then the tcp
   link once more between two real-time processes (REALTIME_LINK: how the rig's real-time
   processes link, their zenoh threads real-time too), against UDP between the same two.
3. After: deadline misses and latency from the supervisor's last status; the rig's data
   rate into the logger (from its MCAP episode) against the logger's capacity (the same
   records rewritten as fast as the writer goes).
"""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from hw_core import topics
from hw_core.bench.echo import HOP_MESSAGES, ping_topic, pong_topic
from hw_core.bench.rig import start_rig
from hw_core.clock import mono_ns
from hw_core.config import load_task, save_resolved
from hw_core.paths import REPO_ROOT
from hw_core.ports import free_port
from hw_core.supervision import percentile
from hw_core.transport import Transport, TransportConfig


# The local links measured side by side, as `[transport]` fields (hw_core/transport_config.py).
HOP_LINKS = {
    "tcp": {"local_link": "tcp"},
    "tcp_lowlatency": {"local_link": "tcp-lowlatency"},
    "unixsock": {"local_link": "unixsock"},
    "tcp_shm": {"local_link": "tcp", "shared_memory_min_bytes": 1024},
}
# The same tcp link between two real-time processes (both ends and their zenoh threads under
# SCHED_FIFO, as the rig's real-time processes run: request_realtime), timed after the others
# against a UDP round trip between the same two real-time processes.
REALTIME_LINK, REALTIME_PRIORITY = "tcp_realtime", 20
ROUTE_TIMEOUT_S = 10.0
RIG_START_TIMEOUT_S = 30.0


def _hop_messages() -> dict:
    """One message of each kind the rig sends, at the rig's sizes."""
    import os

    from schemas import CompressedImage, JointState, Prediction

    return {
        "joint_state": JointState(role="leader", q=[0.1] * 8, dq=[0.2] * 8, tau=[0.3] * 8,
                                  tau_cmd=[0.4] * 8, motor_state=[1] * 8, enabled=True),
        # JPEG bytes are near-random: random bytes of a camera frame's size stand in for them.
        "image": CompressedImage(camera="head", format="jpeg", width=320, height=240,
                                 frame_index=1, data=os.urandom(10_000)),
        "prediction": Prediction(step=1, frame_format="jpeg", width=64, height=64,
                                 frame=os.urandom(3_000), tau_hat=[0.1] * 8, action=[0.1] * 8,
                                 latency_ms=5.0, predictor="learned", model_id="tiny"),
    }


# Each ping carries its number in a field of its own kind, so that a late pong (from a ping
# that timed out) is never taken for the answer to the next one.
TRIP_FIELD = {"joint_state": "feedback_step", "image": "frame_index", "prediction": "step"}


class _Pinger:
    """Ping → echo process → pong over one link, for each message kind."""

    def __init__(self, name: str, config: TransportConfig):
        self.name = name
        self.arrived = threading.Event()
        self.arrived_ns = 0
        self.trip = 0        # the number of the ping being answered
        self.pings = {}
        self.hub = Transport(config, f"bench_hub_{name}", is_hub=True)
        self.transport = None
        try:
            self.transport = Transport(config, f"bench_{name}")
            for kind in HOP_MESSAGES:
                self.transport.on_message(pong_topic(kind), self._on_pong)
                self.pings[kind] = self.transport.publisher(ping_topic(kind))
        except BaseException:
            self.close()  # an open session left to the interpreter's exit can hang it
            raise

    def _on_pong(self, msg) -> None:
        # The pong is received here, in zenoh's callback (as the echo answers in its own):
        # waking the pinging thread afterwards is the bench's cost, not the hop's, and the UDP
        # round trip it is compared with has no such wake either.
        now = mono_ns()
        for kind, field_name in TRIP_FIELD.items():
            if isinstance(msg, HOP_MESSAGES[kind][0]) and getattr(msg, field_name) == self.trip:
                self.arrived_ns = now
                self.arrived.set()

    def wait_route(self, messages: dict) -> None:
        """Routes form ~0.5 s after the echo joins: ping each kind until it answers."""
        deadline = time.monotonic() + ROUTE_TIMEOUT_S
        for kind, msg in messages.items():
            while self.round_trip_us(kind, msg, timeout_s=0.05) is None:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the echo process never answered {kind} over {self.name}")

    def round_trip_us(self, kind: str, msg, timeout_s: float = 1.0) -> float | None:
        self.trip += 1
        msg = dataclasses.replace(msg, **{TRIP_FIELD[kind]: self.trip})
        self.arrived.clear()
        t0 = mono_ns()
        self.pings[kind].put(msg)
        if not self.arrived.wait(timeout_s):
            return None
        return (self.arrived_ns - t0) / 1000.0

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
        self.hub.close()


def _udp_round_trip_us(s: socket.socket, port: int, payload: bytes) -> float | None:
    t0 = mono_ns()
    s.sendto(payload, ("127.0.0.1", port))
    try:
        s.recvfrom(65536)
    except socket.timeout:
        return None
    return (mono_ns() - t0) / 1000.0


def _measure_hops(pingers: list[_Pinger], udp_port: int, hops: int, rounds: int = 10) -> dict:
    """Round trips (µs) per (link, kind), "udp" among the links. Interleaved in rounds, so
    that every link meets the same load as this machine's varies."""
    messages = _hop_messages()
    for pinger in pingers:
        pinger.wait_route(messages)
    trips = {(link, kind): [] for link in [p.name for p in pingers] + ["udp"] for kind in messages}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.settimeout(1.0)
        for _ in range(rounds):
            for kind, msg in messages.items():
                for _ in range(max(1, hops // rounds)):
                    for pinger in pingers:
                        trips[(pinger.name, kind)].append(pinger.round_trip_us(kind, msg))
                        time.sleep(0.002)
                    trips[("udp", kind)].append(_udp_round_trip_us(udp, udp_port, msg.encode()))
                    time.sleep(0.002)
    return {key: [t for t in values if t is not None] for key, values in trips.items()}


def _hop_rows(trips: dict, configured_link: str) -> list[tuple]:
    """The one-way hop (half a round trip) per link and kind, against UDP's for the same bytes."""
    rows = []
    kinds = list(HOP_MESSAGES)
    for kind in kinds:
        rows.append((f"udp_hop_{kind}_p50_us", percentile(trips[("udp", kind)], 50) / 2,
                     f"µs (plain UDP round trip / 2, a {kind} message's bytes)"))
    for link in HOP_LINKS:
        for kind in kinds:
            values, udp = trips[(link, kind)], percentile(trips[("udp", kind)], 50) / 2
            p50 = percentile(values, 50) / 2
            rows += [
                (f"hop_{link}_{kind}_p50_us", p50, "µs (zenoh publish → receive between processes)"),
                (f"hop_{link}_{kind}_p99_us", percentile(values, 99) / 2, "µs"),
                (f"hop_{link}_{kind}_over_udp", p50 / udp if udp else 0.0, "× UDP"),
            ]
    if (REALTIME_LINK, kinds[0]) in trips:
        for kind in kinds:
            values, udp = trips[(REALTIME_LINK, kind)], percentile(trips[("udp_realtime", kind)], 50) / 2
            p50 = percentile(values, 50) / 2
            rows += [
                (f"udp_realtime_hop_{kind}_p50_us", udp, "µs (UDP round trip / 2 between the real-time processes)"),
                (f"hop_{REALTIME_LINK}_{kind}_p50_us", p50, "µs (tcp, both ends real-time)"),
                (f"hop_{REALTIME_LINK}_{kind}_p99_us", percentile(values, 99) / 2, "µs"),
                (f"hop_{REALTIME_LINK}_{kind}_over_udp", p50 / udp if udp else 0.0, "× UDP (real-time)"),
            ]
    # The figures of earlier runs: the task's own link, a joint state.
    task_link = next(name for name, fields in HOP_LINKS.items() if fields == {"local_link": configured_link})
    zenoh = trips[(task_link, "joint_state")]
    udp = percentile(trips[("udp", "joint_state")], 50) / 2
    rows += [
        ("zenoh_hop_p50_us", percentile(zenoh, 50) / 2, f"µs ({task_link}, the task's link; joint state)"),
        ("zenoh_hop_p99_us", percentile(zenoh, 99) / 2, "µs"),
        ("udp_hop_p50_us", udp, "µs (same bytes, plain UDP socket)"),
        ("zenoh_over_udp_ratio", percentile(zenoh, 50) / 2 / udp if udp else 0.0, "×"),
    ]
    return rows


def _measure_realtime_hops(tmp: Path, hops: int) -> tuple[dict, str]:
    """Round trips (µs) between a real-time ping process and a real-time echo process over tcp
    (REALTIME_LINK) and UDP ("udp_realtime"), and why real-time was refused ("" if it was not)."""
    port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    links_file = tmp / "realtime_link.json"
    links_file.write_text(json.dumps({REALTIME_LINK: {"local_link": "tcp", "rig": f"hop{port}",
                                                      "hub": f"tcp/127.0.0.1:{port}"}}))
    out = tmp / "realtime_trips.json"
    base = [sys.executable, "-m", "hw_core.bench.echo", "--links", str(links_file), "--udp-port", str(udp_port),
            "--realtime-priority", str(REALTIME_PRIORITY)]
    echo = subprocess.Popen(base, cwd=REPO_ROOT)
    try:
        subprocess.run(base + ["--ping", str(out), "--hops", str(hops)], cwd=REPO_ROOT, check=True, timeout=120)
    finally:
        echo.terminate()
        echo.wait(5)
    result = json.loads(out.read_text())
    trips = {(("udp_realtime" if link == "udp" else link), kind): values for link, kind, values in result["trips"]}
    return trips, result["refused"]


def _logger_capacity(episode: Path) -> tuple[float, float]:
    """(messages/s, MB/s of JSON) the episode writer sustains rewriting `episode`'s records."""
    from hw_core.data.episode_reader import read_episode
    from hw_core.data.episode_writer import EpisodeWriter
    from schemas.logform import LogRecord

    ep = read_episode(episode)
    records = []
    for topic, info in ep.topics().items():
        for t, body in ep.messages(topic):
            records.append((t, LogRecord(topic, info.schema_name, {"type": "object"}, body)))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with EpisodeWriter(Path(tmp) / "capacity.mcap", {"task": "bench"}) as writer:
            for t, record in records:
                writer.write(record, log_time_ns=t, publish_time_ns=t)
            nbytes = writer.bytes_written
        elapsed = time.perf_counter() - t0
    return len(records) / elapsed, nbytes / elapsed / 1e6


def run_pipeline_bench(duration_s: float = 10.0, task: str = "demo_replay", hops: int = 150) -> list[tuple]:
    port = free_port()
    rig = f"bench{port}"
    overrides = {"transport.hub": f"tcp/127.0.0.1:{port}", "transport.rig": rig}
    cfg = load_task(task, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        rig_proc = start_rig(cfg, out, duration_s=duration_s)
        udp_port = free_port(socket.SOCK_DGRAM)
        links = {}
        for name, fields in HOP_LINKS.items():
            hop_port = free_port()
            links[name] = dict(fields, rig=f"hop{hop_port}", hub=f"tcp/127.0.0.1:{hop_port}")
        links_file = Path(tmp) / "links.json"
        links_file.write_text(json.dumps(links))
        echo = subprocess.Popen([sys.executable, "-m", "hw_core.bench.echo", "--links", str(links_file),
                                 "--udp-port", str(udp_port)], cwd=REPO_ROOT)
        transport = None
        pingers = []
        try:
            transport = Transport(cfg.transport, "bench")
            ticks = transport.subscriber(topics.WORLD_TICK, keep_all=True)
            status = transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=True)
            for name, fields in links.items():  # one by one: those made are closed if one fails
                pingers.append(_Pinger(name, TransportConfig(**fields)))
            # The hops are timed under the running rig's load, not under its start's imports.
            deadline = time.monotonic() + RIG_START_TIMEOUT_S
            last_status = None
            while time.monotonic() < deadline and (last_status is None or last_status.mode != "RUN"):
                last_status = (status.drain() or [last_status])[-1]
                time.sleep(0.05)
            trips = _measure_hops(pingers, udp_port, hops)
            realtime_trips, realtime_refused = _measure_realtime_hops(Path(tmp), hops)
            trips |= realtime_trips
            under_load = rig_proc.poll() is None  # else --duration was too short to time every hop under the rig
            stamps = []
            while True:
                rig_ended = rig_proc.poll() is not None
                stamps += [t.header.stamp_ns for t in ticks.drain()]
                statuses = [s for s in status.drain() if s.mode != "SAFE" or s.reason != "supervisor stopping"]
                last_status = statuses[-1] if statuses else last_status
                if rig_ended:  # drained once more after the end: the hops may outlast the rig
                    break
                time.sleep(0.05)
        finally:
            for pinger in pingers:
                pinger.close()
            if transport is not None:
                transport.close()
            echo.terminate()
            echo.wait(5)
            if rig_proc.poll() is None:
                rig_proc.terminate()
                rig_proc.wait(20)
        (episode,) = sorted(out.glob("*.mcap"))[:1] or [None]
        if episode is None:
            raise RuntimeError(f"the rig wrote no episode (see {out / 'logs'})")
        from hw_core.data.episode_reader import read_episode

        ep = read_episode(episode)
        rig_msgs = ep.message_count / max(ep.duration_s, 1e-9)
        rig_mb = episode.stat().st_size / max(ep.duration_s, 1e-9) / 1e6
        cap_msgs, cap_mb = _logger_capacity(episode)

    period_ms = cfg.period_s * 1000.0
    jitter = [abs((b - a) / 1e6 - period_ms) for a, b in zip(stamps, stamps[1:])]
    return [
        ("duration_s", duration_s, "s"),
        ("ticks", len(stamps), ""),
        ("tick_jitter_p50_ms", percentile(jitter, 50), "ms"),
        ("tick_jitter_p99_ms", percentile(jitter, 99), "ms"),
        ("deadline_misses", last_status.deadline_misses if last_status else -1, ""),
        ("prediction_latency_p50_ms", last_status.latency_p50_ms if last_status else -1.0, "ms (tick → prediction at the supervisor)"),
        ("prediction_latency_p99_ms", last_status.latency_p99_ms if last_status else -1.0, "ms"),
        *_hop_rows(trips, cfg.transport.local_link),
        ("hop_realtime_refused", realtime_refused or "no", "(why the real-time link could not run real-time)"),
        ("hops_all_under_the_rig", "yes" if under_load else "no", "(no: raise --duration)"),
        ("rig_data_rate_msgs_per_s", rig_msgs, "msg/s into the logger"),
        ("rig_data_rate_mb_per_s", rig_mb, "MB/s (MCAP, compressed)"),
        ("logger_capacity_msgs_per_s", cap_msgs, "msg/s"),
        ("logger_capacity_mb_per_s", cap_mb, "MB/s of JSON"),
        ("logger_headroom", cap_msgs / rig_msgs if rig_msgs else 0.0, "× the rig's message rate"),
    ]
