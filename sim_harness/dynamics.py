"""Rigid-body yaw and translation dynamics of a multicopter, simple enough to read in five minutes.

The mock vehicle feeds it what ArduCopter's position controller would be asked for (a velocity in
the local NED frame and a yaw rate, or a yaw angle) and steps it with the harness clock. The model is
a first-order lag towards the target with acceleration and rate limits, which is what a tuned
ArduCopter looks like from a companion computer: commands take effect within a few tenths of a
second and never instantly. Roll and pitch follow from the horizontal acceleration (a tilted thrust
vector), so the camera sees the vehicle lean into a manoeuvre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

GRAVITY = 9.80665


@dataclass(frozen=True, slots=True)
class DynamicsLimits:
    """Rate limits and lags; defaults resemble a 5-inch ArduCopter with default WPNAV/ATC parameters."""

    max_speed: float = 10.0  # m/s horizontal (WPNAV_SPEED is 10 m/s by default)
    max_climb: float = 2.5  # m/s (PILOT_SPEED_UP default)
    max_accel: float = 2.5  # m/s^2 horizontal
    max_yaw_rate: float = math.radians(200.0)  # rad/s
    max_yaw_accel: float = math.radians(360.0)  # rad/s^2
    velocity_lag: float = 0.3  # s, first-order time constant of the velocity loop
    yaw_lag: float = 0.15  # s, first-order time constant of the yaw-rate loop
    max_tilt: float = math.radians(30.0)  # rad


@dataclass(frozen=True, slots=True)
class BodyState:
    """Where the vehicle is. NED metres from home, yaw clockwise from north (rad), rates in rad/s."""

    north: float = 0.0
    east: float = 0.0
    down: float = 0.0
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0

    @property
    def altitude(self) -> float:
        return -self.down


@dataclass(frozen=True, slots=True)
class MotionTarget:
    """What the flight controller is asked to do. `yaw` is used only when `yaw_rate` is None."""

    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    yaw_rate: float | None = 0.0
    yaw: float | None = None


def wrap_pi(angle: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def _approach(current: float, target: float, lag: float, max_step: float, dt: float) -> float:
    """One step of a first-order lag towards `target`, with the change per step limited to `max_step`."""
    desired = (target - current) * (1.0 - math.exp(-dt / lag)) if lag > 0 else target - current
    return current + max(-max_step, min(max_step, desired))


@dataclass(slots=True)
class Dynamics:
    """The vehicle's body state and how it moves; `step(dt, target)` advances it.

    `on_ground` holds the vehicle still at altitude 0 until a climb is commanded (takeoff) and puts
    it back when it descends to the ground (land).
    """

    limits: DynamicsLimits = field(default_factory=DynamicsLimits)
    state: BodyState = field(default_factory=BodyState)
    on_ground: bool = True

    def step(self, dt: float, target: MotionTarget) -> BodyState:
        if dt <= 0:
            return self.state
        s = self.state
        lim = self.limits
        if self.on_ground and target.vd >= 0.0:
            self.state = replace(s, vn=0.0, ve=0.0, vd=0.0, roll=0.0, pitch=0.0, roll_rate=0.0,
                                 pitch_rate=0.0, yaw_rate=0.0, down=0.0)
            return self.state
        self.on_ground = False

        # Horizontal velocity: clamp the target to the speed limit, then lag with an accel limit.
        tn, te = target.vn, target.ve
        speed = math.hypot(tn, te)
        if speed > lim.max_speed:
            tn, te = tn * lim.max_speed / speed, te * lim.max_speed / speed
        dv = lim.max_accel * dt
        vn = _approach(s.vn, tn, lim.velocity_lag, dv, dt)
        ve = _approach(s.ve, te, lim.velocity_lag, dv, dt)
        vd = _approach(s.vd, max(-lim.max_climb, min(lim.max_climb, target.vd)), lim.velocity_lag,
                       GRAVITY * dt, dt)

        # Yaw: rate mode, or angle mode through a P loop on the heading error.
        if target.yaw_rate is not None:
            want_rate = target.yaw_rate
        elif target.yaw is not None:
            want_rate = wrap_pi(target.yaw - s.yaw) / max(lim.yaw_lag * 4.0, 1e-3)
        else:
            want_rate = 0.0
        want_rate = max(-lim.max_yaw_rate, min(lim.max_yaw_rate, want_rate))
        yaw_rate = _approach(s.yaw_rate, want_rate, lim.yaw_lag, lim.max_yaw_accel * dt, dt)
        yaw = wrap_pi(s.yaw + 0.5 * (s.yaw_rate + yaw_rate) * dt)

        # Tilt from the horizontal acceleration, expressed in the body frame (forward, right).
        an, ae = (vn - s.vn) / dt, (ve - s.ve) / dt
        c, sn = math.cos(yaw), math.sin(yaw)
        a_fwd, a_right = c * an + sn * ae, -sn * an + c * ae
        pitch = max(-lim.max_tilt, min(lim.max_tilt, -math.atan2(a_fwd, GRAVITY)))
        roll = max(-lim.max_tilt, min(lim.max_tilt, math.atan2(a_right, GRAVITY)))

        north = s.north + 0.5 * (s.vn + vn) * dt
        east = s.east + 0.5 * (s.ve + ve) * dt
        down = s.down + 0.5 * (s.vd + vd) * dt
        if down >= 0.0 and vd >= 0.0:
            # Touched down: the vehicle rests on the ground.
            self.on_ground = True
            down, vn, ve, vd, roll, pitch, yaw_rate = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        self.state = BodyState(
            north=north, east=east, down=down, vn=vn, ve=ve, vd=vd,
            roll=roll, pitch=pitch, yaw=yaw,
            roll_rate=(roll - s.roll) / dt, pitch_rate=(pitch - s.pitch) / dt, yaw_rate=yaw_rate,
        )
        return self.state

    def reset(self, keep_position: bool = True) -> None:
        """After a reboot the autopilot starts again where the airframe is (on the ground in the harness)."""
        s = self.state
        self.state = BodyState(north=s.north, east=s.east, yaw=s.yaw) if keep_position else BodyState()
        self.on_ground = True


def body_to_ned(forward: float, right: float, yaw: float) -> tuple[float, float]:
    """Rotate a horizontal body-frame vector (x forward, y right) into north/east."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * forward - s * right, s * forward + c * right
