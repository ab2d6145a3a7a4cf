"""Shared fixtures. Tests that need ../shared skip with the reason when it is absent (a fresh clone)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


def shared_path(*parts: str) -> Path:
    """A path under ../shared, or skip the calling test with a reason naming what is missing."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {path} (../shared beside the project root), which is absent here")
    return path


@pytest.fixture
def sot_dir() -> Path:
    return shared_path("data", "sot")


@pytest.fixture
def nanotrack_dir() -> Path:
    return shared_path("peers", "nanotrack", "v2")


@pytest.fixture
def logs_dir() -> Path:
    return shared_path("logs")
