"""Run the protocol's (tracker, clip, start) jobs: from the cache where it has them, else in worker processes.

Workers are spawned, not forked: the parent has already built every tracker once (to skip the ones that
cannot be built, with the reason), and onnxruntime and OpenCV thread pools do not survive a fork. Each
worker builds a fresh tracker per run (nothing leaks from one run to the next, as in `evaluate()`) with
the protocol's thread count (1 by default, so N workers use N cores). Runs are handed out longest
first, so the last worker does not start a long clip while the others idle. The parent writes each
finished run to the cache as it arrives: an interrupted protocol keeps what it had finished.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from tracker.base import TrackerError
from tracker.datasets import DatasetError, Sequence
from tracker.evaluation import EvaluationError, SequenceRun, run_sequence
from tracker.robust.cache import RunCache
from tracker.robust.specs import BuildConfig, TrackerSpec
from tracker.robust.variants import Start

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunJob:
    """One run: which tracker, on which clip, from which start; `key` is its cache key."""

    spec: TrackerSpec
    seq: Sequence
    start: Start
    key: str
    config: BuildConfig

    @property
    def frames(self) -> int:
        return len(self.seq) - self.start.index


@dataclass(frozen=True)
class RunOutcome:
    """What came of one job: the run, or the one-line reason it failed; `cached` if it was not computed."""

    job: RunJob
    run: SequenceRun | None
    error: str | None = None
    cached: bool = False


def execute(job: RunJob) -> RunOutcome:
    """Build the tracker and run it from the job's start (in a worker, or in-process with 1 worker)."""
    try:
        tracker = job.spec.build(job.config)
        run = run_sequence(tracker, job.seq, start=job.start.index, init_box=job.start.box)
    except (EvaluationError, TrackerError, DatasetError) as exc:
        return RunOutcome(job, None, f"{job.seq.name} {job.start.variant.name}: {exc}")
    return RunOutcome(job, run)


def _init_worker(level: int) -> None:
    import cv2

    cv2.setNumThreads(1)
    logging.basicConfig(level=level)


def run_jobs(
    jobs: Iterable[RunJob],
    *,
    cache: RunCache,
    workers: int = 1,
    on_done: Callable[[RunOutcome], None] | None = None,
) -> list[RunOutcome]:
    """Every job's outcome (in the jobs' order); cached runs are not recomputed, new ones are cached."""
    todo: list[RunJob] = []
    queued: set[str] = set()
    done: dict[str, RunOutcome] = {}
    job_list = list(jobs)
    for job in job_list:
        if job.key in done or job.key in queued:
            continue
        hit = cache.load(job.key, job.seq.name)
        if hit is not None:
            done[job.key] = RunOutcome(job, hit, cached=True)
            if on_done:
                on_done(done[job.key])
        else:
            todo.append(job)
            queued.add(job.key)
    todo.sort(key=lambda j: -j.frames)

    def finish(outcome: RunOutcome) -> None:
        if outcome.run is not None:
            cache.store(
                outcome.job.key,
                outcome.run,
                {"tracker": outcome.job.spec.label, "clip": outcome.job.seq.name, "variant": outcome.job.start.variant.name},
            )
        done[outcome.job.key] = outcome
        if on_done:
            on_done(outcome)

    if workers <= 1 or len(todo) <= 1:
        for job in todo:
            finish(execute(job))
    else:
        context = multiprocessing.get_context("spawn")
        level = logging.getLogger().getEffectiveLevel()
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker, initargs=(level,)) as pool:
            futures = [pool.submit(execute, job) for job in todo]
            for future in as_completed(futures):
                finish(future.result())
    return [done[job.key] for job in job_list]
