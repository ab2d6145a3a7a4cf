"""The one interface every tracker implements (got10k / pytracking style).

A tracker is told where the target is once (`init`) and then asked where it went on each new frame
(`update`). Frames are BGR uint8 arrays of shape (H, W, 3); boxes are x, y, w, h floats in image
pixels (GOT-10k convention, x/y = top-left corner).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

Box = tuple[float, float, float, float]


class TrackerError(Exception):
    """A tracker could not be built or was used wrongly (bad frame, bad box, not initialised)."""


class TrackerUnavailable(TrackerError):
    """A tracker cannot be built here (missing module or model file); the message says why."""


@dataclass(frozen=True, slots=True)
class TrackResult:
    """What a tracker says about one frame.

    `score` is the tracker's confidence in [0, 1] (BOBBY2: objectness probability); `present` is its
    verdict on whether the target is in view. When `present` is False the box is the tracker's last
    belief and must not be steered towards.
    """

    box: Box
    score: float
    present: bool

    def __post_init__(self) -> None:
        if len(self.box) != 4:
            raise TrackerError(f"box must have 4 numbers, got {self.box!r}")
        if not (0.0 <= self.score <= 1.0) or math.isnan(self.score):
            raise TrackerError(f"score must be in [0, 1], got {self.score!r}")


@runtime_checkable
class Tracker(Protocol):
    """Protocol for all trackers (BOBBY2, OpenCV peers, the null tracker)."""

    name: str

    def init(self, frame: np.ndarray, box: Box) -> None: ...

    def update(self, frame: np.ndarray) -> TrackResult: ...


def check_frame(frame: np.ndarray) -> None:
    """Reject what no tracker can use, with a message that says what was wrong."""
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        shape = getattr(frame, "shape", None)
        dtype = getattr(frame, "dtype", type(frame).__name__)
        raise TrackerError(f"frame must be a BGR uint8 array of shape (H, W, 3), got shape={shape} dtype={dtype}")


def check_box(box: Box, frame: np.ndarray) -> Box:
    """Validate an init box against its frame; returns it as floats."""
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError) as exc:
        raise TrackerError(f"box must be 4 numbers x,y,w,h, got {box!r}") from exc
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise TrackerError(f"box must be finite, got {box!r}")
    if w <= 0 or h <= 0:
        raise TrackerError(f"box must have positive width and height, got {box!r}")
    H, W = frame.shape[:2]
    if x + w <= 0 or y + h <= 0 or x >= W or y >= H:
        raise TrackerError(f"box {box!r} lies outside the {W}x{H} frame")
    return (x, y, w, h)


class NullTracker:
    """Reports the init box on every frame with full confidence: the reference for tests."""

    name = "null"

    def __init__(self) -> None:
        self._box: Box | None = None

    def init(self, frame: np.ndarray, box: Box) -> None:
        check_frame(frame)
        self._box = check_box(box, frame)

    def update(self, frame: np.ndarray) -> TrackResult:
        check_frame(frame)
        if self._box is None:
            raise TrackerError("update() before init()")
        return TrackResult(self._box, 1.0, True)
