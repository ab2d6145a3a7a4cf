"""Paired bootstrap over videos: is tracker A's difference to the baseline more than the choice of videos?

Frames of one video are not independent draws (one drift ruins a hundred of them), so the unit that is
resampled is the video, as in the VOT and OTB analyses: B resamples of the V videos with replacement,
the same resample for both trackers (paired: a hard video is hard for both and its difficulty cancels).

The statistic is the pooled-by-frames figure the table shows (AO = all IoUs of the resample over its
present frames, SR75, TPR, TNR and wrong likewise as ratios of frame counts), with each video's frame
counts averaged over its runs, so a video weighs by its length and not by how many runs of it
there are. Averaged, not summed, because a TRE run that does not apply to a clip must not make the
clip lighter for the trackers compared (all are compared on the same runs anyway). The 95 % interval
is the 2.5 and 97.5 percentiles of the B differences (percentile bootstrap), B = 2000, seed 0: two
runs of the protocol on the same results print the same intervals, and a tracker against itself gets
exactly [0, 0]. TNR is undefined in a resample without absent frames; such resamples are left out of
its interval (``defined`` says how many counted).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tracker.metrics import FrameScores

#: Metrics the comparison reports, as (key in the tables, what it is).
METRICS: tuple[tuple[str, str], ...] = (
    ("AO", "mean IoU on present frames"),
    ("SR75", "share of present frames with IoU > 0.75"),
    ("TPR", "share of present frames called present"),
    ("TNR", "share of absent frames called absent"),
    ("wrong_lock", "share of present frames called present with IoU 0"),
)
RESAMPLES = 2000
SEED = 0
LEVEL = 0.95


@dataclass(frozen=True, eq=False)
class VideoCounts:
    """Per video (rows) and metric (columns, `METRICS` order): numerator and denominator frame counts,
    each averaged over the video's runs."""

    videos: tuple[str, ...]
    numerators: np.ndarray
    denominators: np.ndarray

    def pooled(self) -> np.ndarray:
        """The pooled figure of each metric over all videos (NaN where nothing was counted)."""
        den = self.denominators.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            result: np.ndarray = np.where(den > 0, self.numerators.sum(axis=0) / np.where(den > 0, den, 1), np.nan)
        return result


def _counts(s: FrameScores) -> tuple[list[float], list[float]]:
    ious = np.nan_to_num(s.ious)
    present = float(ious.size)
    absent = float(s.said_present_on_absent.size)
    num = [
        float(ious.sum()),
        float(np.count_nonzero(ious > 0.75)),
        float(np.count_nonzero(s.said_present_on_present)),
        float(np.count_nonzero(~s.said_present_on_absent)),
        float(np.count_nonzero(s.said_present_on_present & (ious <= 0.0))),
    ]
    return num, [present, present, present, absent, present]


def video_counts(runs_by_video: dict[str, Sequence[FrameScores]]) -> VideoCounts:
    """Frame counts per video, averaged over its runs (videos in the mapping's order)."""
    nums, dens = [], []
    for scores in runs_by_video.values():
        parts = [_counts(s) for s in scores]
        nums.append(np.mean([p[0] for p in parts], axis=0))
        dens.append(np.mean([p[1] for p in parts], axis=0))
    return VideoCounts(tuple(runs_by_video), np.array(nums, dtype=np.float64), np.array(dens, dtype=np.float64))


@dataclass(frozen=True)
class Interval:
    """Tracker minus baseline on one metric: the point difference and its percentile interval."""

    metric: str
    delta: float
    low: float
    high: float
    defined: int


@dataclass(frozen=True)
class Comparison:
    """One tracker against the baseline, paired over the same videos."""

    tracker: str
    baseline: str
    videos: int
    resamples: int
    seed: int
    level: float
    intervals: tuple[Interval, ...]

    def interval(self, metric: str) -> Interval:
        return next(i for i in self.intervals if i.metric == metric)


def paired_bootstrap(
    a: VideoCounts,
    b: VideoCounts,
    *,
    tracker: str = "a",
    baseline: str = "b",
    resamples: int = RESAMPLES,
    seed: int = SEED,
    level: float = LEVEL,
) -> Comparison:
    """Intervals of a - b (see the module docstring); both must cover the same videos in the same order."""
    if a.videos != b.videos:
        raise ValueError(f"{tracker} and {baseline} were not run on the same videos")
    v = len(a.videos)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, v, size=(resamples, v))
    weights = np.zeros((resamples, v), dtype=np.float64)
    np.add.at(weights, (np.repeat(np.arange(resamples), v), picks.ravel()), 1.0)

    def stat(c: VideoCounts) -> np.ndarray:
        num, den = weights @ c.numerators, weights @ c.denominators
        with np.errstate(invalid="ignore", divide="ignore"):
            result: np.ndarray = np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)
        return result

    diffs = stat(a) - stat(b)
    point = a.pooled() - b.pooled()
    tail = (1.0 - level) / 2.0 * 100.0
    intervals = []
    for m, (key, _) in enumerate(METRICS):
        col = diffs[:, m]
        col = col[np.isfinite(col)]
        if col.size:
            low, high = (float(x) for x in np.percentile(col, [tail, 100.0 - tail]))
        else:
            low = high = float("nan")
        intervals.append(Interval(key, float(point[m]), low, high, int(col.size)))
    return Comparison(tracker, baseline, v, resamples, seed, level, tuple(intervals))
