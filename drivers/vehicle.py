"""Typed messages between the app and the MAVLink link: vehicle state, setpoints, ground-station commands.

These are the contract between `drivers.mavlink_link.MavLink` and the app. Units: SI, radians;
MAVLink body frame (x forward, y right, z down; yaw rate positive clockwise seen from above).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the autopilot last told us. `t_heartbeat` is on the link's clock; inf age means never heard."""

    mode: str = "UNKNOWN"  # ArduCopter custom mode by name, e.g. "GUIDED", "LOITER"
    armed: bool = False
    autopilot: int = 0  # MAV_AUTOPILOT_*
    vehicle_type: int = 0  # MAV_TYPE_*
    system_id: int = 0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0
    t_attitude: float = float("-inf")
    t_heartbeat: float = float("-inf")
    heartbeats: int = 0

    def heartbeat_age(self, now: float) -> float:
        return now - self.t_heartbeat


@dataclass(frozen=True, slots=True)
class VelocityYawRate:
    """Body-frame velocity (m/s) and yaw rate (rad/s): SET_POSITION_TARGET_LOCAL_NED, BODY_OFFSET_NED, 0x5C7."""

    vx: float
    vy: float
    vz: float
    yaw_rate: float


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET: roll/pitch angles (rad), yaw rate (rad/s), thrust as climb rate (0.5 = hold)."""

    roll: float
    pitch: float
    yaw_rate: float
    thrust: float = 0.5


@dataclass(frozen=True, slots=True)
class GimbalPitchYaw:
    """GIMBAL_MANAGER_SET_PITCHYAW: angles in rad (NaN = leave), rates in rad/s (NaN = leave)."""

    pitch: float
    yaw: float
    pitch_rate: float = float("nan")
    yaw_rate: float = float("nan")


Setpoint = VelocityYawRate | AttitudeTarget | GimbalPitchYaw


class TrackCommandKind(Enum):
    RECTANGLE = "rectangle"  # MAV_CMD_CAMERA_TRACK_RECTANGLE (2005)
    POINT = "point"  # MAV_CMD_CAMERA_TRACK_POINT (2004)
    STOP = "stop"  # MAV_CMD_CAMERA_STOP_TRACKING (2010)


@dataclass(frozen=True, slots=True)
class TrackCommand:
    """A ground station's "follow this" / "stop", in normalised image coordinates (0..1, top-left origin).

    RECTANGLE: (x1, y1) top-left and (x2, y2) bottom-right. POINT: (x1, y1) and `radius` (0..1).
    """

    kind: TrackCommandKind
    x1: float = 0.0
    y1: float = 0.0
    x2: float = 0.0
    y2: float = 0.0
    radius: float = 0.0
    source: str = "mavlink"  # "mavlink" or "zenoh"
