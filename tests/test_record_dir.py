"""No silent loss of the flight record (issue 24).

An unwritable `machine.record_dir` used to start the service with one recorder WARNING that did not
name the key, and the flight left no record. Now the real `tu3-follow run` refuses it at start (exit 2,
one line naming the key); `record_dir = ""` is the explicit way to fly without a record, and then the
status and a STATUSTEXT say "not recording" and why.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_safety import make_rig
from test_service import RecordingNotifier
from test_startup_errors import _run_case

from app.config import AppConfig
from app.errors import ConfigError
from app.service import NOT_RECORDING, FollowService, check_record_dir


@pytest.fixture
def tmp(tmp_path: Path) -> Path:
    clip = tmp_path / "clip"
    clip.mkdir()
    for i in range(3):
        cv2.imwrite(str(clip / f"{i + 1:08d}.jpg"), np.full((48, 64, 3), 100, np.uint8))
    (tmp_path / "a_file").write_text("not a folder")
    return tmp_path


@pytest.mark.parametrize("record_dir", ["/proc/tu3-flights", "{tmp}/a_file/flights"])
def test_an_unwritable_record_dir_exits_2_naming_the_key(tmp: Path, record_dir: str) -> None:
    code, err = _run_case(tmp, "record", f'[machine]\nrecord_dir = "{record_dir}"\n')
    errors = [line for line in err.splitlines() if line.startswith("tu3-follow run:")]
    assert code == 2, err
    assert len(errors) == 1 and "machine.record_dir" in errors[0] and "cannot write" in errors[0], err
    assert "Traceback" not in err


def test_the_check_makes_a_missing_folder_and_refuses_a_read_only_one(tmp_path: Path) -> None:
    target = tmp_path / "sd" / "flights"
    assert check_record_dir(str(target)) is None and target.is_dir()
    assert list(target.iterdir()) == []  # the probe file is gone
    assert check_record_dir("") == NOT_RECORDING
    if os.geteuid() != 0:  # root writes into a 0o500 folder anyway; /proc covers root above
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(ConfigError, match=r"machine\.record_dir"):
            check_record_dir(str(ro))


def test_flying_without_a_record_says_so_in_the_status_and_a_statustext() -> None:
    cfg = AppConfig().with_value("telemetry.enabled", False)
    assert cfg.machine.record_dir == ""
    for rig in make_rig(cfg):
        notifier = RecordingNotifier()
        service = FollowService(cfg, rig.clock, notifier, source=rig.source, tracker=rig.tracker, link=rig.link)
        service.start(run_pipeline=False)
        try:
            assert service.recorder is None and service.recording_note == NOT_RECORDING
            rig.flush()
            assert f"TU3 {NOT_RECORDING}" in rig.copter.texts()
            service.pipeline.step()
            service.check_health()
            assert notifier.calls[-1][0] == "status" and "not recording" in notifier.calls[-1][1]
        finally:
            service.stop()
