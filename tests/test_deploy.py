"""deploy/: the systemd unit (checked by systemd-analyze), install.sh into a staging root, udev rules, config."""

from __future__ import annotations

import base64
import configparser
import contextlib
import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from app.config import AppConfig, load_config

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
UNIT = DEPLOY / "tu3-follow.service"
EXEC = "/opt/tu3-follow/venv/bin/tu3-follow"
APT_HINT = "install it with: apt-get update && apt-get install -y systemd"


def _systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip(f"systemd-analyze is not installed; {APT_HINT}")
    return exe


def _systemd_version() -> int:
    out = subprocess.run(["systemctl", "--version"], capture_output=True, text=True, check=False).stdout
    m = re.match(r"systemd (\d+)", out)
    return int(m.group(1)) if m else 0


def _unit_for_verify(tmp_path: Path) -> Path:
    """The unit with only its ExecStart binary moved into tmp (verify checks the binary exists)."""
    fake = tmp_path / "opt" / "tu3-follow" / "venv" / "bin" / "tu3-follow"
    fake.parent.mkdir(parents=True)
    fake.write_text("#!/bin/sh\nexit 0\n")
    fake.chmod(0o755)
    text = UNIT.read_text()
    assert text.count(EXEC) == 1
    unit = tmp_path / "tu3-follow.service"
    unit.write_text(text.replace(EXEC, str(fake)))
    return unit


def _unit_keys() -> dict[str, dict[str, list[str]]]:
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), {})
            continue
        key, _, value = line.partition("=")
        assert current is not None, f"key outside a section: {raw}"
        current.setdefault(key, []).append(value)
    return sections


def test_systemd_analyze_verify_accepts_the_unit(tmp_path: Path) -> None:
    exe = _systemd_analyze()
    unit = _unit_for_verify(tmp_path)
    res = subprocess.run([exe, "verify", str(unit)], capture_output=True, text=True, timeout=60, check=False)
    # verify only warns (exit 0) on unknown keys, so any output at all is a failure here.
    assert res.returncode == 0 and res.stdout == "" and res.stderr == "", res.stdout + res.stderr


def test_unit_sandbox_exposure_stays_low(tmp_path: Path) -> None:
    exe = _systemd_analyze()
    unit = _unit_for_verify(tmp_path)
    res = subprocess.run([exe, "security", "--offline=true", "--threshold=30", str(unit)],
                         capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr
    level = re.search(r"Overall exposure level for \S+: ([\d.]+)", res.stdout)
    assert level is not None and float(level.group(1)) <= 3.0


def test_backoff_dropin_is_accepted_where_systemd_knows_it(tmp_path: Path) -> None:
    exe = _systemd_analyze()
    dropin = (DEPLOY / "10-restart-backoff.conf").read_text()
    assert re.search(r"^RestartSteps=\d+$", dropin, re.M) and re.search(r"^RestartMaxDelaySec=\d+s$", dropin, re.M)
    if _systemd_version() < 254:
        pytest.skip(f"systemd {_systemd_version()} < 254 has no RestartSteps (install.sh skips the drop-in there)")
    unit = _unit_for_verify(tmp_path)
    unit.write_text(unit.read_text().replace("RestartSec=2s", "RestartSec=2s\n" + dropin.split("[Service]")[1]))
    res = subprocess.run([exe, "verify", str(unit)], capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0 and res.stdout == "" and res.stderr == "", res.stdout + res.stderr


def test_unit_has_what_the_issue_asks_for() -> None:
    s = _unit_keys()["Service"]
    one = {k: v[-1] for k, v in s.items()}
    assert one["Type"] == "notify"
    assert one["ExecStart"] == f"{EXEC} run --config /etc/tu3-follow/config.toml"
    assert one["WatchdogSec"].endswith("s") and float(one["WatchdogSec"][:-1]) > 0
    assert one["Restart"] == "on-failure" and one["RestartSec"] == "2s"
    assert one["User"] == "tu3-follow" and set(one["SupplementaryGroups"].split()) == {"video", "dialout"}
    assert one["StateDirectory"] == one["LogsDirectory"] == "tu3-follow"
    for key, value in {"ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes",
                       "NoNewPrivileges": "yes"}.items():
        assert one[key] == value, key
    assert "ReadWritePaths" not in s  # State/LogsDirectory are the only writable places
    assert int(one["Nice"]) < 0 and one["CPUSchedulingPolicy"] == "other"
    assert _unit_keys()["Install"]["WantedBy"] == ["multi-user.target"]


def test_sysusers_file_declares_the_user_and_groups() -> None:
    lines = [ln.split() for ln in (DEPLOY / "tu3-follow.sysusers").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert lines[0][:2] == ["u", "tu3-follow"]
    assert {tuple(ln[:3]) for ln in lines[1:]} == {("m", "tu3-follow", "video"), ("m", "tu3-follow", "dialout")}


_UDEV_TOKEN = re.compile(r'\s*([A-Z_]+)(\{[^}]+\})?\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(,|$)')
_UDEV_MATCH_KEYS = {"SUBSYSTEM", "SUBSYSTEMS", "KERNEL", "KERNELS", "ATTR", "ATTRS", "ENV", "DRIVERS", "ACTION"}
_UDEV_ASSIGN_KEYS = {"SYMLINK", "GROUP", "MODE", "OWNER", "TAG", "ENV"}


def test_udev_rules_parse_and_name_the_devices() -> None:
    symlinks = []
    for n, raw in enumerate((DEPLOY / "99-tu3-follow.rules").read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        pos, tokens = 0, []
        while pos < len(line):
            m = _UDEV_TOKEN.match(line, pos)
            assert m, f"99-tu3-follow.rules:{n}: cannot parse at column {pos}: {line[pos:]!r}"
            tokens.append(m.groups()[:4])
            pos = m.end()
        for key, _, op, value in tokens:
            if op in ("==", "!="):
                assert key in _UDEV_MATCH_KEYS, f"line {n}: {key} is not a match key"
            else:
                assert key in _UDEV_ASSIGN_KEYS, f"line {n}: {key} cannot be assigned"
                if key == "SYMLINK":
                    symlinks.append(value)
                if key == "GROUP":
                    assert value in ("video", "dialout")
    assert sorted(set(symlinks)) == ["tu3-camera", "tu3-fc", "tu3-fc-usb"]
    udevadm = shutil.which("udevadm")
    if udevadm and subprocess.run([udevadm, "verify", "--help"], capture_output=True, check=False).returncode == 0:
        res = subprocess.run([udevadm, "verify", str(DEPLOY / "99-tu3-follow.rules")], capture_output=True,
                             text=True, check=False)
        assert res.returncode == 0, res.stdout + res.stderr


def test_example_config_loads_with_the_pi_machine_settings() -> None:
    cfg = load_config(DEPLOY / "config.toml")
    assert cfg.machine.camera == "/dev/tu3-camera"
    assert cfg.machine.link == "/dev/tu3-fc:921600"
    assert cfg.machine.record_dir == "/var/lib/tu3-follow/flights"
    # Everything else is the packaged default (install.sh puts that file beside it as config.toml.default).
    defaults = AppConfig()
    for section in ("tracker", "smoother", "controller", "safety", "telemetry"):
        assert getattr(cfg, section) == getattr(defaults, section), section


# ----------------------------------------------------------------------------------- install.sh
@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                          "--disable-pip-version-check", "-w", str(out), str(ROOT)],
                         capture_output=True, text=True, timeout=300, check=False)
    if res.returncode != 0:
        pytest.fail(f"building the wheel failed: {res.stderr[-2000:]}")
    (whl,) = out.glob("tu3_follow-*.whl")
    return whl


def _install(root: Path, wheel: Path, *extra: str, deps: bool = False) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHON": sys.executable}
    env.pop("DESTDIR", None)
    no_deps = [] if deps else ["--no-deps"]
    return subprocess.run(["bash", str(DEPLOY / "install.sh"), "--root", str(root), "--wheel", str(wheel),
                           *no_deps, *extra], capture_output=True, text=True, env=env, timeout=600, check=False)


def _probe_wheel(folder: Path) -> Path:
    """A dependency-free wheel, the one entry of a stand-in lock (the real runtime set is too big for a test)."""
    files = {
        "tu3_lock_probe.py": b"",
        "tu3_lock_probe-1.0.dist-info/METADATA": b"Metadata-Version: 2.1\nName: tu3-lock-probe\nVersion: 1.0\n",
        "tu3_lock_probe-1.0.dist-info/WHEEL":
            b"Wheel-Version: 1.0\nGenerator: tests\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
    }
    record = "".join(
        f"{name},sha256={base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b'=').decode()},{len(data)}\n"
        for name, data in files.items()) + "tu3_lock_probe-1.0.dist-info/RECORD,,\n"
    path = folder / "tu3_lock_probe-1.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
        zf.writestr("tu3_lock_probe-1.0.dist-info/RECORD", record)
    return path


def test_install_takes_the_dependencies_from_a_hashed_lock(tmp_path: Path, wheel: Path) -> None:
    house = tmp_path / "wheelhouse"
    house.mkdir()
    probe = _probe_wheel(house)
    lock = tmp_path / "lock.txt"
    lock.write_text(f"tu3-lock-probe==1.0 \\\n    --hash=sha256:{'0' * 64}\n")
    root = tmp_path / "root"
    res = _install(root, wheel, "--lock", str(lock), "--wheelhouse", str(house), deps=True)
    assert res.returncode != 0, "a file whose hash is not the lock's is refused"
    assert f"install.sh: pip could not install the locked dependencies from {lock}" in res.stderr
    lock.write_text(f"tu3-lock-probe==1.0 \\\n    --hash=sha256:{hashlib.sha256(probe.read_bytes()).hexdigest()}\n")
    res = _install(root, wheel, "--lock", str(lock), "--wheelhouse", str(house), deps=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"installing the dependencies from {lock}" in res.stdout
    assert list((root / "opt/tu3-follow/venv/lib").glob("python3*/site-packages/tu3_lock_probe.py"))
    res = _install(tmp_path / "r2", wheel, "--lock", str(tmp_path / "nope.txt"), deps=True)
    assert res.returncode != 0 and f"no lock at {tmp_path / 'nope.txt'}" in res.stderr.strip().splitlines()[-1]


def test_install_uses_this_machines_lock_by_default() -> None:
    script = (DEPLOY / "install.sh").read_text()
    assert "requirements/runtime-$(\"$PYTHON\" -c 'import platform; print(platform.machine())').txt" in script
    assert "--require-hashes --only-binary=:all: -r \"$LOCK\"" in script
    assert (ROOT / "requirements/runtime-aarch64.txt").is_file(), "the Pi's lock"
    assert (ROOT / f"requirements/runtime-{platform.machine()}.txt").is_file() or platform.machine() != "x86_64"


def _tree(root: Path) -> dict[str, str]:
    """path -> content hash (or link target); bytecode caches are left out (they carry mtimes)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if "__pycache__" in rel or rel.endswith(".pyc"):
            continue
        if p.is_symlink():
            out[rel] = "-> " + os.readlink(p)
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() + f" {p.stat().st_mode & 0o777:o}"
        else:
            out[rel] = "dir"
    return out


@pytest.fixture(scope="module")
def staged(tmp_path_factory: pytest.TempPathFactory, wheel: Path) -> Iterator[tuple[Path, dict[str, str]]]:
    root = tmp_path_factory.mktemp("stage")
    res = _install(root, wheel)
    assert res.returncode == 0, res.stdout + res.stderr
    yield root, _tree(root)


def test_install_into_a_staging_root_gives_the_expected_tree(staged: tuple[Path, dict[str, str]]) -> None:
    root, tree = staged
    expected = {
        "etc/systemd/system/tu3-follow.service",
        "etc/systemd/system/multi-user.target.wants/tu3-follow.service",
        "etc/udev/rules.d/99-tu3-follow.rules",
        "etc/tu3-follow/config.toml",
        "etc/tu3-follow/config.toml.default",  # the packaged app/default_config.toml
        "usr/lib/sysusers.d/tu3-follow.conf",
        "opt/tu3-follow/README.md",
        "opt/tu3-follow/venv/bin/tu3-follow",
        "opt/tu3-follow/venv/pyvenv.cfg",
    }
    assert expected <= set(tree)
    assert tree["etc/systemd/system/multi-user.target.wants/tu3-follow.service"] == \
        "-> /etc/systemd/system/tu3-follow.service"
    assert (root / "etc/systemd/system/tu3-follow.service").read_bytes() == UNIT.read_bytes()
    assert (root / "etc/tu3-follow/config.toml").read_bytes() == (DEPLOY / "config.toml").read_bytes()
    assert tree["etc/tu3-follow/config.toml"].endswith(" 640")
    packaged = (ROOT / "app" / "default_config.toml").read_text()
    assert (root / "etc/tu3-follow/config.toml.default").read_text() == packaged
    # The staged venv's scripts already name their final place, and the package really is installed.
    assert (root / "opt/tu3-follow/venv/bin/tu3-follow").read_text().splitlines()[0] == \
        "#!/opt/tu3-follow/venv/bin/python"
    assert not any(str(root) in (root / rel).read_text(errors="ignore")
                   for rel in tree if rel.startswith("opt/tu3-follow/venv/bin/") and not tree[rel].startswith("->"))
    res = subprocess.run([str(root / "opt/tu3-follow/venv/bin/python"), "-c",
                          "import app.notify, importlib.metadata as m; print(m.version('tu3-follow'))"],
                         capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0 and res.stdout.strip() == "0.1.0", res.stderr
    with_backoff = "etc/systemd/system/tu3-follow.service.d/10-restart-backoff.conf" in tree
    assert with_backoff == (_systemd_version() >= 254)


def test_install_twice_gives_the_same_tree_and_keeps_an_edited_config(
    staged: tuple[Path, dict[str, str]], wheel: Path
) -> None:
    root, first = staged
    config = root / "etc/tu3-follow/config.toml"
    original = config.read_text()
    edited = original.replace('vehicle_id = "tu3-01"', 'vehicle_id = "tu3-07"')
    config.write_text(edited)
    res = _install(root, wheel)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "keeping the existing" in res.stdout
    assert config.read_text() == edited
    second = _tree(root)
    changed = {k for k in first.keys() | second.keys() if first.get(k) != second.get(k)}
    assert changed == {"etc/tu3-follow/config.toml"}
    config.write_text(original)


def test_uninstall_keeps_config_and_purge_removes_it(
    staged: tuple[Path, dict[str, str]], wheel: Path, tmp_path: Path
) -> None:
    root = tmp_path / "root"
    shutil.copytree(staged[0], root, symlinks=True)  # an installed tree, without a second venv build
    (root / "var/lib/tu3-follow/flights").mkdir(parents=True)
    res = _install(root, wheel, "--uninstall")
    assert res.returncode == 0, res.stderr
    left = set(_tree(root))
    assert not any(p.startswith("opt/tu3-follow") for p in left)
    assert "etc/systemd/system/tu3-follow.service" not in left
    assert "etc/systemd/system/multi-user.target.wants/tu3-follow.service" not in left
    assert "etc/udev/rules.d/99-tu3-follow.rules" not in left
    assert {"etc/tu3-follow/config.toml", "var/lib/tu3-follow/flights"} <= left
    res = _install(root, wheel, "--uninstall", "--purge")
    assert res.returncode == 0, res.stderr
    left = set(_tree(root))
    assert not any("tu3-follow" in p for p in left), left


def test_install_rejects_unknown_options_and_missing_wheels(tmp_path: Path) -> None:
    res = _install(tmp_path / "r", tmp_path / "missing.whl")
    assert res.returncode != 0 and "no wheel at" in res.stderr
    res = subprocess.run(["bash", str(DEPLOY / "install.sh"), "--root", str(tmp_path), "--frobnicate"],
                         capture_output=True, text=True, check=False)
    assert res.returncode != 0 and "unknown option --frobnicate" in res.stderr


def test_configparser_reads_the_unit() -> None:
    # systemd units are ini-like; a stray non-key line would break tools (and systemd would warn).
    parser = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(UNIT.read_text())
    assert parser.sections() == ["Unit", "Service", "Install"]


# ------------------------------------------------- the service's notify protocol, as systemd sees it
class _NotifySocket:
    """systemd's side of NOTIFY_SOCKET: a unix datagram socket collecting (time, message)."""

    def __init__(self, path: Path) -> None:
        import socket

        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []

    def poll(self, seconds: float) -> None:
        import time

        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                self.messages.append((time.monotonic(), self.sock.recv(4096).decode()))

    def wait_for(self, needle: str, timeout: float = 60.0) -> float:
        import time

        end = time.monotonic() + timeout
        while True:
            for t, m in self.messages:
                if needle in m:
                    return t
            assert time.monotonic() < end, f"no {needle!r} from the service; got {[m for _, m in self.messages]}"
            self.poll(0.2)

    def count(self, needle: str) -> int:
        return sum(needle in m for _, m in self.messages)


@pytest.mark.slow
def test_service_notify_ready_watchdog_stops_on_stall_stopping_on_sigterm(tmp_path: Path) -> None:
    """`tu3-follow run` under a fake systemd: READY once, WATCHDOG while frames flow, none once the camera
    stalls (a video that ends), STOPPING=1 on SIGTERM; the flight it recorded replays."""
    import signal
    import socket
    import threading
    import time

    import cv2
    import numpy as np
    from loopback import free_port
    from pymavlink import mavutil

    video = tmp_path / "short.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (320, 240))
    for i in range(45):
        img = np.full((240, 320, 3), 50, np.uint8)
        cv2.rectangle(img, (100 + i, 90), (150 + i, 150), (30, 200, 230), -1)
        writer.write(img)
    writer.release()
    port = free_port(socket.SOCK_DGRAM)
    copter = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.1):
            copter.mav.heartbeat_send(2, 3, 129, 4, 4)  # quadrotor, ArduPilot, armed+custom, GUIDED, active
            copter.mav.attitude_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    beater = threading.Thread(target=beat, daemon=True)
    beater.start()
    config = tmp_path / "vehicle.toml"
    config.write_text(f'[machine]\nrecord_dir = "{tmp_path / "flights"}"\n')
    notify = _NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "1000000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--config", str(config), "--camera", str(video),
                             "--tracker", "null", "--no-telemetry", "--link", f"udpin:127.0.0.1:{port}"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t_ready = notify.wait_for("READY=1")
        notify.wait_for("WATCHDOG=1")
        # The 45-frame video ends within ~1.5 s: from then on no frame is processed, so the pings must
        # stop (systemd would then kill and restart the service) while the process itself stays up.
        deadline = time.monotonic() + 60
        while True:
            notify.poll(0.5)
            pings = [t for t, m in notify.messages if "WATCHDOG=1" in m]
            if time.monotonic() - pings[-1] > 2.0:  # a 2 s silence, at a 0.5 s ping interval
                break
            assert time.monotonic() < deadline, "WATCHDOG pings never stopped after the video ended"
        assert proc.poll() is None, proc.communicate()[0]
        assert len(pings) >= 1 and pings[0] >= t_ready
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, out
        notify.poll(0.3)
        notify.wait_for("STOPPING=1")
        assert notify.count("READY=1") == 1
        assert notify.count("WATCHDOG=1") == len(pings)  # nothing after the stall
    finally:
        stop.set()
        beater.join(5)
        copter.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        notify.sock.close()
    # The service recorded the flight (machine.record_dir); it replays (the tracker that flew: null).
    from app.replay import load_flight, replay_flight, report_for

    (flight_dir,) = (tmp_path / "flights").iterdir()
    flight = load_flight(flight_dir)
    report = report_for(flight, replay_flight(flight))
    assert report["tracker"] == "null" and report["identical"] is True
    assert report["states"]["compared"] >= 40 and report["states"]["mismatches"] == 0
    # (a real-time file source hands over only the newest frame, so one may be skipped)
    assert 40 <= report["frames"] <= 45 and report["frames_missing"] == 0 and report["skipped"] == []
