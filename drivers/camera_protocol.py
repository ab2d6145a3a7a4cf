"""The MAVLink camera component that lets a ground station start and stop tracking, as QGroundControl does.

QGroundControl finds cameras by heartbeat (MAV_TYPE_CAMERA from component 100-105), asks for
CAMERA_INFORMATION with MAV_CMD_REQUEST_MESSAGE and shows its tracking tools only when the flags
carry CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | HAS_TRACKING_RECTANGLE (512 | 1024). It then asks for
CAMERA_TRACKING_IMAGE_STATUS with MAV_CMD_SET_MESSAGE_INTERVAL (500000 us) and sends
MAV_CMD_CAMERA_TRACK_RECTANGLE (2005: normalised top-left and bottom-right corners),
MAV_CMD_CAMERA_TRACK_POINT (2004: normalised x, y, radius) and MAV_CMD_CAMERA_STOP_TRACKING (2010),
each answered by COMMAND_ACK.

With a video stream configured (`CameraInfo.video`), CAMERA_INFORMATION also carries
CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM (256); QGroundControl then asks for VIDEO_STREAM_INFORMATION (269,
MAV_CMD_REQUEST_MESSAGE, param2 = stream id, 0 = all; or the older MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION)
and VIDEO_STREAM_STATUS (270), and plays the stream by itself. For VIDEO_STREAM_TYPE_RTPUDP the URI
is the UDP port the ground station listens on ("5600"), as the MAVLink spec says: QGC turns it into
`udp://0.0.0.0:5600`, both the versions that always prepend `udp://0.0.0.0:` and those that take a
full `udp://` URI as is (a full URI would break the former). MAV_CMD_VIDEO_START/STOP_STREAMING are
acknowledged; the stream runs whenever it is configured.

This module is the protocol logic only: it turns a COMMAND_LONG into a result code plus the messages
to send back, and keeps the tracking status. It owns no connection and starts no thread;
`drivers.mavlink_link.MavLink` feeds it and sends what it returns (ACK first, then replies).
Bad input (NaN, corners outside 0..1, x2 <= x1, unknown command) is answered with a failure result
and a log line (rate-limited: a flood writes a few lines a second) and changes nothing; every command
gets its COMMAND_ACK, never silence. The geometry rule a follow must pass on the frame (the minimum box
in pixels, the same for every command path) is the app's, in app/command_rules.py, applied by the
track handler; its refusal comes back here as MAV_RESULT_DENIED, or TEMPORARILY_REJECTED when the
handler says it will work later (`TrackAnswer.retry`). A component built with `ready=False` is
silent (no heartbeat) and answers every command but a stop TEMPORARILY_REJECTED until `set_ready()`:
the service makes it ready on the first camera frame, so a ground station that engages as soon as the
camera appears is served (issue 24).

Why not mavsdk's CameraServer (measured with mavsdk 4.1 against a pymavlink ground station): it
answers REQUEST_MESSAGE with flags 1536 and streams the status, but it passes NaN, x2 < x1 and
corners outside 0..1 to the callback unchecked, sends no ACK at all for an unknown command, reports
an idle status as zeros instead of NaN, has no MAVLink 2 signing in its C API, and it needs its own
connection (or a raw:// byte bridge with a second MAVLink stack and sequence counter on the same
wire). The setpoints and state need pymavlink anyway, so one pymavlink link owns the connection and
this small module implements the five commands.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.rate_limit import LogLimiter, TokenBucket
from drivers.vehicle import TrackCommand, TrackCommandKind

logger = logging.getLogger(__name__)



@dataclass(frozen=True, slots=True)
class TrackAnswer:
    """The app's answer to a tracking command. `retry` = it cannot be served yet but will be (no frame
    yet, the vehicle not in the expected mode, rate limited): MAV_RESULT_TEMPORARILY_REJECTED, so a
    ground station knows to try again. A refusal without `retry` (a box that breaks the rules, a model
    that failed its self-check) is MAV_RESULT_DENIED: the same command will never work."""

    accepted: bool
    reason: str = ""
    retry: bool = False


TrackHandler = Callable[[TrackCommand], "tuple[bool, str] | TrackAnswer"]
"""Called for each valid tracking command; returns a TrackAnswer (or the older (accepted, reason): a
refusal is then DENIED). The ACK follows its answer."""

#: Why every command but a stop is TEMPORARILY_REJECTED before `set_ready()` (the first frame).
NOT_READY = "camera not ready: no frame yet, try again"

#: Tracking commands per second (sustained, burst) passed to the handler; past it they are
#: TEMPORARILY_REJECTED at once, unparsed by the app (MAV_CMD_CAMERA_STOP_TRACKING always passes). QGroundControl sends one per
#: click or drag; issue 17 sent 1,000 a second.
TRACK_RATE = (50.0, 50)

#: Rate used when a ground station asks for CAMERA_TRACKING_IMAGE_STATUS at "default rate" (interval 0).
DEFAULT_STATUS_HZ = 2.0

CAP_FLAGS = mavlink.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | mavlink.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE

#: Our one video stream's id (MAVLink stream ids start at 1).
VIDEO_STREAM_ID = 1


@dataclass(frozen=True, slots=True)
class VideoStreamInfo:
    """What VIDEO_STREAM_INFORMATION / _STATUS say about the H.264 RTP/UDP stream (app/video_stream.py)."""

    port: int = 5600
    width: int = 640
    height: int = 360
    fps: float = 15.0
    bitrate: int = 1_500_000  # bits/s
    hfov_deg: float = 0.0  # 0 = unknown
    name: str = "TU-3 tracker"

    @property
    def uri(self) -> str:
        """The UDP port the ground station listens on (VIDEO_STREAM_TYPE_RTPUDP: "URI gives the port number")."""
        return str(self.port)


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """What CAMERA_INFORMATION says about us. Focal length and sensor size 0 = unknown."""

    vendor: str = "TU-3"
    model: str = "TU-3 Follow tracker"
    firmware_version: int = 0x00010000  # (dev << 24 | patch << 16 | minor << 8 | major) per MAVLink
    resolution_h: int = 640
    resolution_v: int = 480
    focal_length_mm: float = 0.0
    sensor_size_h_mm: float = 0.0
    sensor_size_v_mm: float = 0.0
    video: VideoStreamInfo | None = None  # None: no stream, no HAS_VIDEO_STREAM flag

    @property
    def flags(self) -> int:
        return CAP_FLAGS | (mavlink.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM if self.video is not None else 0)


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """The COMMAND_ACK result (MAV_RESULT_*), why, and the messages to send after the ACK."""

    result: int
    reason: str = ""
    replies: tuple[mavlink.MAVLink_message, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED


class BadTrackCommand(ValueError):
    """A tracking command's parameters are out of range; the message says which."""


def _fixed(text: str, size: int) -> list[int]:
    data = text.encode("utf-8")[:size]
    return list(data) + [0] * (size - len(data))


def _check_unit(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise BadTrackCommand(f"{name} is {value}, not a number in 0..1")
    if not 0.0 <= value <= 1.0:
        raise BadTrackCommand(f"{name}={value:g} is outside 0..1 (normalised image coordinates)")
    return float(value)


def parse_track_command(command: int, params: Sequence[float]) -> TrackCommand:
    """Decode MAV_CMD_CAMERA_TRACK_* parameters into a `TrackCommand`; raises BadTrackCommand."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    if command == mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE:
        x1 = _check_unit("top-left x (param1)", p[0])
        y1 = _check_unit("top-left y (param2)", p[1])
        x2 = _check_unit("bottom-right x (param3)", p[2])
        y2 = _check_unit("bottom-right y (param4)", p[3])
        if x2 <= x1 or y2 <= y1:
            raise BadTrackCommand(f"empty rectangle ({x1:g}, {y1:g})-({x2:g}, {y2:g}): need x2 > x1 and y2 > y1")
        return TrackCommand(TrackCommandKind.RECTANGLE, x1=x1, y1=y1, x2=x2, y2=y2)
    if command == mavlink.MAV_CMD_CAMERA_TRACK_POINT:
        x = _check_unit("point x (param1)", p[0])
        y = _check_unit("point y (param2)", p[1])
        r = _check_unit("radius (param3)", p[2])
        return TrackCommand(TrackCommandKind.POINT, x1=x, y1=y, radius=r)
    if command == mavlink.MAV_CMD_CAMERA_STOP_TRACKING:
        return TrackCommand(TrackCommandKind.STOP)
    raise BadTrackCommand(f"command {command} is not a camera tracking command")


class CameraTrackingComponent:
    """State and answers of our camera component (MAV_COMP_ID_CAMERA): info, tracking commands, status stream.

    Thread-safe: commands arrive on the link's reader thread, status updates from the pipeline thread
    and status sends from the link's ticker thread.
    """

    TRACK_COMMANDS = frozenset({
        mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE,
        mavlink.MAV_CMD_CAMERA_TRACK_POINT,
        mavlink.MAV_CMD_CAMERA_STOP_TRACKING,
    })

    VIDEO_COMMANDS = frozenset({
        mavlink.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION,  # 2504, deprecated, QGC still sends it
        mavlink.MAV_CMD_REQUEST_VIDEO_STREAM_STATUS,  # 2505, deprecated, QGC still sends it
        mavlink.MAV_CMD_VIDEO_START_STREAMING,  # 2502
        mavlink.MAV_CMD_VIDEO_STOP_STREAMING,  # 2503
    })

    def __init__(self, info: CameraInfo | None = None, status_hz: float = 0.0,
                 time_boot_ms: Callable[[], int] = lambda: 0, ready: bool = True) -> None:
        """`ready=False`: the component is not advertised and answers "not yet" until `set_ready()`."""
        if not (math.isfinite(status_hz) and status_hz >= 0):
            raise ValueError(f"status_hz must be >= 0, got {status_hz}")
        self.info = info or CameraInfo()
        self._time_boot_ms = time_boot_ms
        self._lock = threading.Lock()
        self._handler: TrackHandler | None = None
        self._status_interval: float | None = 1.0 / status_hz if status_hz > 0 else None
        self._active = False
        self._box: tuple[float, float, float, float] | None = None
        self._mode = mavlink.CAMERA_TRACKING_MODE_NONE
        self.bad_commands = 0
        self.commands = 0  # every command handled (each one answered with a COMMAND_ACK by the link)
        self._limited = LogLimiter(logger, rate=1.0, burst=5)  # a flood writes a few lines a second
        self._track_gate = TokenBucket(*TRACK_RATE)
        self._ready = ready

    @property
    def ready(self) -> bool:
        """Whether the component can serve (heartbeat and CAMERA_INFORMATION go out only then)."""
        with self._lock:
            return self._ready

    def set_ready(self, resolution: tuple[int, int] | None = None) -> bool:
        """The first frame is in: advertise from now on, with the frame's real size in CAMERA_INFORMATION.
        Returns True when this call made the component ready (the link then heartbeats at once).

        Why (issue 24): the component used to heartbeat from start-up while the service was still
        loading its model; QGroundControl engaged as soon as it appeared and got DENIED, 80 ms before the
        first frame. A ground station now sees the camera only once a follow can be served."""
        with self._lock:
            if resolution is not None and (self.info.resolution_h, self.info.resolution_v) != resolution:
                self.info = dataclasses.replace(self.info, resolution_h=int(resolution[0]),
                                                resolution_v=int(resolution[1]))
            was, self._ready = self._ready, True
        return not was

    # ---- wiring -------------------------------------------------------------------------------
    def set_track_handler(self, handler: TrackHandler | None) -> None:
        """Who decides on tracking commands (the app). Without one every tracking command is DENIED."""
        with self._lock:
            self._handler = handler

    def set_tracking_status(self, active: bool, box_norm: tuple[float, float, float, float] | None) -> None:
        """What the tracker is doing now; `box_norm` = (x1, y1, x2, y2) normalised corners, or None."""
        if box_norm is not None:
            box = tuple(float(v) for v in box_norm)
            if len(box) != 4 or not all(math.isfinite(v) for v in box):
                raise ValueError(f"box_norm must be 4 finite numbers (x1, y1, x2, y2), got {box_norm!r}")
            box_norm = (box[0], box[1], box[2], box[3])
        with self._lock:
            self._active = bool(active)
            self._box = box_norm

    @property
    def status_interval(self) -> float | None:
        """Seconds between CAMERA_TRACKING_IMAGE_STATUS messages, None = not streaming."""
        with self._lock:
            return self._status_interval

    # ---- commands -----------------------------------------------------------------------------
    def handle_command(self, command: int, params: Sequence[float]) -> CommandOutcome:
        """Answer one COMMAND_LONG addressed to the camera component. Never raises: a bug is MAV_RESULT_FAILED."""
        try:
            outcome = self._handle(command, params)
        except Exception as e:  # noqa: BLE001 - the ground station gets an ACK whatever happens
            self._limited.log(logging.ERROR, "crash", "camera command %s failed", command, exc_info=True)
            outcome = CommandOutcome(mavlink.MAV_RESULT_FAILED, f"internal error: {type(e).__name__}")
        with self._lock:
            self.commands += 1
            self.bad_commands += 0 if outcome.accepted else 1
        if not outcome.accepted:
            self._limited.log(logging.WARNING, "refused", "camera command %s %s: %s", _command_name(command),
                         _result_name(outcome.result), outcome.reason[:200])
        return outcome

    def _handle(self, command: int, params: Sequence[float]) -> CommandOutcome:
        if not self.ready and command != mavlink.MAV_CMD_CAMERA_STOP_TRACKING:  # a stop is always served
            return CommandOutcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, NOT_READY)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            outcome = self._request_message(params)
        elif command == mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION:  # pre-2020 ground stations
            outcome = CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(self.information_message(),))
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            outcome = self._set_interval(params)
        elif command in self.TRACK_COMMANDS:
            outcome = self._track(command, params)
        elif command in self.VIDEO_COMMANDS:
            outcome = self._video_command(command, params)
        else:
            outcome = CommandOutcome(mavlink.MAV_RESULT_UNSUPPORTED, f"command {command} not supported by the camera")
        return outcome

    def _request_message(self, params: Sequence[float]) -> CommandOutcome:
        msg_id = params[0] if params else float("nan")
        if not math.isfinite(msg_id):
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"message id {msg_id} is not a number")
        mid = int(msg_id)
        if mid == mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(self.information_message(),))
        if mid == mavlink.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS:
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(self.status_message(),))
        if mid == mavlink.MAVLINK_MSG_ID_CAMERA_SETTINGS:
            reply = mavlink.MAVLink_camera_settings_message(self._time_boot_ms(), mavlink.CAMERA_MODE_VIDEO, 0, 0, 0)
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(reply,))
        if mid == mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS:
            reply = mavlink.MAVLink_camera_capture_status_message(self._time_boot_ms(), 0, 0, 0.0, 0, float("nan"), 0, 0)
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(reply,))
        if mid == mavlink.MAVLINK_MSG_ID_STORAGE_INFORMATION:  # QGroundControl asks; we record nothing
            reply = mavlink.MAVLink_storage_information_message(
                self._time_boot_ms(), 0, 0, mavlink.STORAGE_STATUS_NOT_SUPPORTED, 0.0, 0.0, 0.0, 0.0, 0.0)
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(reply,))
        if mid in (mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS):
            return self._video_reply(mid, params[1] if len(params) > 1 else 0.0)
        return CommandOutcome(mavlink.MAV_RESULT_UNSUPPORTED, f"message {mid} not provided by the camera")

    def _video_command(self, command: int, params: Sequence[float]) -> CommandOutcome:
        stream = params[0] if params else 0.0
        if command == mavlink.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION:
            return self._video_reply(mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, stream)
        if command == mavlink.MAV_CMD_REQUEST_VIDEO_STREAM_STATUS:
            return self._video_reply(mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS, stream)
        return self._video_reply(None, stream)  # start/stop streaming: it runs whenever configured

    def _video_reply(self, mid: int | None, stream: float) -> CommandOutcome:
        """Answer a request about stream `stream` (0 = all, 1 = ours); `mid` None = acknowledge only."""
        video = self.info.video
        if video is None:
            return CommandOutcome(mavlink.MAV_RESULT_UNSUPPORTED, "no video stream configured (video.enabled)")
        if not (math.isfinite(stream) and stream in (0, VIDEO_STREAM_ID)):
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"stream id {stream:g}: the camera has one stream, id 1")
        if mid is None:
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED)
        running = mavlink.VIDEO_STREAM_STATUS_FLAGS_RUNNING
        hfov = int(round(video.hfov_deg))
        if mid == mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS:
            reply: mavlink.MAVLink_message = mavlink.MAVLink_video_stream_status_message(
                VIDEO_STREAM_ID, running, video.fps, video.width, video.height, video.bitrate, 0, hfov)
        else:
            reply = mavlink.MAVLink_video_stream_information_message(
                VIDEO_STREAM_ID, 1, mavlink.VIDEO_STREAM_TYPE_RTPUDP, running, video.fps, video.width,
                video.height, video.bitrate, 0, hfov, video.name.encode("utf-8")[:32],
                video.uri.encode("utf-8"), mavlink.VIDEO_STREAM_ENCODING_H264)
        return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, replies=(reply,))

    def _set_interval(self, params: Sequence[float]) -> CommandOutcome:
        msg_id = params[0] if params else float("nan")
        interval_us = params[1] if len(params) > 1 else float("nan")
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"message id {msg_id} / interval {interval_us} not numbers")
        if int(msg_id) != mavlink.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS:
            return CommandOutcome(mavlink.MAV_RESULT_UNSUPPORTED, f"message {int(msg_id)} has no stream on the camera")
        if interval_us == -1:
            interval: float | None = None
        elif interval_us == 0:
            interval = 1.0 / DEFAULT_STATUS_HZ
        elif interval_us > 0:
            interval = interval_us * 1e-6
        else:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, f"interval {interval_us:g} us is negative (only -1 = stop)")
        with self._lock:
            self._status_interval = interval
        self._limited.log(logging.INFO, "interval", "CAMERA_TRACKING_IMAGE_STATUS interval set to %s",
                     "off" if interval is None else f"{interval:.3f} s")
        return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED)

    def _track(self, command: int, params: Sequence[float]) -> CommandOutcome:
        if command != mavlink.MAV_CMD_CAMERA_STOP_TRACKING and not self._track_gate.take():
            return CommandOutcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                  f"rate limited: at most {TRACK_RATE[0]:g} tracking commands per second")
        try:
            cmd = parse_track_command(command, params)
        except BadTrackCommand as e:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, str(e))
        with self._lock:
            handler = self._handler
        if handler is None:
            return CommandOutcome(mavlink.MAV_RESULT_DENIED, "no tracker attached")
        try:
            answer = handler(cmd)
        except Exception as e:  # the app's handler failed: say so to the ground station, keep the link alive
            self._limited.log(logging.ERROR, "handler", "track handler raised on %s", cmd, exc_info=True)
            return CommandOutcome(mavlink.MAV_RESULT_FAILED, f"track handler error: {e}")
        if not isinstance(answer, TrackAnswer):
            answer = TrackAnswer(bool(answer[0]), answer[1])
        reason = answer.reason
        if not answer.accepted:
            result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED if answer.retry else mavlink.MAV_RESULT_DENIED
            return CommandOutcome(result, reason or "refused by the tracker")
        with self._lock:
            self._mode = {
                TrackCommandKind.RECTANGLE: mavlink.CAMERA_TRACKING_MODE_RECTANGLE,
                TrackCommandKind.POINT: mavlink.CAMERA_TRACKING_MODE_POINT,
                TrackCommandKind.STOP: mavlink.CAMERA_TRACKING_MODE_NONE,
            }[cmd.kind]
        self._limited.log(logging.INFO, "accepted", "camera tracking command accepted: %s", cmd)
        return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED, reason)

    # ---- messages -----------------------------------------------------------------------------
    def information_message(self) -> mavlink.MAVLink_camera_information_message:
        with self._lock:
            i = self.info
        return mavlink.MAVLink_camera_information_message(
            self._time_boot_ms(), _fixed(i.vendor, 32), _fixed(i.model, 32), i.firmware_version,
            i.focal_length_mm, i.sensor_size_h_mm, i.sensor_size_v_mm, i.resolution_h, i.resolution_v,
            0, i.flags, 0, b"", 0, 0,
        )

    def status_message(self) -> mavlink.MAVLink_camera_tracking_image_status_message:
        """CAMERA_TRACKING_IMAGE_STATUS now: ACTIVE with the box (as rectangle and as centre point) or IDLE."""
        with self._lock:
            active, box, mode = self._active, self._box, self._mode
        nan = float("nan")
        if active and box is not None:
            x1, y1, x2, y2 = box
            cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
            radius = max(x2 - x1, y2 - y1) / 2
            if mode == mavlink.CAMERA_TRACKING_MODE_NONE:
                mode = mavlink.CAMERA_TRACKING_MODE_RECTANGLE
            return mavlink.MAVLink_camera_tracking_image_status_message(
                mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, mode, mavlink.CAMERA_TRACKING_TARGET_DATA_IN_STATUS,
                cx, cy, radius, x1, y1, x2, y2, 0,
            )
        status = mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE if active else mavlink.CAMERA_TRACKING_STATUS_FLAGS_IDLE
        return mavlink.MAVLink_camera_tracking_image_status_message(
            status, mode if active else mavlink.CAMERA_TRACKING_MODE_NONE, 0, nan, nan, nan, nan, nan, nan, nan, 0,
        )


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)
