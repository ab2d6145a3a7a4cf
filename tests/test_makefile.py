"""The Makefile's two installs, both from the hashed locks in requirements/: `make demo` the runtime set +
plots, `make test`'s targets the developer set; `make test-latest` the newest versions, without a lock.

Run in a copy of the Makefile and pyproject.toml with a stand-in venv whose pip and python only print
what they are asked (nothing is installed), so this checks the real make rules, quickly.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def project(tmp_path: Path) -> Path:
    if shutil.which("make") is None:
        pytest.skip("make is not installed here")
    shutil.copy(ROOT / "Makefile", tmp_path)
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    shutil.copytree(ROOT / "requirements", tmp_path / "requirements")
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for tool in ("pip", "python", "tu3-follow", "ruff", "mypy"):
        script = bin_dir / tool
        script.write_text(f'#!/bin/sh\necho "{tool.upper()} $*"\n')
        script.chmod(0o755)
    return tmp_path


def _make(project: Path, *targets: str) -> str:
    # Not the calling make's variables: `make test-latest` runs the tests with VENV=... in MAKEFLAGS.
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES")}
    res = subprocess.run(["make", "--no-print-directory", "SHARED=/nonexistent", *targets], cwd=project,
                         capture_output=True, text=True, timeout=120, check=False, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def test_demo_installs_the_runtime_set_only(project: Path) -> None:
    out = _make(project, "demo")
    assert "PIP install -q --require-hashes -r requirements/runtime-x86_64.txt" in out
    assert "PIP install -q --no-deps -e ." in out, "the project itself, its dependencies being the lock's"
    assert "dev" not in out and "train" not in out and "opencv-contrib" not in out
    assert "TU3-FOLLOW sim --demo" in out
    assert _make(project, "demo").count("PIP install") == 0, "installed once"


def test_the_developer_set_on_top_and_an_existing_developer_venv_is_kept(project: Path) -> None:
    _make(project, "demo")
    out = _make(project, "install")
    assert "PIP install -q --require-hashes -r requirements/dev-x86_64.txt" in out
    assert "PIP install -q --no-deps -e ." in out
    # the OpenCV swap: the contrib wheel from its own hashed lock, not whatever version PyPI has today
    assert "PIP uninstall -q -y opencv-python-headless" in out
    assert "PIP install -q --no-deps --force-reinstall --require-hashes -r requirements/opencv-contrib-x86_64.txt" in out
    assert "PIP install -q -e" not in out, "no unlocked resolve"
    assert (project / ".venv" / ".installed").is_file()
    again = _make(project, "demo")  # a developer venv is not swapped back to the plain runtime set
    assert "PIP install" not in again and "TU3-FOLLOW sim --demo" in again


def test_without_shared_the_data_commands_use_their_own_default(project: Path) -> None:
    out = _make(project, "-n", "bench", "train")
    assert "--dataset" not in out and "--data " not in out and "--extra" not in out
    assert "tu3-follow bench  --trackers" in out.replace(".venv/bin/", "")


def test_a_refreshed_lock_reinstalls(project: Path) -> None:
    _make(project, "install")
    assert "PIP install" not in _make(project, "install")
    stamp = project / ".venv" / ".installed"
    os.utime(stamp, (stamp.stat().st_mtime - 10,) * 2)  # `make lock` has written the lock since
    os.utime(project / "requirements" / "dev-x86_64.txt")
    assert "PIP install -q --require-hashes -r requirements/dev-x86_64.txt" in _make(project, "install")


def test_lock_and_test_latest(project: Path) -> None:
    uv = project / ".venv" / "bin" / "uv"
    uv.write_text('#!/bin/sh\necho "UV $*"\n')
    uv.chmod(0o755)
    out = _make(project, "lock")
    assert out.count("UV pip compile") == 4
    assert "--python-platform aarch64-manylinux_2_36 --only-binary :all: pyproject.toml" in out
    assert "--generate-hashes" in out and "--upgrade" in out
    assert "--find-links /opt/wheels" in out, "torch 2.13.0+cpu from local disk"
    latest = project / "latest"
    out = _make(project, "-n", f"LATEST={latest}", "PY=false", "test-latest")
    assert f"{latest}/bin/pip install -q -e '.[dev,train,plots]'" in out
    assert "require-hashes" not in out.split("peers-opencv")[0], "the newest versions, no lock"
