"""`tu3-follow gcs ui`: the live view served to a browser on the ground-station laptop.

Routes (all JSON unless noted; nothing is loaded from outside this package):
  GET  /                       the page (static/index.html, app.js, style.css)
  GET  /api/state              what the vehicle last said (VehicleSnapshot) plus the server's limits
  GET  /api/preview?after=N&viewer=V
                               long-poll: the newest JPEG with sequence > N (image/jpeg; headers X-Seq,
                               X-Epoch: the vehicle epoch of that picture, X-Track: JSON of the track
                               message of that frame), or 204 after ~1 s. The page asks for the next frame only once it drew the
                               last one, so a slow page or link skips frames and latency never builds up.
                               Each request renews viewer V's lease; the preview is subscribed only while
                               some lease is live.
  POST /api/unlock {"token"}   a per-page session id when the token is right
  POST /api/cmd {"cmd": "follow"|"stop", "bbox"|"point", "epoch", "frame_size", "session"}
                               checked by `gate`, then sent to the vehicle's `cmd` queryable; the reply says
                               whether it was sent and whether the vehicle accepted it, and why.

Binds 127.0.0.1 by default; on loopback the Host header must name loopback (no DNS rebinding).

Hardening (issue 17): at most `UiConfig.max_connections` connections at once (more get 503 and are
closed; 100 idle connections used to hold 100 threads), a socket timeout on each, bodies parsed by
the shared limits of app/command_rules.py (size, depth, number length: no traceback for deep JSON or
a 1,000-digit number), unlocks throttled per client (gate.UNLOCK_RATE), follows sent to the vehicle
at most `FOLLOW_RATE` a second (a stop is never held back), and every request answered with JSON
or a status line: a failure inside a handler is a 500 with a one-line log, never a traceback.

The Stop always gets through (issue 24: any local process that held the 32 slots, idle or slow, got the
operator's Stop a 503 for up to the 10 s socket timeout). `Slots` admits a connection to one of
`max_connections` general slots (at most `max_per_client` per client address), else to one of
`reserved_for_stop` reserve slots, where only `POST /api/cmd {"cmd": "stop"}` is served (anything else
gets 503 and is closed). Waiting for a request has a deadline, whatever the client trickles:
`request_timeout` (3 s) on a general slot, `reserve_timeout` (1 s) on a reserve one; a reaper thread
shuts down a connection past its deadline, so slow clients that take every slot free the reserve
within a second and the page's Stop (which retries a 503 for 5 s) is served.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import sys
import threading
import time
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

import zenoh

from app.command_rules import MIN_BOX_PX, load_json, short
from app.errors import CommandError
from app.gcs_ui.errors import CommandRejected, GcsUiError, VehicleUnreachable
from app.gcs_ui.gate import (
    MIN_TOKEN_CHARS,
    Unlocks,
    UnlockThrottled,
    check_follow,
    parse_page_command,
    vehicle_request,
)
from app.gcs_ui.vehicle import VehicleWatch, check_vehicle_id
from drivers.clock import Clock
from drivers.rate_limit import LogLimiter, TokenBucket

log = logging.getLogger(__name__)
#: Follows this view sends to the vehicle per second (sustained, burst); the vehicle limits again.
FOLLOW_RATE = (5.0, 10)

#: The only files served; anything else is 404 (no directory walking).
STATIC_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/static/style.css": ("style.css", "text/css; charset=utf-8"),
}
LOOPBACK_HOSTS = {"127.0.0.1", "localhost", "::1", "[::1]"}
MAX_BODY = 4096
#: How long one preview long-poll waits for a new frame before answering 204.
PREVIEW_POLL_S = 1.0
SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "default-src 'self'; img-src 'self' blob:; connect-src 'self'",
}


@dataclass(frozen=True, slots=True)
class UiConfig:
    """How the web view serves and how strict it is. Times in seconds."""

    vehicle: str = "tu3-01"
    host: str = "127.0.0.1"
    port: int = 8080
    token: str = ""  # unlocks a page for commands
    vehicle_token: str | None = None  # the vehicle's telemetry.command_token; None = the same as `token`
    vehicle_timeout: float = 3.0
    viewer_lease: float = 4.0
    command_timeout: float = 2.0
    min_box_px: float = MIN_BOX_PX  # never below the vehicle's own minimum (app/command_rules.py)
    max_connections: int = 32  # open HTTP connections at once; a page uses 2-6
    socket_timeout: float = 10.0  # seconds one socket read or write may block (a backstop)
    max_per_client: int = 16  # general slots one client address may hold
    reserved_for_stop: int = 4  # extra connections on which only a stop is served
    request_timeout: float = 3.0  # seconds a general slot may wait for (or read) one request
    reserve_timeout: float = 1.0  # the same on a reserve slot

    def __post_init__(self) -> None:
        check_vehicle_id(self.vehicle)
        if not 0 <= self.port <= 65535:
            raise GcsUiError(f"port: must be 0..65535, got {self.port}")
        if len(self.token) < MIN_TOKEN_CHARS:
            raise GcsUiError(f"token: must be at least {MIN_TOKEN_CHARS} characters, got {len(self.token)}")
        for name in ("vehicle_timeout", "viewer_lease", "command_timeout", "socket_timeout", "max_connections",
                     "max_per_client", "reserved_for_stop", "request_timeout", "reserve_timeout"):
            if getattr(self, name) <= 0:
                raise GcsUiError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.min_box_px < MIN_BOX_PX:
            raise GcsUiError(f"min_box_px: must be >= {MIN_BOX_PX:g} (the vehicle's minimum), got {self.min_box_px}")


GENERAL, RESERVE = "general", "reserve"


class Slots:
    """Who may hold a connection: `general` slots (at most `per_client` per address), then `reserve`
    slots that serve only a stop. Thread-safe; pure bookkeeping, no sockets (tested on its own)."""

    def __init__(self, general: int, per_client: int, reserve: int) -> None:
        self._limits = {GENERAL: general, RESERVE: reserve}
        self._per_client = per_client
        self._used = {GENERAL: 0, RESERVE: 0}
        self._clients: dict[str, int] = {}  # general slots per client address
        self._lock = threading.Lock()

    def admit(self, client: str) -> str | None:
        """GENERAL, RESERVE or None (refuse: every slot is taken)."""
        with self._lock:
            if self._used[GENERAL] < self._limits[GENERAL] and self._clients.get(client, 0) < self._per_client:
                self._used[GENERAL] += 1
                self._clients[client] = self._clients.get(client, 0) + 1
                return GENERAL
            if self._used[RESERVE] < self._limits[RESERVE]:
                self._used[RESERVE] += 1
                return RESERVE
            return None

    def release(self, kind: str, client: str) -> None:
        with self._lock:
            self._used[kind] -= 1
            if kind == GENERAL:
                left = self._clients.get(client, 1) - 1
                if left > 0:
                    self._clients[client] = left
                else:
                    self._clients.pop(client, None)

    def in_use(self) -> dict[str, int]:
        with self._lock:
            return dict(self._used)


class _Server(ThreadingHTTPServer):
    """ThreadingHTTPServer with general and stop-only connection slots, a deadline on every wait for a
    request (enforced by `reap()`) and one-line error logs."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], handler: type[BaseHTTPRequestHandler], config: UiConfig,
                 limited: LogLimiter) -> None:
        self.slots = Slots(config.max_connections, config.max_per_client, config.reserved_for_stop)
        self._max = config.max_connections
        self._timeouts = {GENERAL: config.request_timeout, RESERVE: config.reserve_timeout}
        self._limited = limited
        self._conns: dict[Any, tuple[str, str]] = {}  # socket -> (slot kind, client address)
        self._deadlines: dict[Any, float] = {}  # socket -> when its awaited request must be in
        self._lock = threading.Lock()
        self.refused = 0
        self.reaped = 0
        super().__init__(address, handler)

    def process_request(self, request: Any, client_address: Any) -> None:
        client = str(client_address[0])
        kind = self.slots.admit(client)
        if kind is None:
            self.refused += 1
            self._limited.log(logging.WARNING, "busy", "refused a connection from %s: %d connections open",
                              client, self._max)
            try:
                request.settimeout(0.5)
                request.sendall(b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
            except OSError:
                pass
            self.shutdown_request(request)
            return
        with self._lock:
            self._conns[request] = (kind, client)
        try:
            super().process_request(request, client_address)
        except Exception:
            self._forget(request)
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._forget(request)

    def _forget(self, request: Any) -> None:
        with self._lock:
            kind, client = self._conns.pop(request, (None, ""))
            self._deadlines.pop(request, None)
        if kind is not None:
            self.slots.release(kind, client)

    def slot_of(self, request: Any) -> str:
        with self._lock:
            return self._conns.get(request, (GENERAL, ""))[0]

    def awaiting(self, request: Any) -> None:
        """The connection now waits for (or reads) a request: it has until its slot's timeout."""
        kind = self.slot_of(request)
        with self._lock:
            self._deadlines[request] = time.monotonic() + self._timeouts[kind]

    def arrived(self, request: Any) -> None:
        """The request is in (line, headers, body): no deadline while it is answered (a long-poll)."""
        with self._lock:
            self._deadlines.pop(request, None)

    def reap(self) -> int:
        """Shut down every connection past its deadline (its handler then sees end of file and ends,
        freeing the slot); returns how many."""
        now = time.monotonic()
        with self._lock:
            late = [r for r, t in self._deadlines.items() if t <= now]
            for r in late:
                del self._deadlines[r]
        for r in late:
            with contextlib.suppress(OSError):
                r.shutdown(socket.SHUT_RDWR)
        self.reaped += len(late)
        return len(late)

    def handle_error(self, request: Any, client_address: Any) -> None:
        exc = sys.exc_info()[1]
        self._limited.log(logging.WARNING, "error", "request from %s failed: %s: %s", client_address[0],
                     type(exc).__name__, short(str(exc), 120))


def _static(name: str) -> bytes:
    return resources.files("app.gcs_ui").joinpath("static", name).read_bytes()


class GcsUi:
    """The web view for one vehicle: `start()` serves in a thread, `stop()` shuts down and joins.

    `session` is an open zenoh session the caller owns (and closes after `stop()`).
    """

    def __init__(self, config: UiConfig, session: zenoh.Session, clock: Clock | None = None) -> None:
        self.config = config
        self.watch = VehicleWatch(
            session,
            config.vehicle,
            clock=clock,
            vehicle_timeout=config.vehicle_timeout,
            viewer_lease=config.viewer_lease,
            command_timeout=config.command_timeout,
        )
        self.unlocks = Unlocks(config.token)
        self._follows = TokenBucket(*FOLLOW_RATE)
        self.limited_log = LogLimiter(log, rate=1.0, burst=5)  # a flood writes a few lines a second
        self.rate_limited = 0
        self._httpd: ThreadingHTTPServer | None = None
        self._threads: list[threading.Thread] = []
        self._stopping = threading.Event()

    @property
    def url(self) -> str:
        if self._httpd is None:
            raise GcsUiError("not started")
        host, port = self._httpd.server_address[:2]
        name = host.decode() if isinstance(host, bytes) else str(host)
        return f"http://{'127.0.0.1' if name in ('0.0.0.0', '') else name}:{port}/"

    def start(self) -> None:
        if self._httpd is not None:
            raise GcsUiError("GcsUi already started")
        handler = type("Handler", (_Handler,), {"ui": self, "timeout": self.config.socket_timeout})
        try:
            httpd = _Server((self.config.host, self.config.port), handler, self.config, self.limited_log)
        except OSError as exc:
            raise GcsUiError(f"cannot listen on {self.config.host}:{self.config.port}: {exc}") from exc
        try:
            self.watch.start()
        except Exception:
            httpd.server_close()
            raise
        self._httpd = httpd
        self._stopping.clear()
        self._threads = [
            threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.2}, name="gcs-ui-http"),
            threading.Thread(target=self._housekeeping, name="gcs-ui-leases"),
            threading.Thread(target=self._reaper, args=(httpd,), name="gcs-ui-reaper"),
        ]
        for t in self._threads:
            t.start()
        log.info("ground-station view for vehicle %s at %s", self.config.vehicle, self.url)
        if self.config.host not in LOOPBACK_HOSTS:
            log.warning("serving on %s: anyone on that network can watch (commands still need the token)",
                        self.config.host)

    def stop(self) -> None:
        """Wake waiting requests, stop serving, undeclare zenoh, join every thread."""
        if self._httpd is None:
            return
        self._stopping.set()
        self.watch.stop()
        self._httpd.shutdown()
        for t in self._threads:
            t.join()
        self._httpd.server_close()
        self._httpd = None
        self._threads = []

    def _reaper(self, httpd: _Server) -> None:
        """Ten times a second: close connections that did not deliver a request in time."""
        while not self._stopping.wait(0.1):
            httpd.reap()

    def _housekeeping(self) -> None:
        """Drop expired viewer leases (with the last one, the preview subscription); while a page
        watches, tell the vehicle once a second that its ground station is there."""
        beat = False
        while not self._stopping.wait(0.5):
            watching = self.watch.expire_viewers() > 0
            beat = not beat
            if watching and beat:
                self.watch.ground_station_alive()

    # ---------------------------------------------------------------- request logic (no HTTP here)

    def state(self) -> dict[str, Any]:
        snap = self.watch.snapshot().to_dict()
        snap["limits"] = {
            "vehicle_timeout": self.config.vehicle_timeout,
            "min_box_px": self.config.min_box_px,
        }
        return snap

    def unlock(self, body: Any, client: str = "") -> dict[str, Any]:
        token = body.get("token") if isinstance(body, dict) else None
        try:
            session = self.unlocks.unlock(token, client)
        except CommandRejected as exc:
            self.limited_log.log(logging.WARNING, "unlock", "unlock refused (%s): %s", client or "?", exc)
            raise
        log.info("a page was unlocked for commands")
        return {"ok": True, "session": session}

    def command(self, body: Any) -> dict[str, Any]:
        """Check, send and report one command. Never raises for a bad command: the answer says why."""
        result: dict[str, Any] = {"sent": False, "accepted": False, "cmd": None}
        try:
            self.unlocks.check(body.get("session") if isinstance(body, dict) else None)
            cmd = parse_page_command(body)
            result["cmd"] = cmd.cmd
            if cmd.cmd == "follow":
                check_follow(cmd, self.watch.snapshot(), min_box_px=self.config.min_box_px)
                if not self._follows.take():
                    self.rate_limited += 1
                    raise CommandRejected(f"rate limited: at most {FOLLOW_RATE[0]:g} follows a second")
            request = vehicle_request(cmd, self.config.vehicle_token or self.config.token)
        except CommandRejected as exc:
            self.limited_log.log(logging.INFO, "refused", "command refused before sending: %s", exc)
            result["reason"] = short(str(exc))
            return result
        result["request"] = {k: v for k, v in request.items() if k != "token"}
        try:
            reply = self.watch.send_command(request)
        except VehicleUnreachable as exc:
            self.limited_log.log(logging.WARNING, "unreachable", "%s: %s", request["cmd"], exc)
            result.update(sent=True, reason=short(str(exc)))
            return result
        self.limited_log.log(logging.INFO, "sent", "%s -> %s", result["request"], short(str(reply)))
        result.update(
            sent=True,
            accepted=reply.get("accepted") is True,
            reason=short(str(reply.get("reason", ""))),
            state=reply.get("state") if isinstance(reply.get("state"), str) else None,
        )
        return result


class _Handler(BaseHTTPRequestHandler):
    """HTTP plumbing only; every decision is in GcsUi."""

    ui: GcsUi
    server_version = "tu3-gcs-ui"
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (stdlib signature)
        log.debug("%s %s", self.address_string(), format % args)

    def setup(self) -> None:
        super().setup()
        server = self.server
        self.reserve = isinstance(server, _Server) and server.slot_of(self.request) == RESERVE

    def handle_one_request(self) -> None:
        """Each wait for a request has its slot's deadline (`_Server.reap` enforces it)."""
        if isinstance(self.server, _Server):
            self.server.awaiting(self.request)
        super().handle_one_request()
        if self.reserve:
            self.close_connection = True  # a reserve slot serves one stop, then frees itself

    def parse_request(self) -> bool:
        ok = super().parse_request()
        if ok and self.command != "POST" and isinstance(self.server, _Server):
            self.server.arrived(self.request)  # a POST is in once its body is (see _post)
        return ok

    def _busy(self) -> None:
        self.close_connection = True
        self._json(HTTPStatus.SERVICE_UNAVAILABLE,
                   {"ok": False, "reason": "busy: every connection is in use; only a stop is served now"})

    def _send(self, status: int, body: bytes, content_type: str, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        for k, v in {**SECURITY_HEADERS, **(extra or {})}.items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            try:
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):
                # the page navigated away mid-answer (a long-poll); nothing to do
                self.close_connection = True

    def _json(self, status: int, payload: Any) -> None:
        self._send(status, json.dumps(payload).encode(), "application/json")

    def _host_ok(self) -> bool:
        if self.ui.config.host not in LOOPBACK_HOSTS:
            return True
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        return host in LOOPBACK_HOSTS

    def do_GET(self) -> None:
        self._guarded(self._get)

    def do_POST(self) -> None:
        self._guarded(self._post)

    def _guarded(self, handle: Any) -> None:
        """Run one request; a bug answers 500 with a one-line log (never a traceback, never silence)."""
        try:
            handle()
        except (TimeoutError, ConnectionError):
            self.close_connection = True
        except Exception as exc:  # noqa: BLE001 - one bad request must not cost the connection a traceback
            self.ui.limited_log.log(logging.ERROR, "crash", "%s %s failed: %s: %s", self.command, short(self.path, 80),
                         type(exc).__name__, short(str(exc), 120))
            self.close_connection = True
            with contextlib.suppress(OSError):
                self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"ok": False, "reason": "internal error (see the log)"})

    def _get(self) -> None:
        if self.reserve:
            self._busy()
            return
        if not self._host_ok():
            self._json(HTTPStatus.FORBIDDEN, {"reason": "this view only answers to a loopback Host"})
            return
        url = urlsplit(self.path)
        query = parse_qs(url.query)
        if url.path in STATIC_FILES:
            name, ctype = STATIC_FILES[url.path]
            self._send(HTTPStatus.OK, _static(name), ctype)
        elif url.path == "/api/state":
            self._json(HTTPStatus.OK, self.ui.state())
        elif url.path == "/api/preview":
            self._preview(query)
        else:
            self._json(HTTPStatus.NOT_FOUND, {"reason": f"no such path {short(url.path, 80)}"})

    def _preview(self, query: dict[str, list[str]]) -> None:
        viewer = (query.get("viewer") or [""])[0]
        if not viewer or len(viewer) > 64:
            self._json(HTTPStatus.BAD_REQUEST, {"reason": "viewer=<page id> is required"})
            return
        try:
            raw_after = (query.get("after") or ["0"])[0]
            if len(raw_after) > 20:
                raise ValueError(raw_after)
            after = int(raw_after)
        except ValueError:
            self._json(HTTPStatus.BAD_REQUEST, {"reason": "after must be an integer"})
            return
        self.ui.watch.touch_viewer(viewer)
        frame = self.ui.watch.wait_preview(after, PREVIEW_POLL_S)
        if frame is None:
            self._send(HTTPStatus.NO_CONTENT, b"", "text/plain")
            return
        headers = {
            "X-Seq": str(frame.seq),
            "X-Epoch": frame.epoch,
            "X-Track": json.dumps(frame.track.to_dict() if frame.track else None),
        }
        self._send(HTTPStatus.OK, frame.jpeg, "image/jpeg", headers)

    def _post(self) -> None:
        if not self._host_ok():
            self._json(HTTPStatus.FORBIDDEN, {"reason": "this view only answers to a loopback Host"})
            return
        try:
            length = int(self.headers.get("Content-Length") or "0")
        except ValueError:
            length = -1
        if not 0 < length <= MAX_BODY:
            self.close_connection = True
            self._json(HTTPStatus.BAD_REQUEST, {"reason": f"body must be 1..{MAX_BODY} bytes of JSON"})
            return
        raw = self.rfile.read(length)
        if isinstance(self.server, _Server):
            self.server.arrived(self.request)
        try:
            body = load_json(raw, "body", MAX_BODY)
        except CommandError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"reason": short(str(exc))})
            return
        path = urlsplit(self.path).path
        if self.reserve and not (path == "/api/cmd" and isinstance(body, dict) and body.get("cmd") == "stop"):
            self._busy()
            return
        if path == "/api/unlock":
            try:
                self._json(HTTPStatus.OK, self.ui.unlock(body, self.client_address[0]))
            except UnlockThrottled as exc:
                self._json(HTTPStatus.TOO_MANY_REQUESTS, {"ok": False, "reason": str(exc)})
            except CommandRejected as exc:
                self._json(HTTPStatus.FORBIDDEN, {"ok": False, "reason": str(exc)})
        elif path == "/api/cmd":
            self._json(HTTPStatus.OK, self.ui.command(body))
        else:
            self._json(HTTPStatus.NOT_FOUND, {"reason": f"no such path {short(path, 80)}"})
