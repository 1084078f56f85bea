"""Echo peer of the pipeline benchmark (its own OS process): bench/ping → bench/pong over
zenoh, and a plain UDP echo on loopback, so both round trips cross the same process gap."""

import argparse
import socket
import sys
import threading

from hw_core import topics
from hw_core.runtime import ProcessRuntime
from hw_core.config import load_task


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", required=True)
    parser.add_argument("--udp-port", type=int, required=True)
    args = parser.parse_args(argv)
    cfg = load_task(args.config)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", args.udp_port))
    udp.settimeout(0.2)

    with ProcessRuntime("bench_echo", cfg) as rt:
        def udp_echo():
            while not rt.stop_requested:
                try:
                    data, addr = udp.recvfrom(2048)
                except socket.timeout:
                    continue
                udp.sendto(data, addr)

        threading.Thread(target=udp_echo, daemon=True).start()
        pongs = rt.transport.publisher(topics.BENCH_PONG)
        # Answer on zenoh's own thread, as the UDP echo answers from a blocking recv.
        rt.transport.on_message(topics.BENCH_PING, pongs.put)
        for _ in rt.loop(10.0):
            pass
    udp.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
