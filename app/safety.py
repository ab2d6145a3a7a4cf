"""Safety supervisor: the only code that sends setpoints or stops to the link.

An explicit state machine (states in `app.records.SafetyState`):

    IDLE --engage (GUIDED, armed, heartbeat fresh)--> ENGAGED
    ENGAGED --track weak (score < min_score, not present, estimate invalid)--> COASTING
    COASTING --weak longer than coast_time--> LOST (zero setpoint once)
    COASTING / LOST --confident track again--> ENGAGED
    ENGAGED / COASTING / LOST --frames stale, or ground station lost with policy "hold"--> HOLD (zero once)
    HOLD --gates pass again--> ENGAGED / COASTING
    LOST / HOLD longer than lost_timeout --> IDLE (zero)
    any --pilot mode change, disarm--> IDLE at once, nothing more is sent, never re-engages by itself
    any --autopilot heartbeat lost, ground station lost with policy "disengage", stop command--> IDLE (zero)

Motion setpoints go out only in ENGAGED and COASTING, and only when the vehicle reports the expected
mode, is armed, its heartbeat and our frames are fresh. COASTING keeps turning toward the predicted
bearing but never flies forward blind (vx = 0). Every setpoint is clamped to the controller limits
here again, whatever the controller produced. Every transition is logged, reported to listeners
(zenoh status) and sent to the ground station as STATUSTEXT. "Explicit zero where safe": after a
mode change or disarm nothing is sent (the pilot owns the vehicle; a GUIDED setpoint has no business
arriving in LOITER); in every other stop a zero-velocity, zero-yaw-rate setpoint goes out once.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

from app.config import ControllerConfig, SafetyConfig
from app.controller import clamp
from app.records import ControlOutput, SafetyDecision, SafetyState, Setpoint
from drivers.errors import LinkError
from drivers.vehicle import AttitudeTarget, GimbalPitchYaw, VehicleState, VelocityYawRate

log = logging.getLogger(__name__)

COMMANDING = (SafetyState.ENGAGED, SafetyState.COASTING)

#: ArduCopter's SET_ATTITUDE_TARGET thrust as climb rate: 0.5 holds altitude; stay near it.
THRUST_RANGE = (0.3, 0.7)


class LinkLike(Protocol):
    """What the supervisor needs from `drivers.mavlink_link.MavLink` (the harness passes the real one)."""

    def send_setpoint(self, sp: Setpoint) -> None: ...

    def send_stop(self) -> None: ...

    def statustext(self, text: str) -> None: ...


@dataclass(frozen=True, slots=True)
class CycleInputs:
    """Everything a supervision cycle looks at, sampled once by the pipeline."""

    now: float
    vehicle: VehicleState
    frame_age: float  # now - t_capture of the newest frame (inf: none yet)
    score: float | None  # this cycle's tracker score, None when the tracker did not run
    present: bool | None
    estimate_valid: bool
    gcs_age: float  # now - last ground-station contact (inf: never)
    proposal: ControlOutput | None


def clamp_setpoint(sp: Setpoint, limits: ControllerConfig) -> Setpoint:
    """Bound every field of a setpoint by the configured limits; NaN becomes 0 (gimbal NaN = leave)."""
    if isinstance(sp, VelocityYawRate):
        return VelocityYawRate(
            vx=clamp(sp.vx, -limits.max_backward, limits.max_forward),
            vy=0.0,  # the follow never strafes or climbs: the autopilot holds position laterally and height
            vz=0.0,
            yaw_rate=clamp(sp.yaw_rate, -limits.max_yaw_rate, limits.max_yaw_rate),
        )
    if isinstance(sp, AttitudeTarget):
        mp = math.radians(limits.max_pitch_deg)
        return AttitudeTarget(
            roll=0.0,
            pitch=clamp(sp.pitch, -mp, mp),
            yaw_rate=clamp(sp.yaw_rate, -limits.max_yaw_rate, limits.max_yaw_rate),
            thrust=clamp(sp.thrust, *THRUST_RANGE) if not math.isnan(sp.thrust) else 0.5,
        )
    if isinstance(sp, GimbalPitchYaw):
        r = limits.max_gimbal_rate

        def keep_nan(x: float, lo: float, hi: float) -> float:
            return x if math.isnan(x) else clamp(x, lo, hi)

        return GimbalPitchYaw(
            pitch=keep_nan(sp.pitch, -math.pi / 2, math.pi / 4),
            yaw=keep_nan(sp.yaw, -math.pi, math.pi),
            pitch_rate=keep_nan(sp.pitch_rate, -r, r),
            yaw_rate=keep_nan(sp.yaw_rate, -r, r),
        )
    raise TypeError(f"not a setpoint: {sp!r}")


def vehicle_gate(cfg: SafetyConfig, vehicle: VehicleState, now: float) -> str | None:
    """Why the vehicle may not be commanded now (None: it may): heartbeat, mode, armed."""
    age = vehicle.heartbeat_age(now)
    if not age <= cfg.heartbeat_timeout:
        return ("no autopilot heartbeat yet" if vehicle.heartbeats == 0 else
                f"autopilot heartbeat lost ({age:.1f} s > {cfg.heartbeat_timeout:g} s)")
    if vehicle.mode != cfg.expected_mode:
        return f"vehicle in {vehicle.mode}, not {cfg.expected_mode}"
    if not vehicle.armed:
        return "vehicle disarmed"
    return None


class SafetySupervisor:
    """Owns the follow state and every send to the link. Not thread-safe: the pipeline thread drives it."""

    def __init__(self, config: SafetyConfig, limits: ControllerConfig, link: LinkLike) -> None:
        self.config = config
        self.limits = limits
        self._link = link
        self.state = SafetyState.IDLE
        self.reason = "not engaged"
        self.refusal: str | None = None  # set by refuse(): no follow may start (a broken model)
        self._t_weak: float | None = None  # when the track went weak (COASTING started)
        self._t_stopped: float | None = None  # when LOST / HOLD started
        self._tokens = 0.0  # the setpoint rate limit's bucket (see _due)
        self._t_bucket: float | None = None  # when it was last filled; None: full at the next send
        self._zero_pending = False  # commanded motion since the last zero
        self._listeners: list[Callable[[SafetyState, SafetyState, str], None]] = []
        self.send_errors = 0

    @property
    def link(self) -> LinkLike:
        """Where setpoints go; a recorder may wrap it (`supervisor.link = wrapped`)."""
        return self._link

    @link.setter
    def link(self, value: LinkLike) -> None:
        self._link = value

    def add_listener(self, fn: Callable[[SafetyState, SafetyState, str], None]) -> None:
        """fn(old, new, reason) on every transition (pipeline thread; keep it quick)."""
        self._listeners.append(fn)

    @property
    def engaged(self) -> bool:
        return self.state is not SafetyState.IDLE

    # --------------------------------------------------------------- commands
    def can_engage(self, vehicle: VehicleState, now: float) -> str | None:
        """None if a follow may start now, else the reason it may not."""
        if self.refusal is not None:
            return self.refusal
        return vehicle_gate(self.config, vehicle, now)

    def refuse(self, reason: str) -> None:
        """Never engage from now on (the model failed its self-check): `reason` becomes the idle reason
        every status carries and goes out once as a STATUSTEXT. Stops a follow in progress."""
        self.disengage(reason)
        self.refusal = self.reason = reason
        try:
            self._link.statustext(f"TU3 refusing to follow: {reason}")
        except LinkError as exc:
            log.warning("STATUSTEXT not sent: %s", exc)

    def engage(self, vehicle: VehicleState, now: float, why: str = "follow engaged") -> tuple[bool, str]:
        refused = self.can_engage(vehicle, now)
        if refused is not None:
            return False, refused
        self._t_weak = self._t_stopped = None
        self._t_bucket = None  # a new follow starts with a full bucket
        self._transition(SafetyState.ENGAGED, why)
        return True, why

    def disengage(self, reason: str, send_zero: bool = True) -> SafetyDecision:
        """Stop following. `send_zero=False` after a pilot mode change or disarm (nothing may be sent)."""
        stop_sent = False
        if self.state is not SafetyState.IDLE:
            if send_zero:
                stop_sent = self._send_zero()
            self._zero_pending = False
            transition = self._transition(SafetyState.IDLE, reason)
            return SafetyDecision(self.state, reason, None, stop_sent, transition)
        self.reason = reason if self.refusal is None else self.refusal
        return SafetyDecision(self.state, self.reason)

    # ------------------------------------------------------------------ cycle
    def cycle(self, x: CycleInputs) -> SafetyDecision:
        """One supervision step: check the gates, move the state machine, send at most one setpoint set."""
        cfg = self.config
        if self.state is SafetyState.IDLE:
            return SafetyDecision(self.state, self.reason)
        v = x.vehicle
        # Hard gates: disengage.
        hb_age = v.heartbeat_age(x.now)
        if not hb_age <= cfg.heartbeat_timeout:
            return self.disengage(f"autopilot heartbeat lost ({hb_age:.1f} s > {cfg.heartbeat_timeout:g} s)")
        if v.mode != cfg.expected_mode:
            return self.disengage(f"pilot changed mode to {v.mode}: follow disengaged", send_zero=False)
        if not v.armed:
            return self.disengage("vehicle disarmed: follow disengaged", send_zero=False)
        gcs_lost = cfg.gcs_loss_policy != "ignore" and not x.gcs_age <= cfg.gcs_timeout
        if gcs_lost and cfg.gcs_loss_policy == "disengage":
            return self.disengage(f"ground station lost ({_age(x.gcs_age)} > {cfg.gcs_timeout:g} s)")
        # Soft gates: hold (zero once), resume when they pass.
        hold_reason = None
        if not x.frame_age <= cfg.max_frame_age:
            hold_reason = f"frames stale ({_age(x.frame_age)} > {cfg.max_frame_age:g} s)"
        elif gcs_lost:
            hold_reason = f"ground station lost ({_age(x.gcs_age)} > {cfg.gcs_timeout:g} s)"
        if hold_reason is not None:
            return self._stopped(SafetyState.HOLD, hold_reason, x.now)
        # Track quality.
        confident = bool(x.present) and x.score is not None and x.score >= cfg.min_score and x.estimate_valid
        if confident:
            self._t_weak = None
            self._t_stopped = None
            return self._command(SafetyState.ENGAGED, "following", x, coast=False)
        if self.state is SafetyState.HOLD:  # came back from a hold without a good track: treat as weak
            self._t_stopped = None
            self._t_weak = x.now
        if self._t_weak is None:
            self._t_weak = x.now
        weak = self._weak_reason(x)
        if x.now - self._t_weak <= cfg.coast_time and x.estimate_valid and self.state is not SafetyState.LOST:
            return self._command(SafetyState.COASTING, f"coasting: {weak}", x, coast=True)
        return self._stopped(SafetyState.LOST, f"target lost: {weak}", x.now)

    # ---------------------------------------------------------------- helpers
    def _weak_reason(self, x: CycleInputs) -> str:
        if x.score is None:
            return "no tracker result"
        if not x.present:
            return f"target not present (score {x.score:.2f})"
        if x.score < self.config.min_score:
            return f"score {x.score:.2f} < {self.config.min_score:.2f}"
        return "estimate too old"

    def _command(self, state: SafetyState, reason: str, x: CycleInputs, coast: bool) -> SafetyDecision:
        transition = self._transition(state, reason) if state is not self.state else None
        self.reason = reason
        if x.proposal is None:
            return SafetyDecision(self.state, reason, None, False, transition)
        if not self._due(x.now):
            return SafetyDecision(self.state, reason, None, False, transition)  # rate limit
        motion = x.proposal.motion
        if coast:
            motion = replace(motion, vx=0.0) if isinstance(motion, VelocityYawRate) else replace(motion, pitch=0.0)
        sp = clamp_setpoint(motion, self.limits)
        if not self._send(sp):
            return SafetyDecision(self.state, reason, None, False, transition)
        if x.proposal.gimbal is not None:
            self._send(clamp_setpoint(x.proposal.gimbal, self.limits))
        self._book(x.now)
        self._zero_pending = True
        return SafetyDecision(self.state, reason, sp, False, transition)

    def _stopped(self, state: SafetyState, reason: str, now: float) -> SafetyDecision:
        if self._t_stopped is None:
            self._t_stopped = now
        elif now - self._t_stopped > self.config.lost_timeout:
            return self.disengage(f"{reason} for more than {self.config.lost_timeout:g} s: follow disengaged")
        transition = self._transition(state, reason) if state is not self.state else None
        self.reason = reason
        stop_sent = self._send_zero() if self._zero_pending else False
        return SafetyDecision(self.state, reason, None, stop_sent, transition)

    def _send_zero(self) -> bool:
        self._zero_pending = False
        if not self.config.send_zero_on_stop:
            return False
        try:
            self._link.send_stop()
        except LinkError as exc:
            self.send_errors += 1
            log.error("could not send the stop setpoint: %s", exc)
            return False
        self._t_bucket = None  # after a zero the next command goes out at once
        return True

    # ------------------------------------------------------------- rate limit
    def _due(self, now: float) -> bool:
        """May a setpoint go out at `now`? A token bucket on the pipeline clock: `setpoint_rate_hz`
        tokens a second, at most `setpoint_burst` saved up. Deterministic (the cycle's `now`, not wall
        time), so the sim and a replay send what the flight sent.

        Why a bucket: the limit is a ceiling against a runaway loop, not a decimator. Issue 24 measured
        the previous grid (one period minus a 25 % tolerance between setpoints) against ArduCopter SITL
        at a 10 fps camera: 4-13 of ~185 frames a run sent nothing, because the camera delivers frames
        bunched (one 23 ms after the previous). A bucket passes a frame-paced stream whole whenever the
        camera's average rate is below `setpoint_rate_hz`, and over any window W still sends at most
        W x rate + burst.
        """
        cfg = self.config
        if self._t_bucket is None:
            self._tokens = cfg.setpoint_burst
        else:
            self._tokens = min(cfg.setpoint_burst,
                               self._tokens + max(0.0, now - self._t_bucket) * cfg.setpoint_rate_hz)
        self._t_bucket = now
        return self._tokens >= 1.0 - 1e-9

    def _book(self, now: float) -> None:
        """After a send: spend its token."""
        self._tokens = max(0.0, self._tokens - 1.0)

    def _send(self, sp: Setpoint) -> bool:
        try:
            self._link.send_setpoint(sp)
            return True
        except LinkError as exc:
            self.send_errors += 1
            log.error("could not send %s: %s", type(sp).__name__, exc)
            return False

    def _transition(self, new: SafetyState, reason: str) -> str:
        old = self.state
        self.state = new
        self.reason = reason
        text = f"{old.value}->{new.value}: {reason}"
        log.info("follow %s", text)
        try:
            self._link.statustext(f"TU3 {new.value}: {reason}")  # whole: the link chunks long text
        except LinkError as exc:  # a status line must never stop a stop
            log.warning("STATUSTEXT not sent: %s", exc)
        for fn in self._listeners:
            fn(old, new, reason)
        return text


def _age(age: float) -> str:
    return "never heard" if math.isinf(age) else f"{age:.2f} s"
