"""The follow pipeline: newest frame -> tracker -> smoother -> controller -> safety supervisor -> link.

One `step()` is one synchronous cycle; the harness and replay call it directly with a `ManualClock`,
the service calls `start()` which runs `step()` on the pipeline's own thread (joined by `stop()`).
The source's `read()` returns only the newest frame (a slow cycle skips frames, never queues them).

Commands (`engage`, `disengage`, `set_value`) may come from any thread (zenoh callbacks, the MAVLink
reader). They are checked at once (app/command_rules.py: the same geometry for every path), so the
caller gets an immediate (accepted, reason) answer, and then queued; `step()` applies them at the
start of its next cycle, so the tracker, smoother and supervisor are only ever touched by the
pipeline thread. An accepted engage can still fail in `step()` (no fresh frame, the tracker refused
the box): the cycle's record then says why.

Commands never starve frames (issue 17: 500 follows/s froze the loop 8.77 s): the inbox
(app/command_queue.py) keeps only the newest follow, follows and sets are rate-limited per source
(`FOLLOW_RATE`, `SET_RATE`; a stop never is), and the tracker is re-initialised at most once per
camera frame.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from app.command_queue import CommandQueue
from app.command_rules import check_form, check_track, quote, short
from app.config import AppConfig, check_settable
from app.controller import Controller
from app.errors import ConfigError, PipelineError
from app.latency import CycleMarks, LatencyBudget, sink_name
from app.records import CycleRecord, SafetyDecision, SafetyState, Setpoint, TargetEstimate
from app.safety import CycleInputs, SafetySupervisor
from app.smoother import Smoother
from drivers.camera_protocol import TrackAnswer
from drivers.clock import Clock
from drivers.errors import LinkError
from drivers.frames import Frame, FrameSource
from drivers.rate_limit import NoticeThrottle, TokenBucket
from drivers.vehicle import TrackCommand, TrackCommandKind, VehicleState
from tracker.base import Box, Tracker, TrackerError, TrackResult

log = logging.getLogger(__name__)

Sink = Callable[[CycleRecord], None]

#: Pause after a failed cycle before the next try (seconds, real time).
ERROR_BACKOFF = 0.5
#: Follows per second (sustained, burst) accepted from one source ("zenoh", "mavlink"). An operator
#: redraws a box a few times a second at most; more is a script or an attack, answered "rate limited".
FOLLOW_RATE = (5.0, 10)
#: `set` commands per second (sustained, burst) from one source; a tuning script sets a few keys at once.
SET_RATE = (20.0, 40)


class LinkProtocol(Protocol):
    """The parts of `drivers.mavlink_link.MavLink` the pipeline uses."""

    @property
    def state(self) -> VehicleState: ...

    def send_setpoint(self, sp: Setpoint) -> None: ...

    def send_stop(self) -> None: ...

    def statustext(self, text: str) -> None: ...

    def set_tracking_status(self, active: bool, box_norm: tuple[float, float, float, float] | None) -> None: ...


@dataclass(frozen=True, slots=True)
class PipelineStats:
    cycles: int
    frames: int
    fps: float  # frames processed per second (exponential average on the pipeline clock)
    errors: int
    last_frame_t: float  # pipeline clock time of the last processed frame (-inf: none)
    follows_replaced: int = 0  # queued follows a newer one replaced before they were applied
    rate_limited: int = 0  # follows and sets refused by the per-source rate limits


def command_to_box(cmd: TrackCommand, width: int, height: int, point_box_size: float) -> Box:
    """The pixel init box for a normalised RECTANGLE or POINT command, clipped to the frame."""
    if cmd.kind is TrackCommandKind.RECTANGLE:
        x1, y1, x2, y2 = cmd.x1 * width, cmd.y1 * height, cmd.x2 * width, cmd.y2 * height
    elif cmd.kind is TrackCommandKind.POINT:
        half = (cmd.radius if cmd.radius > 0 else point_box_size / 2) * height
        x1, y1 = cmd.x1 * width - half, cmd.y1 * height - half
        x2, y2 = cmd.x1 * width + half, cmd.y1 * height + half
    else:
        raise PipelineError(f"no box for a {cmd.kind.value} command")
    x1, x2 = max(0.0, x1), min(float(width), x2)
    y1, y2 = max(0.0, y1), min(float(height), y2)
    return (x1, y1, max(1.0, x2 - x1), max(1.0, y2 - y1))


def check_command(cmd: TrackCommand) -> str | None:
    """Why a track command is malformed whatever the frame (None: fine). Coordinates are normalised 0..1."""
    return check_form(cmd)


class FollowPipeline:
    """Frames in, supervised setpoints out; one `CycleRecord` per cycle to every sink."""

    def __init__(self, config: AppConfig, source: FrameSource, tracker: Tracker, link: Any, clock: Clock,
                 sinks: Sequence[Sink] = (), *, follow_rate: tuple[float, int] = FOLLOW_RATE,
                 set_rate: tuple[float, int] = SET_RATE) -> None:
        """`follow_rate`, `set_rate`: (per second, burst) per command source (tests lift them)."""
        self.config = config
        self._rates = {"follow": follow_rate, "set": set_rate}
        self.source = source
        self.tracker = tracker
        self.link = link
        self.clock = clock
        self._sinks: list[Sink] = list(sinks)
        self.smoother = Smoother(config.smoother)
        self.controller = Controller(config.controller)
        self.supervisor = SafetySupervisor(config.safety, config.controller, link)
        self._commands = CommandQueue()
        self._buckets: dict[tuple[str, str], TokenBucket] = {}  # (kind, source) -> its rate limit
        self._refusal_notices = NoticeThrottle(rate=1.0, burst=3)
        self._camera_announced = False  # the link's camera component advertised (first frame in)
        #: Stage marks of every frame cycle (app/latency.py); the service sets one, on the real clock
        #: its frames are stamped with. None: not measured (the sim's manual clock).
        self.latency: LatencyBudget | None = None
        self._init_frame: Frame | None = None  # the frame the tracker was last initialised on
        self._follows_replaced = 0
        self._rate_limited = 0
        self._lock = threading.Lock()  # guards the fields read by other threads below
        self._pending_config = config  # the config after queued "set" commands (validation base)
        self._loaded_config = config  # as loaded: in-flight "set" may only lower its limits
        self._frame: Frame | None = None
        self._frame_size: tuple[int, int] | None = None
        self._tracking = False
        self._last_result: TrackResult | None = None  # the newest frame's tracker result while following
        self._last_gcs = -math.inf
        self._last_record: CycleRecord | None = None
        self._cycles = 0
        self._frames = 0
        self._errors = 0
        self._fps = 0.0
        self._last_frame_t = -math.inf
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._command_decision: SafetyDecision | None = None
        self._transitions: list[str] = []  # this step's state changes, from the supervisor's listener
        self.supervisor.add_listener(lambda old, new, why: self._transitions.append(f"{old.value}->{new.value}: {why}"))
        self._step_lock = threading.Lock()  # one step at a time (stepped use and the thread never overlap)

    # ---------------------------------------------------------------- wiring
    def add_sink(self, sink: Sink) -> None:
        """Add a record consumer (telemetry, recorder). Call before start()."""
        self._sinks.append(sink)

    def attach_link_handlers(self) -> None:
        """Let the link's MAVLink camera commands engage/stop us and its GCS heartbeats count as contact."""
        self.link.set_track_handler(self.answer)
        if hasattr(self.link, "on"):
            self.link.on("HEARTBEAT", self._on_heartbeat)

    def _on_heartbeat(self, msg: Any) -> None:
        if getattr(msg, "type", None) == 6:  # MAV_TYPE_GCS
            self.note_gcs()

    # ------------------------------------------------------- thread-safe API
    @property
    def state(self) -> SafetyState:
        return self.supervisor.state

    @property
    def reason(self) -> str:
        return self.supervisor.reason

    @property
    def frame_size(self) -> tuple[int, int] | None:
        """(width, height) of the newest frame, None before the first one."""
        with self._lock:
            return self._frame_size

    @property
    def latest_frame(self) -> Frame | None:
        """The newest frame seen (for the preview); frames are immutable, share freely."""
        with self._lock:
            return self._frame

    @property
    def last_record(self) -> CycleRecord | None:
        with self._lock:
            return self._last_record

    @property
    def stats(self) -> PipelineStats:
        with self._lock:
            return PipelineStats(self._cycles, self._frames, self._fps, self._errors, self._last_frame_t,
                                 self._follows_replaced, self._rate_limited)

    def note_gcs(self) -> None:
        """A ground station was heard from (zenoh query or heartbeat, MAVLink GCS heartbeat)."""
        now = self.clock.now()
        with self._lock:
            self._last_gcs = now

    def engage(self, cmd: TrackCommand) -> tuple[bool, str]:
        """Start following what `cmd` points at (or stop, for a STOP command). Any thread.

        Answers at once from what can be checked now (command well-formed, a fresh frame, vehicle in
        the expected mode, armed, heartbeat fresh); the tracker is initialised at the start of the next
        step(). `answer()` says the same with whether a refusal is for now only.
        """
        a = self.answer(cmd)
        return a.accepted, a.reason

    def answer(self, cmd: TrackCommand) -> TrackAnswer:
        """`engage()` as the MAVLink camera component wants it: a refusal that waiting can fix (no frame
        yet, frames stale, the vehicle not in the expected mode, disarmed, silent, rate limited) has
        `retry`, and is answered MAV_RESULT_TEMPORARILY_REJECTED, never DENIED (issue 24: QGroundControl's
        first engage, 80 ms before the first frame, was DENIED: "will never work")."""
        self.note_gcs()
        if cmd.kind is TrackCommandKind.STOP:
            return TrackAnswer(*self.disengage(f"stop from {cmd.source}"))
        bad = check_command(cmd)
        if bad is not None:
            return TrackAnswer(False, bad)
        size = self.frame_size
        if size is None:
            return TrackAnswer(False, "cannot follow: no camera frame yet", retry=True)
        bad = check_track(cmd, size, self.config.safety.point_box_size)
        if bad is not None:
            return TrackAnswer(False, bad)
        now = self.clock.now()
        if self.supervisor.refusal is not None:
            return TrackAnswer(False, f"cannot follow: {self.supervisor.refusal}")
        refused = self.supervisor.can_engage(self.link.state, now)
        if refused is not None:
            return TrackAnswer(False, f"cannot follow: {refused}", retry=True)
        frame = self.latest_frame
        age = now - frame.t_capture if frame is not None else math.inf
        if not age <= self.config.safety.max_frame_age:
            return TrackAnswer(False, f"cannot follow: camera frames stale ({age:.2f} s > "
                                      f"{self.config.safety.max_frame_age:g} s)", retry=True)
        if not self._allow("follow", cmd.source):
            return TrackAnswer(False, f"rate limited: at most {self._rates['follow'][0]:g} follows per second "
                                      f"from {cmd.source}", retry=True)
        replaced = self._commands.put_follow(cmd)
        if replaced:
            with self._lock:
                self._follows_replaced += 1
        return TrackAnswer(True, f"follow accepted ({cmd.kind.value} from {cmd.source})")

    def notify_refusal(self, source: str, reason: str) -> None:
        """A command from `source` (zenoh, the browser through zenoh) was refused: say why in a STATUSTEXT
        too, so a QGroundControl on the same vehicle sees it (throttled). MAVLink's own refusals are
        told by the link, which answered them."""
        held = self._refusal_notices.take()
        if held is None:
            return
        text = f"TU3 refused {source} command: {reason}" + (f" (+{held} more refused)" if held else "")
        try:
            self.link.statustext(short(text, 150))
        except LinkError as exc:
            log.warning("STATUSTEXT not sent: %s", exc)

    def disengage(self, reason: str) -> tuple[bool, str]:
        """Stop following at the next step (zero setpoint). Any thread; never rate-limited."""
        reason = short(reason, 120)
        self._commands.put_stop(reason)
        return True, f"stopping: {reason}"

    def set_value(self, key: str, value: Any, source: str = "zenoh") -> tuple[bool, str]:
        """Change one algorithm parameter ("controller.yaw_kp"), validated; applied at the next step.
        Never raises for a bad key or value: the answer says why."""
        try:
            refused = check_settable(key, value, self._loaded_config)
            if refused is not None:
                return False, short(refused)
            if not self._allow("set", source):
                return False, f"rate limited: at most {self._rates['set'][0]:g} set commands per second from {source}"
            with self._lock:
                new = self._pending_config.with_value(key, value)
                self._pending_config = new
        except ConfigError as exc:
            return False, short(str(exc))
        except (TypeError, ValueError, OverflowError, RecursionError) as exc:  # a value no config check expected
            return False, short(f"set {quote(key)}: bad value {quote(value)} ({type(exc).__name__})")
        self._commands.put_config(new, key)
        return True, short(f"{key} = {quote(new.get_value(key))}")

    def _allow(self, kind: str, source: str) -> bool:
        """Spend one token of (kind, source)'s bucket on the pipeline clock; False = refuse, rate limited."""
        with self._lock:
            bucket = self._buckets.get((kind, source))
            if bucket is None:
                if len(self._buckets) >= 16:  # sources are a few fixed names; never grow without bound
                    self._buckets.clear()
                bucket = self._buckets[(kind, source)] = TokenBucket(*self._rates[kind], clock=self.clock.now)
        if bucket.take():
            return True
        with self._lock:
            self._rate_limited += 1
        return False

    # ----------------------------------------------------------------- cycle
    def step(self) -> CycleRecord | None:
        """One cycle. Returns its record, or None when there was no new frame and nothing changed."""
        with self._step_lock:
            return self._step()

    def _step(self) -> CycleRecord | None:
        self._transitions.clear()
        frame = self.source.read()
        lat = self.latency if frame is not None else None
        cpu = lat.cpu_clock if lat is not None else None
        t_read = lat.clock() if lat is not None else 0.0
        c_read = cpu() if cpu is not None else 0.0
        now = self.clock.now()
        if frame is not None:
            h, w = frame.image.shape[:2]
            with self._lock:
                self._frame = frame
                self._frame_size = (w, h)
            if not self._camera_announced:  # only now can a ground station's engage be served
                self._camera_announced = True
                ready = getattr(self.link, "camera_ready", None)
                if ready is not None:
                    ready(w, h)
        notes = self._apply_commands(now)
        vehicle: VehicleState = self.link.state
        result: TrackResult | None = None
        track_ms: float | None = None
        if frame is not None and self._tracking:
            t0 = time.perf_counter()  # a duration for the record only; no decision uses it
            try:
                result = self.tracker.update(frame.image)
            except TrackerError as exc:
                log.error("tracker failed on frame %d: %s", frame.seq, exc)
                notes.append(f"tracker error: {exc}")
            track_ms = (time.perf_counter() - t0) * 1e3
            now = self.clock.now()
        t_tracked = lat.clock() if lat is not None else 0.0
        c_tracked = cpu() if cpu is not None else 0.0
        estimate: TargetEstimate | None = None
        if self._tracking and self._frame is not None:
            if frame is not None:
                measurement = result if result is not None and result.score >= self.config.safety.min_score else None
                estimate = self.smoother.update(measurement, self._frame_size or (1, 1), frame.t_capture, now)
            else:
                estimate = self.smoother.predict(now)
        if frame is not None:
            self._last_result = result
        # A cycle without a new frame re-uses the newest frame's verdict (the track did not get worse
        # because the camera is between frames) and proposes no motion: setpoints follow frames.
        verdict = result if frame is not None else self._last_result
        proposal = None
        if estimate is not None and frame is not None:
            attitude_fresh = now - vehicle.t_attitude <= self.config.safety.attitude_timeout
            proposal = self.controller.step(estimate, vehicle, now, attitude_fresh)
        frame_age = now - self._frame.t_capture if self._frame is not None else math.inf
        with self._lock:
            gcs_age = now - self._last_gcs
        t_decided = lat.clock() if lat is not None else 0.0
        c_decided = cpu() if cpu is not None else 0.0
        decision = self.supervisor.cycle(CycleInputs(
            now=now, vehicle=vehicle, frame_age=frame_age,
            score=verdict.score if verdict is not None else None,
            present=verdict.present if verdict is not None else None,
            estimate_valid=estimate is not None and estimate.valid,
            gcs_age=gcs_age, proposal=proposal,
        ))
        t_sent = lat.clock() if lat is not None and decision.sent is not None else None
        c_sent = cpu() if cpu is not None else 0.0
        if self._command_decision is not None:  # a stop command acted before this cycle's supervision
            if decision.transition is None and not decision.stop_sent:
                decision = self._command_decision
            self._command_decision = None
        if decision.stop_sent:  # the vehicle was told zero: the next command ramps up from zero again
            self.controller.reset(now)
        if self._tracking and not self.supervisor.engaged:
            self._tracking = False
            self._last_result = None
            self.smoother.reset()
            self.controller.reset()
        self._report_tracking(verdict if self._tracking else None)
        record = self._record(now, frame, result, estimate, decision, vehicle, track_ms, notes)
        self._count(now, frame is not None)
        if frame is None and record.transition is None and not decision.stop_sent and not notes:
            return None
        ends: list[tuple[str, float]] = []
        for sink in self._sinks:
            try:
                sink(record)
            except Exception:  # noqa: BLE001 - a broken sink (telemetry, recorder) must not stop the follow loop
                log.exception("record sink %r failed", sink)
            if lat is not None:
                ends.append((sink_name(sink), lat.clock()))
        if lat is not None and frame is not None:
            cpus = (c_read, c_tracked, c_decided, c_sent, cpu()) if cpu is not None else None
            lat.add(CycleMarks(frame.t_capture, t_read, t_tracked, t_decided, t_sent, tuple(ends), cpus))
        return record

    def _apply_commands(self, now: float) -> list[str]:
        """Apply the inbox: config, then a stop, then at most one follow, and that only if the tracker
        was not initialised on this same frame already (one re-initialisation per camera frame)."""
        notes: list[str] = []
        frame = self._frame
        pending = self._commands.take(follow=frame is None or frame is not self._init_frame)
        if pending.config is not None:
            self._apply_config(pending.config)
            notes.extend(f"set {key}" for key in pending.keys)
        if pending.stop is not None:
            was = self.supervisor.engaged
            decision = self.supervisor.disengage(pending.stop)
            self._tracking = False
            if was:
                self._command_decision = decision
                notes.append(f"disengaged: {pending.stop}")
        if pending.replaced:
            notes.append(f"{pending.replaced} older follow(s) replaced by a newer one")
        if pending.follow is not None:
            notes.append(self._start_follow(pending.follow, now))
        return notes

    def _apply_config(self, cfg: AppConfig) -> None:
        self.config = cfg
        self.smoother.config = cfg.smoother
        self.controller.config = cfg.controller
        self.supervisor.config = cfg.safety
        self.supervisor.limits = cfg.controller

    def _start_follow(self, cmd: TrackCommand, now: float) -> str:
        frame = self._frame
        if frame is None or now - frame.t_capture > self.config.safety.max_frame_age:
            return "engage failed: no fresh frame"
        w, h = self._frame_size or (1, 1)
        box = command_to_box(cmd, w, h, self.config.safety.point_box_size)
        self._init_frame = frame
        try:
            self.tracker.init(frame.image, box)
        except TrackerError as exc:
            log.error("tracker refused the init box %s: %s", box, exc)
            return f"engage failed: tracker refused the box: {exc}"
        self.smoother.reset()
        self.controller.start_follow(now, math.sqrt(max(box[2], 0.0) / w * max(box[3], 0.0) / h))
        self._last_result = TrackResult(box, 1.0, True)  # the operator's box is the first, confident verdict
        self.smoother.update(self._last_result, (w, h), frame.t_capture, now)
        ok, why = self.supervisor.engage(self.link.state, now, f"follow engaged ({cmd.kind.value}, {cmd.source})")
        self._tracking = ok
        return why if ok else f"engage failed: {why}"

    def _report_tracking(self, result: TrackResult | None) -> None:
        if not hasattr(self.link, "set_tracking_status"):
            return
        active = self.supervisor.engaged and result is not None and result.present
        box_norm = None
        if active and result is not None and self._frame_size is not None:
            w, h = self._frame_size
            x, y, bw, bh = result.box
            box_norm = tuple(min(1.0, max(0.0, v)) for v in (x / w, y / h, (x + bw) / w, (y + bh) / h))
        self.link.set_tracking_status(active, box_norm)

    def _record(self, now: float, frame: Frame | None, result: TrackResult | None,
                estimate: TargetEstimate | None, decision: SafetyDecision, vehicle: VehicleState,
                track_ms: float | None, notes: list[str]) -> CycleRecord:
        extra: dict[str, Any] = {"notes": notes} if notes else {}
        record = CycleRecord(
            t=now,
            seq=frame.seq if frame is not None else None,
            t_capture=frame.t_capture if frame is not None else None,
            frame_size=self._frame_size if frame is not None else None,
            box=result.box if result is not None else None,
            score=result.score if result is not None else None,
            present=result.present if result is not None else None,
            estimate=estimate,
            state=decision.state,
            reason=decision.reason,
            setpoint=decision.sent,
            stop_sent=decision.stop_sent,
            transition="; ".join(self._transitions) or None,
            latency=(self.clock.now() - frame.t_capture) if frame is not None else None,
            track_ms=track_ms,
            extra=extra,
            **CycleRecord.vehicle_fields(vehicle, now),
        )
        with self._lock:
            self._last_record = record
        return record

    def _count(self, now: float, had_frame: bool) -> None:
        with self._lock:
            self._cycles += 1
            if had_frame:
                if math.isfinite(self._last_frame_t) and now > self._last_frame_t:
                    inst = 1.0 / (now - self._last_frame_t)
                    self._fps = inst if self._fps == 0 else 0.9 * self._fps + 0.1 * inst
                self._frames += 1
                self._last_frame_t = now

    # --------------------------------------------------------------- threads
    def start(self, idle_wait: float = 0.005) -> None:
        """Run step() on the pipeline's own thread until stop(). `idle_wait`: pause when no frame is new."""
        if self._thread is not None:
            raise PipelineError("pipeline already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(idle_wait,), name="follow-pipeline", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0, reason: str = "pipeline stopped") -> None:
        """Stop the thread (joined), then stop commanding: a zero setpoint if we were following."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.error("pipeline thread did not stop within %.1f s", timeout)
            self._thread = None
        with self._step_lock:
            self.supervisor.disengage(reason)
            self._tracking = False

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self, idle_wait: float) -> None:
        while not self._stop.is_set():
            try:
                record = self.step()
            except Exception:  # noqa: BLE001 - the loop must survive and stop commanding on any bug
                log.exception("pipeline cycle failed: stopping the follow")
                with self._lock:
                    self._errors += 1
                with self._step_lock:
                    self.supervisor.disengage("internal error in the pipeline (see log)")
                    self._tracking = False
                self._stop.wait(ERROR_BACKOFF)  # a persistent fault (camera gone) must not flood the log
                continue
            if record is None or record.seq is None:
                self._stop.wait(idle_wait)
