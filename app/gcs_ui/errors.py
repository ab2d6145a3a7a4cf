"""Typed errors of the ground-station web view."""

from __future__ import annotations


class GcsUiError(Exception):
    """Base of every error the web view raises on purpose."""


class CommandRejected(GcsUiError):
    """A command from a page was refused before anything was sent to the vehicle; `str()` says why."""


class VehicleUnreachable(GcsUiError):
    """The vehicle's command queryable did not answer (vanished, out of range, or never started)."""
