"""FollowPipeline: stepped cycles with a ManualClock against real MAVLink; commands queue; records; threads."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_safety import DT, H, Rig, W, make_rig

from app.config import AppConfig
from app.errors import PipelineError
from app.pipeline import FollowPipeline, check_command, command_to_box
from app.records import SafetyState
from drivers.clock import MonotonicClock
from drivers.vehicle import TrackCommand, TrackCommandKind, VelocityYawRate
from tracker.base import NullTracker, TrackerError

RECT = TrackCommand(TrackCommandKind.RECTANGLE, 0.6, 0.4, 0.7, 0.6)


@pytest.fixture(name="rig")
def rig_fixture() -> Iterator[Rig]:
    yield from make_rig()


def test_one_record_per_frame_json_serialisable(rig: Rig) -> None:
    rec = rig.pipeline.step()
    assert rec is not None and rec.seq == 1 and rec.frame_size == (W, H) and rec.state is SafetyState.IDLE
    assert rec.box is None  # not following: the tracker does not run
    rig.engage_right()
    rec = rig.tick()
    assert rec is not None and rec.box == (300.0, 110.0, 60.0, 60.0) and rec.estimate is not None
    d = json.loads(json.dumps(rec.to_dict()))
    assert d["state"] == "ENGAGED" and (d["setpoint"] is None or d["setpoint"]["type"] == "VelocityYawRate")
    assert d["mode"] == "GUIDED" and d["armed"] is True
    assert len(rig.records) == rig.source.seq  # every cycle with a frame went to the sink


def test_no_frame_and_nothing_changed_returns_none(rig: Rig) -> None:
    rig.pipeline.step()
    rig.source.stall = True
    rig.clock.advance(DT)
    assert rig.pipeline.step() is None


def test_cycles_between_frames_keep_the_state_and_send_nothing(rig: Rig) -> None:
    rig.engage_right()
    states, sent_between = [], []
    for i in range(30):
        rig.source.stall = i % 2 == 1  # the pipeline polls faster than the camera delivers
        rig.clock.advance(DT / 2)
        rec = rig.pipeline.step()
        if rec is not None:
            states.append(rec.state)
            if rec.seq is None:
                sent_between.append(rec.setpoint)
    assert set(states) == {SafetyState.ENGAGED}  # no ENGAGED/COASTING flapping between frames
    assert all(sp is None for sp in sent_between)
    assert not any(r.transition for r in rig.records[-15:])


def test_engage_checks_the_command_and_answers_at_once(rig: Rig) -> None:
    ok, why = rig.pipeline.engage(RECT)
    assert not ok and "no camera frame yet" in why
    rig.pipeline.step()
    bad = TrackCommand(TrackCommandKind.RECTANGLE, 0.7, 0.4, 0.6, 0.6)
    ok, why = rig.pipeline.engage(bad)
    assert not ok and "x1 < x2" in why
    ok, why = rig.pipeline.engage(TrackCommand(TrackCommandKind.POINT, 1.5, 0.5))
    assert not ok and "0..1" in why
    ok, why = rig.pipeline.engage(RECT)
    assert ok and "accepted" in why
    assert rig.pipeline.state is SafetyState.IDLE  # nothing happens until the pipeline's own thread steps
    rec = rig.tick()
    assert rec is not None and rec.state is SafetyState.ENGAGED
    assert rig.tracker.inits[-1] == pytest.approx((0.6 * W, 0.4 * H, 0.1 * W, 0.2 * H))


def test_engage_fails_cleanly_when_the_tracker_refuses(rig: Rig) -> None:
    def refuse(frame: object, box: object) -> None:
        raise TrackerError("box too small")

    rig.tracker.init = refuse  # type: ignore[method-assign]
    rig.pipeline.step()
    assert rig.pipeline.engage(RECT)[0]
    rec = rig.tick()
    assert rec is not None and rec.state is SafetyState.IDLE and rec.setpoint is None
    assert "tracker refused the box: box too small" in " ".join(rec.extra["notes"])


def test_engage_needs_a_fresh_frame(rig: Rig) -> None:
    rig.pipeline.step()
    assert rig.pipeline.engage(RECT)[0]
    rig.source.stall = True
    rig.clock.advance(1.0)
    rig.sync_vehicle()
    rec = rig.pipeline.step()
    assert rec is not None and "no fresh frame" in " ".join(rec.extra["notes"])
    assert rig.pipeline.state is SafetyState.IDLE


def test_set_value_applies_at_the_next_step(rig: Rig) -> None:
    ok, why = rig.pipeline.set_value("controller.max_yaw_rate", 0.25)
    assert ok and "0.25" in why
    assert rig.pipeline.config.controller.max_yaw_rate == 0.8
    ok, why = rig.pipeline.set_value("controller.max_yaw_rate", 0.9)
    assert not ok and "may only be lowered in flight" in why
    ok, why = rig.pipeline.set_value("controller.max_yaw_rate", -1)
    assert not ok and "controller.max_yaw_rate: must be in (0, 3]" in why
    ok, why = rig.pipeline.set_value("safety.expected_mode", "LOITER")
    assert not ok and "only smoother, controller, telemetry" in why
    ok, why = rig.pipeline.set_value("telemetry.command_token", "")
    assert not ok and "cannot be set remotely" in why
    rig.engage_right()
    sent = [r.setpoint for r in (rig.tick() for _ in range(60)) if r is not None and r.setpoint is not None]
    assert isinstance(sent[-1], VelocityYawRate) and sent[-1].yaw_rate == pytest.approx(0.25)


def test_command_geometry() -> None:
    assert command_to_box(RECT, 640, 480, 0.15) == pytest.approx((384, 192, 64, 96))
    pt = command_to_box(TrackCommand(TrackCommandKind.POINT, 0.5, 0.5), 640, 480, 0.2)
    assert pt == pytest.approx((320 - 48, 240 - 48, 96, 96))
    edge = command_to_box(TrackCommand(TrackCommandKind.POINT, 0.0, 0.0, radius=0.1), 640, 480, 0.2)
    assert edge[0] == 0.0 and edge[1] == 0.0 and edge[2] == pytest.approx(48)
    assert check_command(TrackCommand(TrackCommandKind.RECTANGLE, math.nan, 0, 1, 1)) is not None


def test_threaded_run_follows_and_stop_sends_zero() -> None:
    """start()/stop() on the real clock: the thread steps on its own; stop() joins and sends the zero."""
    clock = MonotonicClock()
    rigs = make_rig(AppConfig(), clock)
    r = next(rigs)
    beat = threading.Event()
    copter = r.copter

    def heartbeats() -> None:
        while not beat.wait(0.2):
            copter.heartbeat()

    hb = threading.Thread(target=heartbeats, daemon=True)
    hb.start()
    try:
        p = FollowPipeline(AppConfig(), r.source, NullTracker(), r.link, clock)
        p.start()
        with pytest.raises(PipelineError, match="already started"):
            p.start()
        deadline = time.monotonic() + 5
        while p.frame_size is None and time.monotonic() < deadline:
            time.sleep(0.01)
        ok, why = p.engage(TrackCommand(TrackCommandKind.RECTANGLE, 0.7, 0.4, 0.8, 0.6))
        assert ok, why
        r.copter.wait_for(lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.yaw_rate > 0)
        assert p.running
        p.stop()
        assert not p.running and p.state is SafetyState.IDLE
        end = r.flush()
        last = r.copter.setpoints(0, end)[-1]
        assert last.vx == 0 and last.yaw_rate == 0
    finally:
        beat.set()
        hb.join()
        rigs.close()


@pytest.mark.shared
def test_real_tracker_on_real_footage_turns_toward_the_ground_truth(sot_dir: Path) -> None:
    """NanoTrack (OpenCV, the shared v2 model) on a shared clip, engaged on the first ground-truth box: the yaw commands that reach the
    copter over MAVLink have the sign of the true bearing whenever the target is clearly off-centre."""
    from drivers.sources import ImageFolderSource
    from tracker.datasets import load_got10k_sequence
    from tracker.registry import build_tracker

    clip = sot_dir / "person12_1"
    gt = load_got10k_sequence(clip).boxes
    try:
        tracker = build_tracker("nano")
    except TrackerError as exc:
        pytest.skip(f"nano not available here: {exc}")
    for r in make_rig():
        source = ImageFolderSource(clip, r.clock, fps=30.0)
        source.open()
        p = FollowPipeline(AppConfig(), source, tracker, r.link, r.clock)
        first = p.step()
        assert first is not None and first.frame_size is not None
        w, h = first.frame_size
        x, y, bw, bh = gt[0]
        assert p.engage(TrackCommand(TrackCommandKind.RECTANGLE, x / w, y / h, (x + bw) / w, (y + bh) / h))[0]
        agree = disagree = 0
        hfov = math.radians(AppConfig().smoother.hfov_deg)
        margin = math.radians(AppConfig().controller.yaw_deadband_deg) * 3
        for i in range(1, 120):
            r.clock.advance(DT)
            if r.link.state.heartbeat_age(r.clock.now()) > 0.5:
                r.sync_vehicle()
            rec = p.step()
            assert rec is not None
            assert rec.state in (SafetyState.ENGAGED, SafetyState.COASTING), rec.reason
            if rec.setpoint is None or not np.all(np.isfinite(gt[i])):
                continue
            cx = (gt[i][0] + gt[i][2] / 2) / w
            bearing = math.atan((cx - 0.5) * 2 * math.tan(hfov / 2))
            if abs(bearing) < margin or abs(rec.setpoint.yaw_rate) < 1e-3:  # type: ignore[union-attr]
                continue
            if (bearing > 0) == (rec.setpoint.yaw_rate > 0):  # type: ignore[union-attr]
                agree += 1
            else:
                disagree += 1
        source.close()
        p.stop()
        assert agree >= 20 and disagree <= agree * 0.1, (agree, disagree)
