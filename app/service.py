"""`tu3-follow run`: the follow service on the vehicle (camera -> tracker -> smoother -> controller -> link).

`FollowService` owns every thread: the frame source (its grabber), the QGroundControl video encoder
(when `[video]` is enabled; started before the link so the camera component can advertise it), the
MAVLink link (reader, ticker),
the flight recorder (its writer threads; built before the pipeline, which runs on its instrumented
parts), the pipeline thread and zenoh telemetry; `start()` brings them up in that order and `stop()`
takes them down in reverse, each joined. systemd notify protocol (app/notify.py):
- READY=1 once the camera gave a frame, the tracker is built and self-checked (app/model_check.py:
  int8 that is off on this CPU is replaced by fp32; a model that fails even in fp32 leaves the service
  up but refusing to follow, the reason on zenoh status and in a STATUSTEXT) and the link is up;
- WATCHDOG=1 only while the pipeline is processing frames (a stalled camera or pipeline is killed
  and restarted by `WatchdogSec=`);
- STATUS= the follow state and its reason, on every change;
- SIGTERM / SIGINT: stop commanding (an explicit zero setpoint if we were following), STOPPING=1,
  join the threads, exit 0.

For bench tests `--camera` may be a video file or a GOT-10k-layout image folder (played at the
config's frame rate in real time) and `--link` any pymavlink URL (SITL: udpin:0.0.0.0:14550).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
import time
from dataclasses import replace
from typing import Any

from app.config import AppConfig, load_config
from app.configured_tracker import build_configured_tracker as build_configured_tracker  # re-exported
from app.errors import AppError, ConfigError, ServiceError
from app.waits import say_if_slow

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="TOML config (default: the packaged defaults)")
    parser.add_argument("--camera", default=None, metavar="SPEC",
                        help="override machine.camera: /dev/videoN, a video file or a GOT-10k image folder")
    parser.add_argument("--link", default=None, metavar="URL", help="override machine.link (any pymavlink URL)")
    from tracker.registry import check_name

    parser.add_argument("--tracker", default=None, type=check_name, help="override tracker.name (e.g. null, nano, csrt, bobby2)")
    parser.add_argument("--loop", action="store_true", help="loop a video file / image folder")
    parser.add_argument("--no-telemetry", action="store_true", help="no zenoh session")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="override machine.zenoh.connect, e.g. a zenohd router tcp/host:7447 (repeatable)")
    parser.add_argument("--zenoh-mode", choices=("peer", "client"), default=None,
                        help="override machine.zenoh.mode (client: through a router only)")
    parser.add_argument("--latency-json", default=None, metavar="FILE",
                        help="at stop, write the follow loop's latency per stage (p50/p99/max ms) here (soak)")


def apply_overrides(config: AppConfig, args: argparse.Namespace) -> AppConfig:
    machine = config.machine
    zenoh = machine.zenoh
    if getattr(args, "connect", None):
        zenoh = replace(zenoh, connect=tuple(args.connect))
    if getattr(args, "zenoh_mode", None):
        zenoh = replace(zenoh, mode=args.zenoh_mode)
    machine = replace(machine, zenoh=zenoh)
    if args.camera:
        machine = replace(machine, camera=args.camera)
    if args.link:
        machine = replace(machine, link=args.link)
    tracker = replace(config.tracker, name=args.tracker) if args.tracker else config.tracker
    telemetry = replace(config.telemetry, enabled=False) if args.no_telemetry else config.telemetry
    return replace(config, machine=machine, tracker=tracker, telemetry=telemetry)


def link_config(config: AppConfig, video: Any = None) -> Any:
    """The drivers' LinkConfig for this machine section; `video` (a VideoStreamInfo) is advertised to QGC."""
    from drivers.camera_protocol import CameraInfo
    from drivers.errors import LinkError
    from drivers.mavlink_link import LinkConfig

    m = config.machine
    try:
        return LinkConfig(url=m.link, system_id=m.source_system, component_id=m.onboard_component,
                          camera_component_id=m.source_component, target_system=m.target_system,
                          target_component=m.target_component, signing_key_path=m.signing_key or None,
                          signing_key_shared=m.signing_key_shared,
                          camera_info=CameraInfo(resolution_h=m.camera_width, resolution_v=m.camera_height,
                                                 video=video),
                          camera_ready_at_start=False)  # advertised on the first frame (issue 24)
    except LinkError as exc:
        raise ConfigError(f"machine.link: {exc}") from exc


def open_camera(config: AppConfig, clock: Any, loop: bool = False) -> Any:
    """The frame source for machine.camera, not yet opened."""
    from drivers.camera import CameraConfig
    from drivers.errors import DriverError
    from drivers.frames import FrameSourceError
    from drivers.sources import open_source

    m = config.machine
    try:
        cam = CameraConfig(device=m.camera if m.camera.startswith("/dev/") or m.camera.isdigit() else "/dev/video0",
                           width=m.camera_width, height=m.camera_height, fps=m.camera_fps)
        return open_source(m.camera, clock, realtime=True, loop=loop, fps=m.camera_fps, camera=cam)
    except (FrameSourceError, DriverError) as exc:
        raise ServiceError(camera_error(m.camera, exc)) from exc


def camera_error(camera: str, exc: Exception) -> str:
    """One line naming the config key: the drivers' messages already start with the device or path."""
    detail = str(exc)
    for prefix in (f"camera {camera}: ", f"{camera}: "):
        if detail.startswith(prefix):
            detail = detail[len(prefix):]
    return f"machine.camera {camera}: {detail}"


#: What the status and a STATUSTEXT say when `machine.record_dir` is "" (flying without a record is
#: meant, so it is allowed, but never silent).
NOT_RECORDING = 'not recording: machine.record_dir is ""'


def check_record_dir(record_dir: str) -> str | None:
    """Refuse a record folder the service cannot write, before anything starts: ConfigError naming
    `machine.record_dir`. Returns the "not recording" note when the record is off by config ("").

    The folder is made if missing (parents too) and a file is written and removed in it: a folder under
    /proc, on a read-only mount or behind a file fails here, not as a WARNING once the flight is up.
    """
    import tempfile
    from pathlib import Path

    if not record_dir:
        return NOT_RECORDING
    hint = 'set machine.record_dir = "" to fly without a record'
    try:
        Path(record_dir).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=record_dir, prefix=".tu3-write-check-") as f:
            f.write(b"x")
            f.flush()
    except OSError as exc:
        raise ConfigError(f"machine.record_dir {record_dir}: cannot write there "
                          f"({exc.strerror or type(exc).__name__}); {hint}") from exc
    return None


class FollowService:
    """Everything `tu3-follow run` runs. Parts may be injected (tests, the harness); the rest is built."""

    def __init__(self, config: AppConfig, clock: Any = None, notifier: Any = None, *, source: Any = None,
                 tracker: Any = None, link: Any = None, loop: bool = False, latency_json: str | None = None) -> None:
        """`latency_json`: where `stop()` writes the stage latency summary (app/latency.py)."""
        from app.notify import SystemdNotifier
        from drivers.clock import MonotonicClock

        self.config = config
        self.clock = clock or MonotonicClock()
        self.notifier = notifier or SystemdNotifier.from_env()
        self._source, self._tracker, self._link = source, tracker, link
        self._loop = loop
        self._latency_json = latency_json
        self.pipeline: Any = None
        self.telemetry: Any = None
        self.recorder: Any = None
        self.video: Any = None
        self._started: list[str] = []
        self._stop = threading.Event()
        self._last_status = ""
        self._last_frames = 0
        self.model_notes: tuple[str, ...] = ()  # the model self-check's lines (app/model_check.py)
        self.recording_note: str | None = None  # "not recording: ..." when machine.record_dir is ""
        self._heard = False  # the autopilot's heartbeat, once (see note_heartbeat_wait)
        self._next_wait_note = 1.0  # s of waiting after which to say so next

    # ---------------------------------------------------------------- lifecycle
    def start(self, run_pipeline: bool = True) -> None:
        """Model, camera, link, pipeline, telemetry; READY=1 at the end. ServiceError names the part that failed.

        `run_pipeline=False` leaves the pipeline unthreaded, for a caller that steps it (tests, the harness).
        """
        from app.pipeline import FollowPipeline
        from drivers.clock import MonotonicClock
        from drivers.errors import LinkError, SigningKeyError
        from drivers.frames import FrameSourceError
        from drivers.mavlink_link import MavLink

        cfg = self.config
        # The record folder first: a flight must not start (after seconds of model loading) and then
        # leave no record because the folder was never writable.
        self.recording_note = check_record_dir(cfg.machine.record_dir)
        # The model (loaded and self-checked, a few seconds on a loaded Pi) before the camera: frames
        # grabbed meanwhile would only be dropped, and a file source plays on in real time.
        self.notifier.status("starting: model")
        refusal: str | None = None
        notes: tuple[str, ...] = ()
        if self._tracker is None:  # an injected tracker (tests, the harness) is the caller's to check
            from app.model_check import checked_tracker

            checked = checked_tracker(cfg)
            self._tracker, refusal, notes = checked.tracker, checked.refusal, checked.notes
        self.model_notes = notes
        self.notifier.status("starting: camera")
        source = self._source or open_camera(cfg, self.clock, self._loop)
        try:
            with say_if_slow(f"waiting for the camera's first frame ({cfg.machine.camera})", emit=log.info):
                source.open()
        except FrameSourceError as exc:
            raise ServiceError(camera_error(cfg.machine.camera, exc)) from exc
        self._source = source
        self._started.append("camera")
        self.video = self._open_video()
        self.notifier.status("starting: link")
        video_info = self.video.info if self.video is not None else None
        if self._link is None:
            try:
                link = MavLink(link_config(cfg, video_info), self.clock)
            except SigningKeyError as exc:  # a key file problem is the config's: restarting will not help
                raise ConfigError(f"machine.signing_key: {exc}") from exc
            except LinkError as exc:
                raise ConfigError(f"machine.link: {exc}") from exc
            try:
                link.start()
            except LinkError as exc:
                raise ServiceError(f"machine.link: {exc}") from exc
            self._started.append("link")
        else:
            link = self._link
        self._link = link
        # The recorder comes first: the pipeline is built on its instrumented parts (and clock), so
        # nothing is swapped behind the pipeline's back afterwards.
        parts: tuple[Any, Any, Any] = (source, self._tracker, link)
        clock = self.clock
        self.recorder = self._open_recorder()
        if self.recorder is not None:
            parts = self.recorder.instrument(*parts)
            clock = self.recorder.wrap_clock(clock)
        self.pipeline = FollowPipeline(cfg, *parts, clock)
        if isinstance(self.clock, MonotonicClock):  # stage marks need the clock frames are stamped with
            from app.latency import LatencyBudget

            self.pipeline.latency = LatencyBudget(time.monotonic)
        if self.recorder is not None:
            self.recorder.attach_link(link)  # link.tlog: every MAVLink byte in and out
            self.recorder.follow_config(self.pipeline)
            self.pipeline.add_sink(self.recorder)
        self.pipeline.attach_link_handlers()
        if self.video is not None:
            self.pipeline.add_sink(self.video.sink(self.pipeline))
        self.pipeline.supervisor.add_listener(lambda old, new, why: self._status(f"{new.value}: {why}"))
        if len(notes) > 1:  # int8 was off on this CPU and fp32 runs instead: tell the ground station
            link.statustext(f"TU3 {notes[0]}")
        if self.recording_note is not None:  # flying without a record is allowed, never silent
            log.warning("%s", self.recording_note)
            link.statustext(f"TU3 {self.recording_note}")
        if refusal is not None:
            self.pipeline.supervisor.refuse(refusal)  # zenoh status reason + STATUSTEXT; engage refused
            self._status(f"idle: {refusal}")
        if cfg.telemetry.enabled:
            self._start_telemetry()
        if run_pipeline:
            self.pipeline.start()
        self._started.append("pipeline")
        self.notifier.ready(f"ready: {self.pipeline.state.value} (camera {cfg.machine.camera}, "
                            f"tracker {getattr(self._tracker, 'name', '?')}, link {cfg.machine.link})")
        log.info("follow service up (vehicle %s)", cfg.machine.vehicle_id)

    def _start_telemetry(self) -> None:
        """zenoh telemetry and commands. A zenoh config file that does not load is a ConfigError
        naming machine.zenoh.config_file; a session that does not open, a ServiceError."""
        from app.errors import TelemetryError
        from app.telemetry import Telemetry, zenoh_config

        zc = self.config.machine.zenoh
        if zc.config_file:
            try:
                zenoh_config(zc)
            except TelemetryError as exc:
                raise ConfigError(f"machine.zenoh.config_file: {exc}") from exc
            except Exception as exc:  # noqa: BLE001 - zenoh raises its own untyped errors for a bad file
                raise ConfigError(f"machine.zenoh.config_file: {zc.config_file}: {exc}") from exc
        self.telemetry = Telemetry(self.config, self.pipeline)
        self.telemetry.notes = (self.recording_note,) if self.recording_note else ()
        self.pipeline.add_sink(self.telemetry.sink)
        try:
            self.telemetry.start()
        except TelemetryError as exc:
            raise ServiceError(f"machine.zenoh: {exc}") from exc
        self._started.append("telemetry")

    def _open_video(self) -> Any:
        """A started VideoStream when video.enabled, else None. An encoder that does not open is logged
        and the service flies without video (and does not advertise it): video never grounds a follow."""
        if not self.config.video.enabled:
            return None
        from app.video_stream import VideoStream, VideoStreamError

        self.notifier.status("starting: video")
        stream = VideoStream(self.config.video, hfov_deg=self.config.smoother.hfov_deg)
        try:
            stream.start(self.clock.now)
        except VideoStreamError as exc:
            log.error("no QGroundControl video: %s", exc)
            return None
        self._started.append("video")
        return stream

    def _open_recorder(self) -> Any:
        """A started FlightRecorder when machine.record_dir is set, else None. A recorder that does not
        start is a ConfigError naming machine.record_dir (issue 24: an unwritable folder used to start
        the service with one WARNING and the flight left no record)."""
        if not self.config.machine.record_dir:
            return None
        from app.recorder import FlightRecorder, RecorderError

        try:
            rec = FlightRecorder(self.config.machine.record_dir, self.config, self.clock)
            rec.start()
        except RecorderError as exc:
            raise ConfigError(f"machine.record_dir {self.config.machine.record_dir}: {exc}; "
                              f'set machine.record_dir = "" to fly without a record') from exc
        self._started.append("recorder")
        log.info("recording to %s", rec.path)
        return rec

    def request_stop(self) -> None:
        """From a signal handler or another thread: make `run_forever()` return."""
        self._stop.set()

    def run_forever(self, check_every: float | None = None) -> None:
        """Ping the watchdog while frames are processed, until request_stop()."""
        interval = self.notifier.watchdog_interval()
        period = check_every or (min(interval / 2, 1.0) if interval else 1.0)
        started = time.monotonic()
        while not self._stop.wait(period):
            self.check_health()
            self.note_heartbeat_wait(time.monotonic() - started)

    def note_heartbeat_wait(self, waited: float) -> None:
        """Until the autopilot is first heard, say so after a second and every 10 s after that: a
        service that waits for a heartbeat must not look hung (nothing is commanded without one)."""
        from drivers.errors import LinkError

        if self._heard or self._link is None:
            return
        state = getattr(self._link, "state", None)
        if state is None:
            return
        if state.heartbeats > 0:
            self._heard = True
            if self.recording_note is not None:  # the start-up STATUSTEXT may have reached no one
                with contextlib.suppress(LinkError):
                    self._link.statustext(f"TU3 {self.recording_note}")
            if self._next_wait_note > 1.0:  # a wait was announced: close it
                log.info("autopilot heard on %s after %.0f s", self.config.machine.link, waited)
            return
        if waited >= self._next_wait_note:
            log.warning("waiting for the autopilot's heartbeat on %s: %.0f s so far; nothing is commanded until "
                        "it is heard (check machine.link and the wiring)", self.config.machine.link, waited)
            self._next_wait_note = waited + 10.0

    def check_health(self) -> bool:
        """One watchdog check: WATCHDOG=1 only if the pipeline processed frames since the last check."""
        stats = self.pipeline.stats
        alive = stats.frames != self._last_frames
        if alive:
            self.notifier.watchdog()
            self._last_frames = stats.frames
        self._status(f"{self.pipeline.state.value}: {self.pipeline.reason} ({stats.fps:.1f} fps)"
                     + ("" if alive else ", no new frames")
                     + ("; not recording" if self.recording_note else ""))
        return alive

    def stop(self) -> None:
        """Stop commanding first (zero setpoint if following), then every thread in reverse order."""
        self.notifier.stopping("stopping: zero setpoint sent, closing")
        if "pipeline" in self._started:
            self.pipeline.stop(reason="service stopping")  # joins, then the zero setpoint if following
        if "recorder" in self._started:
            self.recorder.stop()  # after the pipeline: the final zero setpoint is in the record
        if "video" in self._started:
            self.video.stop()
            st = self.video.stats
            log.info("video: %d frames sent, %d dropped (encoder busy), %d skipped (over video.fps), encoder "
                     "CPU %.1f %%", st.sent, st.dropped, st.skipped, 100 * st.cpu_share)
        if "telemetry" in self._started:
            self.telemetry.stop()
        if "link" in self._started:
            self._link.stop()
        if "camera" in self._started:
            self._source.close()
        self._started.clear()
        self._write_latency()
        log.info("follow service stopped")

    def _write_latency(self) -> None:
        """The stage latency summary: one log line (capture->sent, capture->published) and `latency_json`."""
        budget = getattr(self.pipeline, "latency", None)
        if budget is None or len(budget) == 0:
            return
        summary = budget.summary()
        for name in ("capture->sent", "capture->published"):
            if name in summary:
                st = summary[name]
                log.info("latency %s: p50 %.1f / p99 %.1f / max %.1f ms over %d frames", name, st["p50"], st["p99"],
                         st["max"], st["n"])
        if self._latency_json:
            import json
            from pathlib import Path

            try:
                Path(self._latency_json).write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
            except OSError as exc:
                log.warning("latency summary not written to %s: %s", self._latency_json, exc)

    def _status(self, text: str) -> None:
        if text != self._last_status:
            self._last_status = text
            self.notifier.status(text)


def one_line(exc: BaseException, limit: int = 400) -> str:
    """An error as one line of at most `limit` characters (zenoh's and OpenCV's messages span several)."""
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def run(args: argparse.Namespace) -> int:
    try:
        config = apply_overrides(load_config(args.config), args)
    except ConfigError as exc:
        print(f"tu3-follow run: {one_line(exc)}", file=sys.stderr)
        return 2
    service = FollowService(config, loop=args.loop, latency_json=getattr(args, "latency_json", None))
    previous = {s: signal.signal(s, lambda *_: service.request_stop()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        service.start()
        service.run_forever()
        return 0
    except ConfigError as exc:  # the config (or a file it names) is wrong: exit 2, a restart will not help
        print(f"tu3-follow run: {one_line(exc)}", file=sys.stderr)
        return 2
    except AppError as exc:  # a device or session did not come up: exit 1, systemd restarts the service
        print(f"tu3-follow run: {one_line(exc)}", file=sys.stderr)
        return 1
    finally:
        service.stop()
        for s, h in previous.items():
            signal.signal(s, h)
