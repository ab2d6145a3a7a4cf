"""Typed errors of the flight app, so callers can tell a bad config from a bad command from a dead device."""

from __future__ import annotations


class AppError(Exception):
    """Base of every error the flight app raises on purpose."""


class ConfigError(AppError):
    """The TOML config is unreadable, has an unknown key or an out-of-range value; the message names the key."""


class CommandError(AppError):
    """A ground-station command (zenoh or MAVLink) is malformed or not allowed now; the message says why."""


class PipelineError(AppError):
    """The follow pipeline was used wrongly (start twice, step while running, no frame source)."""


class TelemetryError(AppError):
    """The zenoh session could not be opened or a key expression is invalid."""


class ServiceError(AppError):
    """The `run` service could not bring up camera, model or link; the message names which."""
