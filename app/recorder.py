"""Flight recorder: everything needed to replay a flight offline, written append-only and flushed.

A flight folder (`<record_dir>/<YYYYmmdd-HHMMSS>/`) holds:

| file | what |
| --- | --- |
| `meta.json` | format version, the recorder settings, the clock offset (wall - pipeline clock) |
| `config.toml` | the full config the pipeline ran with (every key, loadable by `app.config`) |
| `frames.mjpg` | the camera frames as concatenated JPEGs (or `frames.pngs`, lossless PNGs) |
| `frames.csv` | per recorded frame: index, seq, t_capture, t_read, byte offset, length |
| `steps.jsonl` | per pipeline step: the time it read the source, the frame, the vehicle state(s) the
  pipeline saw, tracker init / result, and every setpoint and stop actually sent to the link |
| `cycles.jsonl` | every `CycleRecord` (`to_dict()`), with the step index |
| `events.jsonl` | state transitions, engage/disengage notes, config changes, recorder warnings |
| `link.tlog` | every MAVLink packet the link received and sent, in order (standard tlog: 8-byte
  big-endian µs wall time + the raw packet; MAVProxy, pymavlink and `app.logs` read it) |

Why not `cv2.VideoWriter`: an AVI/MP4 needs its index written at close, so a power cut can lose the
whole file. Concatenated JPEGs with byte offsets are append-only (a cut loses at most the frame being
written), any frame is found without decoding the others, `ffplay -f mjpeg frames.mjpg` plays them,
and PNG gives a lossless option for bit-exact replays.

How it sees everything: `instrument(source, tracker, link)` wraps the three so each step is visible
(source.read() marks a step; the link wrapper records the VehicleState the pipeline read and every
send, including the steps whose CycleRecord the pipeline drops), and `wrap_clock(clock)` records the
times the pipeline read during each step, so a replay gives it exactly the same times. The recorder itself is a pipeline
sink. All hooks are cheap and never raise: encoding and writing happen on the recorder's own thread
behind bounded queues (a full queue drops the item and counts it). Errors, a full disk or a spent
disk budget stop recording with a warning; following never stops because of the recorder.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import math
import os
import queue
import shutil
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import AppConfig, RecorderConfig, to_toml, validate_section
from app.errors import ConfigError
from app.records import CycleRecord
from app.threads import lower_priority
from drivers.clock import Clock
from drivers.frames import Frame
from drivers.vehicle import VehicleState

log = logging.getLogger(__name__)

FORMAT = "tu3-flight"
FORMAT_VERSION = 1

class RecorderError(Exception):
    """A recorder setting is invalid or the flight folder cannot be created (names the setting/path)."""


#: Frames waiting for the encoder thread before new ones are dropped (and counted).
FRAME_QUEUE = 64
#: Steps, cycles, events and tlog packets waiting for the writer thread before new ones are dropped.
RECORD_QUEUE = 20000
#: Share of `recorder.max_total_mb` kept for the logs (steps, cycles, events, link.tlog): frames stop
#: when the rest is spent, the logs when all of it is. The logs grow about 170 MB/h against frames'
#: GBs, so the default budget's last 10 % (800 MB) keeps 4-5 hours of logs after the frames stopped.
LOG_SHARE = 0.1
#: Bytes kept back for the recorder's own last lines ("budget spent", "stopped") in events.jsonl.
FINAL_LINES = 4096


# ------------------------------------------------------------------------------- serialisation
def _num(x: float) -> float:
    """Floats go to JSON as Python writes them (repr round-trips exactly; inf/NaN as Infinity/NaN)."""
    return float(x)


def state_to_dict(s: VehicleState) -> dict[str, Any]:
    return {f.name: getattr(s, f.name) for f in dataclasses.fields(s)}


def state_from_dict(d: dict[str, Any]) -> VehicleState:
    names = {f.name for f in dataclasses.fields(VehicleState)}
    return VehicleState(**{k: v for k, v in d.items() if k in names})


def sent_to_dict(sp: Any) -> dict[str, Any]:
    if sp is None:
        return {"type": "stop"}
    d = {f.name: getattr(sp, f.name) for f in dataclasses.fields(sp)}
    d["type"] = type(sp).__name__
    return d


def config_to_toml(config: AppConfig) -> str:
    """Every key of `config` as TOML (the recorded `config.toml`; `app.config.load_config` reads it)."""
    try:
        body = to_toml(config)
    except ConfigError as exc:
        raise RecorderError(f"config {exc}") from None
    return f"# The config this flight ran with (from {config.source}).\n\n{body}"


# ------------------------------------------------------------------------------------- wrappers
class RecordingSource:
    """A FrameSource that tells the recorder about every read (one read = one pipeline step)."""

    def __init__(self, inner: Any, recorder: FlightRecorder) -> None:
        self.inner = inner
        self._rec = recorder

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    @property
    def stats(self) -> Any:
        return self.inner.stats

    def read(self) -> Frame | None:
        frame = self.inner.read()
        self._rec.on_read(frame)
        return frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class RecordingTracker:
    """A Tracker that passes through and records init boxes and results (exceptions pass untouched)."""

    def __init__(self, inner: Any, recorder: FlightRecorder) -> None:
        self.inner = inner
        self._rec = recorder

    @property
    def name(self) -> str:
        return str(getattr(self.inner, "name", type(self.inner).__name__))

    def init(self, frame: np.ndarray, box: Any) -> None:
        self.inner.init(frame, box)
        self._rec.on_init(box)

    def update(self, frame: np.ndarray) -> Any:
        result = self.inner.update(frame)
        self._rec.on_result(result)
        return result

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class RecordingLink:
    """The link, with the state the pipeline reads and every send recorded; everything else passes through."""

    def __init__(self, inner: Any, recorder: FlightRecorder) -> None:
        self.inner = inner
        self._rec = recorder

    @property
    def state(self) -> VehicleState:
        s = self.inner.state
        self._rec.on_state(s)
        return s

    def send_setpoint(self, sp: Any) -> None:
        self.inner.send_setpoint(sp)
        self._rec.on_sent(sp)

    def send_stop(self) -> None:
        self.inner.send_stop()
        self._rec.on_sent(None)

    def statustext(self, text: str, *args: Any, **kwargs: Any) -> None:
        self.inner.statustext(text, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class RecordingClock:
    """The pipeline's clock, with every reading the pipeline thread takes during a step recorded, so a
    replay returns the very same times (real-time flights replay exactly, not just within microseconds)."""

    def __init__(self, inner: Clock, recorder: FlightRecorder) -> None:
        self.inner = inner
        self._rec = recorder

    def now(self) -> float:
        t = self.inner.now()
        self._rec.on_clock(t)
        return t

    def sleep(self, seconds: float) -> None:
        self.inner.sleep(seconds)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


# ------------------------------------------------------------------------------------ recorder
@dataclass
class _Step:
    i: int
    t: float
    seq: int | None
    t_capture: float | None
    frame: int | None
    states: list[VehicleState] = field(default_factory=list)
    sent: list[Any] = field(default_factory=list)
    init: tuple[float, float, float, float] | None = None
    result: Any = None
    clock: list[float] = field(default_factory=list)


class FlightRecorder:
    """One flight folder. Use: `rec = FlightRecorder(root, config, clock); rec.start();
    source, tracker, link = rec.instrument(source, tracker, link)`, build the pipeline with those and
    `rec.wrap_clock(clock)`, pass `rec` as a pipeline sink; `rec.attach_link(link)` for the tlog;
    `rec.stop()` at the end (joins the writer threads). app.service does exactly this."""

    def __init__(self, root: str | os.PathLike[str], config: AppConfig, clock: Clock,
                 recorder_config: RecorderConfig | None = None, *,
                 wall_time: Callable[[], float] = time.time, name: str | None = None) -> None:
        """`recorder_config` defaults to `config.recorder` (the `[recorder]` section); RecorderError if
        it is out of range (checked like a config file, since it may have been built in code)."""
        self.root = Path(root)
        self.config = config
        self.clock = clock
        try:
            self.rc = validate_section("recorder", recorder_config or config.recorder)
        except ConfigError as exc:
            raise RecorderError(str(exc)) from exc
        self._wall = wall_time
        self._name = name
        self.path: Path | None = None
        self._frames: queue.Queue[tuple[int, Frame, float] | None] = queue.Queue(FRAME_QUEUE)
        self._records: queue.Queue[tuple[str, Any] | None] = queue.Queue(RECORD_QUEUE)
        self._thread: threading.Thread | None = None
        self._frame_thread: threading.Thread | None = None
        self._lock = threading.Lock()  # the current step (pipeline hooks); never held during I/O
        self._io_lock = threading.Lock()  # the files (writer and frame threads)
        self._step: _Step | None = None
        self._steps = 0
        self._frame_index = 0
        self._last_frame_t = -math.inf
        self._pipeline_thread: int | None = None
        self._last_state: VehicleState | None = None
        self._last_config: AppConfig | None = None
        self._pipeline: Any = None
        self._unsubscribe: list[Callable[[], None]] = []
        self.recording = False
        self.frames_enabled = True
        self.dropped = {"frames": 0, "records": 0}
        self.warnings: list[str] = []
        self._files: dict[str, Any] = {}
        self._frames_csv: Any = None
        self._frames_offset = 0
        self._clock_offset = 0.0
        self._budget_lock = threading.Lock()  # the byte accounting below (writer and frame threads)
        self._written = 0  # bytes this flight has written (every file)
        self._others = 0  # bytes of the other flights in record_dir (rotation may shrink it)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> Path:
        """Rotate old flights, create the flight folder and start the writer threads; returns the folder."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecorderError(f"record dir {self.root}: cannot create: {exc.strerror or exc}") from exc
        self._rotate(keep=None)
        self._others = int(_folder_mb(self.root) * 1e6)
        wall = self._wall()
        self._clock_offset = wall - self.clock.now()
        base = self._name or time.strftime("%Y%m%d-%H%M%S", time.gmtime(wall))
        path = self.root / base
        n = 1
        while path.exists():
            n += 1
            path = self.root / f"{base}-{n}"
        try:
            path.mkdir()
            (path / "config.toml").write_text(config_to_toml(self.config), encoding="utf-8")
            meta = {
                "format": FORMAT, "version": FORMAT_VERSION, "created_utc": time.strftime(
                    "%Y-%m-%dT%H:%M:%SZ", time.gmtime(wall)),
                "clock_offset": self._clock_offset, "vehicle_id": self.config.machine.vehicle_id,
                "frame_format": self.rc.frame_format, "frames_file": self._frames_name(),
                "recorder": dataclasses.asdict(self.rc),
            }
            (path / "meta.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
            for name in ("steps.jsonl", "cycles.jsonl", "events.jsonl"):
                self._files[name] = open(path / name, "a", encoding="utf-8", buffering=1)  # noqa: SIM115
            self._files["frames"] = open(path / self._frames_name(), "ab")  # noqa: SIM115
            csv_file = open(path / "frames.csv", "a", encoding="utf-8", newline="", buffering=1)  # noqa: SIM115
            self._files["frames.csv"] = csv_file
            self._frames_csv = csv.writer(csv_file)
            self._frames_csv.writerow(["index", "seq", "t_capture", "t_read", "offset", "length"])
            self._files["link.tlog"] = open(path / "link.tlog", "ab")  # noqa: SIM115
            self._written = int(_folder_mb(path) * 1e6) + 64  # config, meta, the csv header
        except OSError as exc:
            self._close_files()
            raise RecorderError(f"flight folder {path}: {exc.strerror or exc}") from exc
        self.path = path
        self.recording = True
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._frame_thread = threading.Thread(target=self._frame_loop, name="recorder-frames", daemon=True)
        self._thread.start()
        self._frame_thread.start()
        self.event("recorder", f"recording to {path}")
        log.info("recording flight to %s", path)
        return path

    def stop(self) -> None:
        """Flush the last step, drain the queues, close the files; the threads are joined."""
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe.clear()
        with self._lock:
            self._flush_step()
        if self._frame_thread is not None:
            self._frames.put(None)
            self._frame_thread.join(timeout=10)
            self._frame_thread = None
        if self._thread is not None:
            self.event("recorder", f"stopped; dropped {self.dropped}")
            self._records.put(None)
            self._thread.join(timeout=10)
            self._thread = None
        self._close_files()
        self.recording = False

    def instrument(self, source: Any, tracker: Any, link: Any) -> tuple[Any, Any, Any]:
        """Wrap the pipeline's source, tracker and link so each step is recorded (build the pipeline with these)."""
        self.event("tracker", str(getattr(tracker, "name", type(tracker).__name__)))
        return RecordingSource(source, self), RecordingTracker(tracker, self), RecordingLink(link, self)

    def wrap_clock(self, clock: Clock) -> RecordingClock:
        """The clock to give the pipeline: its readings are recorded per step (see RecordingClock)."""
        return RecordingClock(clock, self)

    def attach_link(self, link: Any) -> None:
        """Write every packet the link receives and sends to link.tlog (through its `on_bytes` hook).

        Both directions matter for debugging: the setpoints, ACKs and STATUSTEXTs we sent sit between
        the autopilot's messages exactly as they went out. A link without the hook (a test double)
        gives an empty tlog."""
        on_bytes = getattr(link, "on_bytes", None)
        if on_bytes is None:
            log.info("flight recorder: %s has no on_bytes hook; link.tlog stays empty", type(link).__name__)
            return
        self._unsubscribe.append(on_bytes(self._on_bytes))

    def follow_config(self, pipeline: Any) -> None:
        """Log config changes made in flight ({"cmd": "set"}) as events, so replay applies them too."""
        self._pipeline = pipeline
        self._last_config = pipeline.config

    # ------------------------------------------------------ hooks (pipeline thread)
    def __call__(self, record: CycleRecord) -> None:
        """The pipeline sink: one CycleRecord per cycle."""
        if not self.recording:
            return
        try:
            step = self._steps - 1
            self._put(("cycle", (step, record)))
            if record.transition:
                self.event("transition", record.transition, step)
            for note in record.extra.get("notes", ()):
                self.event("note", str(note), step)
            pipeline = self._pipeline
            if pipeline is not None and pipeline.config is not self._last_config:
                self._config_changed(self._last_config, pipeline.config, step)
                self._last_config = pipeline.config
        except Exception:  # noqa: BLE001 - the recorder must never break the follow loop
            self._fail("recording a cycle failed")

    def on_read(self, frame: Frame | None) -> None:
        if not self.recording:
            return
        try:
            t = self.clock.now()
            with self._lock:
                self._flush_step()
                self._pipeline_thread = threading.get_ident()
                index = None
                if frame is not None and self.frames_enabled and self._frame_due(frame.t_capture):
                    try:
                        self._frames.put_nowait((self._frame_index, frame, t))
                        index = self._frame_index
                        self._frame_index += 1
                        self._last_frame_t = frame.t_capture
                    except queue.Full:
                        self.dropped["frames"] += 1
                self._step = _Step(self._steps, t, frame.seq if frame else None,
                                   frame.t_capture if frame else None, index)
                self._steps += 1
        except Exception:  # noqa: BLE001
            self._fail("recording a frame failed")

    def on_state(self, state: VehicleState) -> None:
        if self._step is not None and threading.get_ident() == self._pipeline_thread:
            with self._lock:
                if self._step is not None:
                    self._step.states.append(state)

    def on_clock(self, t: float) -> None:
        if self._step is not None and threading.get_ident() == self._pipeline_thread:
            with self._lock:
                if self._step is not None:
                    self._step.clock.append(t)

    def on_sent(self, sp: Any) -> None:
        with self._lock:
            if self._step is not None:
                self._step.sent.append(sp)

    def on_init(self, box: Any) -> None:
        with self._lock:
            if self._step is not None:
                self._step.init = tuple(float(v) for v in box)  # type: ignore[assignment]

    def on_result(self, result: Any) -> None:
        with self._lock:
            if self._step is not None:
                self._step.result = result

    def event(self, kind: str, text: str, step: int | None = None, **extra: Any) -> None:
        self._put(("event", {"t": self.clock.now(), "step": step, "kind": kind, "text": text, **extra}))

    def _on_bytes(self, direction: str, data: bytes) -> None:
        """The link's raw-bytes hook ("in" on its reader thread, "out" under its writer lock): queue only."""
        if not self.recording:
            return
        try:
            self._put(("tlog", (self.clock.now() + self._clock_offset, data)))
        except Exception:  # noqa: BLE001
            self._fail("recording a MAVLink packet failed")

    # ---------------------------------------------------------------- internals
    def _frames_name(self) -> str:
        return "frames.mjpg" if self.rc.frame_format == "jpeg" else "frames.pngs"

    def _frame_due(self, t_capture: float) -> bool:
        if self.rc.max_frame_rate <= 0:
            return True
        return t_capture - self._last_frame_t >= 1.0 / self.rc.max_frame_rate - 1e-9

    def _flush_step(self) -> None:
        """Queue the finished step (caller holds the lock). States are stored only when they change."""
        s = self._step
        if s is None:
            return
        self._step = None
        d: dict[str, Any] = {"i": s.i, "t": s.t}
        if s.seq is not None:
            d.update(seq=s.seq, t_capture=s.t_capture, frame=s.frame)
        # One entry per read of link.state in this step: the state, or None for "same as the previous".
        states: list[dict[str, Any] | None] = []
        for st in s.states:
            if st is not self._last_state and st != self._last_state:
                states.append(state_to_dict(st))
                self._last_state = st
            else:
                states.append(None)
        if any(x is not None for x in states):
            d["states"] = states
        if s.clock:
            d["clock"] = s.clock
        if s.sent:
            d["sent"] = [sent_to_dict(sp) for sp in s.sent]
        if s.init is not None:
            d["init"] = list(s.init)
        if s.result is not None:
            r = s.result
            d["result"] = [*map(_num, r.box), _num(r.score), bool(r.present)]
        self._put(("step", d))

    def _put(self, item: tuple[str, Any]) -> None:
        if not self.recording:
            return
        try:
            self._records.put_nowait(item)
        except queue.Full:
            self.dropped["records"] += 1

    def _config_changed(self, old: AppConfig | None, new: AppConfig, step: int) -> None:
        from app.config import SETTABLE_SECTIONS

        for section in SETTABLE_SECTIONS:
            a, b = getattr(old, section, None), getattr(new, section)
            if a == b:
                continue
            for f in dataclasses.fields(b):
                va, vb = getattr(a, f.name, None), getattr(b, f.name)
                if va != vb:
                    self.event("set", f"{section}.{f.name} = {vb!r}", step, key=f"{section}.{f.name}",
                               value=list(vb) if isinstance(vb, tuple) else vb)

    def _fail(self, what: str) -> None:
        log.exception("flight recorder: %s; recording stopped (following continues)", what)
        self.recording = False

    def _warn_once(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)
            log.warning("flight recorder: %s", text)
            # Written directly: this runs on the writer thread, which owns the files.
            self._write_line("events.jsonl", {"t": self.clock.now(), "step": None, "kind": "recorder",
                                              "text": text}, final=True)

    # ------------------------------------------------------------ writer threads
    def _frame_loop(self) -> None:
        import cv2

        lower_priority()  # the follow loop first (app/threads.py)

        if self.rc.frame_format == "jpeg":
            ext, params = ".jpg", [int(cv2.IMWRITE_JPEG_QUALITY), self.rc.jpeg_quality]
        else:
            ext, params = ".png", [int(cv2.IMWRITE_PNG_COMPRESSION), self.rc.png_compression]
        while True:
            item = self._frames.get()
            if item is None:
                return
            index, frame, t_read = item
            if not self.frames_enabled:
                continue
            try:
                ok, buf = cv2.imencode(ext, frame.image, params)
                if not ok:
                    self._warn_once(f"frame {frame.seq}: OpenCV could not encode it; skipped")
                    continue
                data = buf.tobytes()
                if not self._admit(len(data) + 96, frames=True):  # + its frames.csv row
                    continue
                with self._io_lock:
                    f = self._files.get("frames")
                    if f is None:
                        return
                    f.write(data)
                    f.flush()
                    self._frames_csv.writerow([index, frame.seq, repr(frame.t_capture), repr(t_read),
                                               self._frames_offset, len(data)])
                    self._frames_offset += len(data)
            except OSError as exc:
                self._disk_error(exc)
            except Exception:  # noqa: BLE001
                self._fail("writing a frame failed")
                return

    def _write_loop(self) -> None:
        lower_priority()  # the follow loop first (app/threads.py)
        last_sync = time.monotonic()  # I/O pacing only: not pipeline time
        last_check = -math.inf
        while True:
            try:
                item = self._records.get(timeout=0.2)
            except queue.Empty:
                item = ("idle", None)
            if item is None:
                self._sync()
                return
            try:
                kind, payload = item
                if kind == "step":
                    self._write_line("steps.jsonl", payload)
                elif kind == "cycle":
                    step, record = payload
                    self._write_line("cycles.jsonl", {"step": step, **record.to_dict()})
                elif kind == "event":
                    self._write_line("events.jsonl", payload)
                elif kind == "tlog":
                    t_wall, buf = payload
                    if self._admit(8 + len(buf)):
                        with self._io_lock:
                            f = self._files.get("link.tlog")
                            if f is not None:
                                f.write(struct.pack(">Q", int(t_wall * 1e6)) + buf)
                mono = time.monotonic()
                if mono - last_sync >= self.rc.fsync_interval:
                    self._sync()
                    last_sync = mono
                if mono - last_check >= 1.0:
                    self._check_disk()
                    last_check = mono
            except OSError as exc:
                self._disk_error(exc)
            except Exception:  # noqa: BLE001
                self._fail("writing records failed")
                return

    def _write_line(self, name: str, payload: dict[str, Any], final: bool = False) -> None:
        """One JSON line; `final` lines (the recorder's own warnings) may use the FINAL_LINES reserve."""
        line = json.dumps(payload, separators=(",", ":")) + "\n"
        if not self._admit(len(line.encode("utf-8")), final=final):
            return
        with self._io_lock:
            f = self._files.get(name)
            if f is not None:
                f.write(line)

    def _sync(self) -> None:
        with self._io_lock:
            files = list(self._files.values())
        for f in files:
            try:
                f.flush()
                os.fsync(f.fileno())
            except (OSError, ValueError):
                pass

    def _check_disk(self) -> None:
        if self.path is None:
            return
        try:
            free_mb = shutil.disk_usage(self.path).free / 1e6
        except OSError:
            return
        if free_mb < self.rc.min_free_mb and self.frames_enabled:
            self.frames_enabled = False
            self._warn_once(f"only {free_mb:.0f} MB free (< {self.rc.min_free_mb:g}): frames no longer recorded")

    def _admit(self, nbytes: int, frames: bool = False, final: bool = False) -> bool:
        """May `nbytes` more be written within `recorder.max_total_mb` (every file of every flight)?

        Frames may use the budget less LOG_SHARE, the logs all of it less FINAL_LINES (kept for the
        recorder's own last words). When a write does not fit, older flights are deleted first; if it
        still does not fit, frames stop (a frame) or the whole recording stops (a log line), with a
        warning in events.jsonl and the log. Following never stops because of the recorder.
        """
        budget = int(self.rc.max_total_mb * 1e6)
        limit = budget - FINAL_LINES if not final else budget
        if frames:
            limit = int(budget * (1.0 - LOG_SHARE))
        with self._budget_lock:
            if self._others + self._written + nbytes > limit and self._others > 0:
                self._rotate(keep=self.path, budget_mb=(limit - nbytes) / 1e6)
                self._others = max(0, int(_folder_mb(self.root) * 1e6) - self._written)
            fits = self._others + self._written + nbytes <= limit
            if fits:
                self._written += nbytes
        if fits:
            return True
        if frames:
            if self.frames_enabled:
                self.frames_enabled = False
                self._warn_once(f"disk budget of {self.rc.max_total_mb:g} MB (recorder.max_total_mb) all but spent: "
                                f"frames no longer recorded, the logs go on in the last {LOG_SHARE:.0%}")
            return False
        if not final and self.recording:
            self._warn_once(f"disk budget of {self.rc.max_total_mb:g} MB (recorder.max_total_mb) spent: "
                            "recording stopped (following continues)")
            self.frames_enabled = False
            self.recording = False
        return False

    @property
    def bytes_written(self) -> int:
        """Bytes this flight wrote to disk so far (every file), as the budget counts them."""
        return self._written

    def _disk_error(self, exc: OSError) -> None:
        """ENOSPC and friends: stop recording (with a warning), never the follow."""
        self.frames_enabled = False
        self.recording = False
        log.warning("flight recorder stopped: %s (following continues)", exc.strerror or exc)
        if exc.strerror and exc.strerror not in self.warnings:
            self.warnings.append(f"stopped: {exc.strerror}")

    def _rotate(self, keep: Path | None, budget_mb: float | None = None) -> None:
        """Delete the oldest flights while there are too many or they use more than `budget_mb`
        (default recorder.max_total_mb) of disk."""
        budget = self.rc.max_total_mb if budget_mb is None else budget_mb
        flights = sorted(p for p in self.root.iterdir() if p.is_dir() and (p / "meta.json").exists()
                         and p != keep)
        sizes = {p: _folder_mb(p) for p in flights}
        total = sum(sizes.values()) + (_folder_mb(keep) if keep is not None else 0.0)
        while flights and (len(flights) > self.rc.max_flights - 1 or total > budget):
            oldest = flights.pop(0)
            shutil.rmtree(oldest, ignore_errors=True)
            total -= sizes[oldest]
            log.info("flight recorder: deleted old flight %s (%.0f MB)", oldest.name, sizes[oldest])

    def _close_files(self) -> None:
        with self._io_lock:
            files, self._files = self._files, {}
        for f in files.values():
            try:
                f.flush()
                os.fsync(f.fileno())
                f.close()
            except (OSError, ValueError):
                pass


def _folder_mb(path: Path) -> float:
    total = 0
    for dirpath, _, names in os.walk(path):
        for n in names:
            with contextlib.suppress(OSError):
                total += os.stat(os.path.join(dirpath, n)).st_size
    return total / 1e6


def open_recorder(config: AppConfig, clock: Clock) -> FlightRecorder | None:
    """What `app.service` calls when machine.record_dir is set, before it builds the pipeline.

    Returns a started recorder (settings from `config.recorder`), or None with a warning if the
    settings are bad or the folder cannot be made: a flight without a record still flies. The caller
    builds the pipeline with `rec.instrument(source, tracker, link)` and `rec.wrap_clock(clock)`, then
    `rec.attach_link(link)`, `rec.follow_config(pipeline)` and `pipeline.add_sink(rec)`.
    """
    try:
        rec = FlightRecorder(config.machine.record_dir, config, clock)
        rec.start()
    except RecorderError as exc:
        log.warning("not recording: %s", exc)
        return None
    return rec
