"""OpenCV peers and the registry: real OpenCV trackers on a moving target, real NanoTrack on a shared clip."""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tracker import metrics, registry
from tracker.base import NullTracker, Tracker, TrackerError, TrackerUnavailable, TrackResult
from tracker.datasets import load_got10k_sequence
from tracker.peers import NANO_BACKBONE, VITTRACK_SCORE_THRESHOLD, OpenCVTracker, build_nano, build_vittrack


def moving_target(n: int = 25) -> tuple[list[np.ndarray], np.ndarray]:
    """A textured 24x24 patch sliding right and down over a noisy 160x120 background."""
    rng = np.random.default_rng(7)
    background = rng.integers(60, 100, size=(120, 160, 3), dtype=np.uint8)
    patch = np.zeros((24, 24, 3), np.uint8)
    patch[::4] = 255
    patch[:, ::6] = (0, 0, 255)
    cv2.circle(patch, (12, 12), 7, (255, 200, 0), -1)
    frames, boxes = [], []
    for i in range(n):
        x, y = 30 + 2 * i, 30 + i
        frame = background.copy()
        frame[y : y + 24, x : x + 24] = patch
        frames.append(frame)
        boxes.append((x, y, 24, 24))
    return frames, np.array(boxes, dtype=np.float64)


def track(tracker: Tracker, frames: list[np.ndarray], init_box: tuple[float, ...]) -> list[TrackResult]:
    tracker.init(frames[0], (init_box[0], init_box[1], init_box[2], init_box[3]))
    return [tracker.update(f) for f in frames[1:]]


@pytest.mark.parametrize("name", ["kcf", "csrt", "mil", "medianflow"])
def test_opencv_peer_follows_a_moving_target(name: str) -> None:
    frames, gt = moving_target()
    tracker = registry.build_tracker(name)
    results = track(tracker, frames, tuple(gt[0]))
    boxes = np.array([r.box for r in results])
    ious = metrics.iou(boxes, gt[1:])
    assert all(0.0 <= r.score <= 1.0 for r in results)
    assert float(np.mean(ious)) > 0.5, f"{name} lost the target: ious {np.round(ious, 2)}"
    still = metrics.iou(np.repeat(gt[:1], len(gt) - 1, axis=0), gt[1:])
    assert float(np.mean(ious)) > float(np.mean(still))  # it moved with the target


def test_mosse_builds_and_follows_a_slightly_larger_box() -> None:
    frames, gt = moving_target()
    init = gt[0] + np.array([-2, -2, 4, 4])  # legacy MOSSE fails when the box hugs the target exactly
    results = track(registry.build_tracker("mosse"), frames, tuple(init))
    ious = metrics.iou(np.array([r.box for r in results]), gt[1:])
    assert float(np.mean(ious)) > 0.4


class FailingCvTracker:
    """Stands in for an OpenCV tracker that loses the target after two frames."""

    def __init__(self) -> None:
        self.calls = 0

    def init(self, frame: np.ndarray, rect: tuple[int, int, int, int]) -> None:
        self.rect = rect

    def update(self, frame: np.ndarray) -> tuple[bool, Any]:
        self.calls += 1
        if self.calls <= 2:
            x, y, w, h = self.rect
            return True, (x + self.calls, y, w, h)
        return False, (0, 0, 0, 0)


def test_failure_keeps_the_last_box_and_reports_absent() -> None:
    frame = np.zeros((50, 60, 3), np.uint8)
    tracker = OpenCVTracker("fake", FailingCvTracker)
    tracker.init(frame, (10.0, 10.0, 8.0, 8.0))
    first, second, lost, still_lost = (tracker.update(frame) for _ in range(4))
    assert first == TrackResult((11.0, 10.0, 8.0, 8.0), 1.0, True)
    assert second.box == (12.0, 10.0, 8.0, 8.0) and second.present
    assert lost == TrackResult((12.0, 10.0, 8.0, 8.0), 0.0, False)
    assert still_lost.box == second.box and not still_lost.present


def test_init_box_partly_outside_is_clipped_and_bad_input_rejected() -> None:
    frames, _ = moving_target(3)
    tracker = registry.build_tracker("kcf")
    tracker.init(frames[0], (-10.0, -5.0, 40.0, 40.0))  # OpenCV would throw on the raw box
    assert isinstance(tracker.update(frames[1]), TrackResult)
    with pytest.raises(TrackerError, match="update\\(\\) before init"):
        registry.build_tracker("csrt").update(frames[0])
    with pytest.raises(TrackerError, match="BGR uint8"):
        tracker.update(frames[0][:, :, 0])


def test_nano_tracks_a_shared_clip_and_reports_its_score() -> None:
    nano_dir = shared_path("peers", "nanotrack", "v2")
    seq = load_got10k_sequence(shared_path("data", "sot", "person12_1")).head(20)
    tracker = registry.build_tracker("nano", nano_dir=nano_dir)
    frames = [seq.read_frame(i) for i in range(len(seq))]
    results = track(tracker, frames, tuple(seq.boxes[0]))
    ious = metrics.iou(np.array([r.box for r in results]), seq.boxes[1:])
    assert float(np.mean(ious)) > 0.5
    scores = [r.score for r in results]
    assert all(0.0 <= s <= 1.0 for s in scores) and len(set(scores)) > 1  # a real, varying confidence


def test_vittrack_tracks_a_shared_clip_and_says_absent_under_its_threshold() -> None:
    shared_path("peers", "vittrack", "vitTracker.onnx")
    seq = load_got10k_sequence(shared_path("data", "sot", "person12_1")).head(20)
    tracker = registry.build_tracker("vittrack")
    frames = [seq.read_frame(i) for i in range(len(seq))]
    results = track(tracker, frames, tuple(seq.boxes[0]))
    ious = metrics.iou(np.array([r.box for r in results]), seq.boxes[1:])
    assert float(np.mean(ious)) > 0.5
    scores = [r.score for r in results]
    assert all(0.0 <= s <= 1.0 for s in scores) and len(set(scores)) > 1
    # its verdict is OpenCV's: present exactly when the score reaches the threshold
    assert all(r.present == (r.score >= VITTRACK_SCORE_THRESHOLD) for r in results if r.score > 0)


def test_missing_vittrack_model_is_unavailable_naming_the_file(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    missing = tmp_path / "vitTracker.onnx"
    with pytest.raises(TrackerUnavailable, match=f"{missing}.* not found"):
        build_vittrack(missing)
    monkeypatch.setenv(registry.VITTRACK_MODEL_ENV, str(missing))
    assert registry.default_vittrack_model() == missing
    with pytest.raises(TrackerUnavailable, match="not found"):
        registry.build_tracker("vittrack")


def test_missing_nano_model_is_unavailable_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(TrackerUnavailable, match=f"{tmp_path / NANO_BACKBONE}.* not found"):
        build_nano(tmp_path)
    with pytest.raises(TrackerUnavailable, match="not found"):
        registry.build_tracker("nano", nano_dir=tmp_path)


def test_nano_dir_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(registry.NANO_DIR_ENV, str(tmp_path))
    assert registry.default_nano_dir() == tmp_path
    with pytest.raises(TrackerUnavailable, match=str(tmp_path)):
        registry.build_tracker("nano")
    monkeypatch.delenv(registry.NANO_DIR_ENV)
    assert (
        registry.default_nano_dir() == registry.PROJECT_ROOT.parent / "shared" / "peers" / "nanotrack" / "v2"
    )


def test_registry_knows_every_name_and_rejects_unknown_ones() -> None:
    assert set(registry.TRACKER_NAMES) >= {
        "kcf",
        "csrt",
        "mil",
        "mosse",
        "medianflow",
        "nano",
        "vittrack",
        "null",
        "bobby2",
    }
    assert isinstance(registry.build_tracker("null"), NullTracker)
    assert isinstance(registry.build_tracker(" KCF "), OpenCVTracker)
    with pytest.raises(TrackerUnavailable, match="unknown tracker.*known: kcf"):
        registry.build_tracker("goturn")
    with pytest.raises(TrackerUnavailable, match="threads must be >= 1"):
        registry.build_tracker("kcf", threads=0)
    assert registry.parse_names("kcf, CSRT,,kcf") == ["kcf", "csrt"]


def test_bobby2_names_delegate_to_build_bobby2(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[str, int]] = []

    def build_bobby2(variant: str, threads: int = 1) -> Tracker:
        calls.append((variant, threads))
        return NullTracker()

    fake = types.ModuleType("tracker.bobby2")
    fake.build_bobby2 = build_bobby2  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "tracker.bobby2", fake)
    for name in registry.BOBBY2_NAMES:
        registry.build_tracker(name, threads=2)
    assert calls == [(n, 2) for n in registry.BOBBY2_NAMES]


def test_bobby2_without_its_builder_is_unavailable_not_dropped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "tracker.bobby2", types.ModuleType("tracker.bobby2"))
    with pytest.raises(TrackerUnavailable, match="bobby2-int8: tracker.bobby2 has no build_bobby2"):
        registry.build_tracker("bobby2-int8")
