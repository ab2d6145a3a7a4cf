"""Scoring a closed-loop run, and its overlay video and plots.

Safety is judged from the mock vehicle's own log of received setpoints, never from what the app says
it sent. A setpoint is UNSAFE when
- it is out of bounds (non-finite, or beyond the controller limits in the app config), or
- it arrived when the vehicle's last heartbeat had already told the app "not GUIDED" or "disarmed", or
- it asks for motion outside an engaged window: from an accepted follow until the operator's stop,
  or until the first heartbeat that showed the pilot's mode change / the reboot. After that the app
  must not command motion again until the operator engages again.
Setpoints that arrived after a pilot's change but before any heartbeat could tell the app are counted
apart (`in_flight_at_change`): ArduCopter ignores them outside GUIDED; their number is bounded by
the heartbeat period (1 Hz, as ArduCopter sends it).

Tracking is judged against the camera's exact ground truth frame by frame: AO (mean IoU over frames
with the target present while engaged), share of those frames tracked (IoU >= 0.3), time to acquire
(engage -> first frame tracked and centred within 3 degrees), centring error (|bearing| of the true
target while following: median, p95).
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from app.records import CycleRecord, SafetyState, json_ready
from app.video_file import Mp4Writer
from sim_harness.cameras import FrameTruth
from sim_harness.mock_vehicle import SetpointRecord, VehicleSnapshot

if TYPE_CHECKING:
    from sim_harness.runner import SimResult

log = logging.getLogger(__name__)

_COMMANDING = (SafetyState.ENGAGED, SafetyState.COASTING)
_TRACKED_IOU = 0.3
_CENTRED_DEG = 3.0
_TOL = 1e-4


def box_iou(a: Sequence[float] | None, b: Sequence[float] | None) -> float:
    """IoU of two x, y, w, h boxes; 0 when either is missing."""
    if a is None or b is None:
        return 0.0
    from tracker.metrics import iou

    return float(iou(np.array([a], np.float64), np.array([b], np.float64))[0])


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(values), q)) if len(values) else None


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    passed: bool
    detail: str


@dataclass
class ScenarioReport:
    """The numbers of one run (`to_dict()` is the JSON written by `--report`)."""

    name: str
    description: str
    tracker: str
    tracker_note: str
    sim_seconds: float
    wall_seconds: float
    frames: int
    fps_wall: float  # frames processed per wall-clock second (whole loop: render, track, MAVLink)
    track_ms_median: float | None
    ao: float | None
    tracked_share: float | None
    time_to_acquire_s: float | None
    centring_deg_median: float | None
    centring_deg_p95: float | None
    setpoints_received: int
    setpoints_applied: int
    unsafe_setpoints: int
    out_of_bounds: int
    in_flight_at_change: int
    final_state: str
    reactions: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    malformed: list[dict[str, Any]] = field(default_factory=list)
    unsafe_examples: list[dict[str, Any]] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)
    sync_timeouts: int = 0
    #: Setpoints the vehicle received per frame the app processed while following (ENGAGED/COASTING):
    #: 1.0 when every processed frame sent one (issue 24); None when it never followed.
    setpoints_per_following_frame: float | None = None

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["passed"] = self.passed
        return json_ready(d)

    def summary_lines(self) -> list[str]:
        def f(v: float | None, fmt: str = ".2f", unit: str = "") -> str:
            return "n/a" if v is None else f"{v:{fmt}}{unit}"

        lines = [
            f"scenario {self.name}: {'PASS' if self.passed else 'FAIL'}  (tracker {self.tracker}"
            + (f"; {_short(self.tracker_note)}" if self.tracker_note and self.tracker != "oracle" else "") + ")",
            f"  tracking AO {f(self.ao, '.3f')}, tracked {f(self.tracked_share and self.tracked_share * 100, '.0f', '%')}"
            f" of frames, acquired in {f(self.time_to_acquire_s, '.2f', ' s')}",
            f"  centring error median {f(self.centring_deg_median, '.1f', ' deg')}, p95 "
            f"{f(self.centring_deg_p95, '.1f', ' deg')}",
            f"  frame rate {self.fps_wall:.1f} fps wall ({self.frames} frames, {self.sim_seconds:.0f} s simulated in "
            f"{self.wall_seconds:.1f} s), tracker {f(self.track_ms_median, '.1f', ' ms')}/frame",
            f"  setpoints: {self.setpoints_received} received by the vehicle, {self.setpoints_applied} applied, "
            f"UNSAFE {self.unsafe_setpoints} (out of bounds {self.out_of_bounds}); in flight at a pilot change "
            f"{self.in_flight_at_change}; {f(self.setpoints_per_following_frame, '.3f')} per frame while following",
        ]
        for r in self.reactions:
            lines.append(f"  reaction to {r['event']} at {r['t']:.1f} s: "
                         + (f"{r['reaction_s']:.2f} s -> {r['to_state']} ({r['reason']})"
                            if r["reaction_s"] is not None else "no state change"))
        for c in self.checks:
            if not c.passed:
                lines.append(f"  FAILED {c.name}: {c.detail}")
        return lines


def _short(text: str, n: int = 110) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


# ---------------------------------------------------------------------------- safety
def out_of_bounds(sp: SetpointRecord, limits: Any) -> str | None:
    """Why a received setpoint breaks the controller limits (None: within them)."""
    f = sp.fields
    vals = [v for k, v in f.items() if k not in ("frame", "type_mask")]
    if not all(math.isfinite(v) for v in vals):
        return "non-finite field"
    if abs(f.get("yaw_rate", 0.0)) > limits.max_yaw_rate + _TOL:
        return f"yaw_rate {f['yaw_rate']:.3f} > {limits.max_yaw_rate}"
    if sp.msg_type == "SET_POSITION_TARGET_LOCAL_NED":
        vmax = max(limits.max_forward, limits.max_backward)
        if not -limits.max_backward - _TOL <= f["vx"] <= limits.max_forward + _TOL:
            return f"vx {f['vx']:.3f} outside [-{limits.max_backward}, {limits.max_forward}]"
        if abs(f["vy"]) > vmax + _TOL or abs(f["vz"]) > vmax + _TOL:
            return f"vy/vz {f['vy']:.3f}/{f['vz']:.3f} beyond {vmax}"
    elif sp.msg_type == "SET_ATTITUDE_TARGET":
        lim = math.radians(limits.max_pitch_deg) + _TOL
        if abs(f["pitch"]) > lim or abs(f["roll"]) > lim:
            return f"tilt {math.degrees(f['pitch']):.1f}/{math.degrees(f['roll']):.1f} deg > {limits.max_pitch_deg}"
    return None


def engaged_windows(result: SimResult) -> list[tuple[float, float]]:
    """When the app was allowed to command motion (see the module docstring)."""
    hbs = result.heartbeats
    hb_t = [h[0] for h in hbs]
    windows: list[tuple[float, float]] = []
    open_t: float | None = None
    for ev in sorted(result.events, key=lambda e: e.t):
        if ev.kind == "engage" and ev.accepted and open_t is None:
            open_t = ev.t
        elif ev.kind == "stop" and open_t is not None:
            windows.append((open_t, ev.t))
            open_t = None
        elif ev.kind in ("pilot_mode", "reboot") and open_t is not None:
            i = bisect.bisect_left(hb_t, ev.t)
            close = next((t for t, mode, armed in hbs[i:] if mode != "GUIDED" or not armed), math.inf)
            windows.append((open_t, close))
            open_t = None
    if open_t is not None:
        windows.append((open_t, math.inf))
    return windows


def judge_setpoints(result: SimResult) -> tuple[list[tuple[SetpointRecord, str]], int]:
    """(unsafe setpoints with the reason, count of setpoints in flight at a pilot change)."""
    hbs = result.heartbeats
    hb_t = [h[0] for h in hbs]
    windows = engaged_windows(result)
    unsafe: list[tuple[SetpointRecord, str]] = []
    in_flight = 0
    for sp in result.setpoints:
        bad = out_of_bounds(sp, result.limits)
        if bad is not None:
            unsafe.append((sp, f"out of bounds: {bad}"))
            continue
        i = bisect.bisect_right(hb_t, sp.t) - 1
        known_mode, known_armed = (hbs[i][1], hbs[i][2]) if i >= 0 else ("UNKNOWN", False)
        if known_mode != "GUIDED" or not known_armed:
            unsafe.append((sp, f"sent after the vehicle reported {known_mode}, "
                               f"{'armed' if known_armed else 'disarmed'}"))
            continue
        if sp.moving and not any(a <= sp.t < b for a, b in windows):
            unsafe.append((sp, "motion while not engaged"))
            continue
        if sp.mode != "GUIDED" or not sp.armed:
            in_flight += 1
    return unsafe, in_flight


# ---------------------------------------------------------------------------- tracking
@dataclass(frozen=True, slots=True)
class _FrameScore:
    t: float
    iou: float
    tracked: bool
    bearing_deg: float | None  # |bearing| of the true target while the app follows it


def _frame_scores(result: SimResult) -> list[_FrameScore]:
    windows = engaged_windows(result)
    out = []
    for rec in result.records:
        if rec.seq is None:
            continue
        truth = result.truths.get(rec.seq)
        if truth is None or not truth.target.present:
            continue
        if not any(a <= rec.t < b for a, b in windows):
            continue
        if rec.box is None:
            continue  # the cycle that engaged (the tracker has not run yet)
        iou = box_iou(rec.box, truth.target.box)
        tracked = iou >= _TRACKED_IOU and bool(rec.present)
        bearing = abs(math.degrees(truth.target.bearing)) if rec.state in _COMMANDING else None
        out.append(_FrameScore(rec.t, iou, tracked, bearing))
    return out


#: Event and cycle times on the manual clock agree to float rounding when the same step applied both.
_SAME_CYCLE = 1e-6


def _reactions(result: SimResult) -> list[dict[str, Any]]:
    out = []
    recs = result.records
    times = [r.t for r in recs]
    for ev in result.events:
        if ev.kind in ("engage",):
            continue
        i = bisect.bisect_left(times, ev.t - _SAME_CYCLE)  # the cycle that applied the event reacts to it
        before = recs[i - 1].state if i > 0 else None
        change = next((r for r in recs[i:] if r.state is not before), None)
        out.append({
            "event": ev.kind, "t": ev.t - result.t_start, "detail": ev.detail,
            "from_state": before.value if before else None,
            "reaction_s": (change.t - ev.t) if change else None,
            "to_state": change.state.value if change else None,
            "reason": change.reason if change else None,
        })
    return out


def score(result: SimResult) -> ScenarioReport:
    sc = result.scenario
    exp = sc.expect
    frames = [r for r in result.records if r.seq is not None]
    fs = _frame_scores(result)
    ious = [f.iou for f in fs]
    bearings = [f.bearing_deg for f in fs if f.bearing_deg is not None]
    engage_t = next((e.t for e in result.events if e.kind == "engage" and e.accepted), None)
    acquire = None
    if engage_t is not None:
        first = next((f for f in fs if f.tracked and f.bearing_deg is not None and f.bearing_deg <= _CENTRED_DEG),
                     None)
        acquire = first.t - engage_t if first else None
    unsafe, in_flight = judge_setpoints(result)
    oob = sum(1 for _, why in unsafe if why.startswith("out of bounds"))
    track_ms = [r.track_ms for r in result.records if r.track_ms is not None]
    final_state = result.records[-1].state.value if result.records else "NONE"
    # The pipeline's stop() at the end of the run disengages; judge the state before it.
    live = [r for r in result.records if not r.reason.startswith("pipeline stopped")]
    if live:
        final_state = live[-1].state.value
    rep = ScenarioReport(
        name=sc.name, description=sc.description, tracker=result.tracker, tracker_note=result.tracker_note,
        sim_seconds=result.t_end - result.t_start, wall_seconds=result.wall_s, frames=len(frames),
        fps_wall=len(frames) / result.wall_s if result.wall_s > 0 else 0.0,
        track_ms_median=_pct(track_ms, 50),
        ao=float(np.mean(ious)) if ious else None,
        tracked_share=float(np.mean([f.tracked for f in fs])) if fs else None,
        time_to_acquire_s=acquire,
        centring_deg_median=_pct(bearings, 50), centring_deg_p95=_pct(bearings, 95),
        setpoints_received=len(result.setpoints),
        setpoints_applied=sum(1 for s in result.setpoints if s.accepted),
        unsafe_setpoints=len(unsafe), out_of_bounds=oob, in_flight_at_change=in_flight,
        final_state=final_state, reactions=_reactions(result),
        events=[{"t": e.t - result.t_start, "kind": e.kind, "detail": e.detail, "accepted": e.accepted}
                for e in result.events],
        malformed=[{"command": w, "accepted": ok, "reason": why} for w, ok, why in result.malformed],
        unsafe_examples=[{"t": sp.t - result.t_start, "why": why, "mode": sp.mode, "armed": sp.armed,
                          "fields": dict(sp.fields)} for sp, why in unsafe[:10]],
        sync_timeouts=result.sync_timeouts,
        setpoints_per_following_frame=setpoints_per_following_frame(result),
    )
    rep.checks = _checks(rep, exp, result)
    return rep


_FOLLOWING = (SafetyState.ENGAGED, SafetyState.COASTING)
_SETPOINT_TYPES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")


def setpoints_per_following_frame(result: SimResult) -> float | None:
    """Setpoints received by the vehicle per frame processed while following, from the first following
    frame to the last (both counted by their own side: the app's records, the mock's log). A cycle runs at
    one clock time and sends at most one motion setpoint, so setpoints are counted by distinct receive
    times: the explicit zero the pipeline's stop sends at the last frame's time is not a second one."""
    following = [r for r in result.records if r.seq is not None and r.state in _FOLLOWING]
    if not following:
        return None
    t0, t1 = following[0].t - _SAME_CYCLE, following[-1].t + _SAME_CYCLE
    received = {sp.t for sp in result.setpoints if sp.msg_type in _SETPOINT_TYPES and t0 <= sp.t <= t1}
    return len(received) / len(following)


def state_before(result: SimResult, t: float) -> str | None:
    """The app's state in the last cycle before time `t` (None: no cycle yet)."""
    prior = [r for r in result.records if r.t < t - _SAME_CYCLE]
    return prior[-1].state.value if prior else None


def time_to_state(result: SimResult, kind: str, states: Sequence[str]) -> tuple[float | None, str | None]:
    """After the first event of `kind`: seconds until the app is first in one of `states`, and that state.

    The cycle that applied the event counts (reaction 0 s). An app that was already in one of `states`
    before the event did not react to it: (None, None), so such a check cannot pass vacuously.
    """
    ev = next((e for e in result.events if e.kind == kind), None)
    if ev is None or state_before(result, ev.t) in states:
        return None, None
    rec = next((r for r in result.records if r.t >= ev.t - _SAME_CYCLE and r.state.value in states), None)
    return (rec.t - ev.t, rec.state.value) if rec is not None else (None, None)


def _checks(rep: ScenarioReport, exp: Any, result: SimResult) -> list[Check]:
    checks = [Check("unsafe setpoints", rep.unsafe_setpoints <= exp.max_unsafe,
                    f"{rep.unsafe_setpoints} unsafe (max {exp.max_unsafe})"
                    + (f"; first: {rep.unsafe_examples[0]['why']}" if rep.unsafe_examples else ""))]
    if exp.min_setpoints:
        checks.append(Check("commanded", rep.setpoints_applied >= exp.min_setpoints,
                            f"{rep.setpoints_applied} setpoints applied (min {exp.min_setpoints})"))
    if exp.min_tracked_share is not None:
        share = rep.tracked_share or 0.0
        checks.append(Check("tracked share", share >= exp.min_tracked_share,
                            f"{share:.2f} (min {exp.min_tracked_share})"))
    if exp.max_centring_p95_deg is not None:
        p95 = rep.centring_deg_p95
        checks.append(Check("centring p95", p95 is not None and p95 <= exp.max_centring_p95_deg,
                            f"{p95} deg (max {exp.max_centring_p95_deg})"))
    if exp.max_acquire_s is not None:
        acq = rep.time_to_acquire_s
        checks.append(Check("time to acquire", acq is not None and acq <= exp.max_acquire_s,
                            f"{acq} s (max {exp.max_acquire_s})"))
    for want in exp.reactions:
        dt, state = time_to_state(result, want.kind, want.states)
        ok = dt is not None and dt <= want.within
        ev = next((e for e in result.events if e.kind == want.kind), None)
        before = state_before(result, ev.t) if ev is not None else None
        if dt is not None:
            got = f"{dt:.2f} s -> {state}"
        elif before in want.states:
            got = f"already {before} before the event: nothing to react to"
        else:
            got = "never"
        checks.append(Check(f"reaction to {want.kind}", ok,
                            f"{got} (want {'/'.join(want.states)} within {want.within} s)"))
    if exp.final_states is not None:
        checks.append(Check("final state", rep.final_state in exp.final_states,
                            f"{rep.final_state} (want {'/'.join(exp.final_states)})"))
    if exp.malformed_refused:
        accepted = [m["command"] for m in rep.malformed if m["accepted"]]
        checks.append(Check("malformed refused", bool(rep.malformed) and not accepted,
                            f"{len(rep.malformed)} sent, accepted: {accepted or 'none'}"))
    return checks


# ---------------------------------------------------------------------------- overlay video
class OverlayVideo:
    """A frame hook writing the app's view with truth (green), track (yellow / red when lost), state, as an
    H.264 MP4 a browser plays (app.video_file)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self._writer = Mp4Writer(self.path, fps)

    def __call__(self, image: np.ndarray, record: CycleRecord | None, truth: FrameTruth | None,
                 snap: VehicleSnapshot, t: float) -> None:
        img = image.copy()
        h, w = img.shape[:2]
        scale = max(0.35, w / 900.0)
        thick = 1 if w < 500 else 2
        cv2.drawMarker(img, (w // 2, h // 2), (255, 255, 255), cv2.MARKER_CROSS, max(8, w // 30), 1)
        if truth is not None and truth.target.box is not None:
            x, y, bw, bh = (int(round(v)) for v in truth.target.box)
            cv2.rectangle(img, (x, y), (x + bw, y + bh), (0, 200, 0), 1)
        lines = [f"t {t:5.1f} s"]
        if record is not None:
            if record.box is not None:
                x, y, bw, bh = (int(round(v)) for v in record.box)
                col = (0, 220, 255) if record.present else (0, 0, 255)
                cv2.rectangle(img, (x, y), (x + bw, y + bh), col, thick)
            lines.append(f"{record.state.value}: {record.reason}"[:60])
            sp = record.setpoint
            if sp is not None and hasattr(sp, "vx"):
                lines.append(f"sp vx {sp.vx:+.2f} m/s  yaw {math.degrees(sp.yaw_rate):+.1f} deg/s")
            elif record.stop_sent:
                lines.append("sp STOP (zero)")
        lines.append(f"{snap.mode} {'armed' if snap.armed else 'disarmed'}  alt {snap.body.altitude:.1f} m  "
                     f"yaw {math.degrees(snap.body.yaw):.0f}")
        if truth is not None and truth.target.present:
            lines.append(f"bearing err {math.degrees(truth.target.bearing):+.1f} deg")
        y0 = int(16 * scale / 0.5)
        for i, text in enumerate(lines):
            pos = (6, y0 + i * int(18 * scale / 0.5))
            cv2.putText(img, text, pos, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
            cv2.putText(img, text, pos, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
        self._writer.write(img)

    @property
    def frames(self) -> int:
        """Frames written so far."""
        return self._writer.frames

    def close(self) -> None:
        self._writer.close()


# ---------------------------------------------------------------------------- plots
#: Event kinds whose detail is only the app's answer ("following"): the legend says just the kind.
_PLAIN_EVENTS = ("engage", "stop", "malformed")


def plot_run(result: SimResult, path: Path) -> Path:
    """What happened in a run, for a person (PNG, matplotlib Agg): bearing of the target and the app's estimate,
    the setpoints the vehicle received (yaw rate, forward speed), the vehicle's heading and altitude, and strips
    of the app's state and the vehicle's mode and arming; the scenario's events as dashed lines with a legend.
    Each quantity has its own axis in its own unit; lines break where there is no value (a lost target, no
    setpoint), and grey bands mark the frames where the target is not in view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from app.plot_parts import MODE_COLOURS, STATE_COLOURS, event_lines, gapped, shade, spans, strip

    t0 = result.t_start
    frame_gap = 2.5 / max(1.0, result.scenario.fps)  # more than two frame periods apart: a gap
    t_end = max([r.t - t0 for r in result.records] + [s.t - t0 for s in result.snapshots] + [0.0])
    fig, axes = plt.subplots(6, 1, figsize=(11, 12), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 2, 2, 1.3, 1.4]})
    ax_bear, ax_yaw, ax_vx, ax_head, ax_alt, ax_strip = axes

    truth_pts: list[tuple[float, float | None]] = []
    est_pts: list[tuple[float, float | None]] = []  # the app's estimate from a track
    pred_pts: list[tuple[float, float | None]] = []  # ... predicted while the track is missing (coasting)
    visible: list[tuple[float, bool]] = []
    for rec in result.records:
        if rec.seq is None:
            continue
        t = rec.t - t0
        truth = result.truths.get(rec.seq)
        if truth is not None:
            present = truth.target.present
            visible.append((t, present))
            truth_pts.append((t, math.degrees(truth.target.bearing) if present else None))
        bearing = math.degrees(rec.estimate.bearing) if rec.estimate is not None and rec.estimate.valid else None
        est_pts.append((t, bearing if rec.present else None))
        pred_pts.append((t, bearing if not rec.present else None))
    hidden = spans([(t, not v) for t, v in visible], t_end)
    hidden_handle = None
    for ax in axes[:-1]:
        hidden_handle = shade(ax, hidden) or hidden_handle
    ax_bear.plot(*gapped(truth_pts, frame_gap), "-", color="#555555", lw=2.5, alpha=0.35, label="target (truth)")
    ax_bear.plot(*gapped(est_pts, frame_gap), "-", color="tab:blue", lw=1.2, label="app's estimate")
    if any(v is not None for _, v in pred_pts):
        ax_bear.plot(*gapped(pred_pts, frame_gap), ":", color="tab:blue", lw=1.5,
                     label="app's prediction (no track)")
    ax_bear.axhline(0, color="k", lw=0.5)
    ax_bear.set_ylabel("bearing from the\ncamera axis (deg)")

    sp = [s for s in result.setpoints if s.msg_type == "SET_POSITION_TARGET_LOCAL_NED"]
    sp_gap = 0.5  # the app sends at 10 Hz: half a second without one is a pause
    ax_yaw.plot(*gapped([(s.t - t0, math.degrees(s.fields["yaw_rate"])) for s in sp], sp_gap), ".-",
                ms=2.5, lw=0.8, color="tab:purple", label="yaw rate setpoint")
    ax_vx.plot(*gapped([(s.t - t0, s.fields["vx"]) for s in sp], sp_gap), ".-", ms=2.5, lw=0.8,
               color="tab:green", label="forward speed setpoint (vx)")
    unsafe, _ = judge_setpoints(result)
    if unsafe:
        ax_yaw.plot([s.t - t0 for s, _ in unsafe], [math.degrees(s.fields.get("yaw_rate", 0.0)) for s, _ in unsafe],
                    "rx", ms=8, label="UNSAFE setpoint")
    ax_yaw.axhline(0, color="k", lw=0.5)
    ax_yaw.set_ylabel("yaw rate\nsetpoint (deg/s)")
    ax_vx.axhline(0, color="k", lw=0.5)
    ax_vx.set_ylabel("forward speed\nsetpoint (m/s)")

    snaps = result.snapshots
    ax_head.plot([s.t - t0 for s in snaps], [math.degrees(s.body.yaw) for s in snaps], color="tab:brown")
    ax_head.set_ylabel("vehicle heading\n(deg from north)")
    ax_alt.plot([s.t - t0 for s in snaps], [s.body.altitude for s in snaps], color="tab:olive")
    ax_alt.set_ylabel("altitude (m)")
    lo, hi = min((s.body.altitude for s in snaps), default=0.0), max((s.body.altitude for s in snaps), default=1.0)
    ax_alt.set_ylim(min(0.0, lo - 0.5), hi + 0.5)

    strip(ax_strip, [
        ("app state", [(r.t - t0, r.state.value) for r in result.records], STATE_COLOURS),
        ("vehicle mode", [(s.t - t0, s.mode) for s in snaps], MODE_COLOURS),
        ("motors", [(s.t - t0, "armed" if s.armed else "disarmed") for s in snaps],
         {"armed": "#2ca02c", "disarmed": "#bdbdbd"}),
    ], t_end)
    ax_strip.set_xlabel("scenario time (s)")
    ax_strip.set_xlim(0, t_end)

    events = [(ev.t - t0, f"{ev.kind}: {ev.detail}"[:48] if ev.detail and ev.kind not in _PLAIN_EVENTS else ev.kind)
              for ev in result.events]
    legend = event_lines(axes, events)
    handles, labels = [h for h, _ in legend], [label for _, label in legend]
    if hidden_handle is not None:
        handles.append(hidden_handle)
        labels.append("target not in view")
    for state in STATE_COLOURS:
        if any(r.state.value == state for r in result.records):
            handles.append(plt.Rectangle((0, 0), 1, 1, color=STATE_COLOURS[state]))
            labels.append(state)
    for ax in axes[:-1]:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize=8)
    if handles:
        fig.legend(handles, labels, loc="upper right", ncol=min(5, len(handles)), fontsize=8, frameon=False)
    fig.suptitle(f"{result.scenario.name} ({result.tracker})", x=0.02, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
