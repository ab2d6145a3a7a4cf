"""Frame sources over recorded footage (a video file, a GOT-10k-layout image folder) and `open_source`.

The harness and replay drive these with a ManualClock. In the default (non-realtime) mode `read()`
returns the next frame every call, stamped `t_capture = clock.now()`: whoever steps the clock
decides how much time passes between frames. In realtime mode a source behaves like a camera: frame
k is due at start + k / fps on the clock; `read()` sleeps (on the clock) until the next frame is due
and skips frames whose successor is already due, counting them as dropped.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from drivers.camera import CameraConfig, V4L2Camera
from drivers.clock import Clock
from drivers.errors import SourceError
from drivers.frames import Frame, FrameSource, SourceStats
from drivers.source_base import SourceBase

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mjpeg", ".mjpg", ".h264", ".ts")


class _Pacer:
    """Frame bookkeeping shared by the file sources: sequence numbers, realtime pacing, stats."""

    def __init__(self, clock: Clock, fps: float, realtime: bool) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise SourceError(f"fps must be > 0, got {fps}")
        self.clock = clock
        self.fps = fps
        self.realtime = realtime
        self.t_start = 0.0
        self.index = 0  # index of the next frame to hand out (position in the footage)
        self.seq = 0
        self.dropped = 0
        self.t_last: float | None = None
        self.t_first: float | None = None

    def reset(self) -> None:
        self.t_start = self.clock.now()
        self.index = 0

    def frames_to_skip(self) -> int:
        """Realtime: sleep until frame `index` is due; return how many frames to skip to reach the newest due."""
        if not self.realtime:
            return 0
        due = self.t_start + self.index / self.fps
        now = self.clock.now()
        if now < due:
            self.clock.sleep(due - now)
            return 0
        newest_due = int(math.floor((now - self.t_start) * self.fps + 1e-9))
        return max(0, newest_due - self.index)

    def stamp(self, image: np.ndarray) -> Frame:
        t = self.clock.now()
        self.seq += 1
        self.index += 1
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        return Frame(image=image, t_capture=t, seq=self.seq)

    def stats(self) -> SourceStats:
        span = (self.t_last - self.t_first) if self.t_last is not None and self.t_first is not None else 0.0
        fps = (self.seq - 1) / span if self.seq > 1 and span > 0 else 0.0
        age = self.clock.now() - self.t_last if self.t_last is not None else float("inf")
        return SourceStats(fps=fps, frames=self.seq, dropped=self.dropped, reconnects=0, frame_age=age)


class _FootageSource(SourceBase):
    """What the two footage sources share: the path, looping, and the _Pacer behind fps and stats."""

    def __init__(self, path: str | os.PathLike[str], clock: Clock, fps: float, realtime: bool, loop: bool) -> None:
        self.path = Path(path)
        self.loop = loop
        self._pacer = _Pacer(clock, fps, realtime)

    @property
    def fps(self) -> float:
        return self._pacer.fps

    @property
    def stats(self) -> SourceStats:
        return self._pacer.stats()


class VideoFileSource(_FootageSource):
    """Frames of a video file through OpenCV (any container/codec its FFmpeg backend reads).

    `loop=True` starts again at the first frame at the end (the sequence number keeps counting).
    """

    def __init__(self, path: str | os.PathLike[str], clock: Clock, realtime: bool = False, loop: bool = False,
                 fps: float | None = None) -> None:
        super().__init__(path, clock, fps or 30.0, realtime, loop)
        self._cap: cv2.VideoCapture | None = None
        self._fps_override = fps
        self.frame_count = 0

    def open(self) -> None:
        if self._cap is not None:
            return
        if not self.path.is_file():
            raise SourceError(f"{self.path}: no such video file")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"{self.path}: OpenCV cannot open it as a video (unknown container or codec)")
        file_fps = float(cap.get(cv2.CAP_PROP_FPS))
        if self._fps_override is None:
            self._pacer.fps = file_fps if math.isfinite(file_fps) and file_fps > 0 else 30.0
        self.frame_count = max(0, int(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        self._cap = cap
        self._pacer.reset()
        logger.info("video %s: %d frames at %.2f fps", self.path, self.frame_count, self._pacer.fps)

    def read(self) -> Frame | None:
        cap = self._require_open()
        for _ in range(self._pacer.frames_to_skip()):
            if not cap.grab():
                break
            self._pacer.index += 1
            self._pacer.dropped += 1
        ok, img = cap.read()
        if not ok or img is None:
            if not self.loop or self._pacer.index == 0:
                return None
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._pacer.reset()
            ok, img = cap.read()
            if not ok or img is None:
                raise SourceError(f"{self.path}: cannot rewind to the first frame for looping")
        return self._pacer.stamp(img)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _require_open(self) -> cv2.VideoCapture:
        if self._cap is None:
            raise SourceError(f"{self.path}: read() before open()")
        return self._cap


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder in name order (GOT-10k: 00000001.jpg, 00000002.jpg, ...)."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


class ImageFolderSource(_FootageSource):
    """Frames from a folder of images in name order (GOT-10k layout).

    Ground truth beside the frames is a dataset matter: read it with `tracker.datasets` (the one reader,
    with its checks), not here; drivers know nothing of tracking.
    """

    def __init__(self, path: str | os.PathLike[str], clock: Clock, fps: float = 30.0, realtime: bool = False,
                 loop: bool = False) -> None:
        super().__init__(path, clock, fps, realtime, loop)
        self.images: Sequence[Path] = ()
        self._open = False

    @property
    def frame_count(self) -> int:
        return len(self.images)

    def open(self) -> None:
        if self._open:
            return
        if not self.path.is_dir():
            raise SourceError(f"{self.path}: no such folder")
        images = list_images(self.path)
        if not images:
            raise SourceError(f"{self.path}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        self.images = images
        self._open = True
        self._pacer.reset()
        logger.info("image folder %s: %d frames at %.2f fps", self.path, len(images), self._pacer.fps)

    def read(self) -> Frame | None:
        if not self._open:
            raise SourceError(f"{self.path}: read() before open()")
        n = len(self.images)
        skip = self._pacer.frames_to_skip()
        if self._pacer.index + skip >= n:
            if not self.loop:  # the footage ended; frames skipped on the way were never shown
                self._pacer.dropped += max(0, n - self._pacer.index)
                self._pacer.index = n
                return None
            self._pacer.dropped += max(0, n - self._pacer.index)
            self._pacer.reset()
        else:
            self._pacer.index += skip
            self._pacer.dropped += skip
        image_path = self.images[self._pacer.index]
        img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if img is None:
            raise SourceError(f"{image_path}: cannot decode image")
        return self._pacer.stamp(img)

    def close(self) -> None:
        self._open = False


def open_source(spec: str, clock: Clock, *, realtime: bool = False, loop: bool = False, fps: float = 30.0,
                camera: CameraConfig | None = None) -> FrameSource:
    """Pick the source for `spec` and return it NOT yet opened (call `open()` or use it as a context manager).

    - "/dev/video0", "/dev/v4l/by-id/...", or a bare index "0" -> V4L2Camera (mode from `camera`, if given);
    - a folder -> ImageFolderSource at `fps`;
    - a video file -> VideoFileSource (its own fps).
    SourceError if `spec` is none of these.
    """
    if spec.startswith("/dev/") or spec.isdigit():
        return V4L2Camera(dataclasses.replace(camera or CameraConfig(), device=spec), clock)
    p = Path(spec).expanduser()
    if p.is_dir():
        return ImageFolderSource(p, clock, fps=fps, realtime=realtime, loop=loop)
    if p.is_file():
        if p.suffix.lower() not in VIDEO_SUFFIXES:
            logger.warning("%s: unusual video suffix %r; trying OpenCV anyway", p, p.suffix)
        return VideoFileSource(p, clock, realtime=realtime, loop=loop)
    raise SourceError(f"{spec}: not a camera device, an image folder or a video file (nothing at that path)")
