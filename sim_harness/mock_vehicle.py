"""A mock ArduCopter that speaks real MAVLink 2 over loopback UDP or TCP.

It behaves the way ArduCopter behaves towards a companion computer, as far as TU-3 Follow and mavsdk
need: it heartbeats as MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_ARDUPILOTMEGA with ArduCopter's custom
mode numbers, changes mode on SET_MODE and MAV_CMD_DO_SET_MODE, arms and takes off on COMMAND_LONG
with the COMMAND_ACK ArduCopter would give (takeoff while disarmed or outside GUIDED fails; disarm in
flight fails unless forced), accepts SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET only in
GUIDED with ArduCopter's type-mask rules, stops after GUID_TIMEOUT (3 s) without a fresh setpoint,
and streams ATTITUDE, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, SYS_STATUS, SYSTEM_TIME ... at the
rates asked for with SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM.

Every setpoint it receives is logged (`setpoints`) with the time, the mode and armed state at that
moment, whether it was applied and the decoded fields: scenarios judge the app's safety from this
log, not from what the app says it sent.

Two ways to run it:
- stepped (deterministic): the harness owns a `ManualClock`, advances it, and calls `update()`;
- real time: `start()` runs `update()` in a thread on the given clock until `stop()` (mavsdk test).

Fault hooks for scenarios: `set_link_down()` (no bytes in or out), `reboot()`, `pilot_set_mode()`.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.clock import Clock
from sim_harness.dynamics import BodyState, Dynamics, DynamicsLimits, MotionTarget, body_to_ned, wrap_pi

# ArduPilot speaks MAVLink 2; pymavlink picks the wire version from this variable (process-wide).
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

log = logging.getLogger(__name__)

#: ArduCopter custom mode numbers (Copter/mode.h), by name.
COPTER_MODES: dict[str, int] = {name: num for num, name in mavutil.mode_mapping_acm.items()}
MODE_NAMES: dict[int, str] = dict(mavutil.mode_mapping_acm)

#: Modes ArduCopter refuses to arm in (Mode::allows_arming() is false).
_NOT_ARMABLE = {"AUTO", "RTL", "LAND", "CIRCLE", "SMART_RTL", "BRAKE", "AVOID_ADSB", "FOLLOW", "AUTO_RTL"}
#: Modes that need a position estimate (Mode::requires_GPS()).
_NEEDS_POSITION = {"AUTO", "GUIDED", "LOITER", "RTL", "CIRCLE", "POSITION", "DRIFT", "POSHOLD", "BRAKE",
                   "AVOID_ADSB", "SMART_RTL", "FOLLOW", "ZIGZAG", "AUTO_RTL"}
_FORCE_MAGIC = 21196  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces it

# SET_POSITION_TARGET type_mask bits (POSITION_TARGET_TYPEMASK).
_POS_IGNORE = 0x007
_VEL_IGNORE = 0x038
_ACC_IGNORE = 0x1C0
_YAW_IGNORE = 0x400
_YAW_RATE_IGNORE = 0x800
_BODY_FRAMES = {mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED}
_LOCAL_FRAMES = {mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED} | _BODY_FRAMES

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK).
_ATT_YAW_RATE_IGNORE = 0x04
_ATT_THROTTLE_IGNORE = 0x40
_ATT_ATTITUDE_IGNORE = 0x80

#: Telemetry the mock can stream, with the default rate (Hz) ArduPilot's SRx_ parameters give.
DEFAULT_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 10.0,
    "GLOBAL_POSITION_INT": 4.0,
    "LOCAL_POSITION_NED": 4.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "GPS_RAW_INT": 1.0,
    "VFR_HUD": 4.0,
}
#: REQUEST_DATA_STREAM groups as ArduPilot maps them (GCS_MAVLINK::stream_entries).
_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    mav.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mav.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mav.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mav.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "EXTENDED_SYS_STATE"),
}
_STREAM_GROUPS[mav.MAV_DATA_STREAM_ALL] = tuple(n for names in _STREAM_GROUPS.values() for n in names)

_EARTH_RADIUS = 6378137.0
#: (system, component) of the ground station whose commands the mock forwards (QGroundControl's defaults).
GCS_SOURCE = (255, 190)


class MockVehicleError(Exception):
    """The mock vehicle could not open its endpoint or was used wrongly."""


@dataclass(frozen=True, slots=True)
class MockVehicleConfig:
    """How the mock presents itself. `url` is a pymavlink URL; port 0 picks a free port (see `port`)."""

    url: str = "udpin:127.0.0.1:0"
    system_id: int = 1
    component_id: int = 1
    home_lat: float = -35.363261  # ArduPilot SITL's default home (CMAC)
    home_lon: float = 149.165230
    home_alt_amsl: float = 584.0
    guided_timeout: float = 3.0  # GUID_TIMEOUT
    position_ready_after: float = 0.0  # s after boot before the EKF has a position (SITL: tens of s)
    disarm_delay: float = 10.0  # DISARM_DELAY: armed on the ground this long without takeoff -> disarm
    takeoff_speed: float = 2.5  # WPNAV_SPEED_UP, m/s
    land_speed: float = 0.5  # LAND_SPEED, m/s
    rtl_speed: float = 5.0  # m/s
    initial_mode: str = "STABILIZE"
    limits: DynamicsLimits = field(default_factory=DynamicsLimits)
    rates: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES))

    def __post_init__(self) -> None:
        if self.initial_mode not in COPTER_MODES:
            raise MockVehicleError(f"initial_mode: unknown ArduCopter mode {self.initial_mode!r}")
        unknown = set(self.rates) - set(DEFAULT_RATES)
        if unknown:
            raise MockVehicleError(f"rates: cannot stream {sorted(unknown)}; known: {sorted(DEFAULT_RATES)}")


@dataclass(frozen=True, slots=True)
class SetpointRecord:
    """One setpoint message as the mock received it.

    `accepted` says whether ArduCopter would have acted on it; `reason` says why not. `fields` holds
    the decoded message (frame, type_mask, vx, vy, vz, yaw_rate, yaw, ... or roll, pitch, thrust).
    `moving` is True when the setpoint asks for any motion (non-zero velocity or rate, or a tilt).
    """

    t: float
    msg_type: str
    mode: str
    armed: bool
    flying: bool
    accepted: bool
    reason: str
    moving: bool
    fields: Mapping[str, float]


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """A COMMAND_LONG / COMMAND_INT / SET_MODE the mock answered, and its result (MAV_RESULT_*)."""

    t: float
    command: int
    result: int
    text: str


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """The mock's own truth at one instant (not what it tells the link)."""

    t: float
    mode: str
    armed: bool
    flying: bool
    body: BodyState
    link_down: bool
    boots: int


class MockVehicle:
    """An ArduCopter-like MAVLink endpoint (sysid 1, compid 1) driven by an injected clock."""

    def __init__(self, config: MockVehicleConfig | None = None, clock: Clock | None = None) -> None:
        from drivers.clock import MonotonicClock

        self.config = config or MockVehicleConfig()
        self.clock: Clock = clock or MonotonicClock()
        self._lock = threading.RLock()
        self._conn: Any = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._setpoints: list[SetpointRecord] = []
        self._commands: list[CommandRecord] = []
        self._statustexts: list[str] = []
        self._params: dict[str, float] = {
            "SYSID_THISMAV": float(self.config.system_id),
            "GUID_TIMEOUT": self.config.guided_timeout,
            "FRAME_CLASS": 1.0,
            "FRAME_TYPE": 1.0,
            "DISARM_DELAY": self.config.disarm_delay,
            "WPNAV_SPEED_UP": self.config.takeoff_speed * 100.0,
            "LAND_SPEED": self.config.land_speed * 100.0,
            "RTL_ALT": 1500.0,
        }
        self._link_down = False
        self._boots = 0
        self._after_ack: list[str] = []
        self._sent = 0  # messages that left the socket (to at least one client)
        self._received = 0  # messages parsed, including those discarded while the link is down
        self._heartbeats: list[tuple[float, str, bool]] = []  # (t, mode, armed) of every heartbeat sent
        self._gcs_acks: list[tuple[float, int, int]] = []  # (t, command, result) of acks to forwarded commands
        self._boot(first=True)

    # ----------------------------------------------------------------- lifecycle
    def _boot(self, first: bool = False) -> None:
        now = self.clock.now()
        with self._lock:
            self._t_boot = now
            self._t_last = now
            self._mode = self.config.initial_mode
            self._armed = False
            self._t_armed = -math.inf
            if first:
                self._dyn = Dynamics(limits=self.config.limits)
            else:
                self._dyn.reset(keep_position=True)
            self._target = MotionTarget()
            self._guided: dict[str, Any] = {"kind": "hold"}
            self._t_setpoint = -math.inf
            self._hold_alt = self._dyn.state.altitude
            self._intervals: dict[str, float] = {n: 1.0 / hz for n, hz in self.config.rates.items() if hz > 0}
            self._next_send: dict[str, float] = dict.fromkeys(self._intervals, now)
            self._boots += 1

    def open(self) -> None:
        """Open the MAVLink endpoint (for stepped use; `start()` calls it)."""
        if self._conn is not None:
            return
        if "MAVLINK20" not in os.environ:
            os.environ["MAVLINK20"] = "1"
            mavutil.set_dialect("ardupilotmega")
        try:
            self._conn = mavutil.mavlink_connection(
                self.config.url, source_system=self.config.system_id,
                source_component=self.config.component_id, dialect="ardupilotmega",
            )
        except (OSError, ValueError) as exc:
            raise MockVehicleError(f"mock vehicle: cannot open {self.config.url!r}: {exc}") from exc
        log.info("mock ArduCopter listening on %s (port %d)", self.config.url, self.port)

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def start(self) -> None:
        """Real-time mode: a thread receives, steps the dynamics and streams telemetry until stop()."""
        self.open()
        if self._thread is not None:
            return
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._run, name="mock-vehicle", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.close()

    def __enter__(self) -> MockVehicle:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop_event.is_set():
            if self._conn is None:
                break
            self._conn.select(0.005)
            self.update()

    @property
    def port(self) -> int:
        """The local port the endpoint is bound to (useful with port 0)."""
        if self._conn is None:
            raise MockVehicleError("mock vehicle is not open")
        sock = getattr(self._conn, "listen", None) or getattr(self._conn, "port", None)  # tcpin listens
        if sock is None or not hasattr(sock, "getsockname"):
            raise MockVehicleError(f"{self.config.url!r} has no local socket")
        return int(sock.getsockname()[1])

    def client_url(self, scheme: str | None = None) -> str:
        """The URL a client uses to reach this mock: 'udpout:127.0.0.1:PORT' (or 'tcp:...' for a tcpin mock)."""
        if scheme is None:
            scheme = "tcp" if self.config.url.startswith("tcpin:") else "udpout"
        return f"{scheme}:127.0.0.1:{self.port}"

    # ----------------------------------------------------------------- public views
    @property
    def setpoints(self) -> list[SetpointRecord]:
        with self._lock:
            return list(self._setpoints)

    @property
    def setpoint_count(self) -> int:
        with self._lock:
            return len(self._setpoints)

    @property
    def sent_count(self) -> int:
        with self._lock:
            return self._sent

    @property
    def received_count(self) -> int:
        with self._lock:
            return self._received

    @property
    def heartbeats_sent(self) -> list[tuple[float, str, bool]]:
        """(t, mode, armed) of every HEARTBEAT sent: what a client could know about the vehicle, and when."""
        with self._lock:
            return list(self._heartbeats)

    @property
    def commands(self) -> list[CommandRecord]:
        with self._lock:
            return list(self._commands)

    @property
    def statustexts(self) -> list[str]:
        with self._lock:
            return list(self._statustexts)

    def snapshot(self) -> VehicleSnapshot:
        with self._lock:
            return VehicleSnapshot(
                t=self._t_last, mode=self._mode, armed=self._armed, flying=not self._dyn.on_ground,
                body=self._dyn.state, link_down=self._link_down, boots=self._boots,
            )

    # ----------------------------------------------------------------- fault and pilot hooks
    def set_link_down(self, down: bool) -> None:
        """Link drop: while down nothing is sent and everything received is discarded."""
        with self._lock:
            if down != self._link_down:
                log.info("mock vehicle: link %s", "DOWN" if down else "UP")
            self._link_down = down

    def reboot(self) -> None:
        """The autopilot restarts: disarmed, initial mode, default stream rates, on the ground where it is."""
        log.info("mock vehicle: reboot")
        self._boot()

    def pilot_set_mode(self, name: str) -> None:
        """The pilot flips the mode switch on the RC transmitter (no MAVLink involved, always wins)."""
        if name not in COPTER_MODES:
            raise MockVehicleError(f"pilot_set_mode: unknown ArduCopter mode {name!r}")
        with self._lock:
            log.info("mock vehicle: pilot switches %s -> %s", self._mode, name)
            self._enter_mode(name)

    def pilot_arm_takeoff(self, altitude: float, mode: str = "GUIDED") -> None:
        """Preflight as a pilot would do it: select `mode`, arm, climb to `altitude` at once (no MAVLink)."""
        with self._lock:
            self._enter_mode(mode)
            self._armed = True
            self._t_armed = self.clock.now()
            s = self._dyn.state
            self._dyn.state = BodyState(north=s.north, east=s.east, down=-altitude, yaw=s.yaw)
            self._dyn.on_ground = False
            self._guided = {"kind": "hold"}
            self._hold_alt = altitude

    def forward_gcs_command(self, command: int, params: tuple[float, ...], target_component: int = 100) -> None:
        """Route a ground station's COMMAND_LONG to a component behind us (the app's camera, compid 100).

        ArduPilot forwards packets between its links unchanged, so the app sees the GCS's own
        system/component ids (GCS_SOURCE), exactly as when QGroundControl sends TRACK_RECTANGLE.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        with self._lock:
            if self._conn is None:
                raise MockVehicleError("mock vehicle is not open")
            m = self._conn.mav
            old = (m.srcSystem, m.srcComponent)
            m.srcSystem, m.srcComponent = GCS_SOURCE
            try:
                self._send(m.command_long_encode(self.config.system_id, target_component, command, 0, *p[:7]))
            finally:
                m.srcSystem, m.srcComponent = old

    @property
    def gcs_acks(self) -> list[tuple[float, int, int]]:
        """(t, command, MAV_RESULT) of every COMMAND_ACK that came back for a forwarded GCS command."""
        with self._lock:
            return list(self._gcs_acks)

    # ----------------------------------------------------------------- the main step
    def update(self) -> None:
        """Receive everything pending, advance the dynamics to clock.now(), send telemetry that is due."""
        self._receive_all()
        now = self.clock.now()
        with self._lock:
            dt = now - self._t_last
            if dt > 0:
                self._advance(now, dt)
            self._t_last = now
            self._send_due(now)

    def wait(self, timeout: float) -> bool:
        """Block until something can be read (or `timeout` s pass); True if readable."""
        if self._conn is None:
            return False
        return bool(self._conn.select(timeout))

    def pump(self) -> int:
        """Receive and handle what is pending without advancing time; returns messages handled."""
        return self._receive_all()

    def _receive_all(self) -> int:
        if self._conn is None:
            return 0
        n = 0
        while True:
            try:
                msg = self._conn.recv_msg()
            except (OSError, ValueError) as exc:  # a malformed packet or a closed socket
                log.warning("mock vehicle: receive failed: %s", exc)
                return n
            if msg is None:
                return n
            n += 1
            with self._lock:
                if msg.get_type() != "BAD_DATA":
                    self._received += 1
                if self._link_down:
                    continue
                self._handle(msg)

    # ----------------------------------------------------------------- dynamics and modes
    def _position_ready(self, now: float) -> bool:
        return now - self._t_boot >= self.config.position_ready_after

    def _enter_mode(self, name: str) -> None:
        prev = self._mode
        self._mode = name
        self._guided = {"kind": "hold"}
        self._hold_alt = self._dyn.state.altitude
        if name != prev:
            self._statustext(f"Mode {name}")

    def _advance(self, now: float, dt: float) -> None:
        s = self._dyn.state
        mode = self._mode
        target = MotionTarget(vn=0.0, ve=0.0, vd=0.0, yaw_rate=0.0)
        if not self._armed:
            target = MotionTarget(vd=1.0 if not self._dyn.on_ground else 0.0)
        elif mode == "GUIDED":
            target = self._guided_target(now, s)
        elif mode == "LAND":
            target = MotionTarget(vd=self.config.land_speed)
        elif mode in ("RTL", "SMART_RTL", "AUTO_RTL"):
            dn, de = -s.north, -s.east
            dist = math.hypot(dn, de)
            if dist > 0.5:
                v = min(self.config.rtl_speed, dist)
                target = MotionTarget(vn=v * dn / dist, ve=v * de / dist)
            else:
                target = MotionTarget(vd=self.config.land_speed)
        else:  # LOITER, BRAKE, POSHOLD, ALT_HOLD, STABILIZE...: sticks centred, hold
            target = MotionTarget(vd=self._alt_hold_vd(s))
        was_flying = not self._dyn.on_ground
        self._dyn.step(dt, target)
        if was_flying and self._dyn.on_ground and self._armed:
            self._armed = False  # landed: ArduCopter disarms after touchdown in LAND/RTL
            self._statustext("Disarming motors")
        if (self._armed and self._dyn.on_ground and now - self._t_armed > self.config.disarm_delay
                and self.config.disarm_delay > 0):
            self._armed = False
            self._statustext("Disarming motors: auto disarm")

    def _alt_hold_vd(self, s: BodyState) -> float:
        if self._dyn.on_ground:
            return 0.0
        return max(-1.0, min(1.0, (s.altitude - self._hold_alt) * 1.0))

    def _guided_target(self, now: float, s: BodyState) -> MotionTarget:
        g = self._guided
        kind = g["kind"]
        timed_out = now - self._t_setpoint > self.config.guided_timeout
        if kind == "takeoff":
            alt = float(g["alt"])
            if s.altitude >= alt - 0.05:
                self._guided = {"kind": "hold"}
                self._hold_alt = alt
                return MotionTarget(vd=self._alt_hold_vd(s))
            return MotionTarget(vd=-min(self.config.takeoff_speed, max(0.3, alt - s.altitude)))
        if kind == "velocity":
            if timed_out:
                # GUIDED velocity control: no update for GUID_TIMEOUT -> zero velocity and yaw rate.
                self._hold_alt = s.altitude
                return MotionTarget(vd=self._alt_hold_vd(s))
            return MotionTarget(vn=g["vn"], ve=g["ve"], vd=g["vd"], yaw_rate=g.get("yaw_rate"),
                                yaw=g.get("yaw"))
        if kind == "position":
            dn, de, dd = g["n"] - s.north, g["e"] - s.east, g["d"] - s.down
            k = 1.0
            return MotionTarget(vn=k * dn, ve=k * de, vd=k * dd, yaw_rate=g.get("yaw_rate"), yaw=g.get("yaw"))
        if kind == "attitude":
            if timed_out:
                self._hold_alt = s.altitude
                return MotionTarget(vd=self._alt_hold_vd(s))
            # Steady state of a tilted multicopter with drag: speed grows with the tangent of the tilt.
            fwd = -math.tan(g["pitch"]) * 4.0
            right = math.tan(g["roll"]) * 4.0
            vn, ve = body_to_ned(fwd, right, s.yaw)
            return MotionTarget(vn=vn, ve=ve, vd=g["vd"], yaw_rate=g.get("yaw_rate"), yaw=g.get("yaw"))
        return MotionTarget(vd=self._alt_hold_vd(s))

    # ----------------------------------------------------------------- message handling
    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        handler = {
            "SET_MODE": self._on_set_mode,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target,
            "SET_ATTITUDE_TARGET": self._on_attitude_target,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "COMMAND_ACK": self._on_command_ack,
        }.get(mtype)
        if handler is not None:
            handler(msg)

    def _for_us(self, target_system: int, target_component: int | None) -> bool:
        if target_system not in (0, self.config.system_id):
            return False
        return target_component is None or target_component in (0, self.config.component_id)

    def _on_set_mode(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, None):
            return
        result = self._try_mode(int(msg.custom_mode), int(msg.base_mode))
        # ArduPilot acknowledges SET_MODE with a COMMAND_ACK whose command is the message id (11).
        self._ack(mav.MAVLINK_MSG_ID_SET_MODE, result)

    def _try_mode(self, custom_mode: int, base_mode: int) -> int:
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._statustext("Mode change failed: custom mode flag not set")
            return mav.MAV_RESULT_UNSUPPORTED
        name = MODE_NAMES.get(custom_mode)
        if name is None:
            self._statustext(f"Mode change to {custom_mode} failed: unknown mode")
            return mav.MAV_RESULT_UNSUPPORTED
        if name in _NEEDS_POSITION and not self._position_ready(self.clock.now()):
            self._statustext(f"Mode change to {name} failed: requires position")
            return mav.MAV_RESULT_FAILED
        self._enter_mode(name)
        return mav.MAV_RESULT_ACCEPTED

    def _on_command(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        cmd = int(msg.command)
        p = [float(getattr(msg, f"param{i}")) for i in range(1, 5)]
        if msg.get_type() == "COMMAND_INT":
            p += [float(msg.x), float(msg.y), float(msg.z)]
        else:
            p += [float(msg.param5), float(msg.param6), float(msg.param7)]
        self._after_ack = []
        result = self._command(cmd, p)
        self._ack(cmd, result)
        # MAV_CMD_REQUEST_MESSAGE: acknowledge first, then emit the message (as the spec asks).
        now = self.clock.now()
        for name in self._after_ack:
            self._send(self._encode(name, now))
        self._after_ack = []

    def _command(self, cmd: int, p: list[float]) -> int:
        now = self.clock.now()
        if cmd in (mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM) and not all(
                math.isfinite(v) for v in p[:2]):
            return mav.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            return self._try_mode(int(p[1]), int(p[0]))
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0] >= 0.5, int(p[1]) == _FORCE_MAGIC, now)
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if cmd == mav.MAV_CMD_NAV_LAND:
            self._enter_mode("LAND")
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._enter_mode("RTL")
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1], now)
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            return self._send_once(int(p[0]), now)
        if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._send_once(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)
        if cmd == mav.MAV_CMD_GET_HOME_POSITION:
            return self._send_once(mav.MAVLINK_MSG_ID_HOME_POSITION, now)
        if cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return mav.MAV_RESULT_DENIED if self._armed else mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, arm: bool, force: bool, now: float) -> int:
        if arm:
            if self._armed:
                return mav.MAV_RESULT_ACCEPTED
            if not self._position_ready(now) and not force:
                self._statustext("PreArm: Need Position Estimate")
                return mav.MAV_RESULT_FAILED
            if self._mode in _NOT_ARMABLE and not force:
                self._statustext("Arm: Mode not armable")
                return mav.MAV_RESULT_FAILED
            self._armed = True
            self._t_armed = now
            self._statustext("Arming motors")
            return mav.MAV_RESULT_ACCEPTED
        if not self._armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self._dyn.on_ground and not force:
            self._statustext("Disarm: vehicle is flying")
            return mav.MAV_RESULT_FAILED
        self._armed = False
        self._statustext("Disarming motors")
        return mav.MAV_RESULT_ACCEPTED

    def _takeoff(self, altitude: float) -> int:
        if self._mode != "GUIDED":
            self._statustext("Takeoff: not in GUIDED")
            return mav.MAV_RESULT_FAILED
        if not self._armed:
            self._statustext("Takeoff: motors not armed")
            return mav.MAV_RESULT_FAILED
        if not self._dyn.on_ground:
            self._statustext("Takeoff: already flying")
            return mav.MAV_RESULT_FAILED
        if not math.isfinite(altitude) or altitude <= 0:
            return mav.MAV_RESULT_DENIED
        self._guided = {"kind": "takeoff", "alt": altitude}
        self._t_setpoint = self.clock.now()
        return mav.MAV_RESULT_ACCEPTED

    def _set_interval(self, msg_id: int, interval_us: float, now: float) -> int:
        name = _MSG_NAMES.get(msg_id)
        if name is None or name not in DEFAULT_RATES:
            return mav.MAV_RESULT_FAILED
        if interval_us < 0:
            self._intervals.pop(name, None)
        elif interval_us == 0:
            hz = DEFAULT_RATES[name]
            self._intervals[name] = 1.0 / hz
        else:
            self._intervals[name] = interval_us / 1e6
        self._next_send[name] = now
        return mav.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        names = _STREAM_GROUPS.get(int(msg.req_stream_id), ())
        now = self.clock.now()
        for name in names:
            if msg.start_stop == 0 or msg.req_message_rate == 0:
                self._intervals.pop(name, None)
            else:
                self._intervals[name] = 1.0 / float(msg.req_message_rate)
                self._next_send[name] = now

    def _on_param_request_list(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for i, name in enumerate(self._params):
            self._send_param(name, i)

    def _on_param_request_read(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        names = list(self._params)
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index)
        elif name in self._params:
            self._send_param(name, names.index(name))

    def _on_param_set(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name in self._params and math.isfinite(msg.param_value):
            self._params[name] = float(msg.param_value)
            self._send_param(name, list(self._params).index(name))

    def _on_command_ack(self, msg: Any) -> None:
        # Acks to the ground-station commands we forwarded (ArduPilot routes them back to the GCS).
        if msg.target_system == GCS_SOURCE[0]:
            self._gcs_acks.append((self.clock.now(), int(msg.command), int(msg.result)))

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send(self._mav().timesync_encode(int(self.clock.now() * 1e9), msg.ts1))

    def _on_position_target(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        fields = {
            "frame": float(frame), "type_mask": float(mask),
            "x": msg.x, "y": msg.y, "z": msg.z, "vx": msg.vx, "vy": msg.vy, "vz": msg.vz,
            "afx": msg.afx, "afy": msg.afy, "afz": msg.afz, "yaw": msg.yaw, "yaw_rate": msg.yaw_rate,
        }
        pos_ignore = mask & _POS_IGNORE == _POS_IGNORE
        vel_ignore = mask & _VEL_IGNORE == _VEL_IGNORE
        acc_ignore = mask & _ACC_IGNORE == _ACC_IGNORE
        yaw_ignore = bool(mask & _YAW_IGNORE)
        rate_ignore = bool(mask & _YAW_RATE_IGNORE)
        moving = (not vel_ignore and any(abs(v) > 1e-6 for v in (msg.vx, msg.vy, msg.vz))) or (
            not rate_ignore and abs(msg.yaw_rate) > 1e-6) or not pos_ignore or not yaw_ignore
        used = [v for v, ign in ((msg.x, pos_ignore), (msg.y, pos_ignore), (msg.z, pos_ignore),
                                 (msg.vx, vel_ignore), (msg.vy, vel_ignore), (msg.vz, vel_ignore),
                                 (msg.yaw, yaw_ignore), (msg.yaw_rate, rate_ignore)) if not ign]
        reason = ""
        if self._mode != "GUIDED":
            reason = f"not in GUIDED ({self._mode})"
        elif frame not in _LOCAL_FRAMES:
            reason = f"unsupported frame {frame}"
        elif not all(math.isfinite(v) for v in used):
            reason = "non-finite field"
        elif not pos_ignore and not vel_ignore:
            reason = "position+velocity not modelled"
        elif pos_ignore and vel_ignore:
            reason = "acceleration-only not modelled" if not acc_ignore else "invalid type_mask: nothing to do"
        s = self._dyn.state
        yaw_rate = None if rate_ignore else float(msg.yaw_rate)
        yaw = None
        if not yaw_ignore:
            yaw = float(msg.yaw) + (s.yaw if frame == mav.MAV_FRAME_BODY_OFFSET_NED else 0.0)
        if yaw_rate is None and yaw is None:
            yaw_rate = 0.0
        if not reason and pos_ignore:  # velocity control
            vn, ve = float(msg.vx), float(msg.vy)
            if frame in _BODY_FRAMES:
                vn, ve = body_to_ned(vn, ve, s.yaw)
            self._guided = {"kind": "velocity", "vn": vn, "ve": ve, "vd": float(msg.vz),
                            "yaw_rate": yaw_rate, "yaw": yaw}
        elif not reason:  # position control
            x, y, z = float(msg.x), float(msg.y), float(msg.z)
            if frame in _BODY_FRAMES:
                x, y = body_to_ned(x, y, s.yaw)
            if frame != mav.MAV_FRAME_LOCAL_NED:
                x, y, z = x + s.north, y + s.east, z + s.down
            self._guided = {"kind": "position", "n": x, "e": y, "d": z, "yaw_rate": yaw_rate, "yaw": yaw}
        elif self._mode == "GUIDED" and "not modelled" not in reason:
            # ArduCopter: an invalid request in GUIDED stops the vehicle (mode_guided.init(true)).
            self._guided = {"kind": "hold"}
        if not reason:
            self._t_setpoint = self.clock.now()
        self._log_setpoint("SET_POSITION_TARGET_LOCAL_NED", not reason, reason, bool(moving), fields)

    def _on_attitude_target(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mask = int(msg.type_mask)
        q = [float(v) for v in msg.q]
        roll, pitch, yaw = _quat_to_euler(q)
        fields = {"type_mask": float(mask), "roll": roll, "pitch": pitch, "yaw": yaw,
                  "yaw_rate": float(msg.body_yaw_rate), "thrust": float(msg.thrust)}
        rate_used = not mask & _ATT_YAW_RATE_IGNORE
        moving = abs(roll) > 1e-4 or abs(pitch) > 1e-4 or (rate_used and abs(msg.body_yaw_rate) > 1e-6) or (
            abs(msg.thrust - 0.5) > 1e-3)
        reason = ""
        if self._mode != "GUIDED":
            reason = f"not in GUIDED ({self._mode})"
        elif mask & _ATT_THROTTLE_IGNORE:
            reason = "throttle ignored: ArduCopter requires thrust"
        elif mask & _ATT_ATTITUDE_IGNORE:
            reason = "attitude ignored: not modelled"
        elif not all(math.isfinite(v) for v in [*q, msg.thrust, msg.body_yaw_rate]):
            reason = "non-finite field"
        elif abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 0.05:
            reason = "quaternion not normalised"
        if not reason:
            climb = (float(msg.thrust) - 0.5) * 2.0 * self.config.limits.max_climb
            self._guided = {"kind": "attitude", "roll": roll, "pitch": pitch, "vd": -climb,
                            "yaw_rate": float(msg.body_yaw_rate) if rate_used else None,
                            "yaw": None if rate_used else yaw}
            self._t_setpoint = self.clock.now()
        self._log_setpoint("SET_ATTITUDE_TARGET", not reason, reason, bool(moving), fields)

    def _log_setpoint(self, mtype: str, accepted: bool, reason: str, moving: bool,
                      fields: Mapping[str, float]) -> None:
        rec = SetpointRecord(
            t=self.clock.now(), msg_type=mtype, mode=self._mode, armed=self._armed,
            flying=not self._dyn.on_ground, accepted=accepted, reason=reason, moving=moving,
            fields={k: float(v) for k, v in fields.items()},
        )
        self._setpoints.append(rec)
        if not accepted:
            log.debug("mock vehicle: %s ignored: %s", mtype, reason)

    # ----------------------------------------------------------------- sending
    def _mav(self) -> Any:
        return self._conn.mav

    def _send(self, msg: Any) -> None:
        if self._conn is None or self._link_down:
            return
        if not self._has_peer():
            return  # nobody to send to yet: udpin before the first client packet, tcpin before accept
        try:
            self._conn.mav.send(msg)
        except OSError as exc:
            log.debug("mock vehicle: send failed: %s", exc)
            return
        self._sent += 1
        if msg.get_type() == "HEARTBEAT":
            self._heartbeats.append((self.clock.now(), self._mode, self._armed))

    def _has_peer(self) -> bool:
        conn = self._conn
        if hasattr(conn, "clients"):  # udpin: replies go to every client heard from
            return bool(conn.clients)
        if hasattr(conn, "listen"):  # tcpin: one accepted connection
            return getattr(conn, "port", None) is not None
        return True

    def _ack(self, command: int, result: int) -> None:
        self._commands.append(CommandRecord(self.clock.now(), command, result, ""))
        self._send(self._mav().command_ack_encode(command, result))

    def _statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self._statustexts.append(text)
        if self._conn is not None:
            self._send(self._mav().statustext_encode(severity, text.encode()[:50]))

    def _send_param(self, name: str, index: int) -> None:
        self._send(self._mav().param_value_encode(
            name.encode(), self._params[name], mav.MAV_PARAM_TYPE_REAL32, len(self._params), index))

    def _send_due(self, now: float) -> None:
        if self._conn is None or self._link_down:
            return
        for name, interval in list(self._intervals.items()):
            due = self._next_send.get(name, now)
            if now + 1e-9 >= due:
                self._send(self._encode(name, now))
                # Keep the schedule on a grid, but never try to catch up more than one period.
                nxt = due + interval
                self._next_send[name] = nxt if nxt > now else now + interval

    def _send_once(self, msg_id: int, now: float) -> int:
        name = _MSG_NAMES.get(msg_id)
        if name in DEFAULT_RATES or name in ("AUTOPILOT_VERSION", "HOME_POSITION"):
            self._after_ack.append(str(name))
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_FAILED

    def _encode(self, name: str, now: float) -> Any:
        m = self._mav()
        s = self._dyn.state
        boot_ms = int(max(0.0, now - self._t_boot) * 1000) & 0xFFFFFFFF
        lat = self.config.home_lat + math.degrees(s.north / _EARTH_RADIUS)
        lon = self.config.home_lon + math.degrees(
            s.east / (_EARTH_RADIUS * math.cos(math.radians(self.config.home_lat))))
        ready = self._position_ready(now)
        if name == "HEARTBEAT":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self._mode == "GUIDED":
                base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
            if self._armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            status = mav.MAV_STATE_ACTIVE if self._armed else mav.MAV_STATE_STANDBY
            return m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                      COPTER_MODES[self._mode], status)
        if name == "ATTITUDE":
            return m.attitude_encode(boot_ms, s.roll, s.pitch, s.yaw, s.roll_rate, s.pitch_rate, s.yaw_rate)
        if name == "GLOBAL_POSITION_INT":
            hdg = int(round(math.degrees(s.yaw) % 360.0 * 100)) % 36000
            return m.global_position_int_encode(
                boot_ms, int(lat * 1e7), int(lon * 1e7), int((self.config.home_alt_amsl + s.altitude) * 1000),
                int(s.altitude * 1000), int(s.vn * 100), int(s.ve * 100), int(s.vd * 100), hdg)
        if name == "LOCAL_POSITION_NED":
            return m.local_position_ned_encode(boot_ms, s.north, s.east, s.down, s.vn, s.ve, s.vd)
        if name == "SYS_STATUS":
            sensors = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                       | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                       | mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER | mav.MAV_SYS_STATUS_AHRS)
            # ArduPilot reports "pre-arm checks pass" as the health bit of MAV_SYS_STATUS_PREARM_CHECK.
            sensors |= mav.MAV_SYS_STATUS_PREARM_CHECK
            health = sensors if ready else sensors & ~(mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_AHRS
                                                       | mav.MAV_SYS_STATUS_PREARM_CHECK)
            return m.sys_status_encode(sensors, sensors, health, 150, 12600, 500, 80, 0, 0, 0, 0, 0, 0)
        if name == "SYSTEM_TIME":
            return m.system_time_encode(0, boot_ms)
        if name == "EXTENDED_SYS_STATE":
            landed = mav.MAV_LANDED_STATE_ON_GROUND if self._dyn.on_ground else mav.MAV_LANDED_STATE_IN_AIR
            return m.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, landed)
        if name == "GPS_RAW_INT":
            fix = mav.GPS_FIX_TYPE_3D_FIX if ready else mav.GPS_FIX_TYPE_NO_FIX
            return m.gps_raw_int_encode(int(now * 1e6), fix, int(lat * 1e7), int(lon * 1e7),
                                        int((self.config.home_alt_amsl + s.altitude) * 1000), 80, 120,
                                        int(math.hypot(s.vn, s.ve) * 100), 65535, 14)
        if name == "VFR_HUD":
            return m.vfr_hud_encode(math.hypot(s.vn, s.ve), math.hypot(s.vn, s.ve),
                                    int(math.degrees(s.yaw) % 360), 40 if self._armed else 0,
                                    self.config.home_alt_amsl + s.altitude, -s.vd)
        if name == "HOME_POSITION":
            return m.home_position_encode(int(self.config.home_lat * 1e7), int(self.config.home_lon * 1e7),
                                          int(self.config.home_alt_amsl * 1000), 0.0, 0.0, 0.0,
                                          [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if name == "AUTOPILOT_VERSION":
            caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            version = (4 << 24) | (6 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL
            return m.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741,
                                              self.config.system_id)
        raise MockVehicleError(f"cannot encode {name}")


_MSG_NAMES: dict[int, str] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    mav.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mav.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME",
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mav.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    mav.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
}


def _quat_to_euler(q: list[float]) -> tuple[float, float, float]:
    """(w, x, y, z) -> roll, pitch, yaw (rad), aerospace convention as ArduPilot's Quaternion::to_euler."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, wrap_pi(yaw)
