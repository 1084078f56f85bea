"""Echo peer of the pipeline benchmark (its own OS process): for each local link measured, a
zenoh session answering every ping message with the same message on its pong topic, and a
plain UDP echo on loopback, so that all round trips cross the same process gap.

    python -m hw_core.bench.echo --links LINKS.json --udp-port PORT [--realtime-priority P]
    python -m hw_core.bench.echo --links LINKS.json --udp-port PORT --ping OUT.json --hops N [--realtime-priority P]

LINKS.json maps a link's name to the `[transport]` fields of its session (TransportConfig).
With `--ping` the process is the other end instead: it times round trips to an echo over each
link and over UDP, writes them to OUT.json and exits. `--realtime-priority` runs the process,
its zenoh threads included, as a real-time rig process runs (hw_core/runtime.py
request_realtime): a real-time link is both ends so run.
"""

import argparse
import json
import signal
import socket
import sys
import threading

from hw_core.runtime import request_realtime
from hw_core.topics import QoS, Topic
from hw_core.transport import Transport, TransportConfig
from schemas import CompressedImage, JointState, Prediction

# The messages the rig sends, each on ping/pong topics with the QoS its rig topic has.
HOP_MESSAGES = {
    "joint_state": (JointState, QoS.LATEST),       # leader/state, ~400 B
    "image": (CompressedImage, QoS.LOSSLESS),       # camera/<name>/image, a ~10 kB JPEG
    "prediction": (Prediction, QoS.LOSSLESS),       # world/prediction, a 64×64 frame
}


def ping_topic(kind: str) -> Topic:
    msg_type, qos = HOP_MESSAGES[kind]
    return Topic(f"bench/ping/{kind}", msg_type, qos)


def pong_topic(kind: str) -> Topic:
    msg_type, qos = HOP_MESSAGES[kind]
    return Topic(f"bench/pong/{kind}", msg_type, qos)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--links", required=True)
    parser.add_argument("--udp-port", type=int, required=True)
    parser.add_argument("--realtime-priority", type=int, default=0)
    parser.add_argument("--ping", metavar="OUT.json", help="time round trips to an echo instead of echoing")
    parser.add_argument("--hops", type=int, default=150)
    args = parser.parse_args(argv)
    with open(args.links) as f:
        links = {name: TransportConfig(**fields) for name, fields in json.load(f).items()}
    if args.ping:
        return ping(links, args.udp_port, args.ping, args.hops, args.realtime_priority)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", args.udp_port))
    udp.settimeout(0.2)

    def udp_echo():
        request_realtime(args.realtime_priority)  # the UDP baseline's end runs as the zenoh one does
        while not stop.is_set():
            try:
                data, addr = udp.recvfrom(65536)
            except socket.timeout:
                continue
            udp.sendto(data, addr)

    threading.Thread(target=udp_echo, daemon=True).start()
    transports = []
    try:
        for name, cfg in links.items():
            transport = Transport(cfg, f"bench_echo_{name}")
            transports.append(transport)
            for kind in HOP_MESSAGES:
                # Answer on zenoh's own thread, as the UDP echo answers from a blocking recv.
                transport.on_message(ping_topic(kind), transport.publisher(pong_topic(kind)).put)
        refused = request_realtime(args.realtime_priority)
        if refused:
            print(refused, file=sys.stderr)
        stop.wait()
    finally:  # every session closed, also when one failed to open (an open one can hang the exit)
        for transport in transports:
            transport.close()
        udp.close()
    return 0


def ping(links: dict, udp_port: int, out: str, hops: int, realtime_priority: int) -> int:
    """The pinging end, in a process of its own (see the module's docstring)."""
    from hw_core.bench.pipeline import _measure_hops, _Pinger

    pingers = []
    try:
        for name, cfg in links.items():  # one by one: those made are closed if one fails
            pingers.append(_Pinger(name, cfg))
        refused = request_realtime(realtime_priority)
        trips = _measure_hops(pingers, udp_port, hops)
    finally:
        for pinger in pingers:
            pinger.close()
    with open(out, "w") as f:
        json.dump({"refused": refused, "trips": [[link, kind, values] for (link, kind), values in trips.items()]}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
