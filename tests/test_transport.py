"""Typed pub/sub over zenoh on this machine, inside one test process, over each local link."""

import os
import re
import socket
from pathlib import Path

import pytest

from hw_core import topics
from hw_core.config import ConfigError, load_task
from hw_core.transport import Transport, TransportConfig, TransportConfigError, unixsock_hub_path
from schemas import CompressedImage, EpisodeEvent, JointCommand, Tick
from tests.helpers import free_port, wait_for


@pytest.fixture(params=["tcp", "tcp-lowlatency", "unixsock"])
def pair(request):
    port = free_port()
    cfg = TransportConfig(rig=f"t{os.getpid()}x{port}", hub=f"tcp/127.0.0.1:{port}",
                          local_link=request.param)
    hub = Transport(cfg, "hub", is_hub=True)
    peer = Transport(cfg, "peer")
    yield hub, peer
    peer.close()
    hub.close()


def _wait_route(pub, sub, msg):
    """Routes take ~0.5 s to form: publish until the first message is seen."""
    return wait_for(lambda: pub.put(msg) and sub.drain(), 5.0, 0.05)


def test_typed_round_trip_fills_the_header(pair):
    hub, peer = pair
    sub = hub.subscriber(topics.WORLD_TICK, keep_all=True)
    pub = peer.publisher(topics.WORLD_TICK)
    got = _wait_route(pub, sub, Tick(step=1, deadline_ns=5, period_ns=100))
    assert got and got[0].step == 1
    assert got[0].header.source == "peer" and got[0].header.seq >= 1 and got[0].header.stamp_ns > 0


def test_a_message_can_carry_the_instant_it_describes(pair):
    hub, peer = pair
    sub = hub.subscriber(topics.WORLD_TICK, keep_all=True)
    pub = peer.publisher(topics.WORLD_TICK)
    assert _wait_route(pub, sub, Tick(step=1, deadline_ns=5, period_ns=100))
    sent = pub.put(Tick(step=2, deadline_ns=5, period_ns=100), stamp=123_456_789)
    assert sent.header.stamp_ns == 123_456_789
    got = wait_for(lambda: [m for m in sub.drain() if m.step == 2], 5.0)
    assert got and got[0].header.stamp_ns == 123_456_789 and got[0].header.seq == sent.header.seq
    for bad in (-1, 2**63, 1.5, True):
        with pytest.raises(ValueError, match="stamp"):
            pub.put(Tick(step=3, deadline_ns=5, period_ns=100), stamp=bad)


def test_lossless_subscriber_sees_every_message(pair):
    hub, peer = pair
    sub = hub.subscriber(topics.EPISODE_EVENT, keep_all=True)   # a LOSSLESS topic (BLOCK)
    pub = peer.publisher(topics.EPISODE_EVENT)
    assert _wait_route(pub, sub, EpisodeEvent(kind="start", episode="0", note=""))
    for k in range(1, 501):
        pub.put(EpisodeEvent(kind="start", episode=str(k), note=""))
    seen = []
    wait_for(lambda: seen.extend(int(m.episode) for m in sub.drain()) or (seen and seen[-1] == 500), 10.0)
    assert [k for k in seen if k > 0] == list(range(1, 501))


def test_latest_subscriber_keeps_only_the_newest(pair):
    hub, peer = pair
    sub = hub.subscriber(topics.FOLLOWER_CMD)  # LATEST: ring of 1
    pub = peer.publisher(topics.FOLLOWER_CMD)
    assert _wait_route(pub, sub, JointCommand(q=[0.0] * 8))
    for k in range(50):
        pub.put(JointCommand(q=[k * 0.01] * 8))
    # DROP congestion control may lose any message of a burst, the newest too on a loaded
    # machine (measured over both links), so a final marker is published until a FIFO
    # subscriber beside the ring has it: everything before it has reached the ring too.
    everything = hub.subscriber(topics.FOLLOWER_CMD, keep_all=True)
    assert wait_for(lambda: pub.put(JointCommand(q=[0.5] * 8)) and any(
        m.q[0] == pytest.approx(0.5) for m in everything.drain()), 5.0, 0.01)
    kept = sub.drain()
    # The ring kept only the newest: a marker (others may still land during the read), no
    # message of the burst.
    assert kept and all(m.q[0] == pytest.approx(0.5) for m in kept), [m.q[0] for m in kept]


def test_malformed_payloads_are_dropped_and_counted(pair):
    hub, peer = pair
    sub = hub.subscriber(topics.WORLD_TICK, keep_all=True)
    pub = peer.publisher(topics.WORLD_TICK)
    assert _wait_route(pub, sub, Tick(step=0, deadline_ns=0, period_ns=1))
    for payload in (b"", b"\xff\x00garbage", JointCommand(q=[0.0] * 8).encode(), b"\x93\x01\x02\x03"):
        pub.put_raw(payload)
    pub.put(Tick(step=9, deadline_ns=0, period_ns=1))
    got = wait_for(lambda: [m for m in sub.drain() if m.step == 9], 5.0)
    assert got
    assert hub.drops.counts.get("world/tick") == 4


def test_publisher_refuses_the_wrong_type(pair):
    _, peer = pair
    pub = peer.publisher(topics.WORLD_TICK)
    with pytest.raises(TypeError, match="world/tick carries Tick"):
        pub.put(JointCommand(q=[0.0] * 8))


def test_liveliness_tokens_appear_and_vanish(pair):
    hub, peer = pair
    watch = hub.liveliness_watch()
    token = peer.liveliness_token("camera")
    assert wait_for(lambda: "camera" in watch.snapshot(), 5.0)
    token.undeclare()
    assert wait_for(lambda: "camera" not in watch.snapshot(), 5.0)


def test_default_config_binds_loopback_without_multicast():
    cfg = TransportConfig()
    assert cfg.multicast_scouting is False
    assert cfg.hub.startswith("tcp/127.0.0.1:")
    assert all("127.0.0.1" in e for e in cfg.listen)


def test_nothing_a_can_loop_publishes_can_block_it():
    # arm_can publishes its state and, from the same loop, its heartbeat: both must drop
    # rather than wait when a subscriber (a stopped logger) stops reading.
    for topic in (topics.LEADER_STATE, topics.FOLLOWER_STATE, topics.heartbeat("leader"),
                  topics.heartbeat("follower")):
        assert topic.qos is topics.QoS.LATEST, topic


@pytest.mark.parametrize("pair", ["unixsock"], indirect=True)
def test_a_unixsock_rig_links_its_processes_over_unix_sockets_only(pair):
    hub, peer = pair
    sub = hub.subscriber(topics.WORLD_TICK, keep_all=True)
    pub = peer.publisher(topics.WORLD_TICK)
    assert _wait_route(pub, sub, Tick(step=1, deadline_ns=0, period_ns=1))
    links = [str(link.src) + " " + str(link.dst) for link in peer.session.info.links()]
    assert links and all("unixsock-stream/" in link and "tcp/" not in link for link in links), links


def test_large_payloads_cross_in_shared_memory():
    port = free_port()
    cfg = TransportConfig(rig=f"shm{os.getpid()}x{port}", hub=f"tcp/127.0.0.1:{port}",
                          shared_memory_min_bytes=4096)
    hub, peer = Transport(cfg, "hub", is_hub=True), Transport(cfg, "peer")
    try:
        arrived = []
        hub.session.declare_subscriber(hub.key(topics.camera_image("head").name), arrived.append)
        sub = hub.subscriber(topics.camera_image("head"), keep_all=True)
        pub = peer.publisher(topics.camera_image("head"))
        frame = CompressedImage(camera="head", format="jpeg", width=128, height=128,
                                frame_index=0, data=os.urandom(10_000))
        got = _wait_route(pub, sub, frame)
        assert got and got[0].data == frame.data
        assert wait_for(lambda: arrived, 5.0)
        assert arrived[-1].payload.as_shm() is not None   # it came as a shared-memory buffer
        small = peer.wire_payload(b"x" * 300)
        assert small == b"x" * 300                        # below the threshold: bytes as they are
    finally:
        peer.close()
        hub.close()


def test_a_hub_socket_left_by_a_killed_hub_is_replaced():
    port = free_port()
    cfg = TransportConfig(rig=f"stale{os.getpid()}x{port}", hub=f"tcp/127.0.0.1:{port}",
                          local_link="unixsock")
    path = Path(unixsock_hub_path(cfg))
    path.parent.mkdir(parents=True, exist_ok=True)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as dead:
        dead.bind(str(path))   # a socket file nobody listens on, as a SIGKILLed hub leaves it
    hub = Transport(cfg, "hub", is_hub=True)
    peer = Transport(cfg, "peer")
    try:
        sub = hub.subscriber(topics.WORLD_TICK, keep_all=True)
        assert _wait_route(peer.publisher(topics.WORLD_TICK), sub, Tick(step=1, deadline_ns=0, period_ns=1))
    finally:
        peer.close()
        hub.close()


@pytest.mark.parametrize("key, value, says", [
    ("local_link", "shm", "[transport] local_link: 'shm' is not one of tcp, tcp-lowlatency, unixsock"),
    ("shared_memory_min_bytes", -1, "[transport] shared_memory_min_bytes: -1 must be ≥ 0"),
])
def test_a_bad_link_value_names_the_key_to_fix(key, value, says):
    """The message names the key (and the file, when loaded from one)."""
    with pytest.raises(TransportConfigError, match=re.escape(says)):
        TransportConfig(**{key: value})
    with pytest.raises(ConfigError, match=r"demo_replay\.toml: " + re.escape(says)):
        load_task("demo_replay", {f"transport.{key}": value})


def test_the_lan_keeps_the_default_transport():
    with pytest.raises(TransportConfigError, match=re.escape(
            "[transport] local_link: 'unixsock' is for a rig without LAN endpoints")):
        TransportConfig(local_link="unixsock", lan_listen=["tls/10.0.0.1:7448"])
