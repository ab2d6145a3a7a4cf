"""requirements/: the hashed locks `make lock` writes from pyproject's ranges (README, "Upgrading dependencies").

Static checks, fast: every line pinned `==` with hashes, each lock within pyproject's ranges and
complete for them, one version per package across the locks, the OpenCV contrib wheel the same version
as the plain one it replaces, torch the CPU build on local disk. Whether pip can install a lock is
checked by installing it (`make install`, tests/test_wheels_aarch64.py for the Pi, deploy/emulate-pi.sh).
"""

from __future__ import annotations

import hashlib
import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCKS = ROOT / "requirements"
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
# lock file -> the pyproject extras it holds on top of `dependencies`
SETS = {
    "runtime-x86_64.txt": ["plots"],
    "runtime-aarch64.txt": [],
    "dev-x86_64.txt": ["dev", "train", "plots"],
}
LOCAL_TORCH = Path("/opt/wheels/torch-2.13.0+cpu-cp311-cp311-manylinux_2_28_x86_64.whl")
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)((?:\s+--hash=sha256:[0-9a-f]{64})+)$")


def _entries(name: str) -> dict[str, tuple[Version, list[str]]]:
    """name -> (version, hashes) of one lock; fails on any line that is not a hashed == pin."""
    text = (LOCKS / name).read_text()
    logical = re.sub(r"\\\n", " ", text)  # join continuation lines
    out: dict[str, tuple[Version, list[str]]] = {}
    for line in logical.splitlines():
        line = line.split(" #", 1)[0].strip() if not line.lstrip().startswith("#") else ""
        if not line:
            continue
        if line == "--find-links /opt/wheels" and name.startswith("dev-"):
            continue  # the CPU torch's folder (pip.conf names it too)
        m = PIN.match(line)
        assert m, f"{name}: not a hashed == pin: {line[:120]}"
        out[canonicalize_name(m[1])] = (Version(m[2]), re.findall(r"sha256:([0-9a-f]{64})", m[3]))
    return out


def _requirements(extras: list[str]) -> list[Requirement]:
    reqs = [Requirement(r) for r in PROJECT["dependencies"]]
    for extra in extras:
        reqs += [Requirement(r) for r in PROJECT["optional-dependencies"][extra]]
    return reqs


@pytest.mark.parametrize("lock", sorted(SETS))
def test_each_lock_pins_every_direct_dependency_within_pyprojects_range(lock: str) -> None:
    entries = _entries(lock)
    for req in _requirements(SETS[lock]):
        name = canonicalize_name(req.name)
        assert name in entries, f"{lock}: {req.name} (pyproject: {req}) is not locked: make lock"
        version = entries[name][0]
        assert req.specifier.contains(version, prereleases=True), (
            f"{lock}: {req.name}=={version} is outside pyproject's {req}: make lock")


def test_a_package_in_several_locks_has_one_version() -> None:
    versions: dict[str, dict[str, Version]] = {}
    for lock in [*SETS, "opencv-contrib-x86_64.txt"]:
        for name, (version, _) in _entries(lock).items():
            versions.setdefault(name, {})[lock] = version
    split = {n: v for n, v in versions.items() if len(set(v.values())) > 1}
    assert not split, f"one package, several versions across requirements/ (make lock): {split}"


def test_the_contrib_wheel_is_the_same_opencv_as_the_plain_one_it_replaces() -> None:
    (contrib,) = _entries("opencv-contrib-x86_64.txt").items()
    assert contrib[0] == "opencv-contrib-python-headless"
    assert contrib[1][0] == _entries("dev-x86_64.txt")["opencv-python-headless"][0]
    assert "opencv-contrib-python-headless" not in _entries("runtime-aarch64.txt"), "the Pi keeps the plain wheel"


def test_torch_is_the_cpu_build_from_local_disk() -> None:
    version, hashes = _entries("dev-x86_64.txt")["torch"]
    assert version.local == "cpu", f"torch {version}: PyPI's build of that version is CUDA (gigabytes)"
    assert "torch" not in _entries("runtime-aarch64.txt") and "torch" not in _entries("runtime-x86_64.txt")
    if not LOCAL_TORCH.is_file():
        pytest.skip(f"{LOCAL_TORCH} is not on this machine")
    assert hashlib.sha256(LOCAL_TORCH.read_bytes()).hexdigest() in hashes


def test_the_pi_lock_is_for_cpython_311() -> None:
    text = (LOCKS / "runtime-aarch64.txt").read_text()
    assert "python_version" not in text and "sys_platform" not in text, "one platform per lock, no markers"
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"--python-platform aarch64-manylinux_2_36 --only-binary :all:", makefile)
    assert "--python-version 3.11" in makefile
