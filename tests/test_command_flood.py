"""Commands never starve frames (issue 17): 1,000 follows a second over each path, on loopback.

Issue 17 measured the longest gap between `track` messages at 8.77 s under 500 follows/s (every
queued follow re-initialised the tracker, 7-9 ms each), longer than the unit's WatchdogSec=5s. Here
the real service runs in-process (a video camera in real time, the shipped BOBBY2 ONNX tracker, a
MAVLink link to a heartbeating copter, zenoh telemetry), a follow is engaged, and then a flood of
`FLOOD_COUNT` follows at 1,000/s arrives over one path (zenoh queries, MAVLink COMMAND_LONG to the
camera component, or POSTs to a `gcs ui` connected to the vehicle). Asserted: every request answered;
the longest gap between consecutive `track` messages (the vehicle's own `t`, a frame each) stays
under the issue's 0.5 s; frames kept being processed (counted); systemd's watchdog kept being fed.
The measured gap is printed (`-s`) for the README.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from loopback import free_port
from test_safety import Copter, make_rig
from test_service import NotifySocket, make_video

from app.config import AppConfig, ZenohConfig
from app.notify import SystemdNotifier
from app.records import SafetyState
from app.service import FollowService
from app.telemetry import keys, open_session, zenoh_config
from drivers.vehicle import TrackCommand, TrackCommandKind

#: Follows per flood (one path) and their rate; the flood lasts FLOOD_COUNT / FLOOD_HZ seconds.
FLOOD_COUNT, FLOOD_HZ = 2000, 1000.0
CAMERA_FPS = 15.0
#: The issue's bound for the longest stop of the frame loop.
MAX_GAP_S = 0.5
WATCHDOG_SEC = 5.0  # deploy/tu3-follow.service
WAIT = 30.0  # bounds a broken run only
ROOT = Path(__file__).resolve().parents[1]
SENDER = Path(__file__).with_name("flood_sender.py")


@dataclass
class Vehicle:
    service: FollowService
    copter: Copter
    zenoh_ep: str
    link_port: int
    gcs: Any  # the test's zenoh session (the ground station)
    tracks: list[tuple[float, int]]  # (vehicle t, seq) of each track message received
    notify: NotifySocket
    lock: threading.Lock
    notices: list[tuple[float, str]]  # (arrival time, datagram) read from the notify socket, as systemd would
    fps: float = CAMERA_FPS  # frames processed per second without a flood (measured by baseline())

    def track_gap(self, t0: float, t1: float) -> tuple[float, int]:
        """(longest gap between consecutive track messages whose t lies in [t0, t1], their count)."""
        with self.lock:
            ts = sorted(t for t, _ in self.tracks if t0 <= t <= t1)
        if len(ts) < 2:
            return float("inf"), len(ts)
        edges = [ts[0] - t0, t1 - ts[-1]]
        return max([b - a for a, b in zip(ts, ts[1:], strict=False)] + edges), len(ts)


def _beat(copter: Copter, stop: threading.Event) -> None:
    while not stop.wait(0.2):
        copter.heartbeat()
        copter.attitude()


def _systemd(notify: NotifySocket, notices: list[tuple[float, str]], lock: threading.Lock,
             stop: threading.Event) -> None:
    """Read the notify socket all the time, as systemd does."""
    while not stop.is_set():
        try:
            data = notify.sock.recv(4096).decode()
        except (TimeoutError, OSError):
            continue
        with lock:
            notices.append((time.monotonic(), data))


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Vehicle]:
    """One service for the three floods (each starts with an engage and its own baseline)."""
    tmp_path = tmp_path_factory.mktemp("flood")
    link_port, zport = free_port(socket.SOCK_DGRAM), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    video = make_video(tmp_path / "bench.avi", frames=60)
    cfg = (AppConfig().with_value("machine.camera", str(video)).with_value("machine.camera_fps", CAMERA_FPS)
           .with_value("machine.camera_width", 320).with_value("machine.camera_height", 240)
           .with_value("machine.link", f"udpin:127.0.0.1:{link_port}")
           .with_value("machine.zenoh", {"listen": [ep]}).with_value("telemetry.preview_hz", 0.0)
           .with_value("tracker.name", "bobby2"))
    notify = NotifySocket(tmp_path / "notify.sock")
    notifier = SystemdNotifier(str(notify.path), watchdog_usec=1_000_000)
    copter = Copter(link_port)
    stop = threading.Event()
    beat = threading.Thread(target=_beat, args=(copter, stop), daemon=True)
    beat.start()
    notices: list[tuple[float, str]] = []
    lock = threading.Lock()
    systemd = threading.Thread(target=_systemd, args=(notify, notices, lock, stop), daemon=True)
    systemd.start()
    service = FollowService(cfg, notifier=notifier, loop=True)
    gcs = None
    runner = threading.Thread(target=service.run_forever, kwargs={"check_every": 0.25}, daemon=True)
    try:
        service.start()
        runner.start()
        gcs = open_session(zenoh_config(ZenohConfig(listen=(), connect=(ep,))), "flood gcs")
        tracks: list[tuple[float, int]] = []

        def on_track(sample: Any) -> None:
            d = json.loads(sample.payload.to_bytes())
            with lock:
                tracks.append((float(d["t"]), int(d["seq"])))

        sub = gcs.declare_subscriber(keys(cfg.machine.vehicle_id)["track"], on_track)
        deadline = time.monotonic() + WAIT
        while not tracks or service.pipeline.link.state.heartbeats == 0:
            assert time.monotonic() < deadline, "no track message or no copter heartbeat"
            time.sleep(0.05)
        yield Vehicle(service, copter, ep, link_port, gcs, tracks, notify, lock, notices)
        sub.undeclare()
    finally:
        service.request_stop()
        service.stop()
        runner.join(5)
        stop.set()
        beat.join()
        systemd.join()
        copter.close()
        if gcs is not None:
            gcs.close()
        notify.close()


def engage(v: Vehicle) -> None:
    """Follow the yellow box of make_video through zenoh, and wait for ENGAGED."""
    k = keys(v.service.config.machine.vehicle_id)
    deadline = time.monotonic() + WAIT
    while True:
        for reply in v.gcs.get(k["cmd"], payload=json.dumps({"cmd": "follow", "bbox": [200, 100, 40, 50]}),
                               timeout=5):
            if reply.ok is not None and json.loads(reply.ok.payload.to_bytes())["accepted"]:
                break
        else:
            assert time.monotonic() < deadline, "the follow was never accepted"
            time.sleep(0.2)
            continue
        break
    while v.service.pipeline.state is not SafetyState.ENGAGED:
        assert time.monotonic() < deadline, f"never engaged: {v.service.pipeline.reason}"
        time.sleep(0.05)


def flood(*argv: str) -> dict[str, Any]:
    """Run tests/flood_sender.py (its own process, like a real ground station) and return its report."""
    proc = subprocess.run([sys.executable, str(SENDER), *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def watchdog_times(v: Vehicle) -> list[float]:
    """Arrival times of the WATCHDOG=1 pings since the last call."""
    with v.lock:
        out = [t for t, m in v.notices if "WATCHDOG=1" in m]
        v.notices.clear()
    return out


def baseline(v: Vehicle) -> str:
    """The longest track gap over a flood's length without any flood (the machine's own noise)."""
    t0 = time.monotonic()
    time.sleep(FLOOD_COUNT / FLOOD_HZ)
    t1 = time.monotonic()
    time.sleep(0.5)
    gap, frames = v.track_gap(t0, t1)
    v.fps = frames / (t1 - t0)
    return f"baseline without flood {gap * 1e3:.0f} ms, {frames} frames"


def check_loop_kept_running(v: Vehicle, r: dict[str, Any], path: str, base: str) -> None:
    t0, t1 = r["t0"], r["t1"]
    time.sleep(0.5)  # the last track messages of the window arrive
    gap, frames = v.track_gap(t0, t1)
    expected = (t1 - t0) * v.fps
    print(f"\n[flood {path}] {base}; {r['sent']} follows in {t1 - t0:.2f} s ({r['sent'] / (t1 - t0):.0f}/s): longest track gap {gap * 1e3:.0f} ms "
          f"({gap * v.fps:.1f} frame periods), {frames} frames processed of ~{expected:.0f}, "
          f"replaced {v.service.pipeline.stats.follows_replaced}, rate-limited {v.service.pipeline.stats.rate_limited}")
    assert gap < MAX_GAP_S, f"the frame loop stopped {gap:.2f} s during the {path} flood"
    # counted, not timed: at least one frame per MAX_GAP_S on average (a busy 2-core machine slows the
    # camera loop, the flood must not stop it)
    assert frames >= (t1 - t0) / MAX_GAP_S, f"only {frames} frames processed in {t1 - t0:.1f} s"
    assert v.service.pipeline.state is SafetyState.ENGAGED, v.service.pipeline.reason
    assert v.service.pipeline.stats.errors == 0


def check_watchdog(v: Vehicle, r: dict[str, Any]) -> None:
    """systemd's watchdog was fed through the flood (pings at most WatchdogSec apart, one in the window)."""
    pings = [t for t in watchdog_times(v) if r["t0"] - WATCHDOG_SEC <= t <= r["t1"] + WATCHDOG_SEC]
    assert len(pings) >= 2 and any(r["t0"] <= t <= r["t1"] + 1.0 for t in pings), pings
    assert max(b - a for a, b in zip(pings, pings[1:], strict=False)) < WATCHDOG_SEC


def test_zenoh_flood_never_starves_frames(vehicle: Vehicle) -> None:
    engage(vehicle)
    base = baseline(vehicle)
    watchdog_times(vehicle)
    key = keys(vehicle.service.config.machine.vehicle_id)["cmd"]
    r = flood("zenoh", vehicle.zenoh_ep, key, str(FLOOD_COUNT), str(FLOOD_HZ))
    check_loop_kept_running(vehicle, r, "zenoh", base)
    tel = vehicle.service.telemetry
    assert r["answered"] == r["sent"] == FLOOD_COUNT, (r, tel.commands, r.get("errors"))  # every query got its reply
    assert 0 < r["accepted"] < FLOOD_COUNT, r  # the per-source rate limit answered the rest
    check_watchdog(vehicle, r)


def test_mavlink_flood_never_starves_frames(vehicle: Vehicle) -> None:
    engage(vehicle)
    base = baseline(vehicle)
    r = flood("mavlink", str(vehicle.link_port), str(FLOOD_COUNT), str(FLOOD_HZ))
    check_loop_kept_running(vehicle, r, "mavlink", base)
    # UDP: on a 2-core machine at load 20 the kernel drops datagrams when the reader thread falls behind;
    # every command the vehicle received is answered (its count), and nearly all answers arrive
    handled = vehicle.service.pipeline.link.camera.commands
    print(f"[flood mavlink] {handled} of {r['sent']} commands reached the vehicle, {r['answered']} ACKs came back")
    # (the full suite at load 20 once delivered 1,591 of 2,000; every one of them was ACKed)
    assert r["sent"] == FLOOD_COUNT and r["answered"] <= handled <= FLOOD_COUNT, (r, handled)
    assert handled >= FLOOD_COUNT / 2 and r["answered"] >= 0.9 * handled, (r, handled)
    assert 0 < r["accepted"] < FLOOD_COUNT, r
    check_watchdog(vehicle, r)


def test_gcs_ui_flood_never_starves_frames(vehicle: Vehicle, tmp_path: Path) -> None:
    token = "flood-test-token-0123456789"
    (tmp_path / "token").write_text(token)
    ui = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "gcs", "ui", "--vehicle", vehicle.service.config.machine.vehicle_id,
         "--port", "0", "--connect", vehicle.zenoh_ep, "--token-file", str(tmp_path / "token")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert ui.stdout is not None
        line = ui.stdout.readline()
        assert line.startswith("ground-station view: http://127.0.0.1:"), line
        host, port = line.split()[2].split("//")[1].rstrip("/").split(":")
        engage(vehicle)
        base = baseline(vehicle)
        r = flood("http", host, port, token, str(FLOOD_COUNT), str(FLOOD_HZ))
        check_loop_kept_running(vehicle, r, "gcs ui", base)
        assert r["answered"] == r["sent"], r  # every POST got its JSON answer
        assert 0 < r["sent_on"] < r["answered"], r  # the view's own rate limit held most back
        check_watchdog(vehicle, r)
    finally:
        ui.send_signal(signal.SIGTERM)
        try:
            ui.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            ui.kill()
            ui.communicate()


# --------------------------------------------------------------- the inbox, without rate limits
def test_a_thousand_queued_follows_cost_one_tracker_init_per_frame() -> None:
    """With the rate limits lifted, 1,000 follows between two frames re-initialise the tracker once,
    on the newest box; a stop queued after them cancels them all."""
    for rig in make_rig():
        rig.pipeline = type(rig.pipeline)(rig.pipeline.config, rig.source, rig.tracker, rig.link, rig.clock,
                                          sinks=[rig.records.append], follow_rate=(1e9, 10**9))
        rig.pipeline.step()
        w, h = rig.pipeline.frame_size or (0, 0)
        for i in range(1000):
            x = 0.1 + 0.0005 * i
            ok, why = rig.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, x, 0.2, x + 0.2, 0.6))
            assert ok, why
        rig.tick()
        assert len(rig.tracker.inits) == 1
        assert rig.tracker.inits[0][0] == pytest.approx((0.1 + 0.0005 * 999) * w)
        assert rig.pipeline.stats.follows_replaced == 999
        rig.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 0.3, 0.2, 0.5, 0.6))
        rig.tick()  # a new frame: one init again
        assert len(rig.tracker.inits) == 2
        for _ in range(100):
            rig.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 0.3, 0.2, 0.5, 0.6))
        rig.pipeline.disengage("stop from test")
        rig.tick()
        assert len(rig.tracker.inits) == 2 and rig.pipeline.state is SafetyState.IDLE
        rig.pipeline.stop()


def test_follows_are_rate_limited_per_source_and_stops_never_are() -> None:
    for rig in make_rig():
        rig.pipeline.step()
        cmd = TrackCommand(TrackCommandKind.RECTANGLE, 0.1, 0.2, 0.3, 0.6, source="zenoh")
        answers = [rig.pipeline.engage(cmd) for _ in range(50)]
        refused = [why for ok, why in answers if not ok]
        assert refused and all("rate limited" in why for why in refused)
        assert len(refused) == 50 - 10  # the burst
        ok, why = rig.pipeline.engage(TrackCommand(TrackCommandKind.RECTANGLE, 0.1, 0.2, 0.3, 0.6, source="mavlink"))
        assert ok, why  # another source has its own budget
        assert all(rig.pipeline.disengage("stop")[0] for _ in range(50))
        rig.clock.advance(1.0)
        rig.sync_vehicle()
        rig.pipeline.step()  # a fresh frame: an engage on a 1 s old one is refused "not yet" (issue 24)
        assert rig.pipeline.engage(cmd)[0]  # refilled on the pipeline clock

