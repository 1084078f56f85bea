"""`hapticworld bench pipeline`: the rig's timing figures, measured on this machine.

1. Runs the demo rig (supervisor, camera, inference, logger) for `duration_s`.
2. Meanwhile: tick jitter from the Ticks' source stamps, and the one-way hop of a zenoh
   publish→receive between two processes (half the ping→pong round trip with an echo
   process), next to a plain UDP round trip to the same echo process, as a ratio.
3. After: deadline misses and latency from the supervisor's last status; the rig's data
   rate into the logger (from its MCAP episode) against the logger's capacity (the same
   records rewritten as fast as the writer goes).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from hw_core import topics
from hw_core.bench.rig import start_rig
from hw_core.clock import mono_ns
from hw_core.config import load_task, save_resolved
from hw_core.paths import REPO_ROOT
from hw_core.ports import free_port
from hw_core.supervision import percentile
from hw_core.transport import Transport
from schemas import Tick


def _zenoh_round_trips(transport: Transport, n: int) -> list[float]:
    """Round trips (µs) of bench/ping → echo process → bench/pong."""
    arrived = threading.Event()
    transport.on_message(topics.BENCH_PONG, lambda msg: arrived.set())
    ping = transport.publisher(topics.BENCH_PING)
    # Wait for the route (~0.5 s after the echo joins).
    for _ in range(200):
        arrived.clear()
        ping.put(Tick(step=0, deadline_ns=0, period_ns=1))
        if arrived.wait(0.05):
            break
    else:
        raise RuntimeError("the echo process never answered on bench/ping")
    out = []
    for k in range(n):
        arrived.clear()
        t0 = mono_ns()
        ping.put(Tick(step=k, deadline_ns=0, period_ns=1))
        if arrived.wait(1.0):
            out.append((mono_ns() - t0) / 1000.0)
        time.sleep(0.002)
    return out


def _udp_round_trips(port: int, n: int) -> list[float]:
    out = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(1.0)
        payload = Tick(step=0, deadline_ns=0, period_ns=1).encode()
        for _ in range(n):
            t0 = mono_ns()
            s.sendto(payload, ("127.0.0.1", port))
            try:
                s.recvfrom(2048)
            except socket.timeout:
                continue
            out.append((mono_ns() - t0) / 1000.0)
            time.sleep(0.002)
    return out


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


def run_pipeline_bench(duration_s: float = 10.0, task: str = "demo_replay", hops: int = 300) -> list[tuple]:
    port = free_port()
    rig = f"bench{port}"
    overrides = {"transport.hub": f"tcp/127.0.0.1:{port}", "transport.rig": rig}
    cfg = load_task(task, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        rig_proc = start_rig(cfg, out, duration_s=duration_s)
        echo_cfg = Path(tmp) / "echo.json"
        save_resolved(cfg, echo_cfg)
        udp_port = free_port(socket.SOCK_DGRAM)
        echo = subprocess.Popen([sys.executable, "-m", "hw_core.bench.echo", "--config", str(echo_cfg),
                                 "--udp-port", str(udp_port)], cwd=REPO_ROOT)
        transport = Transport(cfg.transport, "bench")
        try:
            ticks = transport.subscriber(topics.WORLD_TICK, keep_all=True)
            status = transport.subscriber(topics.SUPERVISOR_STATUS, keep_all=True)
            time.sleep(1.0)
            zenoh_rtt = _zenoh_round_trips(transport, hops)
            udp_rtt = _udp_round_trips(udp_port, hops)
            stamps, last_status = [], None
            while rig_proc.poll() is None:
                stamps += [t.header.stamp_ns for t in ticks.drain()]
                statuses = [s for s in status.drain() if s.mode != "SAFE" or s.reason != "supervisor stopping"]
                last_status = statuses[-1] if statuses else last_status
                time.sleep(0.05)
            stamps += [t.header.stamp_ns for t in ticks.drain()]
        finally:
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
    zenoh_hop = percentile(zenoh_rtt, 50) / 2
    udp_hop = percentile(udp_rtt, 50) / 2
    return [
        ("duration_s", duration_s, "s"),
        ("ticks", len(stamps), ""),
        ("tick_jitter_p50_ms", percentile(jitter, 50), "ms"),
        ("tick_jitter_p99_ms", percentile(jitter, 99), "ms"),
        ("deadline_misses", last_status.deadline_misses if last_status else -1, ""),
        ("prediction_latency_p50_ms", last_status.latency_p50_ms if last_status else -1.0, "ms (tick → prediction at the supervisor)"),
        ("prediction_latency_p99_ms", last_status.latency_p99_ms if last_status else -1.0, "ms"),
        ("zenoh_hop_p50_us", zenoh_hop, "µs (half a ping→pong round trip between processes)"),
        ("zenoh_hop_p99_us", percentile(zenoh_rtt, 99) / 2, "µs"),
        ("udp_hop_p50_us", udp_hop, "µs (same, plain UDP socket)"),
        ("zenoh_over_udp_ratio", zenoh_hop / udp_hop if udp_hop else 0.0, "×"),
        ("rig_data_rate_msgs_per_s", rig_msgs, "msg/s into the logger"),
        ("rig_data_rate_mb_per_s", rig_mb, "MB/s (MCAP, compressed)"),
        ("logger_capacity_msgs_per_s", cap_msgs, "msg/s"),
        ("logger_capacity_mb_per_s", cap_mb, "MB/s of JSON"),
        ("logger_headroom", cap_msgs / rig_msgs if rig_msgs else 0.0, "× the rig's message rate"),
    ]
