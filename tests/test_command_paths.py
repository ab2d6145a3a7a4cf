"""Every command path answers every request, cleanly, under the same rules (issue 17), on real transports:
zenoh queries to the vehicle's `cmd` queryable, MAVLink COMMAND_LONG bytes to its camera component,
HTTP POSTs to `gcs ui`. The issue's cases first (each must get an answer, none a traceback, no
sub-minimum box accepted), then hypothesis fuzzing of the same paths; after each request the pipeline
still steps and its state is one of the supervisor's states.
"""

from __future__ import annotations

import http.client
import json
import logging
import socket
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from loopback import mavlink_peer, recv_match
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_command_rules import HOSTILE, command_like
from test_gcs_ui import TOKEN, ScriptedVehicle, live_state, running_vehicle
from test_gcs_ui import _ui as make_ui
from test_safety import H, Rig, W, make_rig
from test_telemetry import ZRig, make_zrig

from app.command_rules import MAX_REASON_CHARS, MIN_BOX_PX
from app.gcs_ui.gate import UNLOCK_RATE
from app.gcs_ui.server import GcsUi
from app.records import SafetyState

PATH_FUZZ = settings(max_examples=40, deadline=None,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def assert_consistent(rig: Rig) -> None:
    """The pipeline still steps, its state is a supervisor state, and any init box obeys the minimum."""
    rig.tick()
    assert rig.pipeline.state in SafetyState
    assert rig.pipeline.stats.errors == 0
    for _, _, w, h in rig.tracker.inits:
        assert w >= MIN_BOX_PX - 1e-6 and h >= MIN_BOX_PX - 1e-6, rig.tracker.inits


# ------------------------------------------------------------------------------------------- zenoh
@pytest.fixture
def z() -> Iterator[ZRig]:
    yield from make_zrig()


ZENOH_CASES = {
    **{k: v for k, v in HOSTILE.items() if k != "huge_string"},
    "huge_string": b'{"cmd": "' + b"x" * 2_500_000 + b'"}',
    "sub_pixel_bbox": b'{"cmd": "follow", "bbox": [100, 100, 0.5, 0.5]}',
    "bbox_3px": b'{"cmd": "follow", "bbox": [100, 100, 3, 3]}',
    "far_outside_bbox": b'{"cmd": "follow", "bbox": [5000, 5000, 80, 60]}',
    "set_not_a_key": b'{"cmd": "set", "key": "x.y", "value": 1}',
    "set_deep_value": b'{"cmd": "set", "key": "controller.yaw_kp", "value": [[[[[[[1]]]]]]]}',
}


def test_zenoh_issue_cases_each_get_one_short_refusal_and_little_log(
        z: ZRig, caplog: pytest.LogCaptureFixture) -> None:
    z.rig.pipeline.step()  # a frame, so follows are judged on their geometry
    caplog.set_level(logging.INFO)
    silent, accepted = [], []
    for name, payload in ZENOH_CASES.items():
        try:
            reply = z.query(payload)
        except AssertionError:
            silent.append(name)
            continue
        if reply["accepted"]:
            accepted.append(name)
        assert len(reply["reason"]) <= MAX_REASON_CHARS, (name, reply["reason"][:300])
    assert silent == [] and accepted == []
    logged = sum(len(r.getMessage()) for r in caplog.records)
    assert logged < 20_000, f"{logged} characters of log for {len(ZENOH_CASES)} payloads"
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"
    assert_consistent(z.rig)
    # the good command still works after all that
    z.rig.tracker.box = (300.0, 110.0, 60.0, 60.0)
    ok = z.query(b'{"cmd": "follow", "bbox": [300, 110, 60, 60]}')
    assert ok["accepted"], ok


@PATH_FUZZ
@given(payload=st.one_of(command_like.map(lambda d: json.dumps(d).encode()), st.binary(max_size=200)))
def test_fuzz_zenoh_every_query_is_answered_and_the_pipeline_stays_consistent(z: ZRig, payload: bytes) -> None:
    if z.rig.pipeline.frame_size is None:
        z.rig.pipeline.step()
    reply = z.query(payload)
    assert isinstance(reply["accepted"], bool) and isinstance(reply["reason"], str)
    assert len(reply["reason"]) <= MAX_REASON_CHARS
    assert_consistent(z.rig)


# ----------------------------------------------------------------------------------------- MAVLink
RECT, POINT, STOP = (mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE, mavlink.MAV_CMD_CAMERA_TRACK_POINT,
                     mavlink.MAV_CMD_CAMERA_STOP_TRACKING)


class MavGcs:
    """QGroundControl's side: COMMAND_LONG to the camera component (1, 100), one ACK awaited per command."""

    def __init__(self, rig: Rig) -> None:
        addr = rig.link.local_address
        assert addr is not None
        self.conn: Any = mavlink_peer(addr[1], 255, 190)
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, command: int, params: tuple[float, ...]) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 100, command, 0, *p)
        ack = recv_match(self.conn, "COMMAND_ACK", lambda m: m.command == command, timeout=10.0)
        return None if ack is None else int(ack.result)


@pytest.fixture
def mrig() -> Iterator[tuple[Rig, MavGcs]]:
    for rig in make_rig():
        rig.pipeline.attach_link_handlers()
        rig.pipeline.step()
        g = MavGcs(rig)
        try:
            yield rig, g
        finally:
            g.conn.close()


def test_mavlink_sub_pixel_and_sub_minimum_rectangles_are_denied(mrig: tuple[Rig, MavGcs]) -> None:
    rig, g = mrig
    px = 1.0 / W
    cases = [
        (RECT, (0.3, 0.3, 0.3000001, 0.3000001)),  # issue 17: was ACCEPTED and followed a 1x1 px box
        (RECT, (0.3, 0.3, 0.3 + 3 * px, 0.3 + 0.2)),
        (POINT, (0.5, 0.5, 0.001)),
        (RECT, (float("nan"), 0.1, 0.2, 0.2)),
        (RECT, (0.1, 0.1, float("inf"), 0.2)),
    ]
    for command, params in cases:
        assert g.command(command, params) == mavlink.MAV_RESULT_DENIED, params
    assert g.command(RECT, (0.3, 0.3, 0.3 + 5 * px, 0.3 + 5.0 / H)) == mavlink.MAV_RESULT_ACCEPTED
    rig.tick()
    assert rig.tracker.inits and rig.tracker.inits[-1][2] >= MIN_BOX_PX


unit = st.floats(-0.125, 1.125, width=32) | st.sampled_from([0.0, 1.0, 0.3, 0.3000001, float("nan"), float("inf"),
                                                         -float("inf"), 1e-45, 3.4e38])


@PATH_FUZZ
@given(command=st.sampled_from([RECT, RECT, POINT, STOP]), params=st.tuples(unit, unit, unit, unit))
def test_fuzz_mavlink_parameters_are_acked_and_accepted_boxes_obey_the_minimum(
        mrig: tuple[Rig, MavGcs], command: int, params: tuple[float, ...]) -> None:
    rig, g = mrig
    rig.clock.advance(0.2)  # the follow rate limit refills (pipeline clock)
    result = g.command(command, params)
    assert result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED), (
        command, params, result)
    if result == mavlink.MAV_RESULT_ACCEPTED and command == RECT:
        x1, y1, x2, y2 = params
        assert (x2 - x1) * W >= MIN_BOX_PX - 1e-3 and (y2 - y1) * H >= MIN_BOX_PX - 1e-3
    assert_consistent(rig)


# ------------------------------------------------------------------------------------------- gcs ui
vehicle = pytest.fixture(running_vehicle, name="vehicle")


@pytest.fixture
def ui(vehicle: ScriptedVehicle) -> Iterator[GcsUi]:
    yield from make_ui(vehicle, max_connections=8, socket_timeout=2.0)


def address(ui: GcsUi) -> tuple[str, int]:
    host, port = ui.url.split("//")[1].rstrip("/").split(":")
    return host, int(port)


def post(ui: GcsUi, path: str, body: bytes) -> tuple[int, Any]:
    """One POST on its own connection: (status, decoded JSON). A dropped connection fails the test."""
    conn = http.client.HTTPConnection(*address(ui), timeout=10)
    try:
        conn.request("POST", path, body=body, headers={"Content-Type": "application/json"})
        r = conn.getresponse()
        return r.status, json.loads(r.read())
    finally:
        conn.close()


def test_gcs_ui_issue_cases_are_answered_without_a_traceback(ui: GcsUi, caplog: pytest.LogCaptureFixture) -> None:
    live_state(ui)
    session = post(ui, "/api/unlock", json.dumps({"token": TOKEN}).encode())[1]["session"]
    cases = {
        "deep_json": b"[" * 2000 + b"]" * 2000,
        "deep_in_command": b'{"cmd": "follow", "bbox": ' + b"[" * 1000 + b"]" * 1000 + b"}",
        "non_ascii_session": json.dumps({"cmd": "stop", "session": "s\u00e9ance-\u2603"}).encode(),
        "surrogate_session": b'{"cmd": "stop", "session": "\\udcff"}',
        "digits_1000": b'{"cmd": "follow", "bbox": [' + b"7" * 1000 + b', 1, 50, 50], "session": "x"}',
        "non_ascii_token": json.dumps({"token": "\u00fc" * 20}).encode(),
        "sub_minimum_box": json.dumps({"cmd": "follow", "bbox": [10, 10, 3, 3], "session": session,
                                       "epoch": live_state(ui)["epoch"], "frame_size": [640, 360]}).encode(),
    }
    for name, body in cases.items():
        path = "/api/unlock" if "token" in name else "/api/cmd"
        status, reply = post(ui, path, body)
        assert status in (200, 400, 403), (name, status, reply)
        assert reply.get("accepted") is not True and len(reply.get("reason", "")) <= MAX_REASON_CHARS, (name, reply)
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"


def test_gcs_ui_throttles_unlocks_caps_connections_and_times_out_idle_ones(ui: GcsUi) -> None:
    codes = [post(ui, "/api/unlock", b'{"token": "wrong-wrong-wrong-wrong"}')[0] for _ in range(40)]
    burst = int(UNLOCK_RATE[1])
    assert codes[:burst] == [403] * burst and codes.count(429) >= 40 - burst - 2 * int(UNLOCK_RATE[0]) - 1
    before = threading.active_count()
    idle = [socket.create_connection(address(ui)) for _ in range(30)]
    try:
        assert threading.active_count() - before <= ui.config.max_connections + ui.config.reserved_for_stop + 2
        # the idle ones time out (socket_timeout 2 s); then the view answers again
        for s in idle:
            s.settimeout(20)
            assert s.recv(1024) in (b"", b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\n"
                                         b"Connection: close\r\n\r\n")
        status, _ = post(ui, "/api/cmd", b'{"cmd": "stop"}')
        assert status == 200
    finally:
        for s in idle:
            s.close()


@PATH_FUZZ
@given(body=st.one_of(command_like.map(lambda d: json.dumps(d).encode()), st.binary(min_size=1, max_size=200)),
       path=st.sampled_from(["/api/cmd", "/api/unlock", "/api/nope"]))
def test_fuzz_gcs_ui_post_bodies_get_a_json_answer(ui: GcsUi, body: bytes, path: str) -> None:
    status, reply = post(ui, path, body)
    assert status in (200, 400, 403, 404, 429), (status, reply)
    assert isinstance(reply, dict) and len(str(reply.get("reason", ""))) <= MAX_REASON_CHARS
    if path == "/api/cmd" and status == 200:
        assert reply["accepted"] is False and reply["sent"] is False  # never unlocked: nothing reaches the vehicle
