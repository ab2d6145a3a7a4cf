"""Typed errors raised by the drivers package.

Callers catch `DriverError` for "some hardware-facing thing failed"; the subclasses say which part.
`CameraError` is also a `drivers.frames.FrameSourceError`, so code that handles any frame source
(camera, video file, image folder) catches one type.
"""

from __future__ import annotations

from drivers.frames import FrameSourceError


class DriverError(Exception):
    """Base of every error the drivers raise on purpose."""


class SourceError(FrameSourceError, DriverError):
    """A video file or image folder could not be opened or read; the message names the path."""


class CameraError(FrameSourceError, DriverError):
    """A V4L2 camera is missing, busy, or cannot give the asked mode; the message lists what OpenCV could tell."""


class LinkError(DriverError):
    """The MAVLink link could not be opened, was used before start(), or was given a bad setting."""


class LinkConfigError(LinkError, ValueError):
    """A `LinkConfig` field is out of range or unknown (the message names the field)."""


class SigningKeyError(LinkError):
    """A MAVLink 2 signing key file is missing, unreadable or not one of the accepted formats."""
