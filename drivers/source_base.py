"""The part every frame source in drivers/ shares: open()/close() and `with source:`.

The camera (drivers.camera) and the footage sources (drivers.sources) each wrote the same
__enter__/__exit__ pair; here it is once. A subclass supplies open, read, close and stats (the
`drivers.frames.FrameSource` protocol); the base only turns a `with` block into open() ... close(),
so a source is released even when the block raises.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Self

from drivers.frames import Frame, SourceStats


class SourceBase(ABC):
    """A FrameSource with the context-manager protocol: `with source:` opens it and closes it."""

    @abstractmethod
    def open(self) -> None:
        """Acquire the device or file; calling it on an open source does nothing."""

    @abstractmethod
    def read(self) -> Frame | None:
        """The next frame, or None (see each source for when)."""

    @abstractmethod
    def close(self) -> None:
        """Release what open() acquired; safe to call more than once."""

    @property
    @abstractmethod
    def stats(self) -> SourceStats:
        """Frame rate, counts and the newest frame's age."""

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
