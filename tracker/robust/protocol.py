"""`run_protocol`: every tracker spec, every clip, every start; scored, compared, reported.

The orchestration only: starts come from tracker/robust/variants.py, runs from runner.py (via the
cache of cache.py), figures from report.py, intervals from bootstrap.py. A tracker that cannot be built
is skipped with the reason (like `evaluate_many`); a tracker whose run fails on one clip is skipped as a
whole, naming the clip, because its other figures would no longer pair with the baseline's.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence as SequenceOf
from pathlib import Path

import numpy as np

from tracker import metrics
from tracker.base import TrackerError, TrackerUnavailable
from tracker.datasets import Sequence
from tracker.evaluation import score_run, write_results
from tracker.robust.bootstrap import RESAMPLES, SEED, Comparison, paired_bootstrap, video_counts
from tracker.robust.cache import RunCache, clip_fingerprint, default_cache_dir, run_key, tracker_fingerprint
from tracker.robust.report import RobustReport, RunScore, TrackerResult, summarize_tracker
from tracker.robust.runner import RunJob, RunOutcome, run_jobs
from tracker.robust.specs import BuildConfig, TrackerSpec, parse_spec
from tracker.robust.variants import Start, Variant, parse_variants, start_of

log = logging.getLogger(__name__)


class ProtocolError(ValueError):
    """The protocol cannot run as asked (no clips, unknown baseline, duplicate clip names)."""


def plan_starts(
    sequences: SequenceOf[Sequence], variants: SequenceOf[Variant]
) -> tuple[dict[str, list[Start]], list[tuple[str, str]]]:
    """The starts of every clip (clip name -> starts in variant order) and the (clip, variant) pairs that do not apply."""
    starts: dict[str, list[Start]] = {}
    not_applicable: list[tuple[str, str]] = []
    for seq in sequences:
        frame = seq.read_frame(seq.first_present())
        size = (int(frame.shape[1]), int(frame.shape[0]))
        starts[seq.name] = []
        for v in variants:
            s = start_of(v, seq, size)
            if s is None:
                not_applicable.append((seq.name, v.name))
            else:
                starts[seq.name].append(s)
    return starts, not_applicable


def run_protocol(
    specs: SequenceOf[TrackerSpec | str],
    sequences: SequenceOf[Sequence],
    *,
    variants: str | SequenceOf[Variant] = "robust",
    workers: int = 1,
    baseline: str | None = None,
    config: BuildConfig | None = None,
    max_frames: int | None = None,
    cache_dir: Path | None = None,
    use_cache: bool = True,
    progress: bool = False,
    results_dir: Path | None = None,
    resamples: int = RESAMPLES,
    seed: int = SEED,
) -> RobustReport:
    """Run the robust protocol (see tracker/robust/variants.py for the starts) and return its report.

    `specs`: TrackerSpec or spec strings (``"bobby2:xi=0"``); `variants`: a preset/list string or
    Variants; `baseline`: a spec label the others are compared with (paired bootstrap over videos);
    `cache_dir`: default ``~/.cache/tu3-follow/robust``; `use_cache=False` computes everything and
    stores nothing. Raises ProtocolError for input that cannot run (the message names it).
    """
    t0 = time.monotonic()
    config = config or BuildConfig()
    spec_list = [parse_spec(s) if isinstance(s, str) else s for s in specs]
    variant_list = parse_variants(variants) if isinstance(variants, str) else tuple(variants)
    labels = [s.label for s in spec_list]
    if baseline is not None and baseline not in labels:
        raise ProtocolError(f"--baseline {baseline!r} is not one of the trackers ({', '.join(labels)})")
    clips = [s.head(max_frames) if max_frames else s for s in sequences]
    if not clips:
        raise ProtocolError("no sequences to evaluate")
    names = [c.name for c in clips]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ProtocolError(f"two clips are named {', '.join(dupes)}: pick one with --sequences")
    starts, not_applicable = plan_starts(clips, variant_list)

    skipped: dict[str, str] = {}
    jobs: list[RunJob] = []
    clip_fps = {c.name: clip_fingerprint(c) for c in clips}
    for spec in spec_list:
        try:
            spec.build(config)  # once up front: a tracker that cannot be built is skipped with the reason
            fp = tracker_fingerprint(spec, config)
        except TrackerUnavailable as exc:
            skipped[spec.label] = str(exc)
            log.warning("skipping %s: %s", spec.label, exc)
            continue
        except TrackerError as exc:
            skipped[spec.label] = f"failed: {exc}"
            log.error("%s failed: %s", spec.label, exc)
            continue
        for clip in clips:
            for start in starts[clip.name]:
                key = run_key(fp, clip_fps[clip.name], start, max_frames)
                jobs.append(RunJob(spec, clip, start, key, config))

    cache = RunCache((cache_dir or default_cache_dir()) if use_cache else None)
    from tqdm import tqdm

    counts = {"cached": 0}
    with tqdm(total=len(jobs), desc="robust", unit="run", disable=not progress, leave=False) as bar:

        def on_done(outcome: RunOutcome) -> None:
            counts["cached"] += int(outcome.cached)
            bar.set_postfix_str(f"{counts['cached']} cached")
            bar.update(1)

        outcomes = run_jobs(jobs, cache=cache, workers=workers, on_done=on_done)

    by_label: dict[str, list[tuple[RunScore, metrics.FrameScores, np.ndarray]]] = {}
    frame_scores: dict[str, dict[str, list[metrics.FrameScores]]] = {}
    for outcome in outcomes:
        job = outcome.job
        label = job.spec.label
        if label in skipped:
            continue
        if outcome.run is None:
            skipped[label] = f"failed: {outcome.error}"
            log.error("%s failed: %s", label, outcome.error)
            continue
        fs = score_run(outcome.run, job.seq)
        if results_dir is not None and not outcome.cached:
            write_results(outcome.run, Path(results_dir) / label / job.start.variant.name.replace("/", "of"))
        score = RunScore(job.seq.name, job.start.variant.name, job.start.index, job.start.box, metrics.summarize(fs),
                         outcome.cached)
        by_label.setdefault(label, []).append((score, fs, outcome.run.update_times))
        frame_scores.setdefault(label, {}).setdefault(job.seq.name, []).append(fs)

    results: list[TrackerResult] = [
        summarize_tracker(label, by_label[label], names) for label in labels if label in by_label and label not in skipped
    ]
    comparisons: list[Comparison] = []
    if baseline is not None and baseline in frame_scores and baseline not in skipped:
        base = video_counts({v: frame_scores[baseline][v] for v in names if v in frame_scores[baseline]})
        for t in results:
            if t.label == baseline:
                continue
            ours = video_counts({v: frame_scores[t.label][v] for v in names if v in frame_scores[t.label]})
            comparisons.append(
                paired_bootstrap(ours, base, tracker=t.label, baseline=baseline, resamples=resamples, seed=seed)
            )
    elif baseline is not None:
        log.warning("baseline %s has no results (%s): no intervals", baseline, skipped.get(baseline, "no runs"))
    cached = sum(1 for o in outcomes if o.cached)
    return RobustReport(
        trackers=tuple(results),
        skipped=tuple(skipped.items()),
        comparisons=tuple(comparisons),
        baseline=baseline,
        variants=tuple(v.name for v in variant_list),
        videos=tuple(names),
        not_applicable=tuple(not_applicable),
        runs_due=len(jobs),
        runs_cached=cached,
        runs_computed=len(jobs) - cached,
        seconds=time.monotonic() - t0,
        workers=workers,
        cache_dir=str(cache.root) if cache.root is not None else None,
    )
