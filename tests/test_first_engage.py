"""The first engage from a ground station that behaves as QGroundControl does (issue 24).

Against ArduCopter SITL, a client that waits for the camera heartbeat of (1, 100), asks
CAMERA_INFORMATION and then sends MAV_CMD_CAMERA_TRACK_RECTANGLE got MAV_RESULT_DENIED ("no camera
frame yet") 80 ms before the service's first frame, 3 runs of 3: the camera component was advertised
while the service was still starting. Here the real `FollowService` builds its own MAVLink link
(`udpin:` on loopback); an autopilot stand-in heartbeats GUIDED + armed at it and routes a ground
station's messages both ways as ArduPilot does; the camera's first frame comes late. Real MAVLink
bytes, real threads; waits are bounded, nothing asserts on a duration.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from loopback import free_port
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav
from test_safety import ScriptedTracker
from test_service import RecordingNotifier

from app.config import AppConfig
from app.records import CycleRecord
from app.service import FollowService
from drivers.clock import MonotonicClock
from drivers.frames import Frame, SourceStats

W, H = 480, 270
GUIDED, LOITER = 4, 5
WAIT = 30.0  # real seconds: an upper bound on a loaded machine, not a measured time
TRACK_RECTANGLE = mav.MAV_CMD_CAMERA_TRACK_RECTANGLE
BOX = (0.55, 0.35, 0.7, 0.6)  # right of centre: the follow turns clockwise


class LateCamera:
    """A 30 fps camera whose first frame comes `first_after` s after open() (a camera still warming up
    while the service is already up), then one frame every 1/30 s of real time."""

    def __init__(self, first_after: float = 1.5) -> None:
        self.first_after = first_after
        self.seq = 0
        self.image = np.full((H, W, 3), 90, np.uint8)
        self._next = float("inf")

    def open(self) -> None:
        self._next = time.monotonic() + self.first_after

    def close(self) -> None: ...

    @property
    def stats(self) -> SourceStats:
        return SourceStats(frames=self.seq)

    def read(self) -> Frame | None:
        now = time.monotonic()
        if now < self._next:
            return None
        self._next = max(self._next + 1 / 30, now)
        self.seq += 1
        return Frame(self.image, now, self.seq)


@dataclass
class Autopilot:
    """ArduCopter as the app and a ground station see it: heartbeats (mode settable) to the app, and a
    router that passes the app's messages to the ground station and the ground station's to the app."""

    app_port: int
    mode: int = GUIDED
    setpoints: list[tuple[float, Any]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> int:
        self.app = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.app_port}", source_system=1,
                                              source_component=1, dialect="ardupilotmega")
        self.app.mav = mav.MAVLink(self.app, srcSystem=1, srcComponent=1)
        self.gcs_side = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1,
                                                   dialect="ardupilotmega")
        self.lock = threading.Lock()
        self.threads = [threading.Thread(target=f, daemon=True) for f in (self._beat, self._from_app, self._from_gcs)]
        for t in self.threads:
            t.start()
        return int(self.gcs_side.port.getsockname()[1])

    def stop(self) -> None:
        self._stop.set()
        for t in self.threads:
            t.join(2.0)
        self.app.close()
        self.gcs_side.close()

    def _beat(self) -> None:
        while not self._stop.wait(0.2):
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
            with self.lock:
                self.app.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
                                            mav.MAV_STATE_ACTIVE)
                self.app.mav.attitude_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _from_app(self) -> None:
        while not self._stop.is_set():
            msg = self.app.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.setpoints.append((time.monotonic(), msg))
            self.gcs_side.write(msg.get_msgbuf())  # ArduPilot forwards a companion's messages

    def _from_gcs(self) -> None:
        while not self._stop.is_set():
            msg = self.gcs_side.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() != "BAD_DATA":
                with self.lock:
                    self.app.write(msg.get_msgbuf())


class QgcLikeClient:
    """A ground station on the autopilot's GCS port: heartbeats as MAV_TYPE_GCS, sends COMMAND_LONGs to
    the camera component and keeps everything it receives."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
                                               dialect="ardupilotmega")
        self.conn.mav = mav.MAVLink(self.conn, srcSystem=255, srcComponent=190)
        self.received: list[tuple[float, Any]] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    def _read(self) -> None:
        n = 0
        while not self._stop.is_set():
            n += 1
            if n % 10 == 1:  # a GCS heartbeat now and then opens the route (udpout sends first)
                self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() != "BAD_DATA":
                with self._cond:
                    self.received.append((time.monotonic(), msg))
                    self._cond.notify_all()

    def mark(self) -> int:
        with self._cond:
            return len(self.received)

    def wait_for(self, pred: Any, start: int = 0, what: str = "message") -> Any:
        deadline = time.monotonic() + WAIT
        with self._cond:
            while True:
                for _, m in self.received[start:]:
                    if pred(m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"the ground station never got the {what}")
                self._cond.wait(left)

    def command(self, command: int, *params: float) -> Any:
        """COMMAND_LONG to the camera (1, 100); returns its COMMAND_ACK."""
        start = self.mark()
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, mav.MAV_COMP_ID_CAMERA, command, 0, *p)
        return self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, start,
                             f"COMMAND_ACK of {command}")

    def texts(self, start: int = 0) -> list[tuple[int, str]]:
        """(severity, text) of every whole STATUSTEXT since `start`, chunk groups joined as QGC does."""
        with self._cond:
            msgs = [m for _, m in self.received[start:] if m.get_type() == "STATUSTEXT"]
        out: list[tuple[int, str]] = []
        groups: dict[int, list[bytes]] = {}
        for m in msgs:  # the chunking rule of tests/test_rhythm.py's _reassemble; a group still arriving waits
            raw = bytes(m.text, "utf-8") if isinstance(m.text, str) else bytes(m.text)
            if m.id == 0:
                out.append((m.severity, raw.decode("utf-8", "replace")))
                continue
            parts = groups.setdefault(m.id, [])
            parts.append(raw[:50])
            if len(raw) < 50:
                out.append((m.severity, b"".join(groups.pop(m.id)).decode("utf-8", "replace")))
        return out

    def wait_text(self, pred: Any, start: int, what: str) -> tuple[int, str]:
        deadline = time.monotonic() + WAIT
        while True:
            for sev, text in self.texts(start):
                if pred(text):
                    return sev, text
            if time.monotonic() > deadline:
                raise AssertionError(f"the ground station never got the {what}: {self.texts(start)}")
            time.sleep(0.02)

    def camera_heartbeats(self) -> int:
        with self._cond:
            return sum(1 for _, m in self.received if m.get_type() == "HEARTBEAT"
                       and m.get_srcComponent() == mav.MAV_COMP_ID_CAMERA)


@dataclass
class Bench:
    service: FollowService
    autopilot: Autopilot
    gcs: QgcLikeClient
    records: list[CycleRecord]
    camera: LateCamera


@pytest.fixture
def bench() -> Iterator[Bench]:
    port = free_port(socket.SOCK_DGRAM)
    cfg = (AppConfig().with_value("telemetry.enabled", False)
           .with_value("machine.link", f"udpin:127.0.0.1:{port}")
           .with_value("machine.camera_width", W).with_value("machine.camera_height", H))
    camera = LateCamera()
    tracker = ScriptedTracker()
    tracker.box = (BOX[0] * W, BOX[1] * H, (BOX[2] - BOX[0]) * W, (BOX[3] - BOX[1]) * H)
    service = FollowService(cfg, MonotonicClock(), RecordingNotifier(), source=camera, tracker=tracker)
    autopilot = Autopilot(port)
    gcs_port = autopilot.start()
    gcs = QgcLikeClient(gcs_port)
    records: list[CycleRecord] = []
    try:
        service.start(run_pipeline=False)
        service.pipeline.add_sink(records.append)
        service.pipeline.start()
        yield Bench(service, autopilot, gcs, records, camera)
    finally:
        service.stop()
        gcs.close()
        autopilot.stop()


def is_camera_heartbeat(m: Any) -> bool:
    return bool(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == mav.MAV_COMP_ID_CAMERA)


def test_qgc_engaging_as_soon_as_the_camera_appears_is_accepted_and_setpoints_follow(bench: Bench) -> None:
    gcs = bench.gcs
    # Before the first frame the companion (191) is heard but the camera (100) is not, and a command
    # sent to it anyway is answered "not yet" with the reason, also as a STATUSTEXT.
    gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == mav.MAV_COMP_ID_ONBOARD_COMPUTER,
                 what="companion heartbeat")
    if bench.service.pipeline.stats.frames == 0:
        early = gcs.mark()
        ack = gcs.command(TRACK_RECTANGLE, *BOX)
        if bench.service.pipeline.stats.frames == 0 or ack.result != mav.MAV_RESULT_ACCEPTED:
            assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED, ack
            gcs.wait_text(lambda t: "not ready" in t, early, "refusal text")
            bench.service.pipeline.disengage("test: start over")
    # QGroundControl: camera heartbeat -> CAMERA_INFORMATION -> TRACK_RECTANGLE at once.
    gcs.wait_for(is_camera_heartbeat, what="camera heartbeat (1, 100)")
    assert bench.service.pipeline.stats.frames >= 1  # advertised only once a frame was in
    start = gcs.mark()
    ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_CAMERA_INFORMATION))
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    info = gcs.wait_for(lambda m: m.get_type() == "CAMERA_INFORMATION", start, "CAMERA_INFORMATION")
    assert info.flags & 1536 == 1536 and (info.resolution_h, info.resolution_v) == (W, H)
    n_records = len(bench.records)
    frames_at_ack = bench.service.pipeline.stats.frames
    ack = gcs.command(TRACK_RECTANGLE, *BOX)
    assert ack.result == mav.MAV_RESULT_ACCEPTED, (ack, gcs.texts())
    t_ack = time.monotonic()
    # Setpoints follow: the first motion setpoint goes out on the frame that applied the engage or the next.
    deadline = time.monotonic() + WAIT
    while not any(r.setpoint is not None and r.setpoint.yaw_rate > 0 for r in bench.records[n_records:]):
        assert time.monotonic() < deadline, "no setpoint after the engage"
        time.sleep(0.01)
    frame_records = [r for r in bench.records[n_records:] if r.seq is not None]
    first = next(i for i, r in enumerate(frame_records) if r.setpoint is not None and r.setpoint.yaw_rate > 0)
    assert first <= 2, [(r.state.value, r.setpoint) for r in frame_records[:first + 1]]
    deadline = time.monotonic() + WAIT
    while not any(m.yaw_rate > 0 for _, m in list(bench.autopilot.setpoints)):
        assert time.monotonic() < deadline, "the autopilot never received a motion setpoint"
        time.sleep(0.01)
    t_sp = next(t for t, m in list(bench.autopilot.setpoints) if m.yaw_rate > 0)
    print(f"\n[first engage] camera heartbeat after {bench.camera.seq} frames; ACK -> first motion setpoint at the "
          f"autopilot {1e3 * (t_sp - t_ack):.0f} ms ({bench.service.pipeline.stats.frames - frames_at_ack} frames "
          f"processed since the ACK)")


def test_an_engage_the_vehicle_cannot_serve_yet_is_temporarily_rejected_with_the_reason(bench: Bench) -> None:
    gcs = bench.gcs
    gcs.wait_for(is_camera_heartbeat, what="camera heartbeat (1, 100)")
    bench.autopilot.mode = LOITER
    deadline = time.monotonic() + WAIT
    while bench.service.pipeline.link.state.mode != "LOITER":
        assert time.monotonic() < deadline
        time.sleep(0.02)
    start = gcs.mark()
    ack = gcs.command(TRACK_RECTANGLE, *BOX)
    assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED, ack  # not DENIED: it works once in GUIDED
    severity, text = gcs.wait_text(lambda t: "LOITER" in t, start, "refusal text")
    assert text.startswith("TU3 refused TRACK_RECTANGLE (not yet): cannot follow: vehicle in LOITER"), text
    assert severity == mav.MAV_SEVERITY_WARNING
    # A box that can never work is DENIED, with its reason too.
    start = gcs.mark()
    ack = gcs.command(TRACK_RECTANGLE, 0.5, 0.5, 0.501, 0.501)
    assert ack.result == mav.MAV_RESULT_DENIED
    gcs.wait_text(lambda t: t.startswith("TU3 refused TRACK_RECTANGLE: box"), start, "DENIED text")
    bench.autopilot.mode = GUIDED
    deadline = time.monotonic() + WAIT
    while bench.service.pipeline.link.state.mode != "GUIDED":
        assert time.monotonic() < deadline
        time.sleep(0.02)
    assert gcs.command(TRACK_RECTANGLE, *BOX).result == mav.MAV_RESULT_ACCEPTED
