"""The one MAVLink link between the companion computer and the autopilot (ArduCopter), built on pymavlink.

One `MavLink` owns one pymavlink connection and three threads-worth of work:
- a reader thread that waits on the connection, parses under the connection lock and dispatches each
  message to the handlers registered with `on(msg_type, handler)` (outside the lock);
- callers' sends (setpoints, mode changes, STATUSTEXT, ACKs) go through one writer lock, because
  pymavlink's `send()` is not thread-safe (it packs, bumps `seq` and signs unguarded);
- `on_bytes(fn)` sees every raw packet in both directions (the flight recorder's tlog);
- a ticker thread for periodic output: the 1 Hz heartbeats (MAV_TYPE_ONBOARD_CONTROLLER from
  component 191 and MAV_TYPE_CAMERA from component 100, so ground stations find the tracker) and
  the CAMERA_TRACKING_IMAGE_STATUS stream at the interval a ground station asked for.

Both components share one connection: the writer lock also covers switching `srcComponent` per
message. Periodic scheduling runs on real time (threading waits) because it paces I/O; every
timestamp the app sees (heartbeat age, attitude time) comes from the injected `Clock`.
MAVLink 2 is used from the first byte (camera messages have ids > 255), independent of pymavlink's
MAVLINK20 environment switch.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.camera_protocol import CameraInfo, CameraTrackingComponent, TrackHandler
from drivers.clock import Clock
from drivers.errors import LinkConfigError, LinkError
from drivers.rate_limit import LogLimiter, NoticeThrottle
from drivers.signing import UnsignedPolicy, load_key
from drivers.vehicle import AttitudeTarget, GimbalPitchYaw, Setpoint, VehicleState, VelocityYawRate

logger = logging.getLogger(__name__)
_limited = LogLimiter(logger, rate=1.0, burst=5)  # a command flood writes a few lines a second

MessageHandler = Callable[[Any], None]
"""Receives one decoded pymavlink message (a `MAVLink_message`), on the reader thread; must not block."""

ByteHandler = Callable[[str, bytes], None]
"""Receives (direction, packet): "in" or "out" and one whole raw MAVLink packet as on the wire (header,
payload, CRC and signature if any). See `MavLink.on_bytes`."""

#: type_mask for SET_POSITION_TARGET_LOCAL_NED: use vx, vy, vz and yaw rate; ignore position, accel, yaw.
VELOCITY_YAWRATE_MASK = 0x5C7
#: type_mask for SET_ATTITUDE_TARGET: ignore body roll and pitch rates, use the quaternion, yaw rate, thrust.
ATTITUDE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
#: Roll and pitch held in the earth frame; yaw relative to the vehicle (the gimbal follows the nose).
GIMBAL_FLAGS = mavlink.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | mavlink.GIMBAL_MANAGER_FLAGS_PITCH_LOCK

#: Ask for streams again when the autopilot was silent this long (it rebooted or the link dropped).
STREAM_REQUEST_SILENCE_S = 5.0

#: Connection strings MavLink accepts (pymavlink syntax; mavsdk-style "udp://" is refused with a hint).
URL_PREFIXES = ("udpin:", "udpout:", "udpbcast:", "udp:", "tcp:", "tcpin:", "/dev/", "COM")

ARDUCOPTER_MODES: dict[str, int] = {name: number for number, name in mavutil.mode_mapping_acm.items()}


def _default_stream_rates() -> dict[str, float]:
    return {"ATTITUDE": 20.0, "GLOBAL_POSITION_INT": 5.0, "SYS_STATUS": 1.0}


@dataclass(frozen=True)
class LinkConfig:
    """Where the autopilot is and who we are on the MAVLink network.

    url: pymavlink connection string: "udpin:127.0.0.1:14550" (listen), "udpout:host:port", "tcp:host:port",
    or a serial device "/dev/serial0" / "/dev/serial0:921600" (a ":baud" suffix overrides `baud`).
    system_id: ours; a companion shares the vehicle's (1). stream_rates: message name -> Hz requested
    from the autopilot with MAV_CMD_SET_MESSAGE_INTERVAL. tracking_status_hz: CAMERA_TRACKING_IMAGE_STATUS
    rate before a ground station asks (0 = only once asked). signing_key_path: None = signing off.
    """

    url: str = "udpin:127.0.0.1:14550"
    baud: int = 921600
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
    camera_component_id: int = mavlink.MAV_COMP_ID_CAMERA  # 100
    target_system: int = 1
    target_component: int = 1
    heartbeat_hz: float = 1.0
    stream_rates: Mapping[str, float] = field(default_factory=_default_stream_rates)
    signing_key_path: str | None = None
    signing_key_shared: bool = False  # accept a key file group/others may read (drivers.signing.load_key)
    tracking_status_hz: float = 0.0
    camera_info: CameraInfo = field(default_factory=CameraInfo)
    #: False: the camera component stays silent (no heartbeat) and answers "not yet" until
    #: `MavLink.camera_ready()` (the service calls it on the first frame; issue 24).
    camera_ready_at_start: bool = True

    def __post_init__(self) -> None:
        if not self.url:
            raise LinkConfigError("url: empty; e.g. 'udpin:127.0.0.1:14550' or '/dev/serial0:921600'")
        if "://" in self.url or not self.url.startswith(URL_PREFIXES):
            raise LinkConfigError(f"url: {self.url!r} is not a pymavlink connection string; use udpin:HOST:PORT, "
                                  f"udpout:HOST:PORT, tcp:HOST:PORT or a serial device /dev/...[:BAUD]")
        for name in ("system_id", "component_id", "camera_component_id", "target_system", "target_component"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 1 <= value <= 255:
                raise LinkConfigError(f"{name}: {value!r} is not a MAVLink id in 1..255")
        if self.component_id == self.camera_component_id:
            raise LinkConfigError("camera_component_id must differ from component_id")
        if not (isinstance(self.baud, int) and self.baud > 0):
            raise LinkConfigError(f"baud: {self.baud!r} is not a positive integer")
        for name in ("heartbeat_hz", "tracking_status_hz"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise LinkConfigError(f"{name}: {value!r} must be a number >= 0")
        if self.heartbeat_hz <= 0:
            raise LinkConfigError("heartbeat_hz: must be > 0 (ground stations drop silent components)")
        for msg_name, hz in self.stream_rates.items():
            if message_id(msg_name) is None:
                raise LinkConfigError(f"stream_rates: unknown MAVLink message {msg_name!r}")
            if not (isinstance(hz, int | float) and math.isfinite(hz) and hz >= 0):
                raise LinkConfigError(f"stream_rates.{msg_name}: {hz!r} must be a rate in Hz >= 0 (0 = stop)")


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters since start(). `signing_rejected` counts every message dropped by the signing policy,
    `bad_signatures` those that carried a wrong/stale signature; `unsigned_rejected` is the difference.
    `bad_data` counts bytes pymavlink could not turn into a message (CRC errors, line noise, and also
    the messages signing dropped). `bad_commands` counts camera commands answered with a failure."""

    messages_in: int = 0
    messages_out: int = 0
    bad_data: int = 0
    signing_rejected: int = 0
    bad_signatures: int = 0
    unsigned_rejected: int = 0
    bad_commands: int = 0
    handler_errors: int = 0


def message_id(name: str) -> int | None:
    """MAVLink message id for a name such as "ATTITUDE", or None if the dialect has no such message."""
    value = getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}", None)
    return value if isinstance(value, int) else None


def parse_url(url: str, baud: int) -> tuple[str, int]:
    """Split "/dev/serial0:921600" into ("/dev/serial0", 921600); other URLs pass through with `baud`."""
    if url.startswith("/dev/") or url.startswith("COM"):
        device, sep, rate = url.partition(":")
        if sep:
            if not rate.isdigit() or int(rate) <= 0:
                raise LinkConfigError(f"url: {url!r}: baud after ':' must be a positive integer")
            return device, int(rate)
    return url, baud


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) for aerospace ZYX Euler angles, as SET_ATTITUDE_TARGET.q wants it."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@dataclass
class _AckWaiter:
    """One caller waiting for a COMMAND_ACK: the reader fills `result` and sets `event`."""

    event: threading.Event = field(default_factory=threading.Event)
    result: int | None = None


class MavLink:
    """One MAVLink connection to the autopilot: state in, setpoints out, plus our camera component.

    Use: `link = MavLink(LinkConfig(url=...), clock); link.start(); ... link.stop()`.
    """

    def __init__(self, config: LinkConfig, clock: Clock) -> None:
        self.config = config
        self._clock = clock
        self._t0 = clock.now()
        self._conn: Any = None
        self._io_lock = threading.RLock()  # guards every use of the pymavlink connection
        self._state_lock = threading.Lock()
        self._state = VehicleState()
        self._handlers: dict[str, tuple[MessageHandler, ...]] = {}
        self._byte_handlers: tuple[ByteHandler, ...] = ()
        self._handlers_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._policy: UnsignedPolicy | None = None
        self._counts = {"in": 0, "out": 0, "bad_data": 0, "handler_errors": 0}
        self._ack_lock = threading.Lock()
        self._ack_waiters: dict[int, list[_AckWaiter]] = {}
        self._last_vehicle_hb = float("-inf")
        self._text_id = 0  # STATUSTEXT chunk group id, 1..65535
        self._vehicle_seen = threading.Event()
        self.camera = CameraTrackingComponent(config.camera_info, config.tracking_status_hz, self._time_boot_ms,
                                              ready=config.camera_ready_at_start)
        self._heartbeat_now = threading.Event()  # the camera became ready: advertise it without waiting
        self._refusal_notices = NoticeThrottle(rate=1.0, burst=3)
        self._key = (load_key(config.signing_key_path, allow_shared=config.signing_key_shared)
                     if config.signing_key_path else None)
        self.on("HEARTBEAT", self._on_heartbeat)
        self.on("ATTITUDE", self._on_attitude)
        self.on("COMMAND_ACK", self._on_command_ack)
        self.on("COMMAND_LONG", self._on_command_long)
        self.on("COMMAND_INT", self._on_command_int)

    # ---- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Open the connection and start the reader and ticker threads. LinkError if it cannot open."""
        if self._conn is not None:
            raise LinkError("link already started")
        device, baud = parse_url(self.config.url, self.config.baud)
        try:
            conn = mavutil.mavlink_connection(device, baud=baud, source_system=self.config.system_id,
                                              source_component=self.config.component_id, autoreconnect=True)
        except (OSError, ValueError) as e:  # serial.SerialException is an OSError
            raise LinkError(f"cannot open MAVLink link {self.config.url!r}: {e}") from e
        except ImportError as e:  # pymavlink imports pyserial only for serial devices
            raise LinkError(f"cannot open MAVLink link {self.config.url!r}: serial links need pyserial "
                            f"(pip install pyserial): {e}") from e
        # MAVLink 2 from the first byte, whatever pymavlink's global MAVLINK20 switch says.
        conn.mav = mavlink.MAVLink(conn, srcSystem=self.config.system_id, srcComponent=self.config.component_id)
        conn.mav.robust_parsing = True
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        conn.first_byte = False
        conn.mav.set_send_callback(self._on_sent)  # runs inside mav.send(), so under the writer lock
        if self._key is not None:
            self._policy = UnsignedPolicy(on_reject=self._on_unsigned)
            conn.setup_signing(self._key, sign_outgoing=True, allow_unsigned_callback=self._policy, link_id=0)
            logger.info("MAVLink 2 signing on: outgoing signed, unsigned incoming rejected")
        self._conn = conn
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._reader, name="mavlink-reader", daemon=True),
            threading.Thread(target=self._ticker, name="mavlink-ticker", daemon=True),
        ]
        for t in self._threads:
            t.start()
        logger.info("MAVLink link %s up as (%d, %d) + camera (%d, %d)", self.config.url, self.config.system_id,
                    self.config.component_id, self.config.system_id, self.config.camera_component_id)

    def stop(self) -> None:
        """Stop the threads (joined) and close the connection. Safe to call twice."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
            if t.is_alive():
                logger.error("thread %s did not stop", t.name)
        self._threads = []
        with self._io_lock:
            if self._conn is not None:
                try:
                    self._conn.close()
                except OSError as e:
                    logger.warning("closing link: %s", e)
                self._conn = None

    def __enter__(self) -> MavLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of a UDP socket (useful with "udpin:127.0.0.1:0"), else None."""
        with self._io_lock:
            port = getattr(self._conn, "port", None)
            if port is None or not hasattr(port, "getsockname"):
                return None
            host, p = port.getsockname()[:2]
            return str(host), int(p)

    # ---- handlers -----------------------------------------------------------------------------
    def on(self, msg_type: str, handler: MessageHandler) -> Callable[[], None]:
        """Call `handler(msg)` on the reader thread for every message of `msg_type` (e.g. "ATTITUDE").

        Messages from every system and component arrive here (check `msg.get_srcSystem()` /
        `get_srcComponent()` where that matters). Returns a callable that unsubscribes. Handlers must be
        quick and must not wait for other messages: hand work to another thread.
        """
        key = msg_type.upper()
        with self._handlers_lock:
            self._handlers[key] = self._handlers.get(key, ()) + (handler,)

        def unsubscribe() -> None:
            with self._handlers_lock:
                rest = tuple(h for h in self._handlers.get(key, ()) if h is not handler)
                if rest:
                    self._handlers[key] = rest
                else:
                    self._handlers.pop(key, None)

        return unsubscribe

    def on_bytes(self, handler: ByteHandler) -> Callable[[], None]:
        """Call `handler(direction, packet)` for every raw MAVLink packet; returns the unsubscribe.

        "in": each message received (not BAD_DATA), on the reader thread, before the `on()` handlers see
        it (so a command is seen before the ACK it causes). "out": each message sent, under the writer
        lock right after it was written, in wire order. Packets are exactly the bytes on the wire, so
        `8-byte big-endian µs timestamp + packet` is a standard tlog (the flight recorder writes one).
        The handler must be quick, never block and never send (queue the bytes); if it raises, the
        error is logged and counted in `stats.handler_errors` and the link carries on.
        """
        with self._handlers_lock:
            self._byte_handlers = self._byte_handlers + (handler,)

        def unsubscribe() -> None:
            with self._handlers_lock:
                self._byte_handlers = tuple(h for h in self._byte_handlers if h is not handler)

        return unsubscribe

    def set_track_handler(self, fn: TrackHandler | None) -> None:
        """Who answers TRACK_RECTANGLE / TRACK_POINT / STOP_TRACKING: fn(cmd) -> (accepted, reason).

        It runs on the reader thread and its answer becomes the COMMAND_ACK, so it must decide quickly
        (check and queue the work; do not init a tracker in it). Only valid commands reach it.
        """
        self.camera.set_track_handler(fn)

    def camera_ready(self, width: int, height: int) -> None:
        """The first frame (`width` x `height`) is in: the camera component heartbeats from now on (the
        first at once) and CAMERA_INFORMATION carries that size. Later calls change nothing."""
        if self.camera.set_ready((width, height)):
            self._heartbeat_now.set()
            logger.info("camera component (%d, %d) advertised: first frame %dx%d in", self.config.system_id,
                        self.config.camera_component_id, width, height)

    def set_tracking_status(self, active: bool, box_norm: tuple[float, float, float, float] | None) -> None:
        """Feed CAMERA_TRACKING_IMAGE_STATUS: `box_norm` is (x1, y1, x2, y2), normalised 0..1 corners."""
        self.camera.set_tracking_status(active, box_norm)

    # ---- state --------------------------------------------------------------------------------
    @property
    def state(self) -> VehicleState:
        with self._state_lock:
            return self._state

    def wait_for_vehicle(self, timeout: float) -> bool:
        """Block up to `timeout` real seconds for the autopilot's first heartbeat; True once heard."""
        return self._vehicle_seen.wait(timeout)

    @property
    def stats(self) -> LinkStats:
        with self._io_lock:
            signing = getattr(getattr(self._conn, "mav", None), "signing", None)
            rejected = self._policy.rejected if self._policy is not None else 0
            badsig = int(signing.badsig_count) if signing is not None else 0
            counts = dict(self._counts)
        return LinkStats(
            messages_in=counts["in"], messages_out=counts["out"], bad_data=counts["bad_data"],
            signing_rejected=rejected, bad_signatures=badsig, unsigned_rejected=max(0, rejected - badsig),
            bad_commands=self.camera.bad_commands, handler_errors=counts["handler_errors"],
        )

    # ---- output -------------------------------------------------------------------------------
    def send_setpoint(self, sp: Setpoint) -> None:
        """Send one setpoint, encoded as ArduCopter GUIDED accepts it (see the module constants)."""
        c = self.config
        if isinstance(sp, VelocityYawRate):
            _require_finite(sp, ("vx", "vy", "vz", "yaw_rate"))
            self._send(lambda mav: mav.set_position_target_local_ned_send(
                self._time_boot_ms(), c.target_system, c.target_component, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                VELOCITY_YAWRATE_MASK, 0, 0, 0, sp.vx, sp.vy, sp.vz, 0, 0, 0, 0, sp.yaw_rate))
        elif isinstance(sp, AttitudeTarget):
            _require_finite(sp, ("roll", "pitch", "yaw_rate", "thrust"))
            if not 0.0 <= sp.thrust <= 1.0:
                raise LinkError(f"AttitudeTarget.thrust={sp.thrust:g} outside 0..1 (0.5 = hold altitude)")
            q = euler_to_quaternion(sp.roll, sp.pitch, 0.0)
            self._send(lambda mav: mav.set_attitude_target_send(
                self._time_boot_ms(), c.target_system, c.target_component, ATTITUDE_MASK, q,
                0, 0, sp.yaw_rate, sp.thrust))
        elif isinstance(sp, GimbalPitchYaw):
            self._send(lambda mav: mav.gimbal_manager_set_pitchyaw_send(
                c.target_system, c.target_component, GIMBAL_FLAGS, 0, sp.pitch, sp.yaw, sp.pitch_rate, sp.yaw_rate))
        else:
            raise LinkError(f"not a setpoint: {sp!r}")

    def send_stop(self) -> None:
        """Explicit stop: zero body velocity and zero yaw rate (ArduCopter would otherwise coast for 3 s)."""
        self.send_setpoint(VelocityYawRate(0.0, 0.0, 0.0, 0.0))

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT from the onboard computer, whole: longer text goes in MAVLink 2 chunks.

        MAVLink's rule: chunks share a non-zero `id`, count `chunk_seq` from 0, and a chunk with a NUL in
        `text` is the last, so a text whose last chunk fills all 50 bytes gets an empty chunk after it
        (QGroundControl and MAVProxy reassemble by these). At most `STATUSTEXT_MAX_CHUNKS` go out (the
        rest is cut, marked with "...").
        """
        chunks = statustext_chunks(text)
        if len(chunks) == 1:
            self._send(lambda mav: mav.statustext_send(severity, chunks[0]))
            return
        with self._io_lock:
            self._text_id = self._text_id % 0xFFFF + 1
            text_id = self._text_id
        for seq, chunk in enumerate(chunks):
            self._send(_statustext_chunk(severity, chunk, text_id, seq))

    def command_long(self, command: int, params: tuple[float, ...] = (), target_component: int | None = None) -> None:
        """Send a COMMAND_LONG to the autopilot (7 params, missing ones 0)."""
        p = list(params) + [0.0] * (7 - len(params))
        tc = self.config.target_component if target_component is None else target_component
        self._send(lambda mav: mav.command_long_send(self.config.target_system, tc, command, 0, *p))

    def set_mode(self, name: str, timeout: float = 3.0) -> bool:
        """Ask for an ArduCopter mode by name ("GUIDED"); True if ACKed ACCEPTED or seen in a heartbeat.

        After an ACCEPTED ACK it also waits (within `timeout`) for the heartbeat that shows the mode, so
        `state.mode` agrees when it returns; if that heartbeat is late it still returns True (logged).
        Waits up to `timeout` real seconds. False on denial or silence (logged). LinkError for unknown names.
        Never call it from an `on()` handler: the reader thread delivers the ACK it waits for.
        """
        mode = name.upper()
        if mode not in ARDUCOPTER_MODES:
            raise LinkError(f"unknown ArduCopter mode {name!r}; known: {', '.join(sorted(ARDUCOPTER_MODES))}")
        waiter = _AckWaiter()
        with self._ack_lock:
            self._ack_waiters.setdefault(mavlink.MAV_CMD_DO_SET_MODE, []).append(waiter)
        try:
            self.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                              (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_MODES[mode]))
            deadline = time.monotonic() + timeout
            while True:
                remaining = deadline - time.monotonic()
                if waiter.event.wait(timeout=min(0.05, max(remaining, 0))):
                    result = waiter.result
                    if result == mavlink.MAV_RESULT_ACCEPTED:
                        if self._wait_mode(mode, deadline):
                            logger.info("mode %s accepted and confirmed by heartbeat", mode)
                        else:
                            logger.warning("mode %s accepted, but no heartbeat showed it within %.1f s", mode, timeout)
                        return True
                    logger.warning("mode %s refused by the autopilot: %s", mode, _result_name(result))
                    return False
                if self.state.mode == mode:
                    logger.info("mode %s confirmed by heartbeat", mode)
                    return True
                if remaining <= 0:
                    logger.warning("mode %s: no COMMAND_ACK or heartbeat within %.1f s", mode, timeout)
                    return False
        finally:
            with self._ack_lock:
                waiters = self._ack_waiters.get(mavlink.MAV_CMD_DO_SET_MODE, [])
                if waiter in waiters:
                    waiters.remove(waiter)

    def _wait_mode(self, mode: str, deadline: float) -> bool:
        while self.state.mode != mode:
            if time.monotonic() >= deadline or self._stop.wait(0.02):
                return False
        return True

    def request_streams(self) -> None:
        """Ask the autopilot for each `stream_rates` message with MAV_CMD_SET_MESSAGE_INTERVAL."""
        for msg_name, hz in self.config.stream_rates.items():
            mid = message_id(msg_name)
            interval_us = -1.0 if hz == 0 else 1e6 / hz
            self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid or 0), interval_us))
        logger.info("requested streams %s", dict(self.config.stream_rates))

    # ---- internals ----------------------------------------------------------------------------
    def _time_boot_ms(self) -> int:
        return int((self._clock.now() - self._t0) * 1000) & 0xFFFFFFFF

    def _send(self, build: Callable[[Any], None], component: int | None = None) -> None:
        """Run one pymavlink `*_send` call under the writer lock, from `component` (default: ours)."""
        with self._io_lock:
            conn = self._conn
            if conn is None:
                raise LinkError("MavLink not started (call start())")
            mav = conn.mav
            mav.srcComponent = self.config.component_id if component is None else component
            try:
                build(mav)
                self._counts["out"] += 1
            except OSError as e:
                logger.warning("MAVLink send failed: %s", e)
            finally:
                mav.srcComponent = self.config.component_id

    def _send_msg(self, msg: Any, component: int) -> None:
        self._send(lambda mav: mav.send(msg), component)

    def _reader(self) -> None:
        while not self._stop.is_set():
            conn = self._conn
            if conn is None:
                return
            try:
                ready = conn.select(0.1)
            except (OSError, ValueError):
                ready = False
                self._stop.wait(0.1)
            if not ready:
                continue
            while not self._stop.is_set():
                with self._io_lock:
                    try:
                        msg = conn.recv_msg()
                    except (OSError, mavlink.MAVError) as e:
                        logger.warning("MAVLink read error: %s", e)
                        msg = None
                if msg is None:
                    break
                self._dispatch(msg)

    def _on_sent(self, msg: Any) -> None:
        """pymavlink's send callback (inside `mav.send()`, under the writer lock): the "out" bytes."""
        self._emit_bytes("out", msg)

    def _emit_bytes(self, direction: str, msg: Any) -> None:
        handlers = self._byte_handlers  # a tuple: replaced, never mutated
        if not handlers:
            return
        data = bytes(msg.get_msgbuf())
        for h in handlers:
            try:
                h(direction, data)
            except Exception:  # a faulty recorder must not break sending or reading
                self._counts["handler_errors"] += 1
                logger.exception("byte handler %r raised", h)

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._counts["bad_data"] += 1
            return
        self._counts["in"] += 1
        self._emit_bytes("in", msg)
        with self._handlers_lock:
            handlers = self._handlers.get(mtype, ())
        for h in handlers:
            try:
                h(msg)
            except Exception:  # one faulty handler must not kill the reader thread
                self._counts["handler_errors"] += 1
                logger.exception("handler %r for %s raised", h, mtype)

    def _ticker(self) -> None:
        hb_period = 1.0 / self.config.heartbeat_hz
        next_hb = time.monotonic()
        next_status = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self._heartbeat_now.is_set():
                self._heartbeat_now.clear()
                next_hb = now
            if now >= next_hb:
                self._send_heartbeats()
                next_hb = max(next_hb + hb_period, now)
            interval = self.camera.status_interval
            if interval is None:
                next_status = now
            elif now >= next_status:
                self._send_msg(self.camera.status_message(), self.config.camera_component_id)
                next_status = max(next_status + interval, now)
            due = next_hb if interval is None else min(next_hb, next_status)
            self._stop.wait(min(max(due - time.monotonic(), 0.0), 0.05))

    def _send_heartbeats(self) -> None:
        try:
            self._send(lambda mav: mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                      mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
            if not self.camera.ready:  # advertised only once it can serve (camera_ready)
                return
            self._send(lambda mav: mav.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      mavlink.MAV_STATE_ACTIVE), self.config.camera_component_id)
        except LinkError:
            return  # stopped between checks

    def _is_autopilot(self, msg: Any) -> bool:
        return bool(msg.get_srcSystem() == self.config.target_system
                    and msg.get_srcComponent() == self.config.target_component)

    def _on_heartbeat(self, msg: Any) -> None:
        if not self._is_autopilot(msg):
            return
        now = self._clock.now()
        if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and msg.type in _COPTER_TYPES:
            mode = mavutil.mode_mapping_acm.get(msg.custom_mode, f"MODE({msg.custom_mode})")
        else:
            mode = mavutil.mode_string_v10(msg)
        silent_for = now - self._last_vehicle_hb
        self._last_vehicle_hb = now
        with self._state_lock:
            old = self._state
            self._state = dataclasses.replace(
                old, mode=mode, armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                autopilot=int(msg.autopilot), vehicle_type=int(msg.type), system_id=int(msg.get_srcSystem()),
                t_heartbeat=now, heartbeats=old.heartbeats + 1)
        self._vehicle_seen.set()
        if old.mode != mode or old.armed != self._state.armed:
            logger.info("vehicle: mode %s, %s", mode, "armed" if self._state.armed else "disarmed")
        if silent_for > STREAM_REQUEST_SILENCE_S:
            with contextlib.suppress(LinkError):  # stopped meanwhile
                self.request_streams()

    def _on_attitude(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.config.target_system:
            return
        now = self._clock.now()
        with self._state_lock:
            self._state = dataclasses.replace(
                self._state, roll=float(msg.roll), pitch=float(msg.pitch), yaw=float(msg.yaw),
                roll_rate=float(msg.rollspeed), pitch_rate=float(msg.pitchspeed), yaw_rate=float(msg.yawspeed),
                t_attitude=now)

    def _on_command_ack(self, msg: Any) -> None:
        if msg.target_system not in (0, self.config.system_id) or msg.target_component not in (0, self.config.component_id):
            return
        with self._ack_lock:
            waiters = self._ack_waiters.get(int(msg.command), [])
            for w in waiters:
                w.result = int(msg.result)
                w.event.set()

    def _on_command_long(self, msg: Any) -> None:
        self._on_command(msg, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7))

    def _on_command_int(self, msg: Any) -> None:
        """The same commands sent as COMMAND_INT (allowed by the spec): params 1-4 carry the values."""
        self._on_command(msg, (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z))

    def _on_command(self, msg: Any, params: tuple[float, ...]) -> None:
        """A COMMAND_LONG/INT for us: the camera component's are handled and answered, the rest refused."""
        if msg.target_system != self.config.system_id:
            return
        if msg.target_component == self.config.camera_component_id:
            outcome = self.camera.handle_command(int(msg.command), params)
            self._ack(msg, outcome.result, self.config.camera_component_id)
            for reply in outcome.replies:
                self._send_msg(reply, self.config.camera_component_id)
            if outcome.result in _REFUSALS:
                self._tell_refusal(int(msg.command), outcome)
        elif msg.target_component == self.config.component_id:
            _limited.log(logging.WARNING, "unsupported", "command %d to the onboard computer: unsupported", msg.command)
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED, self.config.component_id)

    def _tell_refusal(self, command: int, outcome: Any) -> None:
        """A refused ground-station command as a STATUSTEXT (WARNING) with its reason, so QGroundControl
        shows why and not a bare refusal (issue 24); throttled, a flood says how many it held back."""
        held = self._refusal_notices.take()
        if held is None:
            return
        name = _command_name(command).removeprefix("MAV_CMD_").replace("CAMERA_", "")
        later = " (not yet)" if outcome.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED else ""
        text = f"TU3 refused {name}{later}: {outcome.reason}"
        if held:
            text += f" (+{held} more refused)"
        with contextlib.suppress(LinkError):
            self.statustext(text[:150], mavlink.MAV_SEVERITY_WARNING)

    def _ack(self, msg: Any, result: int, component: int) -> None:
        self._send(lambda mav: mav.command_ack_send(int(msg.command), result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent()), component)

    def _on_unsigned(self, msg_id: int) -> None:
        logger.warning("dropped MAVLink message id %d without a valid signature", msg_id)


def probe_link(config: LinkConfig, clock: Clock, timeout: float = 3.0) -> dict[str, Any]:
    """For `tu3-follow doctor`: start a link, wait up to `timeout` s for the autopilot's heartbeat, report.

    Never raises; the dict has "ok", "url" and either the vehicle's identity and mode or "error".
    """
    report: dict[str, Any] = {"url": config.url, "ok": False}
    try:
        link = MavLink(config, clock)
        link.start()
    except LinkError as e:
        report["error"] = str(e)
        return report
    try:
        link.wait_for_vehicle(timeout)
        s = link.state
        if s.heartbeats == 0:
            report["error"] = (f"no heartbeat from ({config.target_system}, {config.target_component}) within "
                               f"{timeout:g} s; check the URL/baud and that the autopilot sends MAVLink 2 here")
        else:
            report.update(ok=True, mode=s.mode, armed=s.armed, autopilot=s.autopilot, vehicle_type=s.vehicle_type,
                          system_id=s.system_id, signing=config.signing_key_path is not None)
        report["stats"] = dataclasses.asdict(link.stats)
    finally:
        link.stop()
    return report


_COPTER_TYPES = frozenset({mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_TYPE_OCTOROTOR,
                           mavlink.MAV_TYPE_TRICOPTER, mavlink.MAV_TYPE_COAXIAL, mavlink.MAV_TYPE_HELICOPTER,
                           mavlink.MAV_TYPE_DODECAROTOR, mavlink.MAV_TYPE_DECAROTOR})


#: STATUSTEXT text field size and the most chunks one text may take (ArduPilot's own limit is 3 x 50 bytes;
#: receivers drop a group that does not complete within a few seconds).
STATUSTEXT_BYTES = 50
STATUSTEXT_MAX_CHUNKS = 8


def statustext_chunks(text: str) -> list[bytes]:
    """`text` as the byte chunks of STATUSTEXT messages: one chunk when it fits, else 50-byte chunks plus
    an empty terminator when the last one is full."""
    data = text.encode("utf-8", errors="replace")
    if len(data) <= STATUSTEXT_BYTES:
        return [data]
    limit = STATUSTEXT_BYTES * STATUSTEXT_MAX_CHUNKS
    if len(data) >= limit:
        data = data[:limit - 3]
        while data and (data[-1] & 0xC0) == 0x80:  # do not end inside a character
            data = data[:-1]
        data = data.rstrip(bytes(range(0xC0, 0x100))) + b"..."
    # Every chunk but the last is full: a shorter one has a NUL after it, which means "last chunk". A
    # UTF-8 character may straddle two chunks; receivers join the bytes before decoding.
    chunks = [data[i:i + STATUSTEXT_BYTES] for i in range(0, len(data), STATUSTEXT_BYTES)]
    if len(chunks[-1]) == STATUSTEXT_BYTES:
        chunks.append(b"")
    return chunks


def _statustext_chunk(severity: int, chunk: bytes, text_id: int, seq: int) -> Callable[[Any], None]:
    return lambda mav: mav.statustext_send(severity, chunk, text_id, seq)


def _require_finite(sp: object, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(sp, n)
        if not math.isfinite(v):
            raise LinkError(f"{type(sp).__name__}.{n} is {v}; refusing to send a non-finite setpoint")


#: COMMAND_ACK results that refuse an operator's command (UNSUPPORTED is a ground station probing).
_REFUSALS = frozenset({mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED})


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


def _result_name(result: int | None) -> str:
    if result is None:
        return "none"
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)
