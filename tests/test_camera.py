"""The V4L2 camera's grabber, freshness, drop counting and reconnect, on real OpenCV captures of files.

No /dev/video exists here: the capture factory is injected (cv2.VideoCapture on an MJPG AVI written
with cv2.VideoWriter), so only the V4L2 property calls in `open_v4l2` go untested. A gated capture
lets a test decide exactly how many frames the "camera" delivers, so no assertion depends on timing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from loopback import wait_until

from drivers.camera import CameraConfig, V4L2Camera, describe_device, probe_camera
from drivers.clock import ManualClock, MonotonicClock
from drivers.errors import CameraError
from drivers.frames import FrameSourceError

W, H, N = 160, 120, 24


def frame_value(i: int) -> int:
    return 8 * (i % 30) + 4


def decode_index(img: np.ndarray) -> int:
    """Which file frame an image is (frames are uniform grey levels 8 i + 4, robust to JPEG)."""
    return int(round((float(img.mean()) - 4) / 8))


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cam") / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (W, H))
    assert writer.isOpened()
    for i in range(N):
        writer.write(np.full((H, W, 3), frame_value(i), np.uint8))
    writer.release()
    return path


class GatedCapture:
    """A real file capture whose read() waits for a ticket, so the test decides when frames arrive."""

    def __init__(self, path: Path, fail_after: int | None = None) -> None:
        self.cap = cv2.VideoCapture(str(path))
        self.tickets = threading.Semaphore(0)
        self.shutdown = threading.Event()
        self.reads = 0
        self.fail_after = fail_after
        self.gated = False  # the first read (inside open()) is free

    def isOpened(self) -> bool:
        return bool(self.cap.isOpened())

    def read(self) -> tuple[bool, Any]:
        if self.gated:
            while not self.tickets.acquire(timeout=0.02):
                if self.shutdown.is_set():
                    return False, None
        self.gated = True
        self.reads += 1
        if self.fail_after is not None and self.reads > self.fail_after:
            return False, None
        return self.cap.read()

    def get(self, prop: int) -> float:
        return float(self.cap.get(prop))

    def release(self) -> None:
        self.shutdown.set()
        self.cap.release()


WAIT = 5.0  # real seconds for the grabber thread to catch up: an upper bound, not a measured time


def config(**kw: Any) -> CameraConfig:
    base: dict[str, Any] = {"device": "/dev/video-test", "width": W, "height": H, "reconnect_min_s": 0.01,
                            "reconnect_max_s": 0.04}
    base.update(kw)
    return CameraConfig(**base)


@pytest.fixture
def gated(video: Path) -> Iterator[tuple[V4L2Camera, list[GatedCapture], ManualClock]]:
    caps: list[GatedCapture] = []

    def factory(cfg: CameraConfig) -> GatedCapture:
        caps.append(GatedCapture(video))
        return caps[-1]

    clock = ManualClock(10.0)
    cam = V4L2Camera(config(), clock, factory)
    cam.open()
    yield cam, caps, clock
    for c in caps:
        c.shutdown.set()
    cam.close()


def test_newest_frame_only_and_drops_counted(gated: tuple[V4L2Camera, list[GatedCapture], ManualClock]) -> None:
    cam, caps, clock = gated
    assert cam.stats.frames == 1  # open() waited for a first frame
    for _ in range(5):
        caps[0].tickets.release()
    assert wait_until(lambda: cam.stats.frames == 6, timeout=WAIT)
    f = cam.read()
    assert f is not None and f.seq == 6 and decode_index(f.image) == 5  # the newest, not the oldest
    assert cam.stats.dropped == 5  # frames 1..5 were replaced before anyone read them
    assert cam.read(timeout=0.01) is None  # each frame is handed out once
    caps[0].tickets.release()
    f2 = cam.read(timeout=5.0)
    assert f2 is not None and f2.seq == 7 and decode_index(f2.image) == 6
    assert cam.stats.dropped == 5


def test_frame_age_and_capture_time_from_the_injected_clock(
        gated: tuple[V4L2Camera, list[GatedCapture], ManualClock]) -> None:
    cam, caps, clock = gated
    f = cam.read()
    assert f is not None and f.t_capture == 10.0
    clock.advance(0.25)
    assert cam.stats.frame_age == pytest.approx(0.25)
    caps[0].tickets.release()
    f = cam.read(timeout=5.0)
    assert f is not None and f.t_capture == 10.25 and cam.stats.frame_age == 0.0


def test_reconnects_after_read_failure_and_keeps_counting(video: Path, caplog: pytest.LogCaptureFixture) -> None:
    opened: list[GatedCapture] = []

    def factory(cfg: CameraConfig) -> GatedCapture:
        cap = GatedCapture(video, fail_after=3 if not opened else None)  # the first "device" dies after 3 frames
        opened.append(cap)
        return cap

    cam = V4L2Camera(config(), ManualClock(), factory)
    cam.open()
    try:
        for _ in range(3):
            opened[0].tickets.release()  # reads 2 and 3 succeed, read 4 fails
        # the reopened device delivers its first frame without a ticket, then waits
        assert wait_until(lambda: cam.stats.reconnects == 1 and cam.stats.frames == 4, timeout=WAIT)
        assert len(opened) == 2 and cam.last_error is None
        opened[1].tickets.release()
        assert wait_until(lambda: cam.stats.frames == 5, timeout=WAIT)
        seqs = []
        while (f := cam.read(timeout=0.01)) is not None:
            seqs.append(f.seq)
        assert seqs == [5]  # sequence numbers continue across the reconnect
        assert any("reconnecting" in r.getMessage() for r in caplog.records)
    finally:
        for c in opened:
            c.shutdown.set()
        cam.close()


def test_reconnect_backs_off_while_the_device_is_gone(video: Path, caplog: pytest.LogCaptureFixture) -> None:
    attempts: list[float] = []
    caps: list[GatedCapture] = []

    def factory(cfg: CameraConfig) -> Any:
        attempts.append(time.monotonic())
        if len(attempts) == 1 or len(attempts) >= 4:  # the first open and the 3rd reconnect attempt succeed
            caps.append(GatedCapture(video, fail_after=1 if len(attempts) == 1 else None))
            return caps[-1]
        return cv2.VideoCapture(str(video.with_name("unplugged.avi")))  # not opened: device gone

    cam = V4L2Camera(config(), ManualClock(), factory)
    cam.open()
    try:
        caps[0].tickets.release()  # read 2 fails -> reconnect loop
        assert wait_until(lambda: cam.stats.reconnects == 1, timeout=WAIT)
        failed = [r.getMessage() for r in caplog.records if "reconnect attempt" in r.getMessage()]
        assert len(failed) == 2 and "attempt 1 failed" in failed[0] and "attempt 2 failed" in failed[1]
        assert "next in 0.01 s" in failed[0] and "next in 0.02 s" in failed[1]  # doubling from reconnect_min_s
        assert "does not exist" in failed[0]  # says why
    finally:
        for c in caps:
            c.shutdown.set()
        cam.close()


def test_free_running_file_capture_loops_via_reconnect(video: Path) -> None:
    """Un-gated: the grabber runs as fast as OpenCV decodes; end of file acts like an unplug."""
    cam = V4L2Camera(config(), MonotonicClock(), lambda cfg: cv2.VideoCapture(str(video)))
    with cam:
        assert wait_until(lambda: cam.stats.reconnects >= 2, timeout=20.0)
        f = cam.read(timeout=2.0)
        assert f is not None and f.image.shape == (H, W, 3)
        s = cam.stats
        assert s.frames >= 2 * N and s.dropped >= s.frames - 10 and s.fps > 0
    assert not any(t.name == "camera-grabber" and t.is_alive() for t in threading.enumerate())


def test_unsupported_mode_lists_what_the_device_gives(video: Path) -> None:
    cam = V4L2Camera(config(width=640, height=480), ManualClock(), lambda cfg: cv2.VideoCapture(str(video)))
    with pytest.raises(CameraError, match=r"640x480@30 MJPG not supported: device gives 160x120") as e:
        cam.open()
    assert "v4l2-ctl" in str(e.value)
    lenient = V4L2Camera(config(width=640, height=480, strict_mode=False), ManualClock(),
                         lambda cfg: cv2.VideoCapture(str(video)))
    with lenient:
        f = lenient.read(timeout=2.0)
        assert f is not None and f.image.shape == (H, W, 3)


def test_missing_device_is_a_clear_camera_error() -> None:
    cam = V4L2Camera(CameraConfig(device="/dev/video97"), ManualClock())
    with pytest.raises(CameraError, match=r"/dev/video97 does not exist; video devices here:") as e:
        cam.open()
    assert isinstance(e.value, FrameSourceError)
    with pytest.raises(CameraError, match="before open"):
        cam.read()


def test_device_that_exists_but_is_no_camera(tmp_path: Path) -> None:
    fake = tmp_path / "video0"
    fake.write_bytes(b"")
    assert "exists and is accessible" in describe_device(str(fake))
    cam = V4L2Camera(CameraConfig(device=str(fake)), ManualClock())
    with pytest.raises(CameraError, match="OpenCV cannot open it"):
        cam.open()


def test_probe_camera_reports_for_doctor(video: Path) -> None:
    missing = probe_camera("/dev/video98")
    assert missing["ok"] is False and missing["exists"] is False and "does not exist" in missing["error"]
    good = probe_camera(str(video), factory=lambda cfg: cv2.VideoCapture(str(video)))
    assert good["ok"] is True and good["frame"] == [H, W, 3]
    assert (good["width"], good["height"], good["fourcc"]) == (W, H, "MJPG")


@pytest.mark.parametrize("kw, why", [
    ({"device": ""}, "empty"), ({"width": 0}, "width"), ({"fps": 0.0}, "fps"), ({"fourcc": "MJPEG"}, "fourcc"),
    ({"buffer_size": 0}, "buffer_size"), ({"reconnect_min_s": 2.0, "reconnect_max_s": 1.0}, "backoff"),
])
def test_camera_config_validation(kw: dict[str, Any], why: str) -> None:
    with pytest.raises(CameraError, match=why):
        CameraConfig(**kw)


def test_bare_index_means_dev_video() -> None:
    assert CameraConfig(device="2").path == "/dev/video2"


def test_device_that_opens_but_never_streams_backs_off_instead_of_spinning(
        video: Path, caplog: pytest.LogCaptureFixture) -> None:
    caps: list[GatedCapture] = []

    def factory(cfg: CameraConfig) -> GatedCapture:
        caps.append(GatedCapture(video, fail_after=1 if not caps else 0))  # later opens give no frame at all
        caps[-1].gated = bool(len(caps) > 1)  # the failing reads need no ticket
        caps[-1].tickets.release(1000)
        return caps[-1]

    cam = V4L2Camera(config(), ManualClock(), factory)
    cam.open()
    try:
        assert wait_until(lambda: cam.stats.reconnects >= 4, timeout=WAIT)
        waits = [r.getMessage() for r in caplog.records if "right after reconnecting" in r.getMessage()]
        assert [w.rsplit("next try in ", 1)[1] for w in waits[:3]] == ["0.01 s", "0.02 s", "0.04 s"]
        assert cam.stats.frames == 1 and cam.last_error is not None
    finally:
        for c in caps:
            c.shutdown.set()
        cam.close()


def test_reopen_after_close_gives_fresh_frames(video: Path) -> None:
    clock = ManualClock(0.0)
    cam = V4L2Camera(config(), clock, lambda cfg: cv2.VideoCapture(str(video)))
    cam.open()
    cam.close()
    clock.advance(10.0)
    cam.open()
    try:
        f = cam.read(timeout=2.0)
        assert f is not None and f.t_capture == 10.0  # nothing from the closed session comes back
    finally:
        cam.close()


def test_with_block_stops_the_grabber_and_releases_even_when_it_raises(video: Path) -> None:
    caps: list[cv2.VideoCapture] = []

    def factory(cfg: CameraConfig) -> cv2.VideoCapture:
        caps.append(cv2.VideoCapture(str(video)))  # free-running: the grabber is busy when the block raises
        return caps[-1]

    cam = V4L2Camera(config(), ManualClock(0.0), factory)
    with pytest.raises(RuntimeError, match="boom"), cam as entered:
        assert entered is cam and cam.read(timeout=2.0) is not None
        raise RuntimeError("boom")
    assert caps and not any(c.isOpened() for c in caps)  # released by __exit__ -> close()
    assert not any(t.name == "camera-grabber" and t.is_alive() for t in threading.enumerate())
    with pytest.raises(CameraError, match="before open"):
        cam.read()
