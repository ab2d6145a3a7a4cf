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
"""

from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

import zenoh

from app.gcs_ui.errors import CommandRejected, GcsUiError, VehicleUnreachable
from app.gcs_ui.gate import Unlocks, check_follow, parse_page_command, vehicle_request
from app.gcs_ui.vehicle import VehicleWatch, check_vehicle_id
from drivers.clock import Clock

log = logging.getLogger(__name__)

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
    min_box_px: float = 4.0

    def __post_init__(self) -> None:
        check_vehicle_id(self.vehicle)
        if not 0 <= self.port <= 65535:
            raise GcsUiError(f"port: must be 0..65535, got {self.port}")
        if len(self.token) < 4:
            raise GcsUiError("token: must be at least 4 characters")
        for name in ("vehicle_timeout", "viewer_lease", "command_timeout", "min_box_px"):
            if getattr(self, name) <= 0:
                raise GcsUiError(f"{name}: must be > 0, got {getattr(self, name)}")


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
        handler = type("Handler", (_Handler,), {"ui": self})
        try:
            httpd = ThreadingHTTPServer((self.config.host, self.config.port), handler)
        except OSError as exc:
            raise GcsUiError(f"cannot listen on {self.config.host}:{self.config.port}: {exc}") from exc
        httpd.daemon_threads = True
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

    def unlock(self, body: Any) -> dict[str, Any]:
        token = body.get("token") if isinstance(body, dict) else None
        session = self.unlocks.unlock(token)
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
            request = vehicle_request(cmd, self.config.vehicle_token or self.config.token)
        except CommandRejected as exc:
            log.info("command refused before sending: %s", exc)
            result["reason"] = str(exc)
            return result
        result["request"] = {k: v for k, v in request.items() if k != "token"}
        try:
            reply = self.watch.send_command(request)
        except VehicleUnreachable as exc:
            log.warning("%s: %s", request["cmd"], exc)
            result.update(sent=True, reason=str(exc))
            return result
        log.info("%s -> %s", result["request"], reply)
        result.update(
            sent=True,
            accepted=reply["accepted"],
            reason=str(reply.get("reason", "")),
            state=reply.get("state"),
        )
        return result


class _Handler(BaseHTTPRequestHandler):
    """HTTP plumbing only; every decision is in GcsUi."""

    ui: GcsUi
    server_version = "tu3-gcs-ui"
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (stdlib signature)
        log.debug("%s %s", self.address_string(), format % args)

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
            self._json(HTTPStatus.NOT_FOUND, {"reason": f"no such path {url.path}"})

    def _preview(self, query: dict[str, list[str]]) -> None:
        viewer = (query.get("viewer") or [""])[0]
        if not viewer or len(viewer) > 64:
            self._json(HTTPStatus.BAD_REQUEST, {"reason": "viewer=<page id> is required"})
            return
        try:
            after = int((query.get("after") or ["0"])[0])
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

    def do_POST(self) -> None:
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
        try:
            body = json.loads(self.rfile.read(length))
        except (ValueError, UnicodeDecodeError) as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"reason": f"body is not JSON: {exc}"})
            return
        path = urlsplit(self.path).path
        if path == "/api/unlock":
            try:
                self._json(HTTPStatus.OK, self.ui.unlock(body))
            except CommandRejected as exc:
                self._json(HTTPStatus.FORBIDDEN, {"ok": False, "reason": str(exc)})
        elif path == "/api/cmd":
            self._json(HTTPStatus.OK, self.ui.command(body))
        else:
            self._json(HTTPStatus.NOT_FOUND, {"reason": f"no such path {path}"})
