"""Start-up errors of `tu3-follow run`: one line naming the key, never a traceback (issue 17).

Every case is a bad config file (or a bad file a config points at: signing key, zenoh config, model)
handed to the real command as a subprocess. Exit code 2 when the config is wrong (a restart will not
help), 1 when a device is not there (the camera, a serial port: systemd restarts the service). The
cases run a few at a time: each is a fresh interpreter.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

#: The parts every case needs to get as far as its error: a 3-frame image folder, the null tracker,
#: no zenoh (cases about zenoh switch it back on), a link on a free loopback port.
BASE = {
    "machine": {"camera": "{clip}", "camera_fps": 5.0, "link": "udpin:127.0.0.1:0"},
    "tracker": {"name": "null"},
    "telemetry": {"enabled": False},
}


def _toml(extra: str) -> str:
    """BASE plus `extra` (TOML lines; a `[section]` in `extra` replaces BASE's keys of that section)."""
    lines, sections = [], {}
    current = None
    for line in extra.splitlines():
        if line.startswith("[") and line.rstrip().endswith("]"):
            current = line.strip()[1:-1]
            sections.setdefault(current, [])
        elif current is not None:
            sections[current].append(line)
        else:
            lines.append(line)
    out = list(lines)
    for section, values in BASE.items():
        given = sections.pop(section, [])
        names = {g.split("=")[0].strip() for g in given if "=" in g}
        out.append(f"[{section}]")
        out += [f"{k} = {_lit(v)}" for k, v in values.items() if k not in names] + given
    for section, given in sections.items():
        out.append(f"[{section}]")
        out += given
    return "\n".join(out) + "\n"


def _lit(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


#: Device failures: exit 1. Every other case: exit 2.
DEVICE_CASES = {"link-no-device", "camera-missing", "camera-no-device", "camera-empty-folder"}

#: (case id, config text or raw bytes, a string the one stderr line must contain: the key or the file).
CASES: list[tuple[str, str | bytes, str]] = [
    # The file itself.
    ("not-utf8", b"[machine]\nvehicle_id = \"caf\xe9\"\n", "UTF-8"),
    ("latin1-comment", b"# r\xe9glage du drone\n[safety]\nmin_score = 0.5\n", "UTF-8"),
    ("utf16", "[machine]\nvehicle_id = \"x\"\n".encode("utf-16"), "UTF-8"),
    ("not-toml", "[machine\ncamera = 1\n", "not valid TOML"),
    ("duplicate-key", "[safety]\nmin_score = 0.5\nmin_score = 0.6\n", "not valid TOML"),
    ("unknown-section", "[machin]\ncamera = \"x\"\n", "machin"),
    ("section-not-a-table", "safety = 3\n", "safety"),
    ("nested-not-a-table", "[machine]\nzenoh = \"x\"\n", "machine.zenoh"),
    # Keys and values.
    ("unknown-key", "[safety]\nmin_scor = 0.5\n", "safety.min_scor"),
    ("wrong-type", "[machine]\ncamera_width = \"640\"\n", "machine.camera_width"),
    ("bool-for-int", "[machine]\ncamera_width = true\n", "machine.camera_width"),
    ("float-for-int", "[machine]\ncamera_width = 640.0\n", "machine.camera_width"),
    ("huge-int", "[machine]\ncamera_width = 99999999999999999999999\n", "machine.camera_width"),
    ("out-of-range", "[controller]\nmax_yaw_rate = 9\n", "controller.max_yaw_rate"),
    ("nan", "[safety]\nmin_score = nan\n", "safety.min_score"),
    ("inf", "[machine]\ncamera_fps = inf\n", "machine.camera_fps"),
    ("zero-fps", "[machine]\ncamera_fps = 0\n", "machine.camera_fps"),
    ("list-for-string", "[machine]\ncamera = [\"a\"]\n", "machine.camera"),
    ("string-for-list", "[machine.zenoh]\nlisten = \"tcp/127.0.0.1:7447\"\n", "machine.zenoh.listen"),
    ("bad-choice", "[smoother]\nmodel = \"kalman\"\n", "smoother.model"),
    ("bad-policy", "[safety]\ngcs_loss_policy = \"panic\"\n", "safety.gcs_loss_policy"),
    ("bad-frame-format", "[recorder]\nframe_format = \"gif\"\n", "recorder.frame_format"),
    ("vehicle-id-space", "[machine]\nvehicle_id = \"tu3 01\"\n", "machine.vehicle_id"),
    ("vehicle-id-empty", "[machine]\nvehicle_id = \"\"\n", "machine.vehicle_id"),
    ("same-components", "[machine]\nsource_component = 191\n", "machine.source_component"),
    ("target-size-tiny", "[controller]\ntarget_size = 0.005\n", "controller.target_size"),
    ("threads-zero", "[tracker]\nthreads = 0\n", "tracker.threads"),
    ("params-not-a-table", "[tracker]\nparams = 3\n", "tracker.params"),
    # Enumerated values the autopilot knows.
    ("mode-warp", "[safety]\nexpected_mode = \"WARP\"\n", "safety.expected_mode"),
    ("mode-lowercase", "[safety]\nexpected_mode = \"guided\"\n", "safety.expected_mode"),
    ("mode-empty", "[safety]\nexpected_mode = \"\"\n", "safety.expected_mode"),
    # The link.
    ("link-empty", "[machine]\nlink = \"\"\n", "machine.link"),
    ("link-scheme", "[machine]\nlink = \"http://127.0.0.1:14550\"\n", "machine.link"),
    ("link-garbage", "[machine]\nlink = \"bogus\"\n", "machine.link"),
    ("link-bad-baud", "[machine]\nlink = \"/dev/ttyS99:fast\"\n", "machine.link"),
    ("link-no-device", "[machine]\nlink = \"/dev/tu3-no-such-serial:57600\"\n", "machine.link"),
    ("link-bad-port", "[machine]\nlink = \"udpin:127.0.0.1:99999\"\n", "machine.link"),
    ("link-bad-host", "[machine]\nlink = \"udpin:999.1.1.1:14550\"\n", "machine.link"),
    ("link-no-port", "[machine]\nlink = \"udpin:127.0.0.1\"\n", "machine.link"),
    # The signing key.
    ("key-missing", "[machine]\nsigning_key = \"{tmp}/no-such-key\"\n", "machine.signing_key"),
    ("key-malformed", "[machine]\nsigning_key = \"{tmp}/key_bad\"\n", "machine.signing_key"),
    ("key-readable", "[machine]\nsigning_key = \"{tmp}/key_open\"\n", "chmod 600"),
    ("key-a-folder", "[machine]\nsigning_key = \"{tmp}\"\n", "machine.signing_key"),
    ("key-nul", "[machine]\nsigning_key = \"{tmp}/k\\u0000ey\"\n", "machine.signing_key"),
    ("key-empty-file", "[machine]\nsigning_key = \"{tmp}/key_empty\"\n", "machine.signing_key"),
    # The camera.
    ("camera-missing", "[machine]\ncamera = \"{tmp}/no-such-clip\"\n", "machine.camera"),
    ("camera-nul", "[machine]\ncamera = \"{tmp}/cl\\u0000ip\"\n", "machine.camera"),
    ("camera-no-device", "[machine]\ncamera = \"/dev/video-tu3-none\"\n", "machine.camera"),
    ("camera-empty-folder", "[machine]\ncamera = \"{tmp}/empty\"\n", "machine.camera"),
    # The tracker.
    ("tracker-unknown", "[tracker]\nname = \"nosuch\"\n", "tracker.name"),
    ("tracker-model-missing", "[tracker]\nname = \"bobby2\"\nmodel = \"{tmp}/no-such-model\"\n", "tracker.model"),
    ("tracker-param-unknown", "[tracker]\nname = \"bobby2\"\nparams = {{ no_such_param = 1 }}\n", "tracker.params"),
    ("tracker-param-type", "[tracker]\nname = \"bobby2\"\nparams = {{ presence_threshold = \"high\" }}\n",
     "tracker.params"),
    # zenoh.
    ("zenoh-file-missing", "[telemetry]\nenabled = true\n[machine.zenoh]\nconfig_file = \"{tmp}/none.json5\"\n",
     "machine.zenoh.config_file"),
    ("zenoh-file-bad", "[telemetry]\nenabled = true\n[machine.zenoh]\nconfig_file = \"{tmp}/zenoh_bad.json5\"\n",
     "machine.zenoh.config_file"),
    ("zenoh-endpoint", "[telemetry]\nenabled = true\n[machine.zenoh]\nlisten = [\"garbage\"]\n",
     "machine.zenoh.listen"),
    # The recorder's folder.
    ("record-dir-nul", "[machine]\nrecord_dir = \"{tmp}/fl\\u0000ights\"\n", "machine.record_dir"),
    ("record-dir-proc", "[machine]\nrecord_dir = \"/proc/tu3-flights\"\n", "machine.record_dir"),
    ("record-dir-under-a-file", "[machine]\nrecord_dir = \"{tmp}/key_bad/flights\"\n", "machine.record_dir"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("startup")
    clip = tmp / "clip"
    clip.mkdir()
    for i in range(3):
        cv2.imwrite(str(clip / f"{i + 1:08d}.jpg"), np.full((48, 64, 3), 100, np.uint8))
    (tmp / "empty").mkdir()
    for name, text, mode in (("key_bad", "not a key", 0o600), ("key_open", "11" * 32, 0o644),
                             ("key_empty", "", 0o600)):
        (tmp / name).write_text(text)
        os.chmod(tmp / name, mode)
    (tmp / "zenoh_bad.json5").write_text("{ this is: not json5 ")
    return tmp


def _run_case(tmp: Path, case: str, text: str | bytes) -> tuple[int | None, str]:
    """(exit code, stderr); exit code None when the service started and ran (killed after a while)."""
    path = tmp / f"{case}.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(_toml(text.format(tmp=tmp)).replace("{clip}", str(tmp / "clip")), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--config", str(path)], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, errors="replace")
    try:
        _, err = proc.communicate(timeout=90)  # real seconds: an upper bound for a start-up on a busy machine
        return proc.returncode, err
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return None, err


def test_every_bad_config_is_one_line_naming_the_key(files: Path) -> None:
    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(lambda c: (c, _run_case(files, c[0], c[1])), CASES))
    bad = []
    for (case, _, needle), (code, err) in results:
        errors = [line for line in err.splitlines() if line.startswith("tu3-follow run:")]
        # Besides the error line only log records (a timestamp first): no traceback, no continuation lines.
        stray = [line for line in err.splitlines() if line and not line.startswith("tu3-follow run:")
                 and not re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d", line)]
        want = 1 if case in DEVICE_CASES else 2
        if not (code == want and not stray and len(errors) == 1 and needle in errors[0]):
            bad.append(f"{case}: exit {code} (want {want}), {len(errors)} error lines, stderr tail: "
                       f"{err.strip().splitlines()[-3:]}")
    assert not bad, "\n".join(bad)
