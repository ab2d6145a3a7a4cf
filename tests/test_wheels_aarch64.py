"""The Pi's lock (requirements/runtime-aarch64.txt) installs as binary wheels on Raspberry Pi OS 64-bit
(aarch64, CPython 3.11) and holds the whole runtime set.

pip resolves the lock for that platform without installing anything (`pip install --dry-run --report`,
`--require-hashes` so a dependency missing from the lock fails, `--only-binary=:all:` so one that
would need compiling on the Pi fails). Only metadata is fetched. Skipped with a reason when PyPI cannot
be reached. deploy/emulate-pi.sh installs the same lock for real in an arm64 root.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PI_LOCK = ROOT / "requirements" / "runtime-aarch64.txt"
# Raspberry Pi OS bookworm has glibc 2.36: any manylinux wheel up to that level installs there.
PLATFORMS = ["manylinux2014_aarch64"] + [f"manylinux_2_{minor}_aarch64" for minor in range(17, 37)]


def _pypi_reachable() -> bool:
    try:
        with socket.create_connection(("pypi.org", 443), timeout=5):
            return True
    except OSError:
        return False


def _runtime_requirements() -> list[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return list(project["dependencies"])


@pytest.mark.slow
def test_the_pi_lock_resolves_to_aarch64_cp311_wheels(tmp_path: Path) -> None:
    if not _pypi_reachable():
        pytest.skip("PyPI (pypi.org:443) is not reachable from here: cannot ask pip about aarch64 wheels")
    requirements = _runtime_requirements()
    assert any(r.startswith("onnxruntime") for r in requirements)
    report = tmp_path / "report.json"
    cmd = [
        sys.executable, "-m", "pip", "install", "--dry-run", "--quiet", "--disable-pip-version-check",
        "--ignore-installed", "--require-hashes", "--only-binary=:all:", "--python-version", "3.11",
        "--implementation", "cp", "--abi", "cp311", "--abi", "abi3", "--abi", "none", "--target", str(tmp_path / "target"),
        "--report", str(report),
    ]
    for platform in PLATFORMS:
        cmd += ["--platform", platform]
    res = subprocess.run(cmd + ["-r", str(PI_LOCK)], capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, f"pip could not resolve binary aarch64 wheels:\n{res.stderr[-3000:]}"
    installs = json.loads(report.read_text())["install"]
    names = {item["metadata"]["name"].lower().replace("_", "-") for item in installs}
    for requirement in requirements:
        name = requirement.split(">")[0].split("=")[0].split("<")[0].split("[")[0].strip().lower()
        assert name in names, f"{name} missing from the resolved set"
    for item in installs:
        filename = item["download_info"]["url"].rsplit("/", 1)[-1]
        assert filename.endswith(".whl"), f"{item['metadata']['name']}: not a wheel: {filename}"
        tags = filename[:-4].split("-")[-3:]  # python tag, abi tag, platform tag
        assert tags[2] == "any" or "aarch64" in tags[2], f"{filename}: not an aarch64 wheel"
        assert tags[0].startswith(("cp3", "py3", "py2.py3")), f"{filename}: not for CPython 3"
