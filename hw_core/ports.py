"""A free port on the loopback interface (benchmarks and tests start rigs on their own ports).

The port is drawn at random from below the kernel's ephemeral range. A port the kernel hands
out for a bind to port 0 (`s.bind((host, 0))`) is one that every zenoh session listening on
`tcp/127.0.0.1:0` can be handed next, between the moment it is returned here and the moment
the rig binds it ("Address already in use"); ports below that range are handed out to nobody.
"""

import random
import socket
from pathlib import Path

EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
LOWEST_PORT = 20000   # below: well-known and registered services more often listen
ATTEMPTS = 200
_draw = random.SystemRandom()  # not the global generator: code that seeds it would draw the same ports


def _ephemeral_low(path: Path = EPHEMERAL_RANGE) -> int:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768   # Linux's default


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port of `kind` (TCP or UDP) that nothing has bound, outside the ephemeral
    range where there is room below it; else one the kernel picks."""
    high = _ephemeral_low()
    if high - LOWEST_PORT >= 1000:
        for _ in range(ATTEMPTS):
            port = _draw.randrange(LOWEST_PORT, high)
            with socket.socket(socket.AF_INET, kind) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    continue
                return port
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
