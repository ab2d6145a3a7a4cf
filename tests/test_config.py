"""Config: the packaged defaults load, files override, and every bad input names its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.config import (
    AppConfig,
    ControllerConfig,
    RecorderConfig,
    default_toml,
    load_config,
    validate_section,
)
from app.errors import ConfigError


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "vehicle.toml"
    p.write_text(text)
    return p


def test_packaged_defaults_equal_the_dataclass_defaults() -> None:
    cfg = load_config()
    assert cfg.with_overrides(source="x") == AppConfig(source="x")
    # and the shipped file says exactly what the code's defaults are
    shipped = (Path(__file__).parents[1] / "app" / "default_config.toml").read_text()
    assert shipped.strip().endswith(default_toml().strip())  # regenerate it from default_toml() when keys change


def test_every_key_is_documented() -> None:
    text = default_toml()
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith("#"):
            assert lines[i - 1].startswith("# "), f"{line.split('=')[0].strip()}: no help line in app.config.HELP"


def test_a_file_changes_only_what_it_lists(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, """
[machine]
vehicle_id = "tu3-07"
[machine.zenoh]
connect = ["tcp/10.0.0.1:7447"]
mode = "client"
[controller]
max_yaw_rate = 0.5
[tracker]
name = "nano"
params = { xi = 5 }
"""))
    assert cfg.machine.vehicle_id == "tu3-07" and cfg.machine.zenoh.mode == "client"
    assert cfg.machine.zenoh.connect == ("tcp/10.0.0.1:7447",) and cfg.machine.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert cfg.controller == ControllerConfig(max_yaw_rate=0.5)
    assert cfg.tracker.params == {"xi": 5}
    assert cfg.source.endswith("vehicle.toml")


@pytest.mark.parametrize(("text", "message"), [
    ("[controller]\nmax_yaw_rate = 9\n", "controller.max_yaw_rate: must be in (0, 3], got 9"),
    ("[controller]\nmax_yaw_rate = 0\n", "controller.max_yaw_rate: must be in (0, 3], got 0"),
    ("[controller]\nyaw_gain = 1\n", "controller.yaw_gain: unknown key"),
    ("[controler]\n", "controler: unknown section"),
    ("[safety]\nmin_score = \"high\"\n", "safety.min_score: must be a number"),
    ("[safety]\ngcs_loss_policy = \"panic\"\n", "safety.gcs_loss_policy: must be one of ignore, hold, disengage"),
    ("[telemetry]\nenabled = 1\n", "telemetry.enabled: must be true or false"),
    ("[tracker]\nthreads = 1.5\n", "tracker.threads: must be an integer"),
    ("[machine]\nvehicle_id = \"a/b\"\n", "machine.vehicle_id: letters, digits"),
    ("[machine.zenoh]\nlisten = \"tcp/127.0.0.1:1\"\n", "machine.zenoh.listen: must be a list of strings"),
    ("[machine.zenoh]\nlisten_on = []\n", "machine.zenoh.listen_on: unknown key"),
    ("[smoother]\nmodel = \"kalman\"\n", "smoother.model: must be one of cv, ca"),
    ("[recorder]\nframe_format = \"gif\"\n", "recorder.frame_format: must be one of jpeg, png; got 'gif'"),
    ("[recorder]\njpeg_quality = 0\n", "recorder.jpeg_quality: must be in [1, 100], got 0"),
    ("[recorder]\nfsync_interval = 0\n", "recorder.fsync_interval: must be in (0, 60], got 0"),
    ("[recorder]\ntlog = false\n", "recorder.tlog: unknown key"),
    ("controller = 3\n", "controller: must be a table"),
    ("[controller\n", "not valid TOML"),
])
def test_bad_values_name_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert message in str(info.value)
    assert str(info.value).startswith(str(path))


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.toml")


def test_with_value_validates_like_a_file() -> None:
    cfg = AppConfig()
    assert cfg.with_value("controller.yaw_kp", 2).controller.yaw_kp == 2.0
    assert cfg.with_value("machine.zenoh", {"listen": ["tcp/127.0.0.1:9"]}).machine.zenoh.listen == ("tcp/127.0.0.1:9",)
    for key, value, message in [("controller.max_yaw_rate", 9, "must be in (0, 3]"),
                                ("controller.nope", 1, "controller.nope: unknown key"),
                                ("nope", 1, "not a key"),
                                ("safety.min_score", True, "must be a number")]:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("[", r"\[").replace("]", r"\]")):
            cfg.with_value(key, value)


def test_deploy_config_loads() -> None:
    path = Path(__file__).parents[1] / "deploy" / "config.toml"
    if not path.exists():
        pytest.skip("deploy/config.toml not in this tree")
    assert load_config(path).machine.source_component == 100


def test_recorder_section_loads_and_checks_code_built_values(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "[recorder]\nframe_format = \"png\"\nmax_flights = 3\n"))
    assert cfg.recorder == RecorderConfig(frame_format="png", max_flights=3)
    assert validate_section("recorder", cfg.recorder) is cfg.recorder
    with pytest.raises(ConfigError, match=r"recorder\.max_flights: must be in \[1, 100000\], got 0"):
        validate_section("recorder", RecorderConfig(max_flights=0))
