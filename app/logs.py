"""Autopilot-side logs -> a mode / arming / attitude timeline, to line a replay up with the autopilot's view.

Reads ArduPilot DataFlash `.bin` (and text `.log`) files and MAVLink telemetry logs (`.tlog`, as
QGroundControl, MAVProxy or our recorder write them) with pymavlink's own readers; pymavlink already
knows every DataFlash FMT and every MAVLink dialect, so this module only picks the few messages a
replay needs:

- modes: DataFlash `MODE` (mode number, named with the vehicle's mode table) / MAVLink `HEARTBEAT`
  from the autopilot (custom_mode);
- arming: DataFlash `ARM` or `EV` ids 10/11 (ARMED/DISARMED) / HEARTBEAT base_mode SAFETY_ARMED;
- attitude: DataFlash `ATT` (degrees -> radians) / MAVLink `ATTITUDE` (radians, with body rates);
- texts: DataFlash `MSG` and `ERR` / MAVLink `STATUSTEXT`.

Times are seconds since the first message of the log (`t_start` keeps the log's absolute time).
A damaged log is read as far as it goes: bytes pymavlink had to skip and a cut-off last message are
reported in `skipped`, never hidden (pymavlink's C indexer also prints "bad header" lines to
stderr for such files; that is its own chatter and harmless). PX4 `.ulg` is not read here (it would need pyulog).
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import DFReader, mavutil

log = logging.getLogger(__name__)

_SAFETY_ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
# ArduPilot LOG_EVENT ids (AP_Logger/LogStructure.h LogEvent): the arming pair is stable across versions.
_EV_ARMED = 10
_EV_DISARMED = 11
# Heartbeats from these are not the autopilot (ground stations, companions, cameras, gimbals...).
_NOT_AUTOPILOT_TYPES = {
    mavutil.mavlink.MAV_TYPE_GCS,
    mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavutil.mavlink.MAV_TYPE_CAMERA,
    mavutil.mavlink.MAV_TYPE_GIMBAL,
    mavutil.mavlink.MAV_TYPE_ADSB,
}


class LogError(Exception):
    """A log cannot be read at all (missing, unknown format, no usable message); names the file."""


@dataclass(frozen=True, slots=True)
class ModeChange:
    t: float
    mode: str  # by name, e.g. "LOITER", "GUIDED"; "MODE<n>" when the vehicle's table does not know n
    number: int | None  # custom mode number, None when the log stores only the name
    source: str  # the message it came from: "MODE" or "HEARTBEAT"


@dataclass(frozen=True, slots=True)
class ArmingChange:
    t: float
    armed: bool
    source: str  # "EV", "ARM" or "HEARTBEAT"


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    t: float
    roll: float  # rad
    pitch: float  # rad
    yaw: float  # rad, wrapped to (-pi, pi]
    roll_rate: float = math.nan  # rad/s (NaN when the log has no rates beside the angles)
    pitch_rate: float = math.nan
    yaw_rate: float = math.nan


@dataclass(frozen=True, slots=True)
class LogText:
    t: float
    text: str
    severity: int | None = None  # MAV_SEVERITY when known


@dataclass(frozen=True)
class AutopilotTimeline:
    """What the autopilot did during one log, in log-relative seconds."""

    path: str
    format: str  # "dataflash" or "tlog"
    vehicle_type: int  # MAV_TYPE_* (2 quadrotor, 1 fixed wing, ...)
    t_start: float  # the log's own time of its first message (unix seconds when the log has them)
    duration: float
    messages: int
    modes: tuple[ModeChange, ...]
    arming: tuple[ArmingChange, ...]
    attitude: tuple[AttitudeSample, ...] = field(repr=False)
    texts: tuple[LogText, ...]
    skipped: tuple[str, ...]  # what could not be read, with byte offsets; empty for a clean log

    def mode_at(self, t: float) -> str:
        """The mode in force at log time t ("UNKNOWN" before the first mode message)."""
        current = "UNKNOWN"
        for change in self.modes:
            if change.t > t:
                break
            current = change.mode
        return current

    def armed_at(self, t: float) -> bool | None:
        """Armed state at log time t, None before the log says anything about arming."""
        current: bool | None = None
        for change in self.arming:
            if change.t > t:
                break
            current = change.armed
        return current

    def mode_segments(self) -> list[tuple[str, float, float]]:
        """(mode, t_from, t_to) for each stretch in one mode, the last one ending at the log's end."""
        out: list[tuple[str, float, float]] = []
        for i, change in enumerate(self.modes):
            end = self.modes[i + 1].t if i + 1 < len(self.modes) else self.duration
            out.append((change.mode, change.t, end))
        return out

    def to_dict(self, with_attitude: bool = False) -> dict[str, Any]:
        d: dict[str, Any] = {
            "path": self.path,
            "format": self.format,
            "vehicle_type": self.vehicle_type,
            "t_start": self.t_start,
            "duration": self.duration,
            "messages": self.messages,
            "modes": [asdict(m) for m in self.modes],
            "arming": [asdict(a) for a in self.arming],
            "texts": [asdict(x) for x in self.texts],
            "attitude_samples": len(self.attitude),
            "skipped": list(self.skipped),
        }
        if with_attitude:
            d["attitude"] = {
                k: [_json_float(getattr(s, k)) for s in self.attitude]
                for k in ("t", "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate")
            }
        return d


def read_log(path: str | os.PathLike[str]) -> AutopilotTimeline:
    """Read a DataFlash `.bin`/`.log` or a `.tlog` into a timeline; LogError if nothing is readable."""
    p = Path(path)
    if not p.is_file():
        raise LogError(f"{p}: no such log file")
    suffix = p.suffix.lower()
    if suffix == ".ulg":
        raise LogError(f"{p}: PX4 .ulg logs are not supported (only ArduPilot .bin/.log and MAVLink .tlog)")
    if suffix not in (".bin", ".log", ".tlog"):
        raise LogError(f"{p}: unknown log type {suffix!r}; expected .bin, .log (DataFlash) or .tlog")
    if p.stat().st_size == 0:
        raise LogError(f"{p}: empty file")
    # pymavlink reports damage with print() to stderr; we count the damage ourselves (byte offsets)
    # and keep its chatter out of the service's journal.
    noise = io.StringIO()
    try:
        with contextlib.redirect_stderr(noise):
            conn = mavutil.mavlink_connection(str(p))
            try:
                if isinstance(conn, DFReader.DFReader):
                    builder = _read_dataflash(conn, p)
                else:
                    builder = _read_tlog(conn, p)
            finally:
                with contextlib.suppress(Exception):
                    conn.close()
    except LogError:
        raise
    except Exception as exc:  # pymavlink raises anything from struct.error to IndexError on garbage
        raise LogError(f"{p}: unreadable log: {type(exc).__name__}: {exc}") from exc
    if builder.messages == 0:
        raise LogError(f"{p}: no MAVLink/DataFlash message could be read")
    timeline = builder.build()
    if timeline.skipped:
        log.warning("%s: read with damage: %s", p, "; ".join(timeline.skipped))
    return timeline


@dataclass
class _Builder:
    path: Path
    format: str
    vehicle_type: int = 0
    t0: float | None = None
    t_last: float = 0.0
    messages: int = 0
    modes: list[ModeChange] = field(default_factory=list)
    arming: list[ArmingChange] = field(default_factory=list)
    attitude: list[AttitudeSample] = field(default_factory=list)
    texts: list[LogText] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    skipped_bytes: int = 0
    skipped_runs: int = 0
    first_skip_offset: int | None = None

    def rel(self, timestamp: float) -> float:
        if self.t0 is None:
            self.t0 = timestamp
        self.t_last = timestamp - self.t0  # the last message's time, not the max: damage can forge any time
        return self.t_last

    def add_mode(self, t: float, name: str, number: int | None, source: str) -> None:
        if not self.modes or (self.modes[-1].mode, self.modes[-1].number) != (name, number):
            self.modes.append(ModeChange(t, name, number, source))

    def add_arming(self, t: float, armed: bool, source: str) -> None:
        if not self.arming or self.arming[-1].armed != armed:
            self.arming.append(ArmingChange(t, armed, source))

    def skip(self, offset: int, nbytes: int) -> None:
        self.skipped_bytes += nbytes
        self.skipped_runs += 1
        if self.first_skip_offset is None:
            self.first_skip_offset = offset

    def build(self) -> AutopilotTimeline:
        skipped = list(self.skipped)
        if self.skipped_bytes:
            skipped.insert(
                0,
                f"{self.skipped_bytes} unreadable bytes in {self.skipped_runs} run(s), "
                f"the first at byte offset {self.first_skip_offset}",
            )
        return AutopilotTimeline(
            path=str(self.path),
            format=self.format,
            vehicle_type=self.vehicle_type,
            t_start=self.t0 if self.t0 is not None else 0.0,
            duration=self.t_last,
            messages=self.messages,
            modes=tuple(self.modes),
            arming=tuple(self.arming),
            attitude=tuple(self.attitude),
            texts=tuple(self.texts),
            skipped=tuple(skipped),
        )


def _read_dataflash(reader: Any, path: Path) -> _Builder:
    b = _Builder(path, "dataflash")
    binary = isinstance(reader, DFReader.DFReader_binary)
    pos = 0
    while True:
        msg = reader.recv_msg()
        if msg is None:
            break
        if binary:
            end = reader.offset
            gap = end - pos - msg.fmt.len
            if gap > 0:
                b.skip(pos, gap)
            pos = end
        b.messages += 1
        kind = msg.get_type()
        t = b.rel(msg._timestamp)
        if kind == "MODE":
            b.vehicle_type = reader.mav_type
            if isinstance(msg.Mode, str):
                b.add_mode(t, msg.Mode.upper(), getattr(msg, "ModeNum", None), "MODE")
            else:
                number = int(getattr(msg, "ModeNum", msg.Mode))
                b.add_mode(t, _mode_name(reader.mav_type, number), number, "MODE")
        elif kind == "ARM":
            b.add_arming(t, bool(msg.ArmState), "ARM")
        elif kind == "EV" and msg.Id in (_EV_ARMED, _EV_DISARMED):
            b.add_arming(t, msg.Id == _EV_ARMED, "EV")
        elif kind == "ATT":
            b.attitude.append(
                AttitudeSample(t, math.radians(msg.Roll), math.radians(msg.Pitch), _wrap(math.radians(msg.Yaw)))
            )
        elif kind == "MSG":
            b.texts.append(LogText(t, str(msg.Message)))
        elif kind == "ERR":
            b.texts.append(LogText(t, f"ERR subsystem {msg.Subsys} code {msg.ECode}"))
    b.vehicle_type = reader.mav_type
    if binary and reader.data_len > pos:
        b.skipped.append(f"{reader.data_len - pos} bytes at the end (offset {pos}) do not form a whole message")
    return b


def _read_tlog(conn: Any, path: Path) -> _Builder:
    b = _Builder(path, "tlog")
    autopilot: tuple[int, int] | None = None
    pos = 0
    size = path.stat().st_size
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        end = conn.f.tell()
        kind = msg.get_type()
        if kind == "BAD_DATA":
            b.skip(pos, end - pos)
            pos = end
            continue
        gap = end - pos - (len(msg.get_msgbuf()) + 8)  # 8: the tlog's timestamp before each packet
        if gap > 0:
            b.skip(pos, gap)
        pos = end
        b.messages += 1
        t = b.rel(msg._timestamp)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            if autopilot is None and _is_autopilot(msg):
                autopilot = src
                b.vehicle_type = msg.type
            if src != autopilot:
                continue
            b.add_mode(t, mavutil.mode_string_v10(msg), int(msg.custom_mode), "HEARTBEAT")
            b.add_arming(t, bool(msg.base_mode & _SAFETY_ARMED), "HEARTBEAT")
        elif autopilot is not None and src != autopilot:
            continue
        elif kind == "ATTITUDE":
            b.attitude.append(
                AttitudeSample(
                    t, msg.roll, msg.pitch, _wrap(msg.yaw), msg.rollspeed, msg.pitchspeed, msg.yawspeed
                )
            )
        elif kind == "STATUSTEXT":
            b.texts.append(LogText(t, str(msg.text), int(msg.severity)))
    if size > pos:
        b.skipped.append(f"{size - pos} bytes at the end (offset {pos}) do not form a whole message")
    return b


def _is_autopilot(msg: Any) -> bool:
    return bool(
        msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_AUTOPILOT_TYPES
    )


def _mode_name(vehicle_type: int, number: int) -> str:
    mapping = mavutil.mode_mapping_bynumber(vehicle_type) or {}
    return str(mapping.get(number, f"MODE{number}"))


def _wrap(angle: float) -> float:
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped


def _json_float(x: float) -> float | None:
    return None if math.isnan(x) else x
