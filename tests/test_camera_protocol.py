"""The camera tracking component: its decisions on their own, then the QGroundControl sequence over loopback UDP.

The wire tests play QGroundControl at (255, 190): REQUEST_MESSAGE -> CAMERA_INFORMATION with the
tracking flags, SET_MESSAGE_INTERVAL -> the CAMERA_TRACKING_IMAGE_STATUS stream, TRACK_RECTANGLE /
TRACK_POINT / STOP_TRACKING -> the handler and COMMAND_ACK, and bad input -> a failure ACK.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from loopback import mavlink_peer, recorder, recv_match
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.camera_protocol import (
    CAP_FLAGS,
    BadTrackCommand,
    CameraTrackingComponent,
    parse_track_command,
)
from drivers.clock import ManualClock
from drivers.mavlink_link import LinkConfig, MavLink
from drivers.vehicle import TrackCommand, TrackCommandKind

RECT, POINT, STOP = 2005, 2004, 2010
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4



# ---- the component on its own -----------------------------------------------------------------
def test_rectangle_point_stop_parse_to_track_commands() -> None:
    assert parse_track_command(RECT, [0.1, 0.2, 0.5, 0.6]) == TrackCommand(
        TrackCommandKind.RECTANGLE, x1=0.1, y1=0.2, x2=0.5, y2=0.6)
    assert parse_track_command(POINT, [0.5, 0.25, 0.1]) == TrackCommand(
        TrackCommandKind.POINT, x1=0.5, y1=0.25, radius=0.1)
    assert parse_track_command(STOP, []) == TrackCommand(TrackCommandKind.STOP)


@pytest.mark.parametrize("command, params, why", [
    (RECT, [math.nan, 0.2, 0.5, 0.6], "not a number"),
    (RECT, [0.1, 0.2, 1.2, 0.6], "outside 0..1"),
    (RECT, [-0.1, 0.2, 0.5, 0.6], "outside 0..1"),
    (RECT, [0.5, 0.2, 0.4, 0.6], "x2 > x1"),
    (RECT, [0.1, 0.6, 0.5, 0.6], "y2 > y1"),
    (POINT, [0.5, math.inf, 0.1], "not a number"),
    (POINT, [0.5, 0.5, 2.0], "radius"),
    (2003, [0, 0, 0, 0], "not a camera tracking command"),
])
def test_bad_tracking_parameters_are_rejected_with_a_reason(command: int, params: list[float], why: str) -> None:
    with pytest.raises(BadTrackCommand, match=why):
        parse_track_command(command, params)


unit = st.floats(0.0, 1.0)


@given(unit, unit, unit, unit)
def test_any_rectangle_is_accepted_iff_it_has_area_inside_the_image(a: float, b: float, c: float, d: float) -> None:
    try:
        cmd = parse_track_command(RECT, [a, b, c, d])
    except BadTrackCommand:
        assert c <= a or d <= b
    else:
        assert (cmd.x1, cmd.y1, cmd.x2, cmd.y2) == (a, b, c, d) and c > a and d > b


def test_component_bad_command_changes_nothing_and_is_counted() -> None:
    calls: list[TrackCommand] = []
    comp = CameraTrackingComponent()
    comp.set_track_handler(recorder(calls))
    before = comp.status_message()
    bad: list[tuple[int, list[float]]] = [(RECT, [0.1, 0.1, 0.05, 0.3]), (9999, []),
                                          (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [275, -5])]
    for command, params in bad:
        outcome = comp.handle_command(command, params)
        assert not outcome.accepted and outcome.reason
    assert calls == [] and comp.bad_commands == 3 and comp.status_interval is None
    assert comp.status_message().tracking_mode == before.tracking_mode


def test_component_without_handler_denies_and_handler_error_fails() -> None:
    comp = CameraTrackingComponent()
    assert comp.handle_command(RECT, [0.1, 0.1, 0.2, 0.2]).result == DENIED

    def broken(cmd: TrackCommand) -> tuple[bool, str]:
        raise RuntimeError("tracker not loaded")

    comp.set_track_handler(broken)
    out = comp.handle_command(RECT, [0.1, 0.1, 0.2, 0.2])
    assert out.result == FAILED and "tracker not loaded" in out.reason


def test_status_message_active_rectangle_and_idle() -> None:
    comp = CameraTrackingComponent()
    comp.set_track_handler(lambda c: (True, ""))
    comp.handle_command(RECT, [0.2, 0.2, 0.6, 0.4])
    comp.set_tracking_status(True, (0.25, 0.2, 0.55, 0.5))
    m = comp.status_message()
    assert m.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert m.tracking_mode == mavlink.CAMERA_TRACKING_MODE_RECTANGLE
    assert m.target_data == mavlink.CAMERA_TRACKING_TARGET_DATA_IN_STATUS
    assert (m.rec_top_x, m.rec_top_y, m.rec_bottom_x, m.rec_bottom_y) == (0.25, 0.2, 0.55, 0.5)
    assert (m.point_x, m.point_y) == pytest.approx((0.4, 0.35))
    comp.set_tracking_status(False, None)
    m = comp.status_message()
    assert m.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    assert math.isnan(m.rec_top_x) and math.isnan(m.point_x)
    with pytest.raises(ValueError, match="4 finite"):
        comp.set_tracking_status(True, (0.1, math.nan, 0.2, 0.3))


# ---- over the wire: a ground station talking to the link's camera component -------------------
class Gcs:
    """QGroundControl-like pymavlink endpoint at (255, 190), MAVLink 2."""

    def __init__(self, port: int) -> None:
        self.conn: Any = mavlink_peer(port, 255, 190)
        self.mav: Any = self.conn.mav
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, command: int, *params: float, target_component: int = 100) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, target_component, command, 0, *p)

    def recv(self, mtype: str, cond: Callable[[Any], bool] = lambda m: True, timeout: float = 3.0) -> Any:
        m = recv_match(self.conn, mtype, cond, timeout)
        if m is None:
            raise AssertionError(f"no {mtype} matching the condition within {timeout} s")
        return m

    def ack(self, command: int) -> Any:
        return self.recv("COMMAND_ACK", lambda m: m.command == command)


@pytest.fixture
def link() -> Iterator[MavLink]:
    lk = MavLink(LinkConfig(url="udpin:127.0.0.1:0"), ManualClock(0.0))
    lk.start()
    yield lk
    lk.stop()


@pytest.fixture
def gcs(link: MavLink) -> Iterator[Gcs]:
    addr = link.local_address
    assert addr is not None
    g = Gcs(addr[1])
    yield g
    g.conn.close()


def test_camera_information_has_tracking_flags(link: MavLink, gcs: Gcs) -> None:
    gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    ack = gcs.ack(mavlink.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == ACCEPTED
    assert (ack.get_srcSystem(), ack.get_srcComponent(), ack.target_system, ack.target_component) == (1, 100, 255, 190)
    info = gcs.recv("CAMERA_INFORMATION")
    assert info.get_srcComponent() == 100
    assert info.flags & 1536 == 1536 and info.flags == CAP_FLAGS
    assert bytes(info.vendor_name).rstrip(b"\0") == b"TU-3"
    assert (info.resolution_h, info.resolution_v) == (640, 480)


def test_legacy_request_camera_information(link: MavLink, gcs: Gcs) -> None:
    gcs.command(mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1)
    assert gcs.ack(mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION).result == ACCEPTED
    assert gcs.recv("CAMERA_INFORMATION").flags == CAP_FLAGS


def test_status_stream_at_requested_interval_with_box(link: MavLink, gcs: Gcs) -> None:
    assert link.camera.status_interval is None  # silent until asked
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 275, 500000)
    assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == ACCEPTED
    assert link.camera.status_interval == pytest.approx(0.5)
    idle = gcs.recv("CAMERA_TRACKING_IMAGE_STATUS")
    assert idle.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_IDLE and idle.get_srcComponent() == 100
    link.set_tracking_status(True, (0.1, 0.2, 0.3, 0.5))
    m = gcs.recv("CAMERA_TRACKING_IMAGE_STATUS", lambda m: m.tracking_status == 1, timeout=3.0)
    assert (m.rec_top_x, m.rec_top_y, m.rec_bottom_x, m.rec_bottom_y) == pytest.approx((0.1, 0.2, 0.3, 0.5))
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 275, -1)
    assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == ACCEPTED
    assert link.camera.status_interval is None
    gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100000)  # a stream the camera does not have
    assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == UNSUPPORTED


def test_track_rectangle_point_stop_reach_the_handler_and_are_acked(link: MavLink, gcs: Gcs) -> None:
    got: list[TrackCommand] = []
    link.set_track_handler(recorder(got))
    gcs.command(RECT, 0.1, 0.2, 0.4, 0.6)
    assert gcs.ack(RECT).result == ACCEPTED
    gcs.command(POINT, 0.5, 0.5, 0.05)
    assert gcs.ack(POINT).result == ACCEPTED
    gcs.command(STOP)
    assert gcs.ack(STOP).result == ACCEPTED
    assert [c.kind for c in got] == [TrackCommandKind.RECTANGLE, TrackCommandKind.POINT, TrackCommandKind.STOP]
    assert (got[0].x1, got[0].y1, got[0].x2, got[0].y2) == pytest.approx((0.1, 0.2, 0.4, 0.6))
    assert (got[1].x1, got[1].y1, got[1].radius) == pytest.approx((0.5, 0.5, 0.05))
    assert link.stats.bad_commands == 0


def test_handler_refusal_is_denied(link: MavLink, gcs: Gcs) -> None:
    link.set_track_handler(lambda c: (False, "not armed"))
    gcs.command(RECT, 0.1, 0.2, 0.4, 0.6)
    assert gcs.ack(RECT).result == DENIED
    assert link.stats.bad_commands == 1


@pytest.mark.parametrize("command, params, result", [
    (RECT, (math.nan, 0.2, 0.4, 0.6), DENIED),
    (RECT, (0.1, 0.2, 1.4, 0.6), DENIED),
    (RECT, (0.5, 0.2, 0.4, 0.6), DENIED),
    (POINT, (0.5, -0.5, 0.1), DENIED),
    (2003, (), UNSUPPORTED),
    (mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_ATTITUDE,), UNSUPPORTED),
])
def test_bad_input_gets_failure_ack_and_changes_nothing(link: MavLink, gcs: Gcs, command: int,
                                                        params: tuple[float, ...], result: int,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    got: list[TrackCommand] = []
    link.set_track_handler(recorder(got))
    gcs.command(command, *params)
    assert gcs.ack(command).result == result
    assert got == [] and link.stats.bad_commands == 1
    assert any("camera command" in r.getMessage() for r in caplog.records)


def test_commands_for_other_components_are_not_answered_by_the_camera(link: MavLink, gcs: Gcs) -> None:
    got: list[TrackCommand] = []
    link.set_track_handler(recorder(got))
    gcs.command(RECT, 0.1, 0.2, 0.4, 0.6, target_component=1)  # the autopilot's business, not ours
    gcs.command(RECT, 0.1, 0.2, 0.4, 0.6, target_component=191)  # onboard computer: UNSUPPORTED
    ack = gcs.ack(RECT)
    assert ack.get_srcComponent() == 191 and ack.result == UNSUPPORTED
    assert got == []


def test_track_rectangle_as_command_int_is_handled_the_same(link: MavLink, gcs: Gcs) -> None:
    got: list[TrackCommand] = []
    link.set_track_handler(recorder(got))
    gcs.mav.command_int_send(1, 100, 0, RECT, 0, 0, 0.2, 0.3, 0.6, 0.7, 0, 0, 0.0)
    assert gcs.ack(RECT).result == ACCEPTED
    gcs.mav.command_int_send(1, 100, 0, RECT, 0, 0, 0.6, 0.3, 0.2, 0.7, 0, 0, 0.0)  # x2 < x1
    assert gcs.ack(RECT).result == DENIED
    assert len(got) == 1 and (got[0].x1, got[0].y2) == pytest.approx((0.2, 0.7))


def test_qgc_discovery_requests_get_answers(link: MavLink, gcs: Gcs) -> None:
    for msg_id, mtype in [(mavlink.MAVLINK_MSG_ID_CAMERA_SETTINGS, "CAMERA_SETTINGS"),
                          (mavlink.MAVLINK_MSG_ID_STORAGE_INFORMATION, "STORAGE_INFORMATION"),
                          (mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, "CAMERA_CAPTURE_STATUS"),
                          (mavlink.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, "CAMERA_TRACKING_IMAGE_STATUS")]:
        gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)
        assert gcs.ack(mavlink.MAV_CMD_REQUEST_MESSAGE).result == ACCEPTED
        reply = gcs.recv(mtype)
        assert reply.get_srcComponent() == 100
    assert link.stats.bad_commands == 0
