"""How a process joins the rig over zenoh: the `[transport]` section of a task config.

Plain data, so that the config loader (and everything that reads a config, like the pure
supervision policy) does not load zenoh; hw_core/transport.py turns it into a zenoh config.

The default binds 127.0.0.1 only, with multicast scouting off; every process listens on an
ephemeral loopback port and connects to the rig's hub endpoint (held by the supervisor), and
gossip lets peers link directly. A LAN setup names its endpoints (and TLS, see `TlsConfig`)
in its config file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

DEFAULT_HUB = "tcp/127.0.0.1:7447"


@dataclass
class TlsConfig:
    """Mutual-TLS material for LAN endpoints (`tls/host:port`)."""

    root_ca_certificate: str
    certificate: str
    private_key: str


@dataclass
class TransportConfig:
    rig: str = "local"
    hub: str = DEFAULT_HUB                # the endpoint every process connects to ("" = none)
    mode: str = "peer"                    # peer on the rig; client on another LAN machine
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = field(default_factory=list)  # e.g. the rig's tls/<ip>:7448 (LAN host)
    lan_listen: list[str] = field(default_factory=list)  # the hub's TLS endpoints for LAN hosts
    inference_hosts: list[str] = field(default_factory=list)  # certificate names allowed to predict
    multicast_scouting: bool = False
    lease_ms: int = 2000                  # link lease: a silent peer is dropped after this
    tls: TlsConfig | None = None
