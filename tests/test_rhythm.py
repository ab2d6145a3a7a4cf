"""The follow loop's rhythm on the mock vehicle (issues 17, 24): setpoints per processed frame at a jittery camera.

Against ArduCopter SITL a 10 fps camera with `setpoint_rate_hz = 10` gave 6.3 setpoints/s (issue 17: a
plain minimum interval skipped every frame that came a little early), then 9.0-9.9 (issue 24: a grid
with a 25 % tolerance still skipped bunched frames). Here the camera delivers frame k at k/fps +
U[0, jitter) on the harness's manual clock (seeded), and the setpoints are counted on the mock
vehicle's side of the real MAVLink link against the frames the app processed while following.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import pytest

from sim_harness.runner import RunOptions, SimResult
from sim_harness.scenarios import get_scenario

JITTERY = RunOptions(tracker="oracle", width=320, height=240, progress=False, fps=10.0, camera_jitter=0.02)


def _engaged_setpoints(result: SimResult) -> list[float]:
    """Times of the accepted setpoints the mock got from engage to the end (the engage is at t_start + 1 s)."""
    t0 = result.t_start + 1.0
    return [s.t for s in result.setpoints if s.t >= t0 and s.accepted and s.msg_type == "SET_POSITION_TARGET_LOCAL_NED"]


def _run(config_path: str | None = None, **opts: object) -> tuple[SimResult, list[float]]:
    sc = dataclasses.replace(get_scenario("follow"), duration=13.0)
    result = sc.run(dataclasses.replace(JITTERY, config_path=config_path, **opts))  # type: ignore[arg-type]
    return result, _engaged_setpoints(result)


def _per_second(times: list[float], start: float, seconds: int) -> list[int]:
    bins = Counter(int(math.floor(t - start)) for t in times)
    return [bins.get(i, 0) for i in range(seconds)]


def _following_frames(result: SimResult) -> int:
    return sum(1 for r in result.records if r.seq is not None and r.state.value in ("ENGAGED", "COASTING"))


@pytest.mark.parametrize("fps", [10.0, 30.0])
def test_a_jittery_camera_gets_one_setpoint_per_processed_frame(fps: float) -> None:
    """Issue 24: frame k reaches the loop at k/fps + U[0, 0.8/fps): gaps from 0.2 to 1.8 periods, like
    the 23-96 ms gaps ArduCopter SITL saw at 10 fps. Every processed frame while following sends one."""
    from sim_harness.report import setpoints_per_following_frame

    result, _ = _run(fps=fps, camera_jitter=0.8 / fps)
    assert result.sync_timeouts == 0
    frames = _following_frames(result)
    assert frames >= 10 * fps  # it followed for (at least) 10 of the 12 s after the engage
    per_frame = setpoints_per_following_frame(result)
    assert per_frame is not None and per_frame >= 0.98, (per_frame, frames)
    sent = sum(1 for r in result.records if r.setpoint is not None)
    assert sent >= 0.98 * frames  # the app's own count agrees with the vehicle's


def test_a_bucket_of_one_is_the_old_minimum_interval_and_loses_frames(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The control: rate = the camera's 10 Hz with no burst is a plain minimum interval, and it drops
    every frame that comes early (the 6.1-6.3 setpoints/s of issue 17)."""
    from sim_harness.report import setpoints_per_following_frame

    cfg = tmp_path / "strict.toml"
    cfg.write_text("[safety]\nsetpoint_rate_hz = 10.0\nsetpoint_burst = 1.0\n")
    result, _ = _run(str(cfg), camera_jitter=0.08)
    per_frame = setpoints_per_following_frame(result)
    assert per_frame is not None and per_frame < 0.9, per_frame


def test_a_faster_camera_is_held_to_the_rate(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A 20 fps camera against `setpoint_rate_hz = 10`: about 10 a second, and over any window W at most
    W x rate + burst (the bucket's bound), never 20."""
    cfg = tmp_path / "ten.toml"
    cfg.write_text("[safety]\nsetpoint_rate_hz = 10.0\n")
    result, times = _run(str(cfg), fps=20.0, camera_jitter=0.01)
    start = result.t_start + 2.0
    counts = _per_second(times, start, 10)
    assert 9.5 <= sum(counts) / len(counts) <= 10.0, counts
    window = [t for t in times if start <= t < start + 10.0]
    assert len(window) <= 10 * 10 + 3


def test_jitter_must_be_less_than_a_frame() -> None:
    from sim_harness.runner import SimError

    sc = dataclasses.replace(get_scenario("follow"), duration=1.0)
    with pytest.raises(SimError, match="camera_jitter"):
        sc.run(dataclasses.replace(JITTERY, camera_jitter=0.2))


# ------------------------------------------------------------------------------------ STATUSTEXT
def _reassemble(msgs: list[object]) -> list[str]:
    """What QGroundControl shows: single STATUSTEXTs (id 0) as they are, chunk groups (same id, chunk_seq
    from 0) joined until a chunk shorter than 50 bytes (its NUL ends the group)."""
    out: list[str] = []
    groups: dict[int, list[bytes]] = {}
    for m in msgs:
        # The bytes as received: a 10-byte MAVLink 2 header (byte 1: payload length), then severity, 50
        # text bytes and the extension fields id (uint16) and chunk_seq; MAVLink 2 drops trailing zeros.
        buf = bytes(m.get_msgbuf())  # type: ignore[attr-defined]
        assert buf[0] == 0xFD
        payload = buf[10:10 + buf[1]].ljust(54, b"\0")
        raw = payload[1:51].split(b"\0")[0]
        text_id, seq = int.from_bytes(payload[51:53], "little"), payload[53]
        if text_id == 0:
            out.append(raw.decode("utf-8"))
            continue
        parts = groups.setdefault(text_id, [])
        assert seq == len(parts), f"chunk {seq} of text {text_id} out of order"
        parts.append(raw)
        if len(raw) < 50:  # bytes joined first: a UTF-8 character may straddle two chunks
            out.append(b"".join(groups.pop(text_id)).decode("utf-8"))
    assert not groups, f"unfinished chunk groups: {groups}"
    return out


def test_a_pilot_mode_change_reaches_the_ground_station_whole() -> None:
    from test_safety import LOITER, make_rig

    from app.records import SafetyState

    for rig in make_rig():
        rig.engage_right()
        start = rig.flush()  # everything sent so far (the ENGAGED text) has arrived: count from here
        rig.sync_vehicle(custom_mode=LOITER)
        rec = rig.tick(heartbeat=False)
        assert rec is not None and rec.state is SafetyState.IDLE
        rig.flush()
        msgs = [m for m in rig.copter.received[start:] if m.get_type() == "STATUSTEXT"]
        texts = [t for t in _reassemble(msgs) if not t.startswith("FLUSH")]
        assert texts == ["TU3 IDLE: pilot changed mode to LOITER: follow disengaged"]


@pytest.mark.parametrize("text", [
    "x" * 50,  # fits one message
    "y" * 100,  # two full chunks: an empty third ends the group
    "z" * 1000,  # cut at 8 chunks, marked
    "target lost for 2.0 s, holding position: the ground station should reselect the car " * 2,
    "Zielperson verloren – Flughöhe 12 m, Kurs 270°, bitte neu wählen: " + "ä" * 40,  # characters across chunks
])
def test_long_statustext_survives_the_link_byte_for_byte(text: str) -> None:
    from pymavlink import mavutil

    from drivers.clock import ManualClock
    from drivers.mavlink_link import LinkConfig, MavLink

    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="ardupilotmega")
    port = gcs.port.getsockname()[1]
    link = MavLink(LinkConfig(url=f"udpout:127.0.0.1:{port}", stream_rates={}), ManualClock(0.0))
    link.start()
    try:
        link.statustext(text)
        link.statustext("END")
        msgs: list[object] = []
        for _ in range(200):  # bounded: at most 200 messages or 20 s
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
            if m is not None:
                msgs.append(m)
                if m.text == "END":
                    break
        want = text if len(text) < 400 else text[:397] + "..."
        assert _reassemble(msgs) == [want, "END"]
    finally:
        link.stop()
        gcs.close()


# ------------------------------------------------------------------------- forward-speed reference
def _fly_small_car(config: object, frames: int, shrink_after: int | None = None) -> list[float]:
    """Engage on a car of apparent size 0.058 (issue 17's case) through the real pipeline and link; the vx
    of every setpoint the copter received. `shrink_after`: frames after which the car looks half as big."""
    from test_safety import H, W, make_rig

    from drivers.vehicle import TrackCommand, TrackCommandKind

    bw, bh = 0.058 * W, 0.058 * H
    x, y = W / 2 - bw / 2, H / 2 - bh / 2
    for rig in make_rig(config):  # type: ignore[arg-type]
        rig.tracker.box = (x, y, bw, bh)
        rig.pipeline.step()
        start = rig.copter.mark()
        ok, why = rig.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, x / W, y / H, (x + bw) / W, (y + bh) / H))
        assert ok, why
        for i in range(frames):
            if shrink_after is not None and i == shrink_after:
                rig.tracker.box = (x + bw / 4, y + bh / 4, bw / 2, bh / 2)
            rig.tick()
        end = rig.flush()
        return [m.vx for m in rig.copter.setpoints(start, end)]
    raise AssertionError("no rig")


def test_engaging_on_a_small_car_starts_at_rest() -> None:
    from app.config import AppConfig

    vx = _fly_small_car(AppConfig(), 30)  # 1 s at 30 fps
    assert len(vx) >= 9 and max(abs(v) for v in vx) == 0.0  # the car keeps its size: nothing to close


def test_the_size_at_engage_is_held_when_the_car_pulls_away() -> None:
    from app.config import AppConfig

    vx = _fly_small_car(AppConfig(), 60, shrink_after=15)
    assert max(abs(v) for v in vx[:4]) == 0.0
    assert vx[-1] > 0.5  # half the size it had at engage: fly toward it


def test_a_fixed_target_size_stays_an_option() -> None:
    """controller.target_size = 0.2 on the same car: the old behaviour, forward at once toward the 2 m/s limit."""
    from app.config import AppConfig

    vx = _fly_small_car(AppConfig().with_value("controller.target_size", 0.2), 60)
    assert vx[1] > 0 and vx[-1] == pytest.approx(2.0)
