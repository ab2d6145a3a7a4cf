"""Re-run a recorded flight through tracker, smoother, controller and supervisor; compare with what flew.

`tu3-follow replay FLIGHT_DIR [FLIGHT_DIR ...] [--tracker NAME] [--config FILE] --report OUT.json
[--video OUT.mp4] [--plots DIR] [--compare OTHER_CONFIG_OR_TRACKER] [--jobs N]`

The replay drives the real `FollowPipeline.step()` once per recorded step, on a replay clock that
gives the pipeline the times it read in flight: a replay source returns the recorded frames (with their seq and
capture times), a replay link returns the vehicle states the pipeline read in flight and records
what the replayed supervisor sends. The tracker is re-run on the frames; `--tracker logged` reuses
the recorded tracker outputs instead, to tune smoother/controller/safety alone. Engage, stop and
in-flight "set" commands are re-issued at the step where they took effect.

The report compares, step by step, the setpoints sent (type and every field) and the supervisor
states with the recorded ones, and the replayed tracker boxes with the recorded boxes; with a GOT-10k
`groundtruth.txt` in the flight folder (line k = the frame with seq k+1, as `ImageFolderSource`
numbers a clip) it scores both trackers too. The same flight and config always give the same
report. With the same tracker and config and a deterministic tracker, the setpoints are identical,
for harness flights (stepped clock) and real-time ones alike; with JPEG frames the tracker may see
slightly different pixels (PNG frames, `frame_format = "png"`, are lossless), and the report
measures how much that changes.

A damaged flight (a cut-off last line, unreadable lines, frames missing from the frames file)
replays what is readable and lists exactly what was skipped; a missing piece (no meta.json,
steps.jsonl, config or frames file) is a ReplayError naming it.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.records import json_ready

log = logging.getLogger(__name__)

LOGGED = "logged"  # --tracker logged: the recorded tracker outputs


class ReplayError(Exception):
    """A flight folder cannot be replayed (names the file and what is wrong with it)."""


# --------------------------------------------------------------------------------- loading
@dataclass
class Flight:
    """A recorded flight folder, read as far as it is readable."""

    path: Path
    meta: dict[str, Any]
    steps: list[dict[str, Any]]
    cycles: dict[int, dict[str, Any]]
    events: list[dict[str, Any]]
    frames_path: Path
    frame_index: dict[int, tuple[int, int]]  # recorded frame index -> (offset, length)
    groundtruth: Any  # np.ndarray (N, 4) or None
    skipped: list[str] = field(default_factory=list)

    def frame(self, index: int) -> Any:
        """The recorded image `index` (BGR uint8), or None if it cannot be read."""
        import cv2
        import numpy as np

        where = self.frame_index.get(index)
        if where is None:
            return None
        offset, length = where
        with open(self.frames_path, "rb") as f:
            f.seek(offset)
            data = f.read(length)
        if len(data) != length:
            return None
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _read_jsonl(path: Path, skipped: list[str], required: bool) -> list[dict[str, Any]]:
    if not path.is_file():
        if required:
            raise ReplayError(f"{path}: missing (not a flight folder written by app.recorder?)")
        skipped.append(f"{path.name}: missing")
        return []
    out = []
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
        except json.JSONDecodeError as exc:
            last = n == len(lines) and not text.endswith("\n")
            skipped.append(f"{path.name}:{n}: {'cut-off last line' if last else 'unreadable line'} ({exc.msg})")
            continue
        if not isinstance(item, dict):
            skipped.append(f"{path.name}:{n}: not a JSON object")
            continue
        out.append(item)
    return out


def load_flight(path: str | Path) -> Flight:
    import numpy as np

    p = Path(path)
    if not p.is_dir():
        raise ReplayError(f"{p}: no such flight folder")
    meta_path = p / "meta.json"
    if not meta_path.is_file():
        raise ReplayError(f"{meta_path}: missing (not a flight folder written by app.recorder?)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ReplayError(f"{meta_path}: not valid JSON: {exc}") from exc
    if meta.get("format") != "tu3-flight":
        raise ReplayError(f"{meta_path}: format {meta.get('format')!r} is not a tu3-flight")
    skipped: list[str] = []
    steps = _read_jsonl(p / "steps.jsonl", skipped, required=True)
    if not steps:
        raise ReplayError(f"{p / 'steps.jsonl'}: no readable step")
    for n, s in enumerate(steps):
        if s.get("i") != n:
            skipped.append(f"steps.jsonl: step {n} is missing or out of order (found {s.get('i')}); "
                           "replay stops there")
            steps = steps[:n]
            break
    cycles = {int(c["step"]): c for c in _read_jsonl(p / "cycles.jsonl", skipped, required=False)
              if isinstance(c.get("step"), int)}
    events = _read_jsonl(p / "events.jsonl", skipped, required=False)
    frames_path = p / str(meta.get("frames_file", "frames.mjpg"))
    index: dict[int, tuple[int, int]] = {}
    if any(s.get("frame") is not None for s in steps):
        if not frames_path.is_file():
            raise ReplayError(f"{frames_path}: missing, but steps.jsonl refers to recorded frames")
        size = frames_path.stat().st_size
        csv_path = p / "frames.csv"
        if not csv_path.is_file():
            raise ReplayError(f"{csv_path}: missing (the byte offsets of the frames)")
        with open(csv_path, newline="", encoding="utf-8") as f:
            for n, row in enumerate(csv.reader(f), 1):
                if n == 1 or not row:
                    continue
                try:
                    i, offset, length = int(row[0]), int(row[4]), int(row[5])
                except (ValueError, IndexError):
                    skipped.append(f"frames.csv:{n}: unreadable row {row!r}")
                    continue
                if offset + length > size:
                    skipped.append(f"frames.csv:{n}: frame {i} lies beyond the end of {frames_path.name}")
                    continue
                index[i] = (offset, length)
    gt = None
    gt_path = p / "groundtruth.txt"
    if gt_path.is_file():
        try:
            gt = np.loadtxt(gt_path, delimiter=",", dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise ReplayError(f"{gt_path}: not GOT-10k x,y,w,h lines: {exc}") from exc
        if gt.shape[1] != 4:
            raise ReplayError(f"{gt_path}: expected 4 numbers per line, got {gt.shape[1]}")
    return Flight(p, meta, steps, cycles, events, frames_path, index, gt, skipped)


# ---------------------------------------------------------------------------- replay parts
class ReplayLink:
    """Plays back the vehicle states the pipeline read in flight and records what replay sends."""

    def __init__(self) -> None:
        from drivers.vehicle import VehicleState

        self._current = VehicleState()
        self._entries: list[Any] = []
        self._i = 0
        self.step = -1
        self.sent: dict[int, list[Any]] = {}
        self.texts: list[str] = []
        self.peeking = False

    def begin(self, step: int, entries: list[Any] | None) -> None:
        from app.recorder import state_from_dict

        # Reads of the previous step the replay did not repeat (e.g. a command check made between
        # steps in a stepped flight) still moved the "previous state" the next entries refer to.
        for entry in self._entries[self._i:]:
            if entry is not None:
                self._current = state_from_dict(entry)
        self.step = step
        self._entries = entries or []
        self._i = 0

    @property
    def state(self) -> Any:
        from app.recorder import state_from_dict

        if self.peeking:  # a command check from "another thread" in flight: not a pipeline read
            entry = self._entries[self._i] if self._i < len(self._entries) else None
            return state_from_dict(entry) if entry is not None else self._current
        if self._i < len(self._entries):
            entry = self._entries[self._i]
            self._i += 1
            if entry is not None:
                self._current = state_from_dict(entry)
        return self._current

    def send_setpoint(self, sp: Any) -> None:
        self.sent.setdefault(self.step, []).append(sp)

    def send_stop(self) -> None:
        self.sent.setdefault(self.step, []).append(None)

    def statustext(self, text: str, *args: Any, **kwargs: Any) -> None:
        self.texts.append(text)

    def set_tracking_status(self, active: bool, box_norm: Any) -> None:
        pass

    def set_track_handler(self, fn: Any) -> None:
        pass

    def on(self, msg_type: str, handler: Any) -> Callable[[], None]:
        return lambda: None


class ReplayClock:
    """Gives the pipeline, step by step, the clock readings it took in flight (then holds the last one).

    Without recorded readings (a recorder without `wrap_clock`) it is set to the step's recorded times.
    Reads made while `peeking` (commands that in flight came from other threads) do not consume."""

    def __init__(self, start: float) -> None:
        self._t = start
        self._values: list[float] = []
        self._i = 0
        self.peeking = False

    def begin(self, values: list[float] | None) -> None:
        self._values = [float(v) for v in values or []]
        self._i = 0

    def set(self, t: float) -> None:
        self._t = max(self._t, t)

    def now(self) -> float:
        if not self.peeking and self._i < len(self._values):
            self._t = self._values[self._i]
            self._i += 1
        return self._t

    def sleep(self, seconds: float) -> None:
        pass


class ReplaySource:
    """Returns the recorded frames step by step and moves the clock to each step's recorded time."""

    def __init__(self, flight: Flight, clock: Any, link: ReplayLink,
                 on_step: Callable[[int, dict[str, Any]], None]) -> None:
        self.flight = flight
        self.clock = clock
        self.link = link
        self.on_step = on_step
        self.i = -1
        self.done = False
        self.missing_frames: list[int] = []

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def stats(self) -> Any:
        from drivers.frames import SourceStats

        return SourceStats(frames=max(0, self.i + 1))

    def step_record(self) -> dict[str, Any] | None:
        return self.flight.steps[self.i] if 0 <= self.i < len(self.flight.steps) else None

    def cycle_t(self) -> float | None:
        c = self.flight.cycles.get(self.i)
        return float(c["t"]) if c is not None and c.get("t") is not None else None

    def advance_to(self, t: float) -> None:
        if self.step_record() is None or "clock" not in (self.step_record() or {}):
            self.clock.set(t)

    def read(self) -> Any:
        from drivers.frames import Frame

        self.i += 1
        if self.i >= len(self.flight.steps):
            self.done = True
            return None
        s = self.flight.steps[self.i]
        # In flight the pipeline's `now` was read right after the source returned (recorded as "t");
        # a step without a tracker update has only that `now`, which its cycle record keeps exactly.
        t_cycle = self.cycle_t()
        if "clock" in s:
            self.clock.set(float(s["t"]))
            self.clock.begin(s["clock"])
        else:
            self.clock.begin(None)
            self.advance_to(t_cycle if t_cycle is not None and "result" not in s else float(s["t"]))
        self.link.begin(self.i, s.get("states"))
        self.on_step(self.i, s)
        if s.get("seq") is None:
            return None
        index = s.get("frame")
        image = self.flight.frame(int(index)) if index is not None else None
        if image is None:
            self.missing_frames.append(self.i)
            return None
        return Frame(image=image, t_capture=float(s["t_capture"]), seq=int(s["seq"]))


class ReplayTracker:
    """The tracker under replay; after each update the clock moves to the step's recorded end time."""

    def __init__(self, inner: Any, source: ReplaySource) -> None:
        self.inner = inner
        self.source = source
        self.name = str(getattr(inner, "name", type(inner).__name__))

    def init(self, frame: Any, box: Any) -> None:
        self.inner.init(frame, box)

    def update(self, frame: Any) -> Any:
        result = self.inner.update(frame)
        t = self.source.cycle_t()
        if t is not None:
            self.source.advance_to(t)
        return result


class LoggedTracker:
    """`--tracker logged`: the tracker outputs recorded in flight, step by step."""

    name = LOGGED

    def __init__(self, source: ReplaySource) -> None:
        self.source = source

    def init(self, frame: Any, box: Any) -> None:
        pass

    def update(self, frame: Any) -> Any:
        from tracker.base import TrackResult

        s = self.source.step_record() or {}
        r = s.get("result")
        if r is None:
            h, w = frame.shape[:2]
            return TrackResult((0.0, 0.0, float(w), float(h)), 0.0, False)
        return TrackResult((r[0], r[1], r[2], r[3]), r[4], bool(r[5]))


def command_for_box(box: Sequence[float], width: int, height: int, point_box_size: float) -> Any:
    """A RECTANGLE command that the pipeline turns into exactly `box` (searching a few float ulps)."""
    from app.pipeline import command_to_box
    from drivers.vehicle import TrackCommand, TrackCommandKind

    x, y, w, h = (float(v) for v in box)
    base = [x / width, y / height, (x + w) / width, (y + h) / height]

    def candidates(v: float) -> list[float]:
        out, up, down = [v], v, v
        for _ in range(4):
            up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
            out += [up, down]
        return [min(1.0, max(0.0, c)) for c in out]

    target = (x, y, w, h)

    def rect(c: Sequence[float]) -> TrackCommand:
        return TrackCommand(TrackCommandKind.RECTANGLE, c[0], c[1], c[2], c[3], source="replay")

    def search(axis: int, corners: list[float]) -> tuple[float, float]:
        """Corners `axis` and `axis + 2` (0: x1, x2; 1: y1, y2) giving exactly the target's position and
        size on that axis; the other axis is kept (command_to_box clips the two axes independently)."""
        for lo in candidates(corners[axis]):
            for hi in candidates(corners[axis + 2]):
                trial = list(corners)
                trial[axis], trial[axis + 2] = lo, hi
                bx = command_to_box(rect(trial), width, height, point_box_size)
                if bx[axis] == target[axis] and bx[axis + 2] == target[axis + 2]:
                    return lo, hi
        return corners[axis], corners[axis + 2]

    corners = list(base)
    corners[0], corners[2] = search(0, corners)
    corners[1], corners[3] = search(1, corners)
    cmd = rect(corners)
    exact = command_to_box(cmd, width, height, point_box_size) == target
    return cmd, exact


# ------------------------------------------------------------------------------ the replay
@dataclass
class ReplayRun:
    """What one replay produced, per step."""

    tracker: str
    config_source: str
    records: dict[int, Any]  # step -> CycleRecord of the replay
    sent: dict[int, list[Any]]  # step -> setpoints/stops (None) the replay sent
    results: dict[int, Any]  # step -> TrackResult of the replay tracker
    notes: list[str]
    missing_frames: list[int]


def _config_for(flight: Flight, config_path: str | None) -> Any:
    from app.config import load_config
    from app.errors import ConfigError

    path = Path(config_path) if config_path else flight.path / "config.toml"
    if not path.is_file():
        raise ReplayError(f"{path}: missing (the config the flight ran with); pass --config FILE")
    try:
        return load_config(path)
    except ConfigError as exc:
        raise ReplayError(str(exc)) from exc


def _build_tracker(name: str | None, config: Any, source: ReplaySource) -> Any:
    if name == LOGGED:
        return ReplayTracker(LoggedTracker(source), source)
    from dataclasses import replace

    from app.errors import AppError

    cfg = config if name is None else replace(config, tracker=replace(config.tracker, name=name, params={}))
    try:
        from app.service import build_configured_tracker

        return ReplayTracker(build_configured_tracker(cfg), source)
    except AppError as exc:
        raise ReplayError(f"tracker {cfg.tracker.name}: {exc}") from exc


def replay_flight(flight: Flight, *, tracker: str | None = None, config_path: str | None = None,
                  progress: bool = False) -> ReplayRun:
    """Run the recorded steps through a fresh FollowPipeline; deterministic for a given flight and config."""
    from app.pipeline import FollowPipeline

    config = _config_for(flight, config_path)
    clock = ReplayClock(start=float(flight.steps[0]["t"]))
    link = ReplayLink()
    notes: list[str] = []
    holder: dict[str, Any] = {}
    set_events: dict[int, list[dict[str, Any]]] = {}
    for ev in flight.events:
        if ev.get("kind") == "set" and isinstance(ev.get("step"), int):
            set_events.setdefault(ev["step"], []).append(ev)

    def on_step(i: int, s: dict[str, Any]) -> None:
        pipeline = holder["pipeline"]
        cycle = flight.cycles.get(i) or {}
        for note in (cycle.get("extra") or {}).get("notes", []):
            if isinstance(note, str) and note.startswith("disengaged: "):
                pipeline.disengage(note[len("disengaged: "):])
        for ev in set_events.get(i, []):
            ok, why = pipeline.set_value(ev["key"], ev["value"])
            if not ok:
                notes.append(f"step {i}: set {ev['key']} refused in replay: {why}")
        if s.get("init") is not None:
            size = pipeline.frame_size
            if size is None:
                notes.append(f"step {i}: engage skipped: no frame before it")
                return
            cmd, exact = command_for_box(s["init"], size[0], size[1], pipeline.config.safety.point_box_size)
            if not exact:
                notes.append(f"step {i}: the init box could not be reproduced exactly")
            link.peeking = clock.peeking = True
            try:
                ok, why = pipeline.engage(cmd)
            finally:
                link.peeking = clock.peeking = False
            if not ok:
                notes.append(f"step {i}: engage refused in replay: {why}")

    source = ReplaySource(flight, clock, link, on_step)
    if tracker is None:  # the tracker that flew (the recorder notes it), else the config's
        flown = [str(ev.get("text")) for ev in flight.events if ev.get("kind") == "tracker"]
        if flown and flown[-1] != config.tracker.name:
            tracker = flown[-1]
    trk = _build_tracker(tracker, config, source)
    results: dict[int, Any] = {}

    class _Capture:
        def __init__(self, inner: Any) -> None:
            self.inner = inner
            self.name = getattr(inner, "name", "?")

        def init(self, frame: Any, box: Any) -> None:
            self.inner.init(frame, box)

        def update(self, frame: Any) -> Any:
            r = self.inner.update(frame)
            results[source.i] = r
            return r

    pipeline = FollowPipeline(config, source, _Capture(trk), link, clock)
    holder["pipeline"] = pipeline
    records: dict[int, Any] = {}
    steps = range(len(flight.steps))
    iterator: Iterator[int] | Any = iter(steps)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(steps, desc=f"replay {flight.path.name}", unit="step", leave=False)
    for _ in iterator:
        record = pipeline.step()
        if record is not None:
            records[source.i] = record
    if any(ev.get("kind") == "recorder" and str(ev.get("text", "")).startswith("stopped") for ev in flight.events):
        # The flight ended with a normal shutdown (pipeline.stop() sends a zero if it was following): do the same.
        pipeline.stop(reason="replay end")
    return ReplayRun(getattr(trk, "name", str(tracker)), config.source, records, link.sent, results, notes,
                     source.missing_frames)


# ---------------------------------------------------------------------------- comparing
def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return bool(a == b)


def _sent_dicts(items: Sequence[Any]) -> list[dict[str, Any]]:
    from app.recorder import sent_to_dict

    return [sent_to_dict(x) for x in items]


def compare_setpoints(a: dict[int, list[dict[str, Any]]], b: dict[int, list[dict[str, Any]]],
                      steps: int) -> dict[str, Any]:
    """Step-by-step comparison of two sets of sends (type and every field)."""
    identical = differing = 0
    first = None
    max_diff: dict[str, float] = {}
    count_a = count_b = 0
    for i in range(steps):
        la, lb = a.get(i, []), b.get(i, [])
        count_a += len(la)
        count_b += len(lb)
        if not la and not lb:
            continue
        same = len(la) == len(lb) and all(
            x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x) for x, y in zip(la, lb, strict=False))
        if same:
            identical += 1
        else:
            differing += 1
            if first is None:
                first = {"step": i, "flight": la, "replay": lb}
        for x, y in zip(la, lb, strict=False):
            if x.get("type") != y.get("type"):
                continue
            for k, v in x.items():
                w = y.get(k)
                if isinstance(v, float) and isinstance(w, float) and math.isfinite(v) and math.isfinite(w):
                    max_diff[k] = max(max_diff.get(k, 0.0), abs(v - w))
    return {"flight_sends": count_a, "replay_sends": count_b, "identical_steps": identical,
            "differing_steps": differing, "first_difference": first,
            "max_abs_diff": dict(sorted(max_diff.items()))}


def _tracker_agreement(flight: Flight, run: ReplayRun) -> dict[str, Any]:
    import numpy as np

    from tracker.metrics import center_error, iou

    live, rep = [], []
    for i, s in enumerate(flight.steps):
        r = run.results.get(i)
        if s.get("result") is not None and r is not None:
            live.append(s["result"][:4])
            rep.append(list(r.box))
    if not live:
        return {"compared": 0}
    a, b = np.asarray(live, float), np.asarray(rep, float)
    ious = iou(a, b)
    return {"compared": len(live), "identical_boxes": int(np.sum(np.all(a == b, axis=1))),
            "mean_iou": float(np.mean(ious)), "min_iou": float(np.min(ious)),
            "max_center_error_px": float(np.max(center_error(a, b)))}


def _groundtruth_scores(flight: Flight, boxes: Mapping[int, Sequence[float]]) -> dict[str, Any] | None:
    import numpy as np

    from tracker.metrics import average_overlap, center_error, iou, precision, success_rate

    if flight.groundtruth is None:
        return None
    pred, gt = [], []
    for i, box in boxes.items():
        seq = flight.steps[i].get("seq")
        if seq is None or not 1 <= int(seq) <= len(flight.groundtruth):
            continue
        g = flight.groundtruth[int(seq) - 1]
        if not np.all(np.isfinite(g)) or g[2] <= 0 or g[3] <= 0:
            continue
        pred.append(list(box))
        gt.append(g)
    if not pred:
        return {"frames": 0}
    p, g = np.asarray(pred, float), np.asarray(gt, float)
    ious = iou(p, g)
    return {"frames": len(pred), "ao": average_overlap(ious), "sr50": success_rate(ious, 0.5),
            "sr75": success_rate(ious, 0.75), "precision20": precision(center_error(p, g))}


def report_for(flight: Flight, run: ReplayRun) -> dict[str, Any]:
    """The JSON report of one replay against the flight (deterministic: no wall time, no host data)."""
    n = len(flight.steps)
    live_sent = {i: s.get("sent", []) for i, s in enumerate(flight.steps) if s.get("sent")}
    rep_sent = {i: _sent_dicts(v) for i, v in run.sent.items()}
    setpoints = compare_setpoints(live_sent, rep_sent, n)
    compared = mism = 0
    first_mismatch = None
    for i, c in flight.cycles.items():
        r = run.records.get(i)
        if r is None:
            continue
        compared += 1
        if c.get("state") != r.state.value:
            mism += 1
            if first_mismatch is None:
                first_mismatch = {"step": i, "flight": c.get("state"), "replay": r.state.value,
                                  "flight_reason": c.get("reason"), "replay_reason": r.reason}
    live_transitions = [c["transition"] for _, c in sorted(flight.cycles.items()) if c.get("transition")]
    rep_transitions = [r.transition for _, r in sorted(run.records.items()) if r.transition]
    live_boxes = {i: s["result"][:4] for i, s in enumerate(flight.steps) if s.get("result") is not None}
    rep_boxes = {i: list(r.box) for i, r in run.results.items()}
    report: dict[str, Any] = {
        "flight": str(flight.path),
        "tracker": run.tracker,
        "config": run.config_source,
        "steps": n,
        "frames": sum(1 for s in flight.steps if s.get("seq") is not None),
        "frames_missing": len(run.missing_frames),
        "setpoints": setpoints,
        "states": {"compared": compared, "mismatches": mism, "first_mismatch": first_mismatch},
        # State changes ("IDLE->ENGAGED") compared; the texts also name where a command came from.
        "transitions": {"flight": [t.split(":", 1)[0] for t in live_transitions],
                        "replay": [t.split(":", 1)[0] for t in rep_transitions],
                        "flight_text": live_transitions, "replay_text": rep_transitions},
        "tracker_vs_flight": _tracker_agreement(flight, run),
        "groundtruth": None,
        "notes": run.notes,
        "skipped": flight.skipped,
    }
    if flight.groundtruth is not None:
        report["groundtruth"] = {"flight": _groundtruth_scores(flight, live_boxes),
                                 "replay": _groundtruth_scores(flight, rep_boxes)}
    report["identical"] = (setpoints["differing_steps"] == 0 and mism == 0
                           and setpoints["flight_sends"] == setpoints["replay_sends"]
                           and report["transitions"]["flight"] == report["transitions"]["replay"])
    return report


# ------------------------------------------------------------------------ plots and video
def write_plots(flight: Flight, run: ReplayRun, out_dir: Path, label: str = "replay") -> Path:
    """Bearing error, setpoints, tracker score and state over time (flight vs replay), one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    states = ["IDLE", "ENGAGED", "COASTING", "LOST", "HOLD"]

    def series(items: list[tuple[float, Any]]) -> tuple[list[float], list[Any]]:
        return [t for t, _ in items], [v for _, v in items]

    live = sorted(flight.cycles.items())
    rep = sorted(run.records.items())
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for name, rows, get_t, get in (
        ("flight", live, lambda c: c["t"], lambda c: c),
        (label, rep, lambda r: r.t, lambda r: r.to_dict()),
    ):
        d = [(get_t(x), get(x)) for _, x in rows]
        bearing = [(t, math.degrees(c["estimate"]["bearing"])) for t, c in d
                   if c.get("estimate") and c["estimate"].get("bearing") is not None]
        score = [(t, c["score"]) for t, c in d if c.get("score") is not None]
        state = [(t, states.index(c["state"]) if c["state"] in states else -1) for t, c in d]
        axes[0].plot(*series(bearing), label=name)
        axes[2].plot(*series(score), label=name)
        axes[3].step(*series(state), where="post", label=name)
    for name, sent, style in (("flight", {i: s.get("sent", []) for i, s in enumerate(flight.steps)}, "-"),
                              (label, {i: _sent_dicts(v) for i, v in run.sent.items()}, "--")):
        yaw = [(float(flight.steps[i]["t"]), sp["yaw_rate"]) for i, lst in sorted(sent.items()) for sp in lst
               if sp.get("type") == "VelocityYawRate"]
        vx = [(float(flight.steps[i]["t"]), sp["vx"]) for i, lst in sorted(sent.items()) for sp in lst
              if sp.get("type") == "VelocityYawRate"]
        axes[1].plot(*series(yaw), style, label=f"{name} yaw rate (rad/s)")
        axes[1].plot(*series(vx), style, label=f"{name} vx (m/s)")
    axes[0].set_ylabel("bearing (deg)")
    axes[1].set_ylabel("setpoints")
    axes[2].set_ylabel("tracker score")
    axes[3].set_ylabel("state")
    axes[3].set_yticks(range(len(states)), states)
    axes[3].set_xlabel("pipeline time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    fig.suptitle(f"{flight.path.name}: flight vs {label} ({run.tracker})")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{flight.path.name}_{label}.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def write_video(flight: Flight, run: ReplayRun, out: Path) -> int:
    """Overlay video: flight box (green), replay box (orange), replay state; returns frames written."""
    import cv2

    writer = None
    frames = 0
    try:
        for i, s in enumerate(flight.steps):
            if s.get("frame") is None:
                continue
            image = flight.frame(int(s["frame"]))
            if image is None:
                continue
            if writer is None:
                h, w = image.shape[:2]
                out.parent.mkdir(parents=True, exist_ok=True)
                writer = cv2.VideoWriter(str(out), cv2.VideoWriter.fourcc(*"mp4v"), 30.0, (w, h))
                if not writer.isOpened():
                    raise ReplayError(f"{out}: OpenCV cannot write an mp4v video here")
            if s.get("result") is not None:
                x, y, bw, bh = (int(round(v)) for v in s["result"][:4])
                cv2.rectangle(image, (x, y), (x + bw, y + bh), (0, 200, 0), 2)
            r = run.results.get(i)
            if r is not None:
                x, y, bw, bh = (int(round(v)) for v in r.box)
                cv2.rectangle(image, (x, y), (x + bw, y + bh), (0, 140, 255), 1)
            rec = run.records.get(i)
            text = f"{s.get('seq')} {rec.state.value if rec is not None else ''}"
            cv2.putText(image, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            writer.write(image)
            frames += 1
    finally:
        if writer is not None:
            writer.release()
    return frames


# ------------------------------------------------------------------------------------ CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("flights", nargs="+", metavar="FLIGHT_DIR", help="flight folder(s) written by the recorder")
    parser.add_argument("--tracker", help=f"tracker to re-run (default: the flight's; '{LOGGED}' = recorded outputs)")
    parser.add_argument("--config", help="config to replay with (default: the flight's config.toml)")
    parser.add_argument("--report", required=True, help="write the JSON report here")
    parser.add_argument("--video", help="overlay video (mp4) of the replay (one flight only)")
    parser.add_argument("--plots", help="directory for the plots (bearing, setpoints, score, state)")
    parser.add_argument("--compare", metavar="OTHER",
                        help="also replay with this config file or tracker name and report both side by side")
    parser.add_argument("--jobs", type=int, default=1, help="flights replayed in parallel (processes)")
    parser.add_argument("--autopilot-log", metavar="LOG",
                        help="the autopilot's own .bin/.tlog to line up with (default: the flight's link.tlog)")


def autopilot_alignment(flight: Flight, log_path: Path) -> dict[str, Any]:
    """The autopilot's mode/arming timeline (app.logs) on the flight's clock, and how often the mode the
    pipeline saw agrees with the log's mode at the same moment (times matched through wall time)."""
    from app.logs import LogError, read_log

    try:
        timeline = read_log(log_path)
    except LogError as exc:
        return {"source": str(log_path), "error": str(exc)}
    offset = float(flight.meta.get("clock_offset", 0.0)) - timeline.t_start  # flight clock -> log time
    agree = total = 0
    for c in flight.cycles.values():
        if c.get("t") is None or not c.get("mode"):
            continue
        log_mode = timeline.mode_at(float(c["t"]) + offset)
        if log_mode == "UNKNOWN":
            continue
        total += 1
        agree += log_mode == c["mode"]
    d = timeline.to_dict()
    return {"source": str(log_path), "format": d["format"], "flight_to_log_offset_s": offset,
            "modes": d["modes"], "arming": d["arming"], "skipped": d["skipped"],
            "cycles_compared": total, "mode_agreement": agree / total if total else None}


def replay_one(path: str, tracker: str | None, config: str | None, compare: str | None,
               plots: str | None, video: str | None, progress: bool,
               autopilot_log: str | None = None) -> dict[str, Any]:
    """Replay one flight (and its --compare variant); the report dict. Runs in worker processes too."""
    flight = load_flight(path)
    run = replay_flight(flight, tracker=tracker, config_path=config, progress=progress)
    report = report_for(flight, run)
    log_path = Path(autopilot_log) if autopilot_log else flight.path / "link.tlog"
    if log_path.is_file() and log_path.stat().st_size > 0:
        report["autopilot"] = autopilot_alignment(flight, log_path)
    if plots:
        report["plots"] = [str(write_plots(flight, run, Path(plots)))]
    if video:
        report["video"] = {"path": video, "frames": write_video(flight, run, Path(video))}
    if compare:
        if Path(compare).is_file():
            other = replay_flight(flight, tracker=tracker, config_path=compare, progress=progress)
        else:
            other = replay_flight(flight, tracker=compare, config_path=config, progress=progress)
        other_report = report_for(flight, other)
        n = len(flight.steps)
        report["compare"] = {
            "with": compare,
            "report": other_report,
            "vs_first_replay": compare_setpoints({i: _sent_dicts(v) for i, v in run.sent.items()},
                                                 {i: _sent_dicts(v) for i, v in other.sent.items()}, n),
        }
        if plots:
            report["compare"]["plots"] = [str(write_plots(flight, other, Path(plots), label="compare"))]
    return report


def _summary_line(r: dict[str, Any]) -> str:
    sp = r["setpoints"]
    gt = (r.get("groundtruth") or {}).get("replay") or {}
    ao = f"{gt['ao']:.3f}" if gt.get("ao") is not None else "-"
    return (f"{Path(r['flight']).name:<24} {r['tracker']:<10} {r['steps']:>7} {sp['flight_sends']:>6} "
            f"{sp['identical_steps']:>9} {sp['differing_steps']:>9} {r['states']['mismatches']:>6} {ao:>6} "
            f"{'yes' if r['identical'] else 'no':>9}")


def run(args: argparse.Namespace) -> int:
    if args.video and len(args.flights) > 1:
        print("tu3-follow replay: --video takes one flight", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("tu3-follow replay: --jobs must be >= 1", file=sys.stderr)
        return 2
    reports: list[dict[str, Any]] = []
    errors: list[str] = []
    single = len(args.flights) == 1
    jobs = [(f, args.tracker, args.config, args.compare, args.plots, args.video, single, args.autopilot_log)
            for f in args.flights]
    try:
        if single or args.jobs == 1:
            from tqdm import tqdm

            for job in tqdm(jobs, desc="flights", unit="flight", disable=single):
                try:
                    reports.append(replay_one(*job))
                except ReplayError as exc:
                    errors.append(str(exc))
        else:
            from tqdm import tqdm

            with ProcessPoolExecutor(max_workers=args.jobs) as pool:
                futures = [pool.submit(replay_one, *job) for job in jobs]
                for fut in tqdm(futures, desc="flights", unit="flight"):
                    try:
                        reports.append(fut.result())
                    except ReplayError as exc:
                        errors.append(str(exc))
    except KeyboardInterrupt:
        return 130
    out: dict[str, Any] = reports[0] if single and reports else {"flights": reports}
    if errors:
        out = {**out, "errors": errors} if isinstance(out, dict) else out
    Path(args.report).parent.mkdir(parents=True, exist_ok=True)
    Path(args.report).write_text(json.dumps(json_ready(out), indent=1, allow_nan=False) + "\n")
    print(f"{'flight':<24} {'tracker':<10} {'steps':>7} {'sends':>6} {'same':>9} {'different':>9} "
          f"{'states':>6} {'AO':>6} {'identical':>9}")
    for r in reports:
        print(_summary_line(r))
        for s in r["skipped"]:
            print(f"  skipped: {s}")
        if "compare" in r:
            print(_summary_line(r["compare"]["report"]) + f"   (--compare {r['compare']['with']})")
    for e in errors:
        print(f"tu3-follow replay: {e}", file=sys.stderr)
    print(f"report: {args.report}")
    return 1 if errors else 0
