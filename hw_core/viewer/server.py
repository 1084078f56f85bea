"""The operator view's HTTP server (standard library only: ThreadingHTTPServer).

    GET  /              the page (static/index.html), GET /app.js its script
    GET  /events        Server-Sent Events: every channel's newest value on connect, then
                        each channel again when it changes (see live.py)
    GET  /api/state     the same newest values as one JSON object (scripts, tests)
    POST /api/command   {"command": "start"}: validated (commands.py), handed to the viewer
                        process, which publishes it; 400 with the reason when invalid

Every page gets its own stream, so a reload or a second tab simply opens another one.
Requests from other web sites are refused: a command must be a same-origin JSON POST, and on
a loopback address the Host header must be a loopback name, so that a page elsewhere (or a
DNS-rebound name) cannot switch feedback on or release an e-stop. Bound to anything but
loopback, the server needs a token (`[viewer] token`), and every command must carry it
(`Authorization: Bearer <token>`); the page takes it from its address (`…/#token=<token>`,
the fragment never leaves the browser) or asks for it.
"""

from __future__ import annotations

import hmac
import json
import logging
import queue
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote, urlsplit

from hw_core.viewer.commands import MAX_BODY_BYTES, CommandError, describe, parse_command
from hw_core.viewer.live import LiveChannels

log = logging.getLogger("hw.viewer.http")

STATIC = Path(__file__).resolve().parent / "static"
STATIC_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/app.js": ("app.js", "text/javascript; charset=utf-8"),
}
KEEPALIVE_S = 5.0     # an idle stream sends a comment this often, so dead sockets are noticed
RECONNECT_MS = 1000   # how soon a page's EventSource reconnects after losing the stream
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def viewer_url(host: str, port: int, token: str = "") -> str:
    """The page's address for `[viewer] host`, `port` and `token` (the supervisor prints it)."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host  # all interfaces: this machine's
    if ":" in shown:
        shown = f"[{shown}]"
    fragment = f"#token={quote(token, safe='')}" if token else ""
    return f"http://{shown}:{port}/{fragment}"


def is_loopback(host: str) -> bool:
    return host in LOOPBACK_HOSTS or host.startswith("127.")


class ViewerServer:
    """Serves the page and its streams on `host:port` (port 0: any free port); commands
    from the page go into `outbox`. Raises OSError when the address cannot be bound, and
    ValueError for a non-loopback `host` without a `token`."""

    def __init__(self, host: str, port: int, live: LiveChannels, outbox: queue.Queue, token: str = ""):
        if not is_loopback(host) and not token:
            raise ValueError(f"operator view on {host!r}: a non-loopback address needs a token "
                             f"([viewer] token), or bind 127.0.0.1")
        self.live = live
        self.outbox = outbox
        self.token = token
        self.httpd = ThreadingHTTPServer((host, port), _Handler)
        self.httpd.daemon_threads = True  # open streams never hold up the process's exit
        self.httpd.viewer = self
        self.host = host
        self.port = self.httpd.server_address[1]
        self.loopback_only = is_loopback(host)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return viewer_url(self.host, self.port, self.token)

    def token_ok(self, authorization: str) -> bool:
        """Whether a request's Authorization header carries the token (always, without one)."""
        if not self.token:
            return True
        scheme, _, given = authorization.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), self.token.encode())

    def start(self) -> None:
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="viewer-http",
                                        kwargs={"poll_interval": 0.2}, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.live.close()  # ends every open stream
        self.httpd.shutdown()
        self.httpd.server_close()


class _Handler(BaseHTTPRequestHandler):
    server_version = "HapticWorldViewer/1"

    @property
    def viewer(self) -> ViewerServer:
        return self.server.viewer

    def log_message(self, format, *args):  # noqa: A002 (the base class's name)
        log.debug("%s %s", self.address_string(), format % args)

    # ---- helpers
    def _send_json(self, status: HTTPStatus, body: dict) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(data)

    def _error(self, status: HTTPStatus, message: str) -> None:
        self._send_json(status, {"ok": False, "error": message})

    def _host_allowed(self) -> bool:
        if not self.viewer.loopback_only:
            return True
        host = urlsplit(f"//{self.headers.get('Host', '')}").hostname or ""
        return host in LOOPBACK_HOSTS

    # ---- GET
    def do_GET(self):
        if not self._host_allowed():
            return self._error(HTTPStatus.FORBIDDEN, "Host header is not a loopback address")
        path = urlsplit(self.path).path
        if path in STATIC_FILES:
            name, content_type = STATIC_FILES[path]
            data = (STATIC / name).read_bytes()
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            self.wfile.write(data)
        elif path == "/events":
            self._stream_events()
        elif path == "/api/state":
            self._send_json(HTTPStatus.OK, self.viewer.live.snapshot())
        else:
            self._error(HTTPStatus.NOT_FOUND, f"no page {path}; the operator view is at /")

    def _stream_events(self) -> None:
        live = self.viewer.live
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        version = 0  # a new page gets every channel's newest value first
        try:
            self.wfile.write(f"retry: {RECONNECT_MS}\n\n".encode())
            while not live.closed:
                version, changed = live.changes_since(version, KEEPALIVE_S)
                if changed:
                    chunk = "".join(f"event: {name}\ndata: {text}\n\n" for name, text in changed)
                else:
                    chunk = ": keepalive\n\n"
                self.wfile.write(chunk.encode())
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass  # the page was closed or reloaded: its stream ends here

    # ---- POST
    def do_POST(self):
        if not self._host_allowed():
            return self._error(HTTPStatus.FORBIDDEN, "Host header is not a loopback address")
        path = urlsplit(self.path).path
        if path != "/api/command":
            return self._error(HTTPStatus.NOT_FOUND, f"no endpoint {path}; commands go to /api/command")
        if not self.viewer.token_ok(self.headers.get("Authorization", "")):
            return self._error(HTTPStatus.UNAUTHORIZED,
                               "command refused: this operator view needs its token ([viewer] token); "
                               "open the address the supervisor prints (…/#token=…)")
        origin = self.headers.get("Origin")
        if origin and urlsplit(origin).netloc != self.headers.get("Host", ""):
            return self._error(HTTPStatus.FORBIDDEN, f"cross-origin command from {origin} refused")
        content_type = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
        if content_type != "application/json":
            return self._error(HTTPStatus.BAD_REQUEST,
                               f"Content-Type must be application/json, got {content_type or 'none'!r}")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            return self._error(HTTPStatus.BAD_REQUEST, "Content-Length is required")
        if not 0 <= length <= MAX_BODY_BYTES:
            return self._error(HTTPStatus.BAD_REQUEST,
                               f"body of {length} bytes; a command is at most {MAX_BODY_BYTES}")
        try:
            msg = parse_command(self.rfile.read(length))
        except CommandError as exc:
            return self._error(HTTPStatus.BAD_REQUEST, str(exc))
        try:
            self.viewer.outbox.put_nowait(msg)
        except queue.Full:
            return self._error(HTTPStatus.SERVICE_UNAVAILABLE, "the viewer is not keeping up; try again")
        self._send_json(HTTPStatus.OK, {"ok": True, "sent": describe(msg)})
