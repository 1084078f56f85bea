"""Hosts in network namespaces made here: a switch (a bridge in its own namespace) and hosts
linked to it by veth pairs, on addresses of our own. For the LAN tests and benchmark only:
nothing here touches the machine's own network."""

import shutil
import subprocess
import uuid


def _ip(*args, ns=None, check=True):
    cmd = (["ip", "netns", "exec", ns] if ns else []) + ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=10)


def available() -> str | None:
    """None if namespaces can be made here, else the reason why not."""
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    name = f"hwprobe{uuid.uuid4().hex[:6]}"
    probe = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"cannot create a network namespace: {probe.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


class Lab:
    """hosts: name → address on 10.231.<subnet>.0/24, all on one bridge."""

    def __init__(self, hosts: dict[str, str]):
        self.tag = uuid.uuid4().hex[:4]
        self.switch = f"hwsw{self.tag}"
        self.hosts = {name: f"hw{name[:4]}{self.tag}" for name in hosts}
        self.addresses = hosts
        self.created: list[str] = []
        try:
            self._build()
        except Exception:
            self.close()
            raise

    def _build(self):
        subprocess.run(["ip", "netns", "add", self.switch], check=True, timeout=10)
        self.created.append(self.switch)
        _ip("link", "add", "br0", "type", "bridge", ns=self.switch)
        _ip("link", "set", "br0", "up", ns=self.switch)
        for name, ns in self.hosts.items():
            subprocess.run(["ip", "netns", "add", ns], check=True, timeout=10)
            self.created.append(ns)
            host_end, switch_end = f"h{name[:4]}{self.tag}", self.port(name)
            _ip("link", "add", host_end, "type", "veth", "peer", "name", switch_end)
            _ip("link", "set", host_end, "netns", ns)
            _ip("link", "set", switch_end, "netns", self.switch)
            _ip("link", "set", switch_end, "master", "br0", "up", ns=self.switch)
            _ip("addr", "add", f"{self.addresses[name]}/24", "dev", host_end, ns=ns)
            _ip("link", "set", host_end, "up", ns=ns)
            _ip("link", "set", "lo", "up", ns=ns)

    def port(self, name: str) -> str:
        return f"s{name[:4]}{self.tag}"

    def exec(self, name: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[name], *argv]

    def link(self, name: str, up: bool) -> None:
        """Plug or unplug a host's cable at the switch."""
        _ip("link", "set", self.port(name), "up" if up else "down", ns=self.switch)

    def close(self):
        for ns in reversed(self.created):
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        self.created.clear()
