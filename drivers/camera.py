"""USB webcam through OpenCV's V4L2 backend, with a grabber thread that keeps only the newest frame.

Why a grabber thread: a V4L2 driver queues frames; a tracker that reads at its own pace would work
on images up to (queue length / fps) old. The grabber reads as fast as the camera delivers and keeps
just the newest frame; `read()` hands out each frame at most once, and every frame replaced before
anybody read it counts as dropped. `stats.frame_age` says how old the newest frame is.

On read errors or unplug the grabber releases the device and reopens it with exponential backoff
(`reconnect_min_s` .. `reconnect_max_s`), logging each attempt; `stats.reconnects` counts successes.

The capture object comes from an injectable factory (default `open_v4l2`: cv2.VideoCapture with
CAP_V4L2 plus the V4L2 property calls); tests inject cv2.VideoCapture on real video files.
"""

from __future__ import annotations

import glob
import logging
import math
import os
import shutil
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from drivers.clock import Clock
from drivers.errors import CameraError
from drivers.frames import Frame, SourceStats
from drivers.source_base import SourceBase

logger = logging.getLogger(__name__)


class Capture(Protocol):
    """The part of cv2.VideoCapture the camera uses (so tests can wrap or replace it)."""

    def isOpened(self) -> bool: ...

    def read(self) -> tuple[bool, Any]: ...

    def get(self, prop_id: int) -> float: ...

    def release(self) -> None: ...


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Which camera and which mode. `device`: "/dev/video0", "/dev/v4l/by-id/usb-...-video-index0" or "0"."""

    device: str = "/dev/video0"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    fourcc: str = "MJPG"
    buffer_size: int = 1
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 8.0
    strict_mode: bool = True  # open() fails if the device gives another size or pixel format
    open_timeout_s: float = 5.0  # how long open() waits for the first frame

    def __post_init__(self) -> None:
        if not self.device:
            raise CameraError("camera device: empty; e.g. /dev/video0 or /dev/v4l/by-id/...")
        if not (isinstance(self.width, int) and isinstance(self.height, int) and self.width > 0 and self.height > 0):
            raise CameraError(f"camera width/height: {self.width}x{self.height} must be positive integers")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise CameraError(f"camera fps: {self.fps} must be > 0")
        if len(self.fourcc) != 4:
            raise CameraError(f"camera fourcc: {self.fourcc!r} must be 4 characters such as MJPG or YUYV")
        if self.buffer_size < 1:
            raise CameraError(f"camera buffer_size: {self.buffer_size} must be >= 1")
        if not 0 < self.reconnect_min_s <= self.reconnect_max_s:
            raise CameraError("camera reconnect backoff: need 0 < reconnect_min_s <= reconnect_max_s")
        if self.open_timeout_s <= 0:
            raise CameraError("camera open_timeout_s must be > 0")

    @property
    def path(self) -> str:
        """The device path, with a bare index "0" meaning /dev/video0."""
        return f"/dev/video{self.device}" if self.device.isdigit() else self.device


CaptureFactory = Callable[[CameraConfig], Capture]


def fourcc_to_str(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4)) if c > 0 else "?"


def open_v4l2(config: CameraConfig) -> Capture:
    """The real capture: V4L2 backend, then the mode. The order matters: FOURCC before size and rate."""
    cap = cv2.VideoCapture(config.path, cv2.CAP_V4L2)
    if cap.isOpened():
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*config.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height)
        cap.set(cv2.CAP_PROP_FPS, config.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, config.buffer_size)
    return cap


def list_video_devices() -> list[str]:
    """Camera device nodes on this machine: stable by-id links first, then /dev/video*."""
    return sorted(glob.glob("/dev/v4l/by-id/*")) + sorted(glob.glob("/dev/video*"))


def describe_device(path: str) -> str:
    """What the OS can tell about a device path (exists, resolves to, permissions), for error messages."""
    if not os.path.exists(path):
        found = list_video_devices()
        return f"{path} does not exist; video devices here: {', '.join(found) if found else 'none'}"
    real = os.path.realpath(path)
    parts = [f"{path}" + (f" -> {real}" if real != path else "")]
    if not os.access(real, os.R_OK | os.W_OK):
        parts.append("no read/write permission (add the user to the 'video' group)")
    else:
        parts.append("exists and is accessible; it may be busy (another process has it open) or not a capture node")
    return ", ".join(parts)


def list_device_modes(path: str, timeout: float = 2.0) -> str | None:
    """The modes a V4L2 device offers, from `v4l2-ctl --list-formats-ext` (package v4l-utils), if installed.

    OpenCV cannot enumerate modes, so this is the one place the drivers ask another tool. None if
    v4l2-ctl is missing or fails.
    """
    tool = shutil.which("v4l2-ctl")
    if tool is None or not os.path.exists(path):
        return None
    try:
        out = subprocess.run([tool, "-d", path, "--list-formats-ext"], capture_output=True, text=True,
                             timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0 or not out.stdout.strip():
        return None
    return out.stdout.strip()


def _modes_hint(path: str) -> str:
    modes = list_device_modes(path)
    if modes is None:
        return f". List its modes with `v4l2-ctl -d {path} --list-formats-ext` (package v4l-utils)."
    return f". The device offers:\n{modes}"


def probe_camera(device: str, factory: CaptureFactory = open_v4l2, config: CameraConfig | None = None) -> dict[str, Any]:
    """For `tu3-follow doctor`: open the device once, read one frame, report what it gives. Never raises."""
    cfg = config or CameraConfig(device=device)
    report: dict[str, Any] = {"device": cfg.path, "exists": os.path.exists(cfg.path), "ok": False,
                              "devices": list_video_devices()}
    if report["exists"]:
        report["resolved"] = os.path.realpath(cfg.path)
    try:
        cap = factory(cfg)
    except (cv2.error, OSError) as e:
        report["error"] = f"open failed: {e}"
        return report
    try:
        if not cap.isOpened():
            report["error"] = f"OpenCV could not open it: {describe_device(cfg.path)}"
            return report
        report.update(_mode_of(cap))
        ok, img = cap.read()
        report["frame"] = None if not ok or img is None else list(img.shape)
        report["modes"] = list_device_modes(cfg.path)
        report["ok"] = bool(ok and img is not None)
        if not report["ok"]:
            report["error"] = "opened but no frame came"
    finally:
        cap.release()
    return report


def _mode_of(cap: Capture) -> dict[str, Any]:
    return {
        "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
        "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        "fps": float(cap.get(cv2.CAP_PROP_FPS)),
        "fourcc": fourcc_to_str(cap.get(cv2.CAP_PROP_FOURCC)),
        "backend": _backend_name(cap),
    }


def _backend_name(cap: Capture) -> str:
    getter = getattr(cap, "getBackendName", None)
    if getter is None:
        return "?"
    try:
        return str(getter())
    except cv2.error:
        return "?"


class V4L2Camera(SourceBase):
    """A FrameSource over a V4L2 webcam (or any Capture the factory returns), newest frame only."""

    def __init__(self, config: CameraConfig, clock: Clock, factory: CaptureFactory = open_v4l2) -> None:
        self.config = config
        self._clock = clock
        self._factory = factory
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cap: Capture | None = None
        self._newest: Frame | None = None
        self._newest_taken = True
        self._seq = 0
        self._frames = 0
        self._dropped = 0
        self._reconnects = 0
        self._times: deque[float] = deque(maxlen=30)
        self._error: str | None = None
        self._delay = config.reconnect_min_s  # next backoff wait; back to the minimum after each good frame
        self._frames_at_reconnect = -1  # frame count when the device was last reopened
        self.mode: dict[str, Any] = {}

    # ---- FrameSource --------------------------------------------------------------------------
    def open(self) -> None:
        """Open the device, check the mode, wait for a first frame, start the grabber. CameraError if not."""
        if self._thread is not None:
            return
        cap = self._open_capture()
        self._check_mode(cap)
        deadline = time.monotonic() + self.config.open_timeout_s
        while True:
            ok, img = cap.read()
            if ok and img is not None:
                break
            time.sleep(0.02)  # a failing read returns at once; do not spin
            if time.monotonic() > deadline:
                cap.release()
                raise CameraError(f"camera {self.config.path}: opened ({self._mode_text()}) but gave no frame "
                                  f"within {self.config.open_timeout_s:g} s; it may be busy (another process "
                                  f"streams from it: `fuser {self.config.path}`) or not support this mode"
                                  f"{_modes_hint(self.config.path)}")
        self._cap = cap
        with self._cond:  # a frame from before a close() is not news
            self._newest_taken = True
        self._publish(img)
        self._stop.clear()
        self._thread = threading.Thread(target=self._grab_loop, name="camera-grabber", daemon=True)
        self._thread.start()
        logger.info("camera %s open: %s", self.config.path, self._mode_text())

    def read(self, timeout: float = 0.5) -> Frame | None:
        """The newest frame not yet returned; waits up to `timeout` real seconds, then None."""
        if self._thread is None:
            raise CameraError(f"camera {self.config.path}: read() before open()")
        with self._cond:
            if self._newest_taken:
                self._cond.wait_for(lambda: not self._newest_taken or self._stop.is_set(), timeout=timeout)
            if self._newest_taken or self._newest is None:
                return None
            self._newest_taken = True
            return self._newest

    def close(self) -> None:
        """Stop the grabber (joined) and release the device."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                logger.error("camera grabber for %s did not stop", self.config.path)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    @property
    def stats(self) -> SourceStats:
        with self._cond:
            times = list(self._times)
            newest = self._newest
            fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
            return SourceStats(
                fps=fps, frames=self._frames, dropped=self._dropped, reconnects=self._reconnects,
                frame_age=self._clock.now() - newest.t_capture if newest is not None else float("inf"),
            )

    @property
    def last_error(self) -> str | None:
        """Why the grabber last lost the camera (None while healthy)."""
        return self._error

    # ---- internals ----------------------------------------------------------------------------
    def _open_capture(self) -> Capture:
        try:
            cap = self._factory(self.config)
        except (cv2.error, OSError) as e:
            raise CameraError(f"camera {self.config.path}: {e}; {describe_device(self.config.path)}") from e
        if not cap.isOpened():
            cap.release()
            raise CameraError(f"camera {self.config.path}: OpenCV cannot open it: {describe_device(self.config.path)}")
        return cap

    def _check_mode(self, cap: Capture) -> None:
        self.mode = _mode_of(cap)
        c = self.config
        problems = []
        if (self.mode["width"], self.mode["height"]) != (c.width, c.height):
            problems.append(f"size {self.mode['width']}x{self.mode['height']} instead of {c.width}x{c.height}")
        if self.mode["fourcc"] not in ("?", c.fourcc):
            problems.append(f"pixel format {self.mode['fourcc']} instead of {c.fourcc}")
        if problems and c.strict_mode:
            cap.release()
            raise CameraError(f"camera {c.path}: mode {c.width}x{c.height}@{c.fps:g} {c.fourcc} not supported: "
                              f"device gives {self._mode_text()} ({'; '.join(problems)})"
                              f"{_modes_hint(c.path)}")
        if self.mode["fps"] > 0 and abs(self.mode["fps"] - c.fps) > 0.1 * c.fps:
            problems.append(f"{self.mode['fps']:g} fps instead of {c.fps:g}")
        if problems:
            logger.warning("camera %s: %s", c.path, "; ".join(problems))

    def _mode_text(self) -> str:
        m = self.mode
        return f"{m.get('width')}x{m.get('height')}@{m.get('fps', 0):g} {m.get('fourcc')} via {m.get('backend')}"

    def _publish(self, img: np.ndarray) -> None:
        t = self._clock.now()
        with self._cond:
            if not self._newest_taken:
                self._dropped += 1
            self._seq += 1
            self._frames += 1
            self._newest = Frame(image=img, t_capture=t, seq=self._seq)
            self._newest_taken = False
            self._times.append(t)
            self._delay = self.config.reconnect_min_s
            self._cond.notify_all()

    def _grab_loop(self) -> None:
        while not self._stop.is_set():
            cap = self._cap
            if cap is None:
                self._reconnect()
                continue
            try:
                ok, img = cap.read()
            except cv2.error as e:
                ok, img = False, None
                self._error = f"read error: {e}"
            if ok and img is not None:
                self._publish(img)
                continue
            self._error = self._error or "read returned no frame (unplugged or stalled)"
            cap.release()
            self._cap = None
            if self._frames == self._frames_at_reconnect:
                # reopened but not one frame since: wait before the next try instead of spinning open/close
                logger.warning("camera %s: %s right after reconnecting; next try in %.2f s",
                               self.config.path, self._error, self._delay)
                if self._stop.wait(self._backoff()):
                    return
            else:
                logger.warning("camera %s: %s; reconnecting", self.config.path, self._error)

    def _backoff(self) -> float:
        """The wait to use now; doubles the next one up to reconnect_max_s."""
        delay = self._delay
        self._delay = min(delay * 2, self.config.reconnect_max_s)
        return delay

    def _reconnect(self) -> None:
        attempt = 0
        while not self._stop.is_set():
            attempt += 1
            try:
                cap = self._open_capture()
                self._check_mode(cap)
            except CameraError as e:
                logger.warning("camera reconnect attempt %d failed: %s; next in %.2f s", attempt, e, self._delay)
                if self._stop.wait(self._backoff()):
                    return
                continue
            self._cap = cap
            with self._cond:
                self._reconnects += 1
                self._frames_at_reconnect = self._frames
            self._error = None
            logger.info("camera %s reconnected after %d attempt(s)", self.config.path, attempt)
            return
