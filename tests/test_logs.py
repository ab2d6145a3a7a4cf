"""app.logs on the real autopilot logs in ../shared/logs, checked against the logs' own messages."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import shared_path
from pymavlink import mavutil

from app.logs import AutopilotTimeline, LogError, read_log

# ArduPilot's own mode numbering (ArduCopter mode.h, ArduPlane mode.h), written out here so the test
# does not trust the same pymavlink table the reader uses.
COPTER = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND"}
PLANE = {0: "MANUAL", 1: "CIRCLE", 15: "GUIDED", 17: "QSTABILIZE", 19: "QLOITER", 20: "QLAND", 21: "QRTL"}

BIN = "arducopter-3.3_loiter_log171.bin"
TLOG = "arduplane-sitl_quadplane_guided.tlog"


def _dedup(seq: list) -> list:
    out: list = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


def _raw_mode_numbers_bin(path: Path) -> list[int]:
    reader = mavutil.mavlink_connection(str(path))
    numbers = []
    while (m := reader.recv_match(type="MODE")) is not None:
        numbers.append(int(m.ModeNum))
    return numbers


def _raw_heartbeats_tlog(path: Path) -> list[tuple[float, int, bool]]:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    t0 = None
    while (m := conn.recv_match()) is not None:
        if t0 is None:
            t0 = m._timestamp
        if m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1):
            out.append((m._timestamp - t0, int(m.custom_mode), bool(m.base_mode & 128)))
    return out


@pytest.fixture(scope="module")
def copter_log() -> Path:
    return shared_path("logs", BIN)


@pytest.fixture(scope="module")
def plane_log() -> Path:
    return shared_path("logs", TLOG)


_CLEAN: dict[str, AutopilotTimeline] = {}


def _clean(name: str) -> AutopilotTimeline:
    """Each shared log is parsed once per test session (they take about a second each)."""
    if name not in _CLEAN:
        _CLEAN[name] = read_log(shared_path("logs", name))
    return _CLEAN[name]


def test_dataflash_modes_match_the_logs_mode_messages(copter_log: Path) -> None:
    tl = _clean(BIN)
    raw = _raw_mode_numbers_bin(copter_log)
    assert len(raw) == 3  # LOITER at boot, LOITER re-selected, then ACRO
    assert [m.number for m in tl.modes] == _dedup(raw)
    assert [m.mode for m in tl.modes] == [COPTER[n] for n in _dedup(raw)] == ["LOITER", "ACRO"]
    assert all(m.source == "MODE" for m in tl.modes)
    assert tl.format == "dataflash"
    assert tl.vehicle_type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    assert tl.duration == pytest.approx(242.6, abs=0.5)
    assert tl.skipped == ()
    assert tl.mode_at(100.0) == "LOITER"
    assert tl.mode_at(tl.duration) == "ACRO"


def test_dataflash_arming_and_attitude(copter_log: Path) -> None:
    tl = _clean(BIN)
    # EV 10 (ARMED) is the only arming event in this log; its time against the log start.
    assert [(a.armed, a.source) for a in tl.arming] == [(True, "EV")]
    assert tl.arming[0].t == pytest.approx(61.15, abs=0.05)
    assert tl.armed_at(10.0) is None
    assert tl.armed_at(100.0) is True
    reader = mavutil.mavlink_connection(str(copter_log))
    atts = []
    while (m := reader.recv_match(type="ATT")) is not None:
        atts.append(m)
    assert len(tl.attitude) == len(atts) == 2383
    for sample, raw in zip(tl.attitude[::97], atts[::97], strict=True):
        assert sample.roll == pytest.approx(math.radians(raw.Roll))
        assert sample.pitch == pytest.approx(math.radians(raw.Pitch))
        assert math.cos(sample.yaw - math.radians(raw.Yaw)) == pytest.approx(1.0)
        assert -math.pi < sample.yaw <= math.pi
    assert [s.t for s in tl.attitude] == sorted(s.t for s in tl.attitude)


def test_tlog_modes_match_the_autopilots_heartbeats(plane_log: Path) -> None:
    tl = _clean(TLOG)
    beats = _raw_heartbeats_tlog(plane_log)
    assert [m.number for m in tl.modes] == _dedup([b[1] for b in beats])
    assert [m.mode for m in tl.modes] == ["QLOITER", "CIRCLE", "GUIDED", "QLAND"]
    assert [m.mode for m in tl.modes] == [PLANE[m.number] for m in tl.modes if m.number is not None]
    first_guided = next(b[0] for b in beats if b[1] == 15)
    assert tl.modes[2].t == pytest.approx(first_guided)
    assert tl.vehicle_type == mavutil.mavlink.MAV_TYPE_FIXED_WING
    segments = tl.mode_segments()
    assert segments[2][0] == "GUIDED" and segments[2][2] - segments[2][1] == pytest.approx(38.4, abs=0.5)


def test_tlog_disarm_matches_the_autopilots_statustext(plane_log: Path) -> None:
    tl = _clean(TLOG)
    assert [a.armed for a in tl.arming] == [True, False]
    disarm_texts = [x for x in tl.texts if x.text == "Throttle disarmed"]
    assert len(disarm_texts) == 1
    assert tl.arming[1].t == pytest.approx(disarm_texts[0].t, abs=1.0)
    assert any(x.text.startswith("ArduPlane V3.10") for x in tl.texts)
    assert len(tl.attitude) == 888
    assert all(not math.isnan(s.yaw_rate) for s in tl.attitude)
    d = tl.to_dict(with_attitude=True)
    assert d["modes"][2]["mode"] == "GUIDED" and len(d["attitude"]["t"]) == 888


def _damaged(src: Path, dst: Path, *, cut: float | None = None, smash_at: int | None = None) -> Path:
    data = bytearray(src.read_bytes())
    if smash_at is not None:
        data[smash_at : smash_at + 400] = b"\x55" * 400
    if cut is not None:
        data = data[: int(len(data) * cut) + 37]
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("name", [BIN, TLOG])
def test_corrupt_middle_reads_the_rest_and_says_where(name: str, tmp_path: Path) -> None:
    src = shared_path("logs", name)
    clean = _clean(name)
    smash_at = src.stat().st_size // 3
    bad = read_log(_damaged(src, tmp_path / name, smash_at=smash_at))
    assert [m.mode for m in bad.modes] == [m.mode for m in clean.modes]
    assert 0 < clean.messages - bad.messages < 50
    assert len(bad.skipped) == 1
    skipped_bytes, _, rest = bad.skipped[0].partition(" unreadable bytes")
    assert 400 <= int(skipped_bytes) < 1000
    first_offset = int(rest.rsplit(" ", 1)[1])
    assert smash_at - 300 <= first_offset <= smash_at


@pytest.mark.parametrize("name", [BIN, TLOG])
def test_truncated_log_keeps_the_readable_part(name: str, tmp_path: Path) -> None:
    src = shared_path("logs", name)
    clean = _clean(name)
    cut = read_log(_damaged(src, tmp_path / name, cut=0.5))
    assert cut.modes == clean.modes[: len(cut.modes)]
    assert 1 <= len(cut.modes) < len(clean.modes)
    assert cut.messages < clean.messages
    assert cut.skipped and "do not form a whole message" in cut.skipped[-1]


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("missing.bin", None, "no such log file"),
        ("empty.tlog", b"", "empty file"),
        ("flight.ulg", b"ULog\x01", "PX4 .ulg"),
        ("flight.csv", b"a,b\n", "unknown log type"),
        ("noise.bin", bytes(range(256)) * 3, "no MAVLink/DataFlash message"),
        ("noise.tlog", bytes(range(256)) * 3, "no MAVLink/DataFlash message"),
    ],
)
def test_unreadable_logs_are_clear_errors(tmp_path: Path, name: str, content: bytes | None, message: str) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError, match=message) as info:
        read_log(path)
    assert name in str(info.value)
