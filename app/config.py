"""The one TOML config of the flight app: typed, frozen, validated on load.

Two parts: `[machine]` and `[recorder]` (this airframe's devices and links: camera, MAVLink URL,
vehicle id, record dir and recording budget, signing key) and the algorithm part (`[tracker]`, `[smoother]`, `[controller]`, `[safety]`,
`[telemetry]`), plus `[video]` (the QGroundControl video stream, off by default). Every key has a default (see `app/default_config.toml`, shipped with the package and
kept identical to these defaults by a test); a file only lists what it changes. Unknown keys, wrong
types and out-of-range values raise `ConfigError` naming the key, e.g.
``controller.max_yaw_rate: must be in (0, 3.0], got 9``.

Ranges live next to each field (`field(metadata=...)`), so one generic loader validates all sections
and `AppConfig.with_value("controller.yaw_kp", 1.5)` (the ground station's "set" command) goes
through exactly the same checks.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

from app.command_rules import quote
from app.errors import ConfigError
from tracker.registry import TRACKER_NAMES

T = TypeVar("T")
log = logging.getLogger(__name__)

#: Keys a config may still carry (an older file, a recorded flight's config.toml) that no longer do
#: anything: section -> key -> why. They are dropped with a warning instead of refusing the file.
RETIRED_KEYS: dict[str, dict[str, str]] = {
    "safety": {"setpoint_rate_tolerance": "the setpoint rate limit is a token bucket now (safety.setpoint_burst, "
                                          "issue 24)"},
}


def _rng(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> dict[str, Any]:
    return {"range": (lo, hi, lo_open, hi_open)}


def _choice(*values: str) -> dict[str, Any]:
    return {"choices": values}


# ----------------------------------------------------------------------------------------- sections
@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How this vehicle's zenoh session connects. Default: a peer listening on loopback only, no scouting.

    A fleet uses a router (zenohd) instead: `mode = "client"` (or peer) and `connect = ["tcp/host:7447"]`.
    TLS and access control are zenoh's own config: point `config_file` at a zenoh JSON5 file with e.g.
    ``transport.link.tls.root_ca_certificate``, ``listen_certificate``, ``listen_private_key``,
    ``enable_mtls`` and an ``access_control`` block; endpoints then use ``tls/host:port``. The keys
    below are applied on top of that file.
    """

    mode: str = field(default="peer", metadata=_choice("peer", "client", "router"))
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False  # peers learn of each other through a router; off for a lone loopback peer
    config_file: str = ""  # optional zenoh JSON5 file (TLS, access control); "" = none


@dataclass(frozen=True, slots=True)
class MachineConfig:
    """This airframe: devices, links, identity. Never tuned in flight."""

    vehicle_id: str = "tu3-01"
    camera: str = "/dev/video0"  # V4L2 device, video file or GOT-10k-layout image folder
    camera_width: int = field(default=640, metadata=_rng(16, 7680))
    camera_height: int = field(default=480, metadata=_rng(16, 4320))
    camera_fps: float = field(default=30.0, metadata=_rng(0, 240, lo_open=True))
    link: str = "udpin:127.0.0.1:14551"  # any pymavlink URL: /dev/serial0,921600  udpin:0.0.0.0:14550 ...
    source_system: int = field(default=1, metadata=_rng(1, 255))  # same system as the autopilot
    source_component: int = field(default=100, metadata=_rng(1, 255))  # our camera component (QGC tracking UI)
    onboard_component: int = field(default=191, metadata=_rng(1, 255))  # MAV_COMP_ID_ONBOARD_COMPUTER: setpoints
    target_system: int = field(default=1, metadata=_rng(1, 255))
    target_component: int = field(default=1, metadata=_rng(0, 255))
    signing_key: str = ""  # path to a MAVLink 2 signing key file; "" = unsigned
    signing_key_shared: bool = False  # accept a key file group/others may read (refused by default)
    record_dir: str = ""  # flight recordings go here; "" = do not record
    zenoh: ZenohConfig = ZenohConfig()


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Which tracker runs and with how many threads; `params` passes tracker-specific keys through."""

    name: str = field(default="bobby2", metadata=_choice(*TRACKER_NAMES))
    threads: int = field(default=1, metadata=_rng(1, 8))
    model: str = ""  # model file; "" = the tracker's packaged default
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SmootherConfig:
    """Kalman smoother on box centre and size (normalised); camera geometry for bearing/elevation.

    Defaults measured on ../shared/data/sot ground truth with noise and gaps (see app/smoother.py).
    `hfov_deg` 65: the ELP USB webcams with the common 3.6 mm lens are 60-70 deg horizontally; measure
    yours (a checkerboard or a known-width object at known distance) and set it.
    """

    model: str = field(default="cv", metadata=_choice("cv", "ca"))  # constant velocity / acceleration
    hfov_deg: float = field(default=65.0, metadata=_rng(10, 170))
    vfov_deg: float = field(default=0.0, metadata=_rng(0, 170))  # 0 = from hfov and the frame's aspect
    accel_noise: float = field(default=0.05, metadata=_rng(0, 100, lo_open=True))  # (norm/s^2)^2 / Hz
    pos_noise: float = field(default=0.015, metadata=_rng(0, 1, lo_open=True))  # measurement std, normalised
    size_noise: float = field(default=0.015, metadata=_rng(0, 1, lo_open=True))
    gate_sigma: float = field(default=4.0, metadata=_rng(1, 100))  # Mahalanobis gate (std devs)
    reset_after_rejects: int = field(default=5, metadata=_rng(1, 1000))  # re-seed after N gated boxes
    max_coast: float = field(default=1.5, metadata=_rng(0, 30))  # s of prediction without measurement
    latency_compensation: bool = True


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Gains and limits. Yaw rate from bearing; forward motion from size and/or elevation."""

    mode: str = field(default="velocity", metadata=_choice("velocity", "attitude", "gimbal"))
    yaw_kp: float = field(default=1.5, metadata=_rng(0, 20))  # rad/s per rad of bearing
    yaw_kd: float = field(default=0.1, metadata=_rng(0, 10))  # rad/s per rad/s of bearing rate
    yaw_deadband_deg: float = field(default=2.0, metadata=_rng(0, 30))
    max_yaw_rate: float = field(default=0.8, metadata=_rng(0, 3.0, lo_open=True))  # rad/s
    max_yaw_accel: float = field(default=3.0, metadata=_rng(0, 50, lo_open=True))  # rad/s^2
    rate_compensation: bool = True  # add the vehicle's own yaw/pitch rate to the bearing/elevation rate
    forward_source: str = field(default="size", metadata=_choice("size", "elevation", "both", "none"))
    target_size: float = field(default=0.0, metadata=_rng(0, 1.0))  # desired sqrt(w*h); 0 = size at engage
    size_kp: float = field(default=4.0, metadata=_rng(0, 50))  # m/s per unit relative size error
    size_deadband: float = field(default=0.1, metadata=_rng(0, 1))  # relative size error ignored
    target_elevation_deg: float = field(default=-15.0, metadata=_rng(-89, 89))  # where the target should sit
    elevation_kp: float = field(default=3.0, metadata=_rng(0, 50))  # m/s per rad
    max_forward: float = field(default=2.0, metadata=_rng(0, 10))  # m/s
    max_backward: float = field(default=1.0, metadata=_rng(0, 10))  # m/s
    max_accel: float = field(default=1.5, metadata=_rng(0, 20, lo_open=True))  # m/s^2
    camera_pitch_deg: float = field(default=0.0, metadata=_rng(-90, 90))  # fixed mount tilt, + = up
    pitch_per_mps: float = field(default=0.08, metadata=_rng(0, 1))  # attitude mode: rad per m/s wanted
    max_pitch_deg: float = field(default=10.0, metadata=_rng(0, 30, lo_open=True))  # attitude mode
    gimbal_kp: float = field(default=2.0, metadata=_rng(0, 20))  # gimbal mode: rad/s per rad
    max_gimbal_rate: float = field(default=1.0, metadata=_rng(0, 5, lo_open=True))  # rad/s


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Gates and timeouts of the safety supervisor (app/safety.py)."""

    expected_mode: str = "GUIDED"
    min_score: float = field(default=0.5, metadata=_rng(0, 1))
    coast_time: float = field(default=0.7, metadata=_rng(0, 10))  # s of weak track before stopping
    lost_timeout: float = field(default=15.0, metadata=_rng(0, 600))  # s LOST/HOLD before disengaging
    max_frame_age: float = field(default=0.3, metadata=_rng(0, 10, lo_open=True))  # s
    heartbeat_timeout: float = field(default=2.5, metadata=_rng(0, 30, lo_open=True))  # s
    attitude_timeout: float = field(default=1.0, metadata=_rng(0, 30, lo_open=True))  # s; rate comp off
    gcs_timeout: float = field(default=5.0, metadata=_rng(0, 600, lo_open=True))  # s
    gcs_loss_policy: str = field(default="ignore", metadata=_choice("ignore", "hold", "disengage"))
    send_zero_on_stop: bool = True  # an explicit zero-velocity setpoint, then nothing (GUID_TIMEOUT)
    setpoint_rate_hz: float = field(default=50.0, metadata=_rng(0, 100, lo_open=True))  # sustained ceiling
    setpoint_burst: float = field(default=3.0, metadata=_rng(1, 20))  # setpoints saved up: bunched frames
    point_box_size: float = field(default=0.15, metadata=_rng(0.01, 1))  # TRACK_POINT box, frame height


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """What goes out over zenoh and how often."""

    enabled: bool = True
    status_hz: float = field(default=1.0, metadata=_rng(0, 50, lo_open=True))
    track_every: int = field(default=1, metadata=_rng(1, 1000))  # publish every Nth cycle
    preview_hz: float = field(default=12.0, metadata=_rng(0, 30))  # 0 = no preview; issue 9: 10-15 fps
    preview_width: int = field(default=640, metadata=_rng(32, 1920))  # 640x360 from a 16:9 camera
    preview_quality: int = field(default=60, metadata=_rng(1, 100))
    command_token: str = ""  # when set, every zenoh command must carry {"token": <this>}


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    """The flight recorder (app/recorder.py): what it writes and how much disk it may use.

    Recording is on when `machine.record_dir` is set. Frames are stored as concatenated JPEGs (small,
    lossy) or PNGs (lossless: bit-exact replays, but slow to encode on a Pi).
    """

    frame_format: str = field(default="jpeg", metadata=_choice("jpeg", "png"))
    jpeg_quality: int = field(default=85, metadata=_rng(1, 100))
    png_compression: int = field(default=1, metadata=_rng(0, 9))  # 1: fast
    max_frame_rate: float = field(default=0.0, metadata=_rng(0, 1000))  # 0 = every frame the pipeline read
    max_total_mb: float = field(default=8000.0, metadata=_rng(0, 1e9, lo_open=True))  # all flights together
    max_flights: int = field(default=100, metadata=_rng(1, 100000))
    min_free_mb: float = field(default=500.0, metadata=_rng(0, 1e9))  # below it frames stop being written
    fsync_interval: float = field(default=1.0, metadata=_rng(0, 60, lo_open=True))  # what a power cut loses


@dataclass(frozen=True, slots=True)
class VideoConfig:
    """The H.264 RTP/UDP stream for QGroundControl (app/video_stream.py). Off unless enabled.

    Defaults: 640x360 at 15 fps, 1.5 Mbit/s, a keyframe (with SPS/PPS) every second, RTP packets of
    1200 bytes (fits any link MTU, the usual choice for Wi-Fi and radio links). The whole camera frame
    is scaled, never cropped, so QGC's normalised clicks land where the tracker looks.
    """

    enabled: bool = False
    host: str = ""  # the ground station's address; required when enabled, never a broadcast
    port: int = field(default=5600, metadata=_rng(1, 65535))  # QGC's "UDP h.264 video stream" default
    width: int = field(default=640, metadata=_rng(64, 1920))
    height: int = field(default=360, metadata=_rng(48, 1080))
    fps: float = field(default=15.0, metadata=_rng(1, 60))
    bitrate_kbps: int = field(default=1500, metadata=_rng(100, 20000))
    keyframe_interval: float = field(default=1.0, metadata=_rng(0.1, 10))  # s: a late-joining QGC waits at most this
    encoder: str = field(default="auto", metadata=_choice("auto", "h264_v4l2m2m", "libx264"))
    packet_size: int = field(default=1200, metadata=_rng(200, 1472))  # bytes per RTP/UDP datagram


#: One line per key for the commented defaults file (`default_toml()`, app/default_config.toml).
HELP: dict[str, str] = {
    "machine.vehicle_id": "this vehicle's name on zenoh (tu3/<vehicle_id>/...): letters, digits, '-', '_'",
    "machine.camera": "V4L2 device (/dev/video0, /dev/v4l/by-id/...), a video file or a GOT-10k image folder",
    "machine.camera_width": "camera mode asked for, pixels",
    "machine.camera_height": "camera mode asked for, pixels",
    "machine.camera_fps": "camera frame rate asked for (also the pace of a file or folder source)",
    "machine.link": "pymavlink URL of the autopilot: /dev/serial0:921600, udpin:0.0.0.0:14550, tcp:host:5760",
    "machine.source_system": "our MAVLink system id: the autopilot's (a companion shares it)",
    "machine.source_component": "our camera component id (100 = MAV_COMP_ID_CAMERA: QGC's tracking UI)",
    "machine.onboard_component": "component id the setpoints come from (191 = MAV_COMP_ID_ONBOARD_COMPUTER)",
    "machine.target_system": "the autopilot's system id",
    "machine.target_component": "the autopilot's component id",
    "machine.signing_key": "MAVLink 2 signing key file; \"\" = unsigned",
    "machine.signing_key_shared": "accept a signing key file that group or others may read (default: refused, "
                                  "chmod 600 it)",
    "machine.record_dir": "flight recordings go here; \"\" = do not record",
    "machine.zenoh.mode": "peer (default), client (through a zenohd router) or router",
    "machine.zenoh.listen": "endpoints this vehicle listens on; loopback only by default",
    "machine.zenoh.connect": "endpoints to connect to, e.g. a router: [\"tcp/gcs-host:7447\"]",
    "machine.zenoh.multicast_scouting": "find peers by UDP multicast (off: explicit endpoints only)",
    "machine.zenoh.gossip_scouting": "learn of peers through a router",
    "machine.zenoh.config_file": "a zenoh JSON5 file applied first (TLS: transport.link.tls.*, access_control)",
    "recorder.frame_format": "jpeg (small, lossy) or png (lossless: bit-exact replays, slow on a Pi)",
    "recorder.jpeg_quality": "JPEG quality of recorded frames, 1-100",
    "recorder.png_compression": "PNG compression level of recorded frames, 0-9 (1: fast)",
    "recorder.max_frame_rate": "most frames per second written; 0 = every frame the pipeline read",
    "recorder.max_total_mb": "disk budget of all flights in machine.record_dir, MB; the oldest are deleted first",
    "recorder.max_flights": "flights kept in machine.record_dir; the oldest are deleted first",
    "recorder.min_free_mb": "frames are no longer written below this much free disk, MB (following goes on)",
    "recorder.fsync_interval": "seconds between fsyncs: the most a power cut can lose",
    "tracker.name": "bobby2, bobby2-int8, bobby2-paper, nano, csrt, kcf, mil, mosse, medianflow, null",
    "tracker.threads": "CPU threads for the tracker (1 is fastest on a shared 2-4 core Pi)",
    "tracker.model": "BOBBY2 model stem (<stem>.exemplar.onnx, <stem>.track.onnx); \"\" = the packaged one",
    "tracker.params": "BOBBY2 parameters (tracker/bobby2/params.py), e.g. { xi = 10, presence_threshold = 0.5 }",
    "smoother.model": "Kalman motion model: cv (constant velocity, measured best) or ca (constant acceleration)",
    "smoother.hfov_deg": "camera horizontal field of view, degrees (ELP 3.6 mm lens: 60-70)",
    "smoother.vfov_deg": "vertical field of view, degrees; 0 = from hfov and the frame's aspect ratio",
    "smoother.accel_noise": "process noise: acceleration variance of the target in the image, (1/s^2)^2",
    "smoother.pos_noise": "tracker box centre noise, std dev in frame widths/heights",
    "smoother.size_noise": "tracker box size noise, std dev",
    "smoother.gate_sigma": "boxes farther than this many std devs from the prediction are rejected",
    "smoother.reset_after_rejects": "after this many rejected boxes in a row, believe them (re-seed)",
    "smoother.max_coast": "seconds the estimate stays valid without a measurement",
    "smoother.latency_compensation": "predict the estimate from capture time to the time the setpoint goes out",
    "controller.mode": "velocity (GUIDED velocity + yaw rate), attitude (pitch angle) or gimbal (gimbal pitch)",
    "controller.yaw_kp": "yaw rate (rad/s) per rad of bearing",
    "controller.yaw_kd": "yaw rate per rad/s of the target's angular rate",
    "controller.yaw_deadband_deg": "bearing ignored around the image centre, degrees",
    "controller.max_yaw_rate": "yaw rate limit, rad/s (positive = clockwise)",
    "controller.max_yaw_accel": "yaw rate change limit, rad/s^2",
    "controller.rate_compensation": "use the autopilot's attitude rates so the loop does not chase its own turn",
    "controller.forward_source": "forward speed from size, elevation, both, or none (yaw only)",
    "controller.target_size": "wanted apparent size sqrt(w*h) of the target, fraction of the frame (0.01-1); "
                              "0 = its size when the follow was engaged (no jump at engage)",
    "controller.size_kp": "forward speed (m/s) per unit of relative size error",
    "controller.size_deadband": "relative size error ignored",
    "controller.target_elevation_deg": "where the target should sit below the horizon, degrees (negative = below)",
    "controller.elevation_kp": "forward speed (m/s) per rad of elevation error",
    "controller.max_forward": "forward speed limit, m/s",
    "controller.max_backward": "backward speed limit, m/s",
    "controller.max_accel": "speed change limit, m/s^2",
    "controller.camera_pitch_deg": "fixed camera mount tilt, degrees (+ = up)",
    "controller.pitch_per_mps": "attitude mode: pitch (rad) per m/s of wanted speed",
    "controller.max_pitch_deg": "attitude mode: pitch limit, degrees",
    "controller.gimbal_kp": "gimbal mode: gimbal pitch rate (rad/s) per rad of elevation",
    "controller.max_gimbal_rate": "gimbal mode: gimbal rate limit, rad/s",
    "safety.expected_mode": "the only flight mode we command in (a pilot's switch away disengages at once)",
    "safety.min_score": "tracker objectness needed to follow; below it we coast, then stop",
    "safety.coast_time": "seconds of weak track we keep turning toward the prediction before stopping",
    "safety.lost_timeout": "seconds in LOST/HOLD before the follow disengages",
    "safety.max_frame_age": "frames older than this (seconds) stop commanding (HOLD)",
    "safety.heartbeat_timeout": "seconds without an autopilot heartbeat before disengaging",
    "safety.attitude_timeout": "attitude older than this (seconds) is not used for rate compensation",
    "safety.gcs_timeout": "seconds without ground-station contact before gcs_loss_policy applies",
    "safety.gcs_loss_policy": "ignore, hold (zero, resume when it is back) or disengage",
    "safety.send_zero_on_stop": "send one explicit zero-velocity setpoint when stopping",
    "safety.setpoint_rate_hz": "most setpoints per second sent to the autopilot, sustained (a ceiling: one "
                               "setpoint per processed frame below it)",
    "safety.setpoint_burst": "setpoints the rate limit saves up, so frames the camera delivers bunched still "
                             "send (camera jitter); over any window W at most W x rate + burst go out",
    "safety.point_box_size": "box side for a follow-a-point command, fraction of the frame height",
    "telemetry.enabled": "zenoh telemetry and commands on/off",
    "telemetry.status_hz": "status messages per second (plus one on every state change)",
    "telemetry.track_every": "publish the track message every Nth cycle",
    "telemetry.preview_hz": "preview JPEGs per second, encoded only while someone subscribes; 0 = none",
    "telemetry.preview_width": "preview width, pixels (never upscaled)",
    "telemetry.preview_quality": "preview JPEG quality 1-100",
    "telemetry.command_token": "when set, zenoh commands must carry {\"token\": ...} with this value",
    "video.enabled": "send the camera as H.264 over RTP/UDP for QGroundControl (and advertise it over MAVLink)",
    "video.host": "the ground station's IP address or name, e.g. \"192.168.1.20\" (required when enabled; no broadcast)",
    "video.port": "UDP port on the ground station; 5600 is QGC's default for \"UDP h.264 video stream\"",
    "video.width": "stream width, pixels (even; the whole camera frame is scaled to it, never cropped)",
    "video.height": "stream height, pixels (even; keep the camera's aspect ratio to avoid stretching)",
    "video.fps": "most frames per second sent; frames come from the tracker's camera, extra ones are skipped",
    "video.bitrate_kbps": "target bit rate, kbit/s (1500 suits 640x360 at 15 fps)",
    "video.keyframe_interval": "seconds between keyframes with SPS/PPS: how long a late-joining QGC waits for a picture",
    "video.encoder": "auto (the Pi 4's hardware h264_v4l2m2m when it opens, else libx264), h264_v4l2m2m or libx264",
    "video.packet_size": "largest RTP/UDP datagram, bytes (1200 fits any link MTU)",
}


SECTIONS: dict[str, type] = {
    "machine": MachineConfig,
    "recorder": RecorderConfig,
    "tracker": TrackerConfig,
    "smoother": SmootherConfig,
    "controller": ControllerConfig,
    "safety": SafetyConfig,
    "telemetry": TelemetryConfig,
    "video": VideoConfig,
}

#: Sections the ground station may change in flight with {"cmd": "set"}; machine and tracker need a
#: restart, and the safety gates are deliberately not remotely tunable (a typo on a laptop must not
#: be able to switch off a gate). Limits (`controller.max_*`) may only be lowered in flight.
SETTABLE_SECTIONS = ("smoother", "controller", "telemetry")
NOT_SETTABLE_KEYS = ("telemetry.command_token",)


def check_settable(key: str, value: Any, loaded: AppConfig) -> str | None:
    """Why `key` may not be set to `value` in flight (None: it may). `loaded` is the config from the file."""
    section, _, name = key.partition(".")
    if section not in SETTABLE_SECTIONS:
        return f"{key}: only {', '.join(SETTABLE_SECTIONS)} keys can be set in flight"
    if key in NOT_SETTABLE_KEYS:
        return f"{key}: cannot be set remotely"
    if section == "controller" and name.startswith("max_"):
        limit = loaded.get_value(key)
        if isinstance(value, int | float) and not isinstance(value, bool) and value > limit:
            return f"{key}: limits may only be lowered in flight (the config file says {_fmt(limit)}), got {_fmt(value)}"
    return None


@dataclass(frozen=True, slots=True)
class AppConfig:
    machine: MachineConfig = MachineConfig()
    recorder: RecorderConfig = RecorderConfig()
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    smoother: SmootherConfig = SmootherConfig()
    controller: ControllerConfig = ControllerConfig()
    safety: SafetyConfig = SafetyConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    video: VideoConfig = VideoConfig()
    source: str = "<defaults>"  # the file it came from, for messages

    def with_value(self, key: str, value: Any) -> AppConfig:
        """A copy with one dotted key changed (e.g. "controller.yaw_kp"), validated like a file."""
        section, _, name = key.partition(".")
        if section not in SECTIONS or not name or "." in name:
            raise ConfigError(f"{key}: not a key (use <section>.<key>, sections: {', '.join(SECTIONS)})")
        current = getattr(self, section)
        table = {f.name: _to_toml(getattr(current, f.name)) for f in dataclasses.fields(current)}
        if name not in table:
            raise ConfigError(f"{key}: unknown key")
        table[name] = value
        return dataclasses.replace(self, **{section: _build(SECTIONS[section], table, section)})

    def get_value(self, key: str) -> Any:
        section, _, name = key.partition(".")
        try:
            return getattr(getattr(self, section), name)
        except AttributeError as exc:
            raise ConfigError(f"{key}: unknown key") from exc

    def with_overrides(self, **changes: Any) -> AppConfig:
        """Replace whole sections (for tests and the CLI): `cfg.with_overrides(safety=SafetyConfig(...))`."""
        return dataclasses.replace(self, **changes)


def _to_toml(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_toml(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return list(value)
    return value


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(x)


def _check_value(key: str, ftype: Any, value: Any, meta: Any) -> Any:
    """Coerce a TOML value to the field's type, or raise ConfigError naming the key."""
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: must be true or false, got {quote(value)}")
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: must be an integer, got {quote(value)}")
        out: Any = value
    elif ftype is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: must be a number, got {quote(value)}")
        out = float(value)
        if not math.isfinite(out):
            raise ConfigError(f"{key}: must be finite, got {quote(value)}")
    elif ftype is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: must be a string, got {quote(value)}")
        if "\x00" in value:
            raise ConfigError(f"{key}: contains a NUL character, got {quote(value)}")
        out = value
    elif ftype == tuple[str, ...]:
        if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{key}: must be a list of strings, got {quote(value)}")
        return tuple(value)
    elif ftype == dict[str, Any]:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: must be a table, got {quote(value)}")
        return dict(value)
    else:  # pragma: no cover - a programming error in this module
        raise ConfigError(f"{key}: unsupported field type {ftype!r}")
    if "range" in meta:
        lo, hi, lo_open, hi_open = meta["range"]
        ok = (out > lo if lo_open else out >= lo) and (out < hi if hi_open else out <= hi)
        if not ok:
            interval = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
            raise ConfigError(f"{key}: must be in {interval}, got {_fmt(out) if isinstance(out, float) else quote(out)}")
    if "choices" in meta and out not in meta["choices"]:
        raise ConfigError(f"{key}: must be one of {', '.join(meta['choices'])}; got {quote(out)}")
    return out


def _build(cls: type[T], table: Any, prefix: str) -> T:
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}: must be a table, got {table!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for name in sorted(set(table) & set(RETIRED_KEYS.get(prefix, {}))):
        log.warning("%s.%s is no longer used (ignored): %s", prefix, name, RETIRED_KEYS[prefix][name])
        table = {k: v for k, v in table.items() if k != name}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{prefix}.{unknown[0]}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, value in table.items():
        ftype = hints[name]
        key = f"{prefix}.{name}"
        if dataclasses.is_dataclass(ftype):
            kwargs[name] = _build(ftype, value, key)  # type: ignore[arg-type]
        else:
            kwargs[name] = _check_value(key, ftype, value, fields[name].metadata)
    obj = cls(**kwargs)
    _cross_check(obj, prefix)
    return obj


def arducopter_modes() -> tuple[str, ...]:
    """ArduCopter's flight mode names, from pymavlink's mapping (the names the link reports)."""
    from pymavlink import mavutil

    return tuple(mavutil.mode_mapping_acm.values())


#: pymavlink connection strings the link accepts: network schemes with HOST:PORT, or a serial device.
NETWORK_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")


def check_link_url(url: str) -> str | None:
    """Why `url` is not a pymavlink connection string the link can open (None: it is)."""
    example = "e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760 or /dev/serial0:921600"
    if url.startswith("/"):
        device, sep, baud = url.partition(":")
        if "," in device:
            device, _, baud = device.partition(",")
            sep = ","
        if sep and not (baud.isdigit() and 0 < int(baud) <= 10_000_000):
            return f"{url!r}: the baud rate after {sep!r} must be a positive integer ({example})"
        return None
    scheme, _, rest = url.partition(":")
    if scheme not in NETWORK_SCHEMES or not rest:
        return f"{url!r} is not a pymavlink connection string ({example})"
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        return f"{url!r}: needs HOST:PORT with a port in 0..65535 ({example})"
    if host.replace(".", "").isdigit():
        import ipaddress

        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"{url!r}: {host!r} is not an IPv4 address ({example})"
    return None


def _check_endpoints(key: str, endpoints: tuple[str, ...]) -> None:
    for ep in endpoints:
        proto, sep, addr = ep.partition("/")
        if not sep or not addr or not proto.replace("-", "").isalnum():
            raise ConfigError(f"{key}: {quote(ep)} is not a zenoh endpoint (PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447)")


def _cross_check(obj: Any, prefix: str) -> None:
    """Checks of one section that go beyond a range or a fixed list of choices."""
    if isinstance(obj, SafetyConfig) and obj.expected_mode not in arducopter_modes():
        raise ConfigError(f"{prefix}.expected_mode: {quote(obj.expected_mode)} is not an ArduCopter mode "
                          f"(the follow commands in GUIDED; known: {', '.join(arducopter_modes())})")
    if isinstance(obj, MachineConfig):
        why = check_link_url(obj.link)
        if why is not None:
            raise ConfigError(f"{prefix}.link: {why}")
    if isinstance(obj, ZenohConfig):
        _check_endpoints(f"{prefix}.listen", obj.listen)
        _check_endpoints(f"{prefix}.connect", obj.connect)
    if isinstance(obj, MachineConfig) and not obj.vehicle_id.replace("-", "").replace("_", "").isalnum():
        raise ConfigError(f"{prefix}.vehicle_id: letters, digits, '-' and '_' only (it is a zenoh key), "
                          f"got {obj.vehicle_id!r}")
    if isinstance(obj, ControllerConfig) and 0 < obj.target_size < 0.01:
        raise ConfigError(f"{prefix}.target_size: 0 (the size at engage) or in [0.01, 1], got {obj.target_size:g}")
    if isinstance(obj, MachineConfig) and obj.source_component == obj.onboard_component:
        raise ConfigError(f"{prefix}.source_component: must differ from onboard_component ({obj.onboard_component})")
    if isinstance(obj, VideoConfig):
        _check_video(obj, prefix)


#: Addresses that reach every host on a network: the stream goes to one ground station, never these.
_BROADCAST_NAMES = ("255.255.255.255", "<broadcast>", "broadcast")


def _check_video(obj: VideoConfig, prefix: str) -> None:
    for name in ("width", "height"):
        if getattr(obj, name) % 2:
            raise ConfigError(f"{prefix}.{name}: must be even (H.264 4:2:0), got {getattr(obj, name)}")
    host = obj.host
    if host.strip().lower() in _BROADCAST_NAMES:
        raise ConfigError(f"{prefix}.host: {host!r} is a broadcast address; give the ground station's own "
                          f"address, e.g. \"192.168.1.20\"")
    if any(c.isspace() or c in "/?#@:[]" for c in host):
        raise ConfigError(f"{prefix}.host: {host!r} is not an IPv4 address or host name (no scheme, no port: "
                          f"the port is {prefix}.port), e.g. \"192.168.1.20\"")
    if obj.enabled and not host:
        raise ConfigError(f"{prefix}.host: required when {prefix}.enabled = true: the ground station's address, "
                          f"e.g. \"192.168.1.20\" (127.0.0.1 for QGC on this computer)")


def validate_section(name: str, obj: T) -> T:
    """Check a section built in code (`RecorderConfig(jpeg_quality=0)`) exactly as a file would be.

    The dataclasses themselves do not validate (tests build odd ones on purpose); a consumer that must
    not run with bad values (the recorder) calls this. Returns `obj`; ConfigError names `name.key`.
    """
    if name not in SECTIONS or not isinstance(obj, SECTIONS[name]):
        raise ConfigError(f"{name}: not a config section (sections: {', '.join(SECTIONS)})")
    _build(SECTIONS[name], _to_toml(obj), name)
    return obj


def from_dict(data: dict[str, Any], source: str = "<dict>") -> AppConfig:
    """Build and validate an AppConfig from a parsed TOML document."""
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"{source}: {unknown[0]}: unknown section (known: {', '.join(SECTIONS)})")
    sections: dict[str, Any] = {name: _build(cls, data.get(name, {}), name) for name, cls in SECTIONS.items()}
    return AppConfig(**sections, source=source)


def load_config(path: str | Path | None = None) -> AppConfig:
    """Load `path` (or the packaged defaults when None); every error names the file and the key."""
    if path is None:
        text = resources.files("app").joinpath("default_config.toml").read_text(encoding="utf-8")
        source = "app/default_config.toml"
    else:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read config: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
                              f"TOML files are UTF-8: save it as UTF-8") from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"{source}: not a config TOML: {str(exc)[:80]}") from None
    try:
        return from_dict(data, source)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(source) else f"{source}: {msg}") from None


def default_toml() -> str:
    """The defaults as TOML text (what `app/default_config.toml` must say); used by a test and `doctor`."""
    return to_toml(AppConfig(), notes=True)


def to_toml(config: AppConfig, *, notes: bool = False) -> str:
    """Every key of `config` as TOML that `load_config` reads back; with `notes`, each key's HELP line above it."""
    lines: list[str] = []

    def emit(section: str, obj: Any) -> None:
        lines.append(f"[{section}]")
        nested = []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                nested.append((f"{section}.{f.name}", v))
                continue
            note = HELP.get(f"{section}.{f.name}") if notes else None
            if note:
                lines.append(f"# {note}")
            lines.append(f"{f.name} = {_toml_literal(v, f'{section}.{f.name}')}")
        lines.append("")
        for name, sub in nested:
            emit(name, sub)

    for name in SECTIONS:
        emit(name, getattr(config, name))
    return "\n".join(lines)


def _toml_literal(v: Any, key: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_literal(x, key) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_literal(x, key)}" for k, x in v.items()) + "}"
    raise ConfigError(f"{key}: value {v!r} cannot be written as TOML")
