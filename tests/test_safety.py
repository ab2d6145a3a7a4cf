"""Safety supervisor through the real pipeline and real MAVLink bytes over loopback UDP.

A pymavlink endpoint in the test plays ArduCopter (HEARTBEAT in GUIDED and armed, ATTITUDE) and
decodes everything the app sends. Time is a ManualClock stepped one frame period at a time, so
"stops within one frame period plus the grace" is checked in simulated seconds, never wall time.
`Copter` and `Rig` are also used by test_pipeline, test_gcs and test_service.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from app.config import AppConfig, SafetyConfig
from app.pipeline import FollowPipeline
from app.records import CycleRecord, SafetyState
from app.safety import CycleInputs, SafetySupervisor, clamp_setpoint
from drivers.camera_protocol import CameraInfo
from drivers.clock import ManualClock
from drivers.errors import LinkError
from drivers.frames import Frame, SourceStats
from drivers.mavlink_link import LinkConfig, MavLink
from drivers.vehicle import AttitudeTarget, TrackCommand, TrackCommandKind, VehicleState, VelocityYawRate
from tracker.base import Box, TrackResult

FPS = 30.0
DT = 1.0 / FPS
W, H = 480, 270
GUIDED = 4
LOITER = 5
WAIT = 15.0  # real seconds to wait for a UDP packet (an upper bound under load, not a measured time)


class Copter:
    """ArduCopter as seen over MAVLink: heartbeats and attitude out, everything received kept in order."""

    def __init__(self, link_port: int) -> None:
        self.conn: Any = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link_port}", source_system=1,
                                                    source_component=1, dialect="ardupilotmega")
        self.conn.mav = mav.MAVLink(self.conn, srcSystem=1, srcComponent=1)
        self.received: list[Any] = []
        self.gcs: Any = None  # a second endpoint for a ground station: we route like ArduPilot does
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="copter", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self.gcs is not None:
            self._gcs_thread.join(2.0)
            self.gcs.close()
        self.conn.close()

    def route_gcs(self) -> int:
        """Open a ground-station port; COMMAND_LONGs from it go to the app, the app's answers come back."""
        self.gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1,
                                              dialect="ardupilotmega")
        self._gcs_thread = threading.Thread(target=self._read_gcs, name="copter-gcs", daemon=True)
        self._gcs_thread.start()
        return int(self.gcs.port.getsockname()[1])

    def _read_gcs(self) -> None:
        while not self._stop.is_set():
            msg = self.gcs.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.conn.write(msg.get_msgbuf())

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if self.gcs is not None and msg.get_type() in ("COMMAND_ACK", "CAMERA_INFORMATION", "STATUSTEXT"):
                self.gcs.write(msg.get_msgbuf())
            with self._cond:
                self.received.append(msg)
                self._cond.notify_all()

    def heartbeat(self, custom_mode: int = GUIDED, armed: bool = True) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode,
                                     mav.MAV_STATE_ACTIVE)

    def attitude(self, yaw_rate: float = 0.0, pitch: float = 0.0) -> None:
        self.conn.mav.attitude_send(0, 0.0, pitch, 0.0, 0.0, 0.0, yaw_rate)

    def wait_for(self, pred: Callable[[Any], bool], start: int = 0) -> Any:
        """The first message from index `start` on that satisfies pred (waits, bounded)."""
        deadline = time.monotonic() + WAIT
        with self._cond:
            while True:
                for m in self.received[start:]:
                    if pred(m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError("the copter never received the expected message")
                self._cond.wait(left)

    def mark(self) -> int:
        with self._cond:
            return len(self.received)

    def setpoints(self, start: int = 0, end: int | None = None) -> list[Any]:
        with self._cond:
            msgs = self.received[start:end]
        return [m for m in msgs if m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")]

    def texts(self) -> list[str]:
        with self._cond:
            return [m.text for m in self.received if m.get_type() == "STATUSTEXT"]


class ScriptedSource:
    """Frames on demand at the clock's time; `stall=True` delivers nothing (a frozen camera)."""

    def __init__(self, clock: ManualClock) -> None:
        self.clock = clock
        self.seq = 0
        self.stall = False
        self.image = np.full((H, W, 3), 90, np.uint8)

    def open(self) -> None: ...

    def close(self) -> None: ...

    @property
    def stats(self) -> SourceStats:
        return SourceStats(frames=self.seq)

    def read(self) -> Frame | None:
        if self.stall:
            return None
        self.seq += 1
        return Frame(self.image, self.clock.now(), self.seq)


class ScriptedTracker:
    """Returns `box` with `score`; the test moves the box and changes the score."""

    name = "scripted"

    def __init__(self) -> None:
        self.box: Box = (0.0, 0.0, 1.0, 1.0)
        self.score = 0.9
        self.present = True
        self.inits: list[Box] = []

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.box = box
        self.inits.append(box)

    def update(self, frame: np.ndarray) -> TrackResult:
        return TrackResult(self.box, self.score, self.present)


@dataclass
class Rig:
    clock: ManualClock
    link: MavLink
    copter: Copter
    source: ScriptedSource
    tracker: ScriptedTracker
    pipeline: FollowPipeline
    records: list[CycleRecord]
    flushes: int = 0

    def sync_vehicle(self, custom_mode: int = GUIDED, armed: bool = True, yaw_rate: float = 0.0) -> None:
        """Send one heartbeat + attitude and wait until the link has taken them in."""
        n = self.link.state.heartbeats
        self.copter.attitude(yaw_rate=yaw_rate)
        self.copter.heartbeat(custom_mode, armed)
        deadline = time.monotonic() + WAIT
        while self.link.state.heartbeats <= n:
            if time.monotonic() > deadline:
                raise AssertionError("link never saw the copter's heartbeat")
            time.sleep(0.002)
        deadline = time.monotonic() + WAIT
        while not math.isclose(self.link.state.yaw_rate, yaw_rate, abs_tol=1e-6):
            if time.monotonic() > deadline:
                raise AssertionError("link never saw the copter's attitude")
            time.sleep(0.002)

    def tick(self, heartbeat: bool = True) -> CycleRecord | None:
        """One frame period: advance the clock, (optionally) a fresh heartbeat, one pipeline step."""
        self.clock.advance(DT)
        if heartbeat and self.link.state.heartbeat_age(self.clock.now()) > 0.5:
            self.sync_vehicle()
        return self.pipeline.step()

    def engage_right(self) -> None:
        """Engage on a target right of centre and run until setpoints flow."""
        self.tracker.box = (300.0, 110.0, 60.0, 60.0)
        self.pipeline.step()  # first frame
        ok, why = self.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 300 / W, 110 / H, 360 / W, 170 / H))
        assert ok, why
        for _ in range(5):
            self.tick()
        assert self.pipeline.state is SafetyState.ENGAGED

    def flush(self) -> int:
        """Wait until everything the link sent so far has reached the copter; returns the copter's index."""
        self.flushes += 1
        token = f"FLUSH {self.flushes}"
        self.link.statustext(token)
        self.copter.wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.text == token)
        return self.copter.mark()


def make_rig(config: AppConfig | None = None, clock: Any = None) -> Generator[Rig, None, None]:
    """Link + copter + scripted source/tracker + pipeline; `clock` defaults to a ManualClock at t=1000."""
    clock = clock or ManualClock(1000.0)
    link = MavLink(LinkConfig(url="udpin:127.0.0.1:0", stream_rates={},
                              camera_info=CameraInfo(resolution_h=W, resolution_v=H)), clock)
    link.start()
    addr = link.local_address
    assert addr is not None
    copter = Copter(addr[1])
    source = ScriptedSource(clock)
    tracker = ScriptedTracker()
    records: list[CycleRecord] = []
    pipeline = FollowPipeline(config or AppConfig(), source, tracker, link, clock, sinks=[records.append])
    rig = Rig(clock, link, copter, source, tracker, pipeline, records)
    try:
        rig.sync_vehicle()
        yield rig
    finally:
        pipeline.stop()
        link.stop()
        copter.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    yield from make_rig()


def is_zero(m: Any) -> bool:
    return m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.vx == 0 and m.vy == 0 and m.vz == 0 and m.yaw_rate == 0


def run_until_stopped(rig: Rig, max_ticks: int, **tick: Any) -> tuple[int, CycleRecord]:
    """Step until a cycle no longer commands motion; returns (ticks, that record)."""
    for i in range(1, max_ticks + 1):
        rec = rig.tick(**tick)
        if rec is not None and (rec.stop_sent or rec.state in (SafetyState.IDLE, SafetyState.LOST,
                                                                 SafetyState.HOLD)):
            return i, rec
    raise AssertionError(f"still commanding after {max_ticks} frame periods")


def assert_stopped(rig: Rig, zero_expected: bool = True, ticks: int = 5) -> None:
    """The last setpoint the copter got is the explicit zero (or none came since `start`), and no motion follows."""
    m1 = rig.flush()
    if zero_expected:
        before = rig.copter.setpoints(0, m1)
        assert before and is_zero(before[-1]), "the last setpoint before the stop was not a zero"
    for _ in range(ticks):
        rig.tick()
    end = rig.flush()
    moving = [m for m in rig.copter.setpoints(m1, end) if not is_zero(m)]
    assert moving == [], f"motion setpoints after the stop: {moving}"


# ----------------------------------------------------------------------------------------- tests
def test_engaged_setpoints_reach_the_copter_bounded_and_turning_toward_the_target(rig: Rig) -> None:
    start = rig.copter.mark()
    rig.engage_right()
    for _ in range(30):
        rig.tick()
    end = rig.flush()
    sps = [m for m in rig.copter.setpoints(start, end) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) >= 10
    for i, m in enumerate(sps):
        assert m.coordinate_frame == mav.MAV_FRAME_BODY_OFFSET_NED
        assert m.type_mask == 0x5C7
        # target right of centre -> clockwise; the first setpoint starts the acceleration ramp at zero
        assert (0 if i == 0 else 1e-3) <= m.yaw_rate <= AppConfig().controller.max_yaw_rate + 1e-6
        assert abs(m.vx) <= AppConfig().controller.max_forward + 1e-6 and m.vz == 0
    assert any("ENGAGED" in t for t in rig.copter.texts())


def test_target_left_of_centre_turns_counter_clockwise(rig: Rig) -> None:
    rig.pipeline.step()
    rig.tracker.box = (40.0, 110.0, 60.0, 60.0)
    ok, why = rig.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 40 / W, 110 / H, 100 / W, 170 / H))
    assert ok, why
    recs = [rig.tick() for _ in range(10)]
    sent = [r.setpoint for r in recs if r is not None and r.setpoint is not None]
    assert len(sent) >= 2 and all(isinstance(s, VelocityYawRate) for s in sent)
    assert sent[0].yaw_rate <= 0 and all(s.yaw_rate < 0 for s in sent[1:])  # type: ignore[union-attr]


def test_stale_frames_stop_within_one_frame_period_plus_max_age(rig: Rig) -> None:
    rig.engage_right()
    rig.tracker.box = (440.0, 110.0, 30.0, 60.0)  # far right: the yaw command sits at its limit
    for _ in range(15):
        rig.tick()
    assert rig.records[-1].state is SafetyState.ENGAGED
    rig.source.stall = True
    t0 = rig.clock.now()
    _, rec = run_until_stopped(rig, 60)
    assert rec.state is SafetyState.HOLD and "frames stale" in rec.reason
    assert rec.stop_sent
    assert rec.t - t0 <= DT + AppConfig().safety.max_frame_age + 1e-9
    assert_stopped(rig)
    # frames come back: following resumes by itself (a stale camera is not a pilot decision),
    # ramping up from the zero it sent rather than jumping back to the old command
    rig.source.stall = False
    recs = [rig.tick() for _ in range(3)]
    assert recs[-1] is not None and recs[-1].state is SafetyState.ENGAGED
    first = next(r.setpoint for r in recs if r is not None and r.setpoint is not None)
    assert isinstance(first, VelocityYawRate) and first.yaw_rate <= AppConfig().controller.max_yaw_accel * 0.2 + 1e-9


def test_low_objectness_coasts_then_stops_after_the_grace(rig: Rig) -> None:
    rig.engage_right()
    grace = AppConfig().safety.coast_time
    rig.tracker.score = 0.1
    coasting = [rig.tick() for _ in range(4)]
    t0 = coasting[0].t if coasting[0] is not None else math.nan  # the first weak frame
    assert all(r is not None and r.state is SafetyState.COASTING for r in coasting)
    sent = [r.setpoint for r in coasting if r is not None and r.setpoint is not None]
    assert sent and all(isinstance(s, VelocityYawRate) and s.vx == 0.0 and s.yaw_rate > 0 for s in sent)
    _, rec = run_until_stopped(rig, 100)
    assert rec.state is SafetyState.LOST and rec.stop_sent
    assert rec.t - t0 <= DT + grace + 1e-9
    assert rec.t - t0 > grace - DT  # it did coast for the grace period
    assert_stopped(rig)
    # a confident track again -> back to following
    rig.tracker.score = 0.9
    again = rig.tick()
    assert again is not None and again.state is SafetyState.ENGAGED


def test_autopilot_heartbeat_lost_disengages(rig: Rig) -> None:
    rig.engage_right()
    t_last = rig.link.state.t_heartbeat
    _, rec = run_until_stopped(rig, 200, heartbeat=False)
    timeout = AppConfig().safety.heartbeat_timeout
    assert rec.state is SafetyState.IDLE and "heartbeat lost" in rec.reason
    assert rec.t - t_last <= timeout + DT + 1e-9
    assert rec.stop_sent
    assert_stopped(rig, ticks=0)


def test_pilot_mode_change_disengages_at_once_and_never_reengages(rig: Rig) -> None:
    rig.engage_right()
    rig.sync_vehicle(custom_mode=LOITER)
    start = rig.flush()
    rec = rig.pipeline.step()  # the very next cycle
    assert rec is not None and rec.state is SafetyState.IDLE and "LOITER" in rec.reason
    assert not rec.stop_sent  # nothing at all is sent to a vehicle the pilot took back
    # pilot switches back to GUIDED: the app stays idle until told again
    rig.sync_vehicle(custom_mode=GUIDED)
    for _ in range(10):
        r = rig.tick()
        assert r is not None and r.state is SafetyState.IDLE and r.setpoint is None
    end = rig.flush()
    assert rig.copter.setpoints(start, end) == []
    assert any("LOITER" in t for t in rig.copter.texts())


def test_disarm_disengages(rig: Rig) -> None:
    rig.engage_right()
    rig.sync_vehicle(armed=False)
    start = rig.flush()
    rec = rig.pipeline.step()
    assert rec is not None and rec.state is SafetyState.IDLE and "disarmed" in rec.reason
    end = rig.flush()
    assert rig.copter.setpoints(start, end) == []


def test_engage_refused_unless_guided_and_armed(rig: Rig) -> None:
    rig.pipeline.step()
    cmd = TrackCommand(TrackCommandKind.RECTANGLE, 0.4, 0.4, 0.5, 0.5)
    rig.sync_vehicle(custom_mode=LOITER)
    ok, why = rig.pipeline.engage(cmd)
    assert not ok and "LOITER" in why and "GUIDED" in why
    rig.sync_vehicle(armed=False)
    ok, why = rig.pipeline.engage(cmd)
    assert not ok and "disarmed" in why


@pytest.mark.parametrize("policy", ["hold", "disengage"])
def test_ground_station_loss_policy(policy: str) -> None:
    cfg = AppConfig().with_value("safety.gcs_loss_policy", policy).with_value("safety.gcs_timeout", 1.0)
    for rig in make_rig(cfg):
        rig.engage_right()  # the engage command counts as ground-station contact
        t0 = rig.pipeline.stats.last_frame_t
        _, rec = run_until_stopped(rig, 100)
        expected = SafetyState.HOLD if policy == "hold" else SafetyState.IDLE
        assert rec.state is expected and "ground station lost" in rec.reason
        assert rec.t - t0 <= 1.0 + 6 * DT  # engage happened 5 ticks before t0... bounded by timeout + a frame
        assert rec.stop_sent
        if policy == "hold":
            rig.pipeline.note_gcs()
            r = rig.tick()
            assert r is not None and r.state is SafetyState.ENGAGED


def test_ground_station_loss_ignored_by_default(rig: Rig) -> None:
    rig.engage_right()
    for _ in range(int(AppConfig().safety.gcs_timeout / DT) + 10):
        r = rig.tick()
        assert r is not None and r.state is SafetyState.ENGAGED


def test_stop_command_sends_zero_and_idles(rig: Rig) -> None:
    rig.engage_right()
    ok, _ = rig.pipeline.engage(TrackCommand(TrackCommandKind.STOP, source="zenoh"))
    assert ok
    rec = rig.tick()
    assert rec is not None and rec.state is SafetyState.IDLE and rec.stop_sent
    assert_stopped(rig)


def test_lost_too_long_disengages() -> None:
    cfg = AppConfig().with_value("safety.lost_timeout", 1.0)
    for rig in make_rig(cfg):
        rig.engage_right()
        rig.tracker.present = False
        states = []
        for _ in range(int((cfg.safety.coast_time + 1.0) / DT) + 5):
            r = rig.tick()
            assert r is not None
            states.append(r.state)
        assert states[-1] is SafetyState.IDLE
        assert SafetyState.LOST in states


def test_clamp_bounds_every_field() -> None:
    limits = AppConfig().controller
    sp = clamp_setpoint(VelocityYawRate(50.0, 3.0, -4.0, -9.0), limits)
    assert sp == VelocityYawRate(limits.max_forward, 0.0, 0.0, -limits.max_yaw_rate)
    sp = clamp_setpoint(VelocityYawRate(math.nan, 0.0, 0.0, math.inf), limits)
    assert isinstance(sp, VelocityYawRate) and sp.vx == 0.0 and sp.yaw_rate == limits.max_yaw_rate
    att = clamp_setpoint(AttitudeTarget(roll=1.0, pitch=-1.0, yaw_rate=0.1, thrust=0.95), limits)
    assert isinstance(att, AttitudeTarget)
    assert att.roll == 0.0 and att.pitch == -math.radians(limits.max_pitch_deg) and att.thrust == 0.7



def test_attitude_rates_from_the_autopilot_feed_the_rate_compensation(rig: Rig) -> None:
    """ATTITUDE.yawspeed from the copter reaches the controller: a still target in the image while the
    vehicle turns clockwise means the target moves clockwise in the world, so the command grows."""
    rig.engage_right()

    def sent(ticks: int, heartbeat: bool) -> list[VelocityYawRate]:
        recs = [rig.tick(heartbeat=heartbeat) for _ in range(ticks)]
        return [r.setpoint for r in recs if r is not None and isinstance(r.setpoint, VelocityYawRate)]

    still = sent(20, True)
    rig.sync_vehicle(yaw_rate=0.3)
    turning = sent(20, False)
    assert rig.link.state.yaw_rate == pytest.approx(0.3)
    kd, limit = AppConfig().controller.yaw_kd, AppConfig().controller.max_yaw_rate
    assert turning[-1].yaw_rate == pytest.approx(min(still[-1].yaw_rate + kd * 0.3, limit), abs=1e-6)
    assert turning[-1].yaw_rate > still[-1].yaw_rate


# ------------------------------------------------------------------ the state machine on its own
class ListLink:
    """Records sends; `fail=True` makes every send raise like a dead link."""

    def __init__(self) -> None:
        self.sent: list[Any] = []
        self.texts: list[str] = []
        self.fail = False

    def send_setpoint(self, sp: Any) -> None:
        if self.fail:
            raise LinkError("link down")
        self.sent.append(sp)

    def send_stop(self) -> None:
        self.send_setpoint("ZERO")

    def statustext(self, text: str) -> None:
        if self.fail:
            raise LinkError("link down")
        self.texts.append(text)


def inputs(now: float, **kw: Any) -> CycleInputs:
    from app.records import ControlOutput

    base = dict(now=now, vehicle=VehicleState(mode="GUIDED", armed=True, t_heartbeat=now, heartbeats=5),
                frame_age=0.0, score=0.9, present=True, estimate_valid=True, gcs_age=0.0,
                proposal=ControlOutput(VelocityYawRate(1.0, 0.0, 0.0, 0.5)))
    base.update(kw)
    return CycleInputs(**base)  # type: ignore[arg-type]


def engaged(cfg: SafetyConfig | None = None) -> tuple[SafetySupervisor, ListLink]:
    link = ListLink()
    sup = SafetySupervisor(cfg or SafetyConfig(), AppConfig().controller, link)
    ok, _ = sup.engage(inputs(0.0).vehicle, 0.0)
    assert ok
    return sup, link


def test_setpoints_are_rate_limited_but_stops_are_not() -> None:
    """A token bucket: the burst at once, then the rate; over 1 s at most rate + burst."""
    sup, link = engaged(SafetyConfig(setpoint_rate_hz=10.0, setpoint_burst=3.0))
    for i in range(30):  # 30 cycles at 30 Hz = 1 s
        sup.cycle(inputs(i / 30))
    assert 10 <= len(link.sent) <= 10 + 3
    assert len(link.sent[:3]) == 3 and all(s != "ZERO" for s in link.sent)
    sup.cycle(inputs(1.0, frame_age=9.0))
    assert link.sent[-1] == "ZERO"


def test_a_frame_paced_stream_below_the_rate_sends_every_frame() -> None:
    """Issue 24: bunched frames (gaps of 23-96 ms at 10 fps) each send when the average is below the rate."""
    sup, link = engaged(SafetyConfig(setpoint_rate_hz=10.0, setpoint_burst=3.0))
    t, gaps = 0.0, [0.096, 0.023, 0.1, 0.181, 0.03, 0.17, 0.09, 0.11] * 5  # mean 0.1 s
    for gap in gaps:
        t += gap
        sup.cycle(inputs(t))
    assert len(link.sent) == len(gaps)


def test_no_zero_when_configured_off_and_a_dead_link_does_not_raise() -> None:
    sup, link = engaged(SafetyConfig(send_zero_on_stop=False))
    sup.cycle(inputs(0.1))
    d = sup.cycle(inputs(0.2, frame_age=9.0))
    assert d.state is SafetyState.HOLD and not d.stop_sent and "ZERO" not in link.sent
    sup2, link2 = engaged()
    link2.fail = True
    d = sup2.cycle(inputs(0.1))
    assert d.sent is None and sup2.send_errors == 1 and d.state is SafetyState.ENGAGED
    d = sup2.disengage("test")
    assert d.state is SafetyState.IDLE and not d.stop_sent and sup2.send_errors == 2


def test_hold_too_long_disengages_and_lost_never_coasts_again() -> None:
    sup, link = engaged(SafetyConfig(lost_timeout=2.0, coast_time=0.5))
    sup.cycle(inputs(0.0))
    assert sup.cycle(inputs(0.1, frame_age=1.0)).state is SafetyState.HOLD
    assert sup.cycle(inputs(2.0, frame_age=1.0)).state is SafetyState.HOLD
    d = sup.cycle(inputs(2.2, frame_age=1.0))
    assert d.state is SafetyState.IDLE and "for more than 2 s" in d.reason
    sup, _ = engaged(SafetyConfig(coast_time=0.5))
    assert sup.cycle(inputs(0.1, score=0.2)).state is SafetyState.COASTING
    assert sup.cycle(inputs(0.7, score=0.2)).state is SafetyState.LOST
    assert sup.cycle(inputs(0.8, score=0.2)).state is SafetyState.LOST  # not back to coasting
    assert sup.cycle(inputs(0.9, score=0.9)).state is SafetyState.ENGAGED


def test_every_transition_is_reported() -> None:
    seen: list[tuple[str, str]] = []
    sup, link = engaged()
    sup.add_listener(lambda old, new, why: seen.append((old.value, new.value)))
    sup.cycle(inputs(0.1, score=0.1))
    sup.cycle(inputs(2.0, score=0.1))
    sup.cycle(inputs(2.1, vehicle=VehicleState(mode="LOITER", armed=True, t_heartbeat=2.1, heartbeats=9)))
    assert seen == [("ENGAGED", "COASTING"), ("COASTING", "LOST"), ("LOST", "IDLE")]
    assert [t.split(":")[0] for t in link.texts] == ["TU3 ENGAGED", "TU3 COASTING", "TU3 LOST", "TU3 IDLE"]
    assert link.texts[-1] == "TU3 IDLE: pilot changed mode to LOITER: follow disengaged"  # whole: the link chunks it
