"""Video-file and image-folder sources (non-realtime and realtime on a ManualClock) and `open_source`."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import V4L2Camera
from drivers.clock import ManualClock
from drivers.errors import SourceError
from drivers.frames import FrameSourceError
from drivers.sources import ImageFolderSource, VideoFileSource, open_source

W, H, N = 96, 64, 12


def value(i: int) -> int:
    return 16 * i + 8


def index_of(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - 8) / 16))


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("src") / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (W, H))
    for i in range(N):
        w.write(np.full((H, W, 3), value(i), np.uint8))
    w.release()
    return path


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("seq")
    for i in range(N):
        cv2.imwrite(str(d / f"{i + 1:08d}.png"), np.full((H, W, 3), value(i), np.uint8))
    (d / "groundtruth.txt").write_text("".join(f"{i},{i + 1},10,20\n" for i in range(N)))
    (d / "meta_info.ini").write_text("[METAINFO]\n")
    return d


def test_video_non_realtime_every_frame_in_order_stamped_by_the_clock(video: Path) -> None:
    clock = ManualClock(5.0)
    with VideoFileSource(video, clock) as src:
        assert src.fps == pytest.approx(10.0) and src.frame_count == N
        got = []
        while (f := src.read()) is not None:
            got.append((f.seq, index_of(f.image), f.t_capture))
            clock.advance(0.5)  # the harness decides the time between frames
        assert got == [(i + 1, i, 5.0 + 0.5 * i) for i in range(N)]
        assert src.read() is None and src.stats.frames == N and src.stats.dropped == 0


def test_video_loop_restarts_and_sequence_continues(video: Path) -> None:
    with VideoFileSource(video, ManualClock(), loop=True) as src:
        frames = [src.read() for _ in range(N + 3)]
    assert all(f is not None for f in frames)
    assert [index_of(f.image) for f in frames if f] == list(range(N)) + [0, 1, 2]
    assert [f.seq for f in frames if f] == list(range(1, N + 4))


def test_video_realtime_paces_on_the_clock_and_drops_late_frames(video: Path) -> None:
    clock = ManualClock(0.0)
    with VideoFileSource(video, clock, realtime=True) as src:
        f0 = src.read()
        assert f0 is not None and index_of(f0.image) == 0 and f0.t_capture == 0.0
        f1 = src.read()  # not due yet: the source sleeps on the clock until 0.1 s
        assert f1 is not None and index_of(f1.image) == 1 and f1.t_capture == pytest.approx(0.1)
        clock.advance(0.35)  # now 0.45 s: frames 2 and 3 are stale, 4 is the newest due
        f4 = src.read()
        assert f4 is not None and index_of(f4.image) == 4 and src.stats.dropped == 2
        assert src.stats.fps == pytest.approx(2 / 0.45)  # delivered rate: 3 frames in 0.45 s


def test_image_folder_in_name_order(folder: Path) -> None:
    clock = ManualClock()
    src = ImageFolderSource(folder, clock, fps=25)
    with src:
        assert src.frame_count == N
        idx = []
        while (f := src.read()) is not None:
            idx.append(index_of(f.image))
        assert idx == list(range(N))


def test_image_folder_realtime_and_loop(folder: Path) -> None:
    clock = ManualClock()
    with ImageFolderSource(folder, clock, fps=10, realtime=True) as src:
        assert src.read() is not None
        clock.advance(0.55)  # frames 1..4 late, 5 is due
        f = src.read()
        assert f is not None and index_of(f.image) == 5 and src.stats.dropped == 4
        clock.advance(10.0)  # far past the end of the footage
        assert src.read() is None
    with ImageFolderSource(folder, ManualClock(), loop=True) as src:
        seen = [index_of(f.image) for _ in range(N + 2) if (f := src.read()) is not None]
        assert seen == list(range(N)) + [0, 1]


def test_shared_got10k_clip_reads(sot_dir: Path) -> None:
    clip = sot_dir / "bike1"  # the fixture skips when ../shared is absent
    if not clip.is_dir():
        pytest.skip(f"needs {clip}")
    with ImageFolderSource(clip, ManualClock()) as src:
        f = src.read()
        assert f is not None and f.image.ndim == 3 and f.image.shape[2] == 3
        assert src.frame_count == len(list(clip.glob("*.jpg")))


def test_errors_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="no such video file"):
        VideoFileSource(tmp_path / "none.mp4", ManualClock()).open()
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all" * 10)
    with pytest.raises(SourceError, match="junk.avi: OpenCV cannot open"):
        VideoFileSource(junk, ManualClock()).open()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SourceError, match="no images"):
        ImageFolderSource(empty, ManualClock()).open()
    with pytest.raises(SourceError, match="before open"):
        ImageFolderSource(empty, ManualClock()).read()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "00000001.jpg").write_bytes(b"\xff\xd8 truncated")
    with ImageFolderSource(broken, ManualClock()) as src, pytest.raises(SourceError, match="cannot decode"):
        src.read()
    with pytest.raises(SourceError, match="fps"):
        ImageFolderSource(empty, ManualClock(), fps=0)


def test_open_source_picks_by_spec(video: Path, folder: Path) -> None:
    clock = ManualClock()
    assert isinstance(open_source("/dev/video0", clock), V4L2Camera)
    assert isinstance(open_source("/dev/v4l/by-id/usb-Cam-video-index0", clock), V4L2Camera)
    cam = open_source("1", clock)
    assert isinstance(cam, V4L2Camera) and cam.config.path == "/dev/video1"
    assert isinstance(open_source(str(folder), clock, fps=15), ImageFolderSource)
    vid = open_source(str(video), clock, loop=True)
    assert isinstance(vid, VideoFileSource) and vid.loop
    with pytest.raises(FrameSourceError, match="not a camera device, an image folder or a video file"):
        open_source(str(folder / "missing.mp4"), clock)


def test_with_block_closes_footage_sources_even_when_it_raises(video: Path, folder: Path) -> None:
    clock = ManualClock()
    for src in (VideoFileSource(video, clock), ImageFolderSource(folder, clock)):
        with pytest.raises(RuntimeError, match="boom"), src as entered:
            assert entered is src and src.read() is not None
            raise RuntimeError("boom")
        with pytest.raises(SourceError, match="before open"):
            src.read()  # closed by __exit__
        with src:  # and a closed source opens again, from its first frame
            f = src.read()
            assert f is not None and index_of(f.image) == 0
