"""`tu3-follow run`: the whole service as a subprocess (systemd notify socket, real MAVLink, real zenoh),
and in-process checks of READY / WATCHDOG / STATUS and start-up failures."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from loopback import free_port
from test_safety import Copter, Rig, make_rig

from app.cli import main
from app.config import AppConfig
from app.records import SafetyState
from app.service import FollowService

ROOT = Path(__file__).resolve().parents[1]
WAIT = 60.0  # real seconds, an upper bound: the subprocess imports OpenCV, onnxruntime and zenoh first


class NotifySocket:
    """A systemd stand-in: a unix datagram socket that collects sd_notify messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []

    def wait_for(self, needle: str) -> str:
        deadline = time.monotonic() + WAIT
        for m in self.messages:
            if needle in m:
                return m
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            self.messages.append(data)
            if needle in data:
                return data
        raise AssertionError(f"no sd_notify message with {needle!r}; got {self.messages}")

    def close(self) -> None:
        self.sock.close()


def make_video(path: Path, frames: int = 40) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (320, 240))
    assert writer.isOpened(), "OpenCV cannot write MJPG AVI here"
    for i in range(frames):
        img = np.full((240, 320, 3), 60, np.uint8)
        cv2.rectangle(img, (200 + i % 5, 100), (240 + i % 5, 150), (20, 200, 240), -1)
        writer.write(img)
    writer.release()
    return path


@pytest.fixture
def copter_port() -> Iterator[tuple[Copter, int]]:
    port = free_port(socket.SOCK_DGRAM)
    copter = Copter(port)
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.2):
            copter.heartbeat()
            copter.attitude()

    t = threading.Thread(target=beat, daemon=True)
    t.start()
    yield copter, port
    stop.set()
    t.join()
    copter.close()


@pytest.mark.slow
def test_run_subprocess_ready_follow_watchdog_and_sigterm_stops_commanding(
        tmp_path: Path, copter_port: tuple[Copter, int], capsys: pytest.CaptureFixture[str]) -> None:
    copter, port = copter_port
    zport = free_port()
    video = make_video(tmp_path / "bench.avi")
    config = tmp_path / "vehicle.toml"
    config.write_text(f'[machine]\nvehicle_id = "bench-1"\n[machine.zenoh]\nlisten = ["tcp/127.0.0.1:{zport}"]\n'
                      '[telemetry]\npreview_hz = 0.0\n')
    notify = NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "1000000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "run", "--config", str(config), "--camera", str(video), "--loop",
         "--tracker", "null", "--link", f"udpin:127.0.0.1:{port}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        notify.wait_for("READY=1")
        notify.wait_for("WATCHDOG=1")  # frames are flowing
        # the service's link learns the copter's address from its heartbeats; follow a box right of centre
        deadline = time.monotonic() + WAIT
        while True:
            rc = main(["gcs", "follow", "--bbox", "200,100,40,50", "--vehicle", "bench-1",
                       "--connect", f"tcp/127.0.0.1:{zport}"])
            if rc == 0:
                break
            assert time.monotonic() < deadline, capsys.readouterr()
            time.sleep(0.2)
        moving = copter.wait_for(lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.yaw_rate > 0)
        assert moving.yaw_rate <= AppConfig().controller.max_yaw_rate + 1e-6
        notify.wait_for("ENGAGED")
        mark = copter.mark()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=WAIT)
        assert proc.returncode == 0, out
        notify.wait_for("STOPPING=1")
        zero = copter.wait_for(lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.vx == 0
                               and m.yaw_rate == 0, mark)
        assert zero is not None
        sps = copter.setpoints(mark)
        assert sps and sps[-1].vx == 0 and sps[-1].yaw_rate == 0  # the last word was "stop"
    except AssertionError as exc:
        if proc.poll() is None:
            proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"{exc}\n--- service output ---\n{out}") from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        notify.close()


class RecordingNotifier:
    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def ready(self, status: str | None = None) -> bool:
        self.calls.append(("ready", status or ""))
        return True

    def status(self, text: str) -> bool:
        self.calls.append(("status", text))
        return True

    def watchdog(self) -> bool:
        self.calls.append(("watchdog", ""))
        return True

    def stopping(self, status: str | None = None) -> bool:
        self.calls.append(("stopping", status or ""))
        return True

    def watchdog_interval(self) -> float | None:
        return 1.0

    def count(self, kind: str) -> int:
        return sum(1 for k, _ in self.calls if k == kind)


@pytest.fixture
def served() -> Iterator[tuple[Rig, FollowService, RecordingNotifier]]:
    cfg = AppConfig().with_value("telemetry.enabled", False)
    for rig in make_rig(cfg):
        notifier = RecordingNotifier()
        service = FollowService(cfg, rig.clock, notifier, source=rig.source, tracker=rig.tracker, link=rig.link)
        service.start(run_pipeline=False)
        try:
            yield rig, service, notifier
        finally:
            service.stop()


def test_ready_after_parts_are_up_and_watchdog_only_while_frames_flow(
        served: tuple[Rig, FollowService, RecordingNotifier]) -> None:
    rig, service, notifier = served
    assert notifier.count("ready") == 1 and notifier.calls[-1][0] == "ready"
    assert not service.check_health()  # no frame processed yet: no watchdog ping
    service.pipeline.step()
    assert service.check_health() and notifier.count("watchdog") == 1
    rig.source.stall = True
    rig.clock.advance(0.1)
    service.pipeline.step()
    assert not service.check_health() and notifier.count("watchdog") == 1
    assert "no new frames" in notifier.calls[-1][1]


def test_status_follows_the_state_and_stop_sends_zero(served: tuple[Rig, FollowService, RecordingNotifier]) -> None:
    rig, service, notifier = served
    service.pipeline.step()
    assert service.pipeline.engage(_right())[0]
    for _ in range(5):
        rig.clock.advance(1 / 30)
        service.pipeline.step()
    assert service.pipeline.state is SafetyState.ENGAGED
    assert any(k == "status" and text.startswith("ENGAGED") for k, text in notifier.calls)
    mark = rig.flush()
    service.stop()
    assert notifier.count("stopping") == 1
    end = rig.flush()
    sps = rig.copter.setpoints(mark, end)
    assert sps and sps[-1].vx == 0 and sps[-1].yaw_rate == 0


def _right() -> Any:
    from drivers.vehicle import TrackCommand, TrackCommandKind

    return TrackCommand(TrackCommandKind.RECTANGLE, 0.6, 0.4, 0.7, 0.6)


def test_start_up_failures_name_the_part(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety]\nmax_frame_age = -1\n")
    assert main(["run", "--config", str(bad)]) == 2
    assert "safety.max_frame_age: must be in (0, 10], got -1" in capsys.readouterr().err
    assert main(["run", "--camera", str(tmp_path / "nothing"), "--no-telemetry"]) == 1
    assert "camera" in capsys.readouterr().err
    video = make_video(tmp_path / "v.avi", 5)
    with pytest.raises(SystemExit) as exc:  # an unknown tracker is refused before anything starts
        main(["run", "--camera", str(video), "--tracker", "no-such", "--no-telemetry"])
    assert exc.value.code == 2
    assert "unknown tracker 'no-such'" in capsys.readouterr().err


def test_doctor_reports_each_part(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    video = make_video(tmp_path / "v.avi", 5)
    port = free_port(socket.SOCK_DGRAM)
    rc = main(["doctor", "--camera", str(video), "--tracker", "null", "--link", f"udpin:127.0.0.1:{port}",
               "--timeout", "0.3", "--skip", "zenoh"])
    out = capsys.readouterr().out
    assert rc == 1  # nobody heartbeats on that port
    assert "OK   camera" in out and "320x240" in out and "OK   model" in out
    assert "FAIL link" in out and "no heartbeat" in out


def test_record_dir_records_the_flight(tmp_path: Path) -> None:
    """The service builds its pipeline on the recorder's parts: every setpoint the supervisor sends (the
    copter counts them on the wire), including the final zero at stop, is in the record."""
    import json

    from pymavlink import mavutil
    from test_safety import DT, H, W

    from drivers.vehicle import TrackCommand, TrackCommandKind

    cfg = AppConfig().with_value("telemetry.enabled", False).with_value("machine.record_dir", str(tmp_path))
    for rig in make_rig(cfg):
        service = FollowService(cfg, rig.clock, RecordingNotifier(), source=rig.source, tracker=rig.tracker,
                                link=rig.link)
        service.start(run_pipeline=False)
        assert service.recorder is not None
        mark = rig.copter.mark()
        rig.tracker.box = (300.0, 110.0, 60.0, 60.0)
        service.pipeline.step()
        ok, why = service.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 300 / W, 110 / H, 360 / W,
                                                       170 / H))
        assert ok, why
        for _ in range(8):
            rig.clock.advance(DT)
            if rig.link.state.heartbeat_age(rig.clock.now()) > 0.5:
                rig.sync_vehicle()
            service.pipeline.step()
        assert service.pipeline.state is SafetyState.ENGAGED
        service.stop()  # the zero setpoint, then the recorder is closed
        on_wire = rig.copter.setpoints(mark, rig.flush())
        flights = list(tmp_path.glob("*/steps.jsonl"))
        assert len(flights) == 1
        steps = [json.loads(line) for line in flights[0].read_text().splitlines()]
        assert [s["seq"] for s in steps] == list(range(1, 10))
        sent = [sp for s in steps for sp in s.get("sent", [])]
        assert len(sent) == len(on_wire) >= 3 and sent[-1]["type"] == "stop"  # one per frame, then the zero
        assert len((flights[0].parent / "cycles.jsonl").read_text().splitlines()) == 9
        # link.tlog holds what we sent too, readable by pymavlink: the same setpoints as on the wire.
        tlog = mavutil.mavlink_connection(str(flights[0].parent / "link.tlog"))
        logged = []
        while (m := tlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
            logged.append(m)
        tlog.close()
        assert [m.get_msgbuf() for m in logged] == [m.get_msgbuf() for m in on_wire]


def test_command_line_overrides() -> None:
    import argparse

    from app.service import add_arguments, apply_overrides

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--camera", "clip/", "--link", "udpin:0.0.0.0:14550", "--tracker", "nano",
                              "--connect", "tcp/10.0.0.2:7447", "--zenoh-mode", "client", "--no-telemetry"])
    cfg = apply_overrides(AppConfig(), args)
    assert cfg.machine.camera == "clip/" and cfg.machine.link == "udpin:0.0.0.0:14550"
    assert cfg.tracker.name == "nano" and not cfg.telemetry.enabled
    assert cfg.machine.zenoh.connect == ("tcp/10.0.0.2:7447",) and cfg.machine.zenoh.mode == "client"
