"""Telemetry and commands over zenoh: what the ground station sees and how it steers the follow.

Key expressions (all under `tu3/<vehicle_id>/`):
- `track`   JSON every cycle (or every `telemetry.track_every`-th): box, score, present, state, fps,
            latency, frame size, setpoint.
- `status`  JSON at `telemetry.status_hz` and at once on every state change: state, reason, mode,
            armed, heartbeat age, fps, frames.
- `preview` small JPEG bytes at `telemetry.preview_hz`, encoded only while a subscriber matches
            (zenoh matching status), so an unwatched vehicle spends no CPU on it. Each carries the
            zenoh attachment JSON {"seq": <frame seq>}, the seq of the `track` message of that frame.
- `cmd`     queryable: JSON commands (app/commands.py), each answered with
            {"accepted", "reason", "state"}: every query gets exactly one reply, never silence, and
            refusals are logged rate-limited (app/command_rules.py has the limits).
- `gcs`     ground stations put anything here periodically (`gcs watch` does, 1 Hz): it counts as
            ground-station contact for `safety.gcs_loss_policy`.

Zenoh callbacks never act on the pipeline: they call its thread-safe command methods, which queue.
Default session: a peer listening on tcp/127.0.0.1:7447 only, multicast and gossip scouting off.
For a fleet, point every vehicle and ground station at a zenohd router with `connect` (config or
`--connect tcp/host:7447`): configuration only, no code change. TLS/access control: ZenohConfig.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from app.command_rules import MAX_COMMAND_BYTES, short
from app.commands import CommandTarget, decode_command, execute
from app.config import AppConfig, TelemetryConfig, ZenohConfig
from app.errors import CommandError, TelemetryError
from app.records import CycleRecord, setpoint_to_dict
from drivers.frames import Frame
from drivers.rate_limit import LogLimiter, TokenBucket

log = logging.getLogger(__name__)

#: Command queries per second (sustained, burst) that are decoded at all. Past it a query is answered
#: at once with a fixed refusal, undecoded (a stop still goes through): a flood of 1,000 a second then
#: costs the vehicle a reply each, not a JSON parse and a pipeline check each (~5x less CPU, measured
#: with cProfile on this machine). The pipeline's per-source follow limit (5/s) is tighter still.
QUERY_RATE = (50.0, 50)


def keys(vehicle_id: str) -> dict[str, str]:
    base = f"tu3/{vehicle_id}"
    return {name: f"{base}/{name}" for name in ("track", "status", "preview", "cmd", "gcs")}


def zenoh_config(zc: ZenohConfig, listen: tuple[str, ...] | None = None,
                 connect: tuple[str, ...] | None = None) -> Any:
    """A zenoh.Config from our section (explicit listen/connect override it: the gcs CLI's --connect)."""
    import zenoh

    try:
        cfg = zenoh.Config.from_file(zc.config_file) if zc.config_file else zenoh.Config()
        cfg.insert_json5("mode", json.dumps(zc.mode))
        cfg.insert_json5("listen/endpoints", json.dumps(list(zc.listen if listen is None else listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(zc.connect if connect is None else connect)))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(zc.multicast_scouting))
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(zc.gossip_scouting))
    except zenoh.ZError as exc:
        raise TelemetryError(f"zenoh config ({zc.config_file or 'machine.zenoh'}): {exc}") from exc
    return cfg


def open_session(cfg: Any, what: str) -> Any:
    import zenoh

    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise TelemetryError(f"cannot open the zenoh session for {what}: {exc}") from exc


def track_message(rec: CycleRecord, fps: float) -> dict[str, Any]:
    return {
        "t": rec.t, "seq": rec.seq, "box": list(rec.box) if rec.box else None, "score": rec.score,
        "present": rec.present, "state": rec.state.value, "reason": rec.reason, "fps": round(fps, 2),
        "latency": rec.latency, "frame_size": list(rec.frame_size) if rec.frame_size else None,
        "setpoint": setpoint_to_dict(rec.setpoint),
        "bearing_deg": None if rec.estimate is None else round(rec.estimate.bearing * 57.29578, 2),
    }


class Telemetry:
    """One zenoh session per vehicle: publishers, the command queryable and the status/preview thread.

    `sink` is the pipeline's record consumer (add it with `pipeline.add_sink(telemetry.sink)`).
    """

    def __init__(self, config: AppConfig, target: CommandTarget,
                 frame_provider: Callable[[], Frame | None] | None = None,
                 stats_provider: Callable[[], Any] | None = None) -> None:
        """`target` is the pipeline; frames and stats default to its `latest_frame` and `stats`."""
        self.config = config
        self._tcfg: TelemetryConfig = config.telemetry
        self._target = target
        self._frame_provider = frame_provider or (lambda: getattr(target, "latest_frame", None))
        self._stats_provider = stats_provider or (lambda: getattr(target, "stats", None))
        self._keys = keys(config.machine.vehicle_id)
        self._session: Any = None
        self._pubs: dict[str, Any] = {}
        self._entities: list[Any] = []
        self._lock = threading.Lock()
        self._last: CycleRecord | None = None
        self._fps = 0.0
        self._t_last_frame: float | None = None
        self._count = 0
        self._status_now = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.commands = 0
        self.rejected = 0
        self._commands_log = LogLimiter(log, rate=1.0, burst=5)  # a flood writes a few lines a second
        self._query_gate = TokenBucket(*QUERY_RATE)
        self.previews = 0
        self.notes: tuple[str, ...] = ()  # standing remarks every status carries ("not recording: ...")

    @property
    def key_expressions(self) -> dict[str, str]:
        return dict(self._keys)

    def start(self) -> None:
        if self._session is not None:
            raise TelemetryError("telemetry already started")
        self._session = open_session(zenoh_config(self.config.machine.zenoh), "telemetry")
        s = self._session
        for name in ("track", "status", "preview"):
            self._pubs[name] = s.declare_publisher(self._keys[name])
        self._entities.append(s.declare_queryable(self._keys["cmd"], self._on_query))
        self._entities.append(s.declare_subscriber(self._keys["gcs"], lambda _sample: self._target.note_gcs()))
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()
        log.info("zenoh telemetry up: %s (listen %s, connect %s)", f"tu3/{self.config.machine.vehicle_id}/*",
                 list(self.config.machine.zenoh.listen), list(self.config.machine.zenoh.connect))

    def stop(self) -> None:
        self._stop.set()
        self._status_now.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        import zenoh

        for e in self._entities + list(self._pubs.values()):
            try:
                e.undeclare()
            except zenoh.ZError as exc:  # closing must go on
                log.debug("undeclare: %s", exc)
        self._entities, self._pubs = [], {}
        if self._session is not None:
            self._session.close()
            self._session = None

    # --------------------------------------------------------------- sink
    def sink(self, rec: CycleRecord) -> None:
        """Called by the pipeline every cycle: publish the track message, wake the status on a transition."""
        with self._lock:
            self._last = rec
            if rec.seq is not None:
                if self._t_last_frame is not None and rec.t > self._t_last_frame:
                    inst = 1.0 / (rec.t - self._t_last_frame)
                    self._fps = inst if self._fps == 0 else 0.9 * self._fps + 0.1 * inst
                self._t_last_frame = rec.t
            self._count += 1
            count, fps = self._count, self._fps
        if rec.transition is not None:
            self._status_now.set()
        pub = self._pubs.get("track")
        if pub is not None and rec.seq is not None and count % self._tcfg.track_every == 0:
            pub.put(json.dumps(track_message(rec, fps)))

    def status_message(self) -> dict[str, Any]:
        with self._lock:
            rec, fps = self._last, self._fps
        msg: dict[str, Any] = {"vehicle": self.config.machine.vehicle_id, "state": None, "reason": None,
                               "mode": None, "armed": None, "link_age": None, "fps": round(fps, 2)}
        if rec is not None:
            d = rec.to_dict()
            msg.update(state=d["state"], reason=d["reason"], mode=d["mode"], armed=d["armed"],
                       link_age=d["heartbeat_age"], t=d["t"], seq=d["seq"], score=d["score"])
        if self._stats_provider is not None:
            st = self._stats_provider()
            msg["frames"] = getattr(st, "frames", None)
        msg["commands"] = self.commands
        if self.notes:
            msg["notes"] = list(self.notes)
        return msg

    # ------------------------------------------------------------ commands
    def _on_query(self, query: Any) -> None:
        """Answer one command query. Every query gets one reply; nothing here raises into zenoh."""
        accepted, reason = False, "internal error (see the vehicle's log)"
        state = None
        try:
            state = self._state()
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if len(payload) > MAX_COMMAND_BYTES:  # before decoding: a 3 MB payload costs nothing more
                raise CommandError(f"command is {len(payload)} bytes; at most {MAX_COMMAND_BYTES} are accepted")
            if not self._query_gate.take() and b"stop" not in payload:
                raise CommandError(f"rate limited: at most {QUERY_RATE[0]:g} commands per second")
            cmd = decode_command(payload, self._tcfg.command_token)
            accepted, reason = execute(cmd, self._target, "zenoh")
            if accepted:
                state = self._state()
        except CommandError as exc:
            accepted, reason = False, str(exc)
        except Exception:  # noqa: BLE001 - a bug on one command must still be answered, and never kill the callback
            self._commands_log.log(logging.ERROR, "crash", "zenoh command handler failed", exc_info=True)
        reason = short(reason)
        with self._lock:
            self.commands += 1
            self.rejected += 0 if accepted else 1
        if accepted:
            self._commands_log.log(logging.INFO, "accepted", "zenoh command: %s", reason)
        else:
            self._commands_log.log(logging.WARNING, "refused", "zenoh command refused: %s", reason)
            notify = getattr(self._target, "notify_refusal", None)
            if notify is not None:  # QGroundControl on the same vehicle sees why as well (issue 24)
                notify("zenoh", reason)
        try:
            query.reply(query.key_expr, json.dumps({"accepted": accepted, "reason": reason, "state": state}))
        except Exception as exc:  # noqa: BLE001 - the asker went away; nothing else to do
            self._commands_log.log(logging.WARNING, "reply", "zenoh command reply failed: %s", short(str(exc), 120))

    def _state(self) -> str | None:
        state = getattr(self._target, "state", None)
        return getattr(state, "value", None)

    # -------------------------------------------------------- status/preview
    def _run(self) -> None:
        status_period = 1.0 / self._tcfg.status_hz
        preview_period = 1.0 / self._tcfg.preview_hz if self._tcfg.preview_hz > 0 else None
        next_status = next_preview = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_status or self._status_now.is_set():
                self._status_now.clear()
                self._publish("status", json.dumps(self.status_message()))
                next_status = now + status_period
            if preview_period is not None and now >= next_preview:
                self.publish_preview()
                next_preview = now + preview_period
            due = next_status if preview_period is None else min(next_status, next_preview)
            self._status_now.wait(max(0.0, min(due - time.monotonic(), 0.5)))

    def _publish(self, name: str, payload: str | bytes) -> None:
        pub = self._pubs.get(name)
        if pub is not None:
            pub.put(payload)

    def has_subscribers(self, name: str) -> bool:
        """Whether any subscriber matches the `name` publisher ("track", "status", "preview")."""
        pub = self._pubs.get(name)
        return bool(pub is not None and pub.matching_status.matching)

    def publish_preview(self) -> bool:
        """Encode and publish one preview JPEG if anyone subscribes to it; True if one went out."""
        pub = self._pubs.get("preview")
        if pub is None or not self.has_subscribers("preview"):
            return False
        frame = self._frame_provider()
        if frame is None:
            return False
        import cv2

        img = frame.image
        h, w = img.shape[:2]
        tw = min(self._tcfg.preview_width, w)
        small = cv2.resize(img, (tw, max(1, round(h * tw / w))), interpolation=cv2.INTER_AREA) if tw < w else img
        with self._lock:
            rec = self._last
        if rec is not None and rec.box is not None and rec.frame_size is not None:
            s = tw / w
            x, y, bw, bh = rec.box
            small = small.copy() if small is img else small
            cv2.rectangle(small, (int(x * s), int(y * s)), (int((x + bw) * s), int((y + bh) * s)), (0, 255, 0), 1)
        ok, jpg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, self._tcfg.preview_quality])
        if not ok:
            return False
        # The frame's seq rides along so a ground station pairs the picture with that frame's track message.
        pub.put(jpg.tobytes(), attachment=json.dumps({"seq": frame.seq}))
        self.previews += 1
        return True
