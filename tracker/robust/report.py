"""What the robust protocol found, as frozen dataclasses, a printed table and a JSON-ready dict.

One job: turn scored runs into figures. The pooled row pools every frame of every run (GOT-10k style,
`tracker.metrics.summarize`); the per-video table gives each video's mean, min and max AO over its
runs and the spread (max - min), whose mean over videos says how much one run of one video can be
trusted; the success-curve band is the min and max, at each threshold, of the curves pooled over all
videos for one variant at a time (what a single-run evaluation could have drawn with another start).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracker import metrics
from tracker.base import Box
from tracker.robust.bootstrap import METRICS, Comparison


@dataclass(frozen=True)
class RunScore:
    """One run's figures: which video, which start, and its summary over the frames after the start."""

    video: str
    variant: str
    start: int
    box: Box
    summary: metrics.Summary
    cached: bool


@dataclass(frozen=True)
class VideoRow:
    """One video's AO over its runs."""

    video: str
    runs: int
    ao_mean: float
    ao_min: float
    ao_max: float
    wrong_frames: int = 0  # present frames called present with the box off the target (IoU 0), over its runs

    @property
    def spread(self) -> float:
        return self.ao_max - self.ao_min


@dataclass(frozen=True, eq=False)
class TrackerResult:
    """One tracker (spec label) over all runs of all videos."""

    label: str
    pooled: metrics.Summary
    ms_per_frame: float | None
    ms_p90: float | None
    runs: tuple[RunScore, ...]
    videos: tuple[VideoRow, ...]
    curve: np.ndarray
    curve_low: np.ndarray
    curve_high: np.ndarray
    gone_lost: float = math.nan
    """Share of present frames called absent with the box off the target (IoU 0): the tracking lost it."""
    gone_unsure: float = math.nan
    """Share of present frames called absent with the box on the target (IoU > 0): the verdict doubted it."""

    @property
    def mean_spread(self) -> float:
        """Mean over videos of max - min AO across a video's runs."""
        spreads = [v.spread for v in self.videos if math.isfinite(v.spread)]
        return float(np.mean(spreads)) if spreads else float("nan")

    def video(self, name: str) -> VideoRow:
        return next(v for v in self.videos if v.video == name)


@dataclass(frozen=True, eq=False)
class RobustReport:
    """Everything one protocol run produced (`tracker.robust.run_protocol`)."""

    trackers: tuple[TrackerResult, ...]
    skipped: tuple[tuple[str, str], ...]
    comparisons: tuple[Comparison, ...]
    baseline: str | None
    variants: tuple[str, ...]
    videos: tuple[str, ...]
    not_applicable: tuple[tuple[str, str], ...]
    runs_due: int
    runs_cached: int
    runs_computed: int
    seconds: float
    workers: int
    cache_dir: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def tracker(self, label: str) -> TrackerResult:
        return next(t for t in self.trackers if t.label == label)

    def comparison(self, label: str) -> Comparison:
        return next(c for c in self.comparisons if c.tracker == label)

    def as_dict(self) -> dict[str, Any]:
        """The JSON report (NaN -> null)."""
        out = {
            "protocol": {
                "variants": list(self.variants),
                "videos": list(self.videos),
                "not_applicable": [{"video": v, "variant": n} for v, n in self.not_applicable],
                "runs_due": self.runs_due,
                "runs_cached": self.runs_cached,
                "runs_computed": self.runs_computed,
                "seconds": self.seconds,
                "workers": self.workers,
                "cache_dir": self.cache_dir,
                "pooled": "every frame of every run, GOT-10k style (init frame and absent frames out of overlap)",
                "spread": "per video max - min AO over its runs; mean_spread = its mean over videos",
                "curve_band": "min and max at each IoU threshold of the per-variant pooled curves",
                "gone": "gone_lost / gone_unsure: shares of present frames called absent with IoU 0 / IoU > 0",
            },
            "trackers": {t.label: _tracker_dict(t) for t in self.trackers},
            "skipped": dict(self.skipped),
            "baseline": self.baseline,
            "comparisons": {c.tracker: _comparison_dict(c) for c in self.comparisons},
            **self.extra,
        }
        result: dict[str, Any] = _clean(out)
        return result


def _tracker_dict(t: TrackerResult) -> dict[str, Any]:
    return {
        **t.pooled.as_dict(),
        "ms_per_frame": t.ms_per_frame,
        "ms_p90": t.ms_p90,
        "runs": len(t.runs),
        "mean_spread": t.mean_spread,
        "gone_lost": t.gone_lost,
        "gone_unsure": t.gone_unsure,
        "curve": t.curve.tolist(),
        "curve_low": t.curve_low.tolist(),
        "curve_high": t.curve_high.tolist(),
        "videos": {
            v.video: {"runs": v.runs, "AO_mean": v.ao_mean, "AO_min": v.ao_min, "AO_max": v.ao_max, "spread": v.spread,
                      "wrong_frames": v.wrong_frames}
            for v in t.videos
        },
        "per_run": [
            {"video": r.video, "variant": r.variant, "start": r.start, "box": list(r.box), "cached": r.cached,
             **r.summary.as_dict()}
            for r in t.runs
        ],
    }


def _comparison_dict(c: Comparison) -> dict[str, Any]:
    return {
        "baseline": c.baseline,
        "videos": c.videos,
        "resamples": c.resamples,
        "seed": c.seed,
        "level": c.level,
        "method": "paired bootstrap over videos, pooled-by-frames figures, each video's counts averaged over its runs",
        **{i.metric: {"delta": i.delta, "low": i.low, "high": i.high, "defined": i.defined} for i in c.intervals},
    }


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def summarize_tracker(
    label: str, runs: Sequence[tuple[RunScore, metrics.FrameScores, np.ndarray]], videos: Sequence[str]
) -> TrackerResult:
    """Figures of one tracker from its scored runs: (score, frame scores, update times) per run."""
    pooled = metrics.summarize([fs for _, fs, _ in runs])
    times = np.concatenate([t for _, _, t in runs]) if runs else np.zeros(0)
    rows = []
    for video in videos:
        aos = np.array([r.summary.AO for r, _, _ in runs if r.video == video], dtype=np.float64)
        wrong = sum(wrong_frames(fs) for r, fs, _ in runs if r.video == video)
        finite = aos[np.isfinite(aos)]
        if finite.size:
            rows.append(VideoRow(video, int(aos.size), float(finite.mean()), float(finite.min()), float(finite.max()), wrong))
        else:
            rows.append(VideoRow(video, int(aos.size), math.nan, math.nan, math.nan, wrong))
    by_variant: dict[str, list[metrics.FrameScores]] = {}
    for r, fs, _ in runs:
        by_variant.setdefault(r.variant, []).append(fs)
    curves = np.array([metrics.pooled_curve(v) for v in by_variant.values()]) if by_variant else np.zeros((0, 101))
    curve = metrics.pooled_curve([fs for _, fs, _ in runs])
    low = np.nanmin(curves, axis=0) if len(curves) else curve
    high = np.nanmax(curves, axis=0) if len(curves) else curve
    lost, unsure = gone_while_there([fs for _, fs, _ in runs])
    return TrackerResult(
        label,
        pooled,
        float(np.median(times)) * 1e3 if times.size else None,
        float(np.percentile(times, 90)) * 1e3 if times.size else None,
        tuple(r for r, _, _ in runs),
        tuple(rows),
        curve,
        low,
        high,
        lost,
        unsure,
    )


def wrong_frames(scores: metrics.FrameScores) -> int:
    """Frames of one run on which the tracker said `present` with its box off the target (IoU 0): on
    another object or on nothing; a crossing that hands the track to a look-alike shows here."""
    return int(np.sum(metrics.wrong_lock_mask(scores.ious, scores.said_present_on_present)))


def gone_while_there(scores: Sequence[metrics.FrameScores]) -> tuple[float, float]:
    """(lost, unsure): the shares of all present frames that were called absent with the box off the
    target (IoU 0) and on it (IoU > 0). Which one dominates says whether TPR is lost to the tracking
    (the window left the target: issue 26 found 2,994 of 3,463 such frames on dev) or to the verdict."""
    ious = np.concatenate([fs.ious for fs in scores]) if scores else np.zeros(0)
    said = np.concatenate([fs.said_present_on_present for fs in scores]).astype(bool) if scores else np.zeros(0, bool)
    if ious.size == 0:
        return math.nan, math.nan
    gone = ~said
    return float(np.mean(gone & ~(ious > 0))), float(np.mean(gone & (ious > 0)))


def format_gone(report: RobustReport) -> str:
    """Where TPR goes: present frames called absent, split by whether the box was still on the target."""
    if not report.trackers:
        return ""
    width = max(14, *(len(t.label) + 2 for t in report.trackers))
    lines = [
        "present frames called absent (1 - TPR): box off the target (lost) / still on it (unsure)",
        f"{'tracker':<{width}}{'lost':>8}{'unsure':>8}",
    ]
    lines += [f"{t.label:<{width}}{_f(t.gone_lost):>8}{_f(t.gone_unsure):>8}" for t in report.trackers]
    return "\n".join(lines)


def _f(value: float | None, spec: str = ".3f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def format_pooled(report: RobustReport) -> str:
    """The pooled row per tracker (all frames of all runs) with the mean per-video spread."""
    columns = [("AO", "AO"), ("SR50", "SR50"), ("SR75", "SR75"), ("AUC", "AUC"), ("P@20", "precision20"),
               ("TPR", "TPR"), ("TNR", "TNR"), ("F", "F"), ("wrong", "wrong_lock")]
    width = max([14, *(len(t.label) + 2 for t in report.trackers), *(len(n) + 2 for n, _ in report.skipped)])
    header = f"{'tracker':<{width}}" + "".join(f"{c:>8}" for c, _ in columns) + f"{'ms':>8}{'spread':>8}{'runs':>6}"
    lines = [header, "-" * len(header)]
    for t in report.trackers:
        d = t.pooled.as_dict()
        cells = "".join(f"{_f(d[k]):>8}" for _, k in columns)  # type: ignore[arg-type]
        lines.append(f"{t.label:<{width}}{cells}{_f(t.ms_per_frame, '.2f'):>8}{_f(t.mean_spread):>8}{len(t.runs):>6}")
    for name, reason in report.skipped:
        lines.append(f"{name:<{width}}skipped: {reason}")
    return "\n".join(lines)


def format_videos(report: RobustReport) -> str:
    """Per video and tracker: mean AO over the runs and [min, max]."""
    if not report.trackers:
        return ""
    vw = max(12, *(len(v) + 2 for v in report.videos))
    cw = max(20, *(len(t.label) + 2 for t in report.trackers))
    lines = [f"{'video':<{vw}}{'runs':>5}  " + "".join(f"{t.label:<{cw}}" for t in report.trackers)]
    lines.append("-" * len(lines[0]))
    for video in report.videos:
        rows = [t.video(video) for t in report.trackers]
        cells = "".join(f"{_f(r.ao_mean)} [{_f(r.ao_min, '.2f')}, {_f(r.ao_max, '.2f')}]".ljust(cw) for r in rows)
        lines.append(f"{video:<{vw}}{rows[0].runs:>5}  {cells}")
    spreads = "".join(f"{_f(t.mean_spread)}".ljust(cw) for t in report.trackers)
    lines.append(f"{'mean spread':<{vw}}{'':>5}  {spreads}")
    return "\n".join(lines)


def format_wrong(report: RobustReport) -> str:
    """Per video where any tracker has some: frames called present with the box off the target, over
    all its runs (where the identity went to something else: crossings, look-alikes, drift)."""
    if not report.trackers:
        return ""
    videos = [v for v in report.videos if any(t.video(v).wrong_frames for t in report.trackers)]
    if not videos:
        return "present on the wrong object (IoU 0): no frame, any tracker"
    vw = max(12, *(len(v) + 2 for v in videos))
    cw = max(10, *(len(t.label) + 2 for t in report.trackers))
    lines = ["present on the wrong object (IoU 0): frames over all runs, videos with any",
             f"{'video':<{vw}}" + "".join(f"{t.label:>{cw}}" for t in report.trackers)]
    for v in videos:
        lines.append(f"{v:<{vw}}" + "".join(f"{t.video(v).wrong_frames:>{cw}}" for t in report.trackers))
    return "\n".join(lines)


def format_comparisons(report: RobustReport) -> str:
    """Each tracker minus the baseline: point difference and 95 % interval per metric."""
    if not report.comparisons:
        return ""
    c0 = report.comparisons[0]
    width = max(14, *(len(c.tracker) + 2 for c in report.comparisons))
    head = (
        f"minus {report.baseline} (paired bootstrap over {c0.videos} videos, {c0.resamples} resamples, "
        f"seed {c0.seed}, {c0.level:.0%} interval)"
    )
    if c0.videos < 5:
        head += f": only {c0.videos} video(s), too few to resample, read these as the point difference alone"
    cols = [k for k, _ in METRICS]
    lines = [head, f"{'tracker':<{width}}" + "".join(f"{('wrong' if k == 'wrong_lock' else k):>26}" for k in cols)]
    for c in report.comparisons:
        cells = []
        for k in cols:
            i = c.interval(k)
            cells.append(f"{_f(i.delta, '+.3f')} [{_f(i.low, '+.3f')}, {_f(i.high, '+.3f')}]".rjust(26))
        lines.append(f"{c.tracker:<{width}}" + "".join(cells))
    return "\n".join(lines)


def format_report(report: RobustReport) -> str:
    """Pooled table, per-video table, intervals and where the runs came from."""
    n_variants = len(report.variants)
    parts = [
        f"robust protocol: {n_variants} variants ({', '.join(report.variants)}) x {len(report.videos)} videos",
        format_pooled(report),
        "",
        "AO per video: mean [min, max] over its runs",
        format_videos(report),
    ]
    parts += ["", format_gone(report), "", format_wrong(report)]
    if report.comparisons:
        parts += ["", format_comparisons(report)]
    if report.not_applicable:
        parts.append(f"not applicable (no present frame to start from): {len(report.not_applicable)} video/variant pairs")
    parts.append(
        f"runs: {report.runs_due} due, {report.runs_cached} from cache, {report.runs_computed} computed "
        f"in {report.seconds:.0f} s on {report.workers} worker(s)"
    )
    return "\n".join(parts)
