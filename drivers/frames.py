"""Frames and the frame-source interface shared by the camera, video files and image folders."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True, slots=True)
class Frame:
    """One image with the monotonic time it was captured (from the injected clock) and its sequence number."""

    image: np.ndarray = field(repr=False)
    t_capture: float
    seq: int


@dataclass(frozen=True, slots=True)
class SourceStats:
    """Health of a frame source: measured rate, frames lost, age of the newest frame."""

    fps: float = 0.0
    frames: int = 0
    dropped: int = 0
    reconnects: int = 0
    frame_age: float = float("inf")


class FrameSourceError(Exception):
    """A frame source could not be opened or read; the message names the device or file."""


class FrameSource(Protocol):
    def open(self) -> None: ...

    def read(self) -> Frame | None:
        """The newest frame not yet returned, or None when the source has ended (files) or has nothing new."""
        ...

    def close(self) -> None: ...

    @property
    def stats(self) -> SourceStats: ...
