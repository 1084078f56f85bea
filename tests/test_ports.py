"""free_port: a port no zenoh session listening on port 0 can be handed meanwhile."""

import socket

import pytest

from hw_core import ports


@pytest.mark.parametrize("kind", [socket.SOCK_STREAM, socket.SOCK_DGRAM])
def test_a_free_port_lies_below_the_ephemeral_range_and_binds(kind):
    low = ports._ephemeral_low()
    for _ in range(20):
        port = ports.free_port(kind)
        assert ports.LOWEST_PORT <= port < low
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", port))


def test_a_port_in_use_is_never_returned(monkeypatch):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        busy = taken.getsockname()[1]
        taken.listen()
        draws = iter([busy, busy, busy + 1 if busy + 1 < 65536 else busy - 1])
        monkeypatch.setattr(ports, "_ephemeral_low", lambda: 65535)
        monkeypatch.setattr(ports._draw, "randrange", lambda lo, hi: next(draws))
        assert ports.free_port() != busy


def test_the_range_is_read_and_without_room_below_it_the_kernel_picks(tmp_path, monkeypatch):
    wide = tmp_path / "range"
    wide.write_text("1024\t65535\n")
    assert ports._ephemeral_low(wide) == 1024
    assert ports._ephemeral_low(tmp_path / "missing") == 32768   # Linux's default
    monkeypatch.setattr(ports, "_ephemeral_low", lambda: 1024)
    monkeypatch.setattr(ports._draw, "randrange", lambda lo, hi: pytest.fail("drew below a full range"))
    port = ports.free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
