"""Immutable messages between the pipeline's stages, and the one-per-cycle `CycleRecord`.

Every record carries times from the pipeline's injected clock (monotonic seconds), so the harness,
the recorder and replay see the same numbers. Angles are radians; sizes and centres are normalised
image coordinates (0..1, top-left origin). `to_dict()` gives JSON-ready dicts (no NaN: None instead).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any

from drivers.vehicle import AttitudeTarget, GimbalPitchYaw, VehicleState, VelocityYawRate

Setpoint = VelocityYawRate | AttitudeTarget | GimbalPitchYaw


class SafetyState(Enum):
    """The supervisor's states. Only ENGAGED and COASTING send motion setpoints."""

    IDLE = "IDLE"  # not following; nothing is sent
    ENGAGED = "ENGAGED"  # following a fresh, confident track
    COASTING = "COASTING"  # track weak or missing for less than the grace period: yaw from the prediction
    LOST = "LOST"  # grace period over: zero setpoint sent, waiting for the tracker to re-acquire
    HOLD = "HOLD"  # a gate failed (stale frames, ground station lost): zero setpoint sent, waiting


def json_ready(value: Any) -> Any:
    """JSON has no NaN/inf: map them to None, recursively; enums to their value; tuples to lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value


@dataclass(frozen=True, slots=True)
class TargetEstimate:
    """The smoother's belief about the target at time `t` (already predicted to `t`, latency compensated).

    bearing: horizontal angle from the optical axis, positive = target right of centre.
    elevation: vertical angle from the optical axis, positive = target above centre.
    size: sqrt(w_norm * h_norm) of the box, 0..1. `*_rate` are per second in the same units.
    age: seconds since the last accepted measurement. `valid` is False before the first measurement
    and once the prediction has coasted longer than the smoother's `max_coast`.
    """

    t: float
    cx: float
    cy: float
    bearing: float
    elevation: float
    size: float
    bearing_rate: float = 0.0
    elevation_rate: float = 0.0
    size_rate: float = 0.0
    age: float = math.inf
    valid: bool = False
    accepted: bool = False  # this cycle's measurement passed the gate and updated the filter

    def to_dict(self) -> dict[str, Any]:
        return json_ready(asdict(self))


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """The controller's proposal for one cycle: a motion setpoint and, with a gimbal, a gimbal setpoint."""

    motion: VelocityYawRate | AttitudeTarget
    gimbal: GimbalPitchYaw | None = None


@dataclass(frozen=True, slots=True)
class SafetyDecision:
    """What the supervisor decided this cycle: its state, why, and what (if anything) it sent."""

    state: SafetyState
    reason: str
    sent: Setpoint | None = None  # the clamped setpoint actually sent, or None
    stop_sent: bool = False  # an explicit zero / stop went out this cycle
    transition: str | None = None  # "ENGAGED->COASTING: score 0.21 < 0.50", when the state changed


def setpoint_to_dict(sp: Setpoint | None) -> dict[str, Any] | None:
    if sp is None:
        return None
    d = json_ready(asdict(sp))
    d["type"] = type(sp).__name__
    return d


@dataclass(frozen=True, slots=True)
class CycleRecord:
    """Everything one pipeline cycle saw and did: the unit of recording, replay and telemetry.

    `seq`/`t_capture` are None for a cycle without a new frame (the supervisor still ran, e.g. to stop
    on stale frames). `box` is the tracker's box in pixels, None when the tracker did not run.
    """

    t: float
    seq: int | None
    t_capture: float | None
    frame_size: tuple[int, int] | None  # (width, height)
    box: tuple[float, float, float, float] | None
    score: float | None
    present: bool | None
    estimate: TargetEstimate | None
    state: SafetyState
    reason: str
    setpoint: Setpoint | None
    stop_sent: bool
    transition: str | None
    mode: str
    armed: bool
    heartbeat_age: float
    attitude: tuple[float, float, float]  # roll, pitch, yaw (rad)
    rates: tuple[float, float, float]  # roll, pitch, yaw rate (rad/s)
    latency: float | None  # clock.now() - t_capture at the end of the cycle, seconds
    track_ms: float | None = None  # time spent in tracker.update, milliseconds (clock time)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def commanding(self) -> bool:
        """True when this cycle sent a non-zero motion setpoint."""
        return self.setpoint is not None and not self.stop_sent

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": json_ready(self.t),
            "seq": self.seq,
            "t_capture": json_ready(self.t_capture),
            "frame_size": list(self.frame_size) if self.frame_size else None,
            "box": json_ready(self.box) if self.box is not None else None,
            "score": json_ready(self.score),
            "present": self.present,
            "estimate": self.estimate.to_dict() if self.estimate is not None else None,
            "state": self.state.value,
            "reason": self.reason,
            "setpoint": setpoint_to_dict(self.setpoint),
            "stop_sent": self.stop_sent,
            "transition": self.transition,
            "mode": self.mode,
            "armed": self.armed,
            "heartbeat_age": json_ready(self.heartbeat_age),
            "attitude": json_ready(self.attitude),
            "rates": json_ready(self.rates),
            "latency": json_ready(self.latency),
            "track_ms": json_ready(self.track_ms),
            "extra": json_ready(self.extra),
        }

    @staticmethod
    def vehicle_fields(state: VehicleState, now: float) -> dict[str, Any]:
        """The vehicle part of a record, from the link's latest state."""
        return {
            "mode": state.mode,
            "armed": state.armed,
            "heartbeat_age": state.heartbeat_age(now),
            "attitude": (state.roll, state.pitch, state.yaw),
            "rates": (state.roll_rate, state.pitch_rate, state.yaw_rate),
        }
