"""Score trackers on annotated footage (GOT-10k, OTB or UAV123 layout); its CLI is tracker/eval_cli.py.

Each tracker is initialised on the first frame where the target is visible with the ground-truth box,
then updated on every later frame; only ``update()`` is timed (``time.perf_counter``), frame decoding is
not. Accuracy follows the GOT-10k toolkit (see `tracker.metrics`): init frame and absent frames excluded
from overlap, frames pooled over the dataset. A tracker that cannot be built is reported under
"skipped" with the reason, never dropped silently.

Other code (BOBBY2 experiments, the simulation harness) calls `evaluate()` directly with a factory.
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import platform
import time
from collections.abc import Callable
from collections.abc import Sequence as SequenceOf
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracker import metrics
from tracker.base import Box, Tracker, TrackerError, TrackerUnavailable
from tracker.datasets import Sequence

log = logging.getLogger(__name__)

TrackerFactory = Callable[[], Tracker]


class EvaluationError(RuntimeError):
    """A tracker failed while being evaluated (the message names the sequence and frame)."""


@dataclass(frozen=True, eq=False)
class SequenceRun:
    """What one tracker did on one sequence.

    Arrays have one row per frame. Frames before `init_index` were not tracked (NaN box, NaN time); the
    init row holds the ground-truth box and the time of ``init()``; later rows hold ``update()`` output.
    """

    name: str
    init_index: int
    boxes: np.ndarray
    present: np.ndarray
    scores: np.ndarray
    times: np.ndarray
    image_size: tuple[int, int]

    @property
    def update_times(self) -> np.ndarray:
        """Seconds per ``update()`` (the init frame and untracked frames left out)."""
        t: np.ndarray = self.times[self.init_index + 1 :]
        return t[np.isfinite(t)]


def run_sequence(
    tracker: Tracker,
    seq: Sequence,
    *,
    on_frame: Callable[[], None] | None = None,
    start: int | None = None,
    init_box: Box | None = None,
) -> SequenceRun:
    """Run `tracker` over `seq` once; raises EvaluationError naming the frame if the tracker fails.

    By default it is initialised on the first present frame with the ground-truth box; `start` and
    `init_box` choose another frame and box (the robust protocol's TRE and SRE runs, tracker/robust/).
    """
    n = len(seq)
    boxes = np.full((n, 4), np.nan)
    present = np.zeros(n, dtype=bool)
    scores = np.full(n, np.nan)
    times = np.full(n, np.nan)
    if start is None:
        start = seq.first_present()
    frame = seq.read_frame(start)
    image_size = (int(frame.shape[1]), int(frame.shape[0]))
    if init_box is None:
        gx, gy, gw, gh = (float(v) for v in seq.boxes[start])
        init_box = (gx, gy, gw, gh)
    try:
        t0 = time.perf_counter()
        tracker.init(frame, (init_box[0], init_box[1], init_box[2], init_box[3]))
        times[start] = time.perf_counter() - t0
    except TrackerError as exc:
        raise EvaluationError(f"{seq.name} frame {start + 1} (init): {exc}") from exc
    boxes[start] = init_box
    present[start] = True
    scores[start] = 1.0
    if on_frame:
        on_frame()
    for i in range(start + 1, n):
        frame = seq.read_frame(i)
        try:
            t0 = time.perf_counter()
            result = tracker.update(frame)
            times[i] = time.perf_counter() - t0
        except TrackerError as exc:
            raise EvaluationError(f"{seq.name} frame {i + 1}: {exc}") from exc
        boxes[i] = result.box
        present[i] = result.present
        scores[i] = result.score
        if on_frame:
            on_frame()
    return SequenceRun(seq.name, start, boxes, present, scores, times, image_size)


def score_run(run: SequenceRun, seq: Sequence, *, clip_to_image: bool = True) -> metrics.FrameScores:
    """Per-frame scores of a run against the sequence's ground truth."""
    bound = (float(run.image_size[0]), float(run.image_size[1])) if clip_to_image else None
    return metrics.score_frames(
        run.boxes, run.present, seq.boxes, seq.absent, init_index=run.init_index, bound=bound
    )


def write_results(run: SequenceRun, tracker_dir: Path) -> Path:
    """GOT-10k result files: ``<seq>/<seq>_001.txt`` (boxes), ``<seq>_time.txt`` (seconds per frame)
    and the sidecar ``<seq>_presence.txt`` (``present,score`` per frame) our metrics also need."""
    seq_dir = tracker_dir / run.name
    seq_dir.mkdir(parents=True, exist_ok=True)
    np.savetxt(seq_dir / f"{run.name}_001.txt", run.boxes, fmt="%.3f", delimiter=",")
    np.savetxt(seq_dir / f"{run.name}_time.txt", run.times, fmt="%.8f")
    with open(seq_dir / f"{run.name}_presence.txt", "w", encoding="utf-8") as fh:
        for flag, score in zip(run.present, run.scores, strict=True):
            fh.write(f"{int(flag)},{score:.6f}\n" if math.isfinite(score) else f"{int(flag)},nan\n")
    return seq_dir


def _timing(times: np.ndarray) -> dict[str, float | None]:
    if times.size == 0:
        return {"ms_per_frame": None, "ms_p90": None, "fps": None}
    median = float(np.median(times))
    return {
        "ms_per_frame": median * 1e3,
        "ms_p90": float(np.percentile(times, 90)) * 1e3,
        "fps": 1.0 / median if median > 0 else None,
    }


def _clean(value: Any) -> Any:
    """JSON has no NaN: turn NaN/inf into null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def evaluate(
    tracker_factory: TrackerFactory,
    sequences: SequenceOf[Sequence],
    *,
    name: str = "tracker",
    max_frames: int | None = None,
    results_dir: Path | None = None,
    clip_to_image: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate one tracker on `sequences`; returns the report entry for it (see the module docstring).

    `tracker_factory` is called once per sequence so that no state leaks from one clip to the next.
    Keys: AO, SR50, SR75, AUC, precision20, TPR, TNR, F (VOT-LT F-score; pooled over all frames), ms_per_frame (median
    ``update()``), ms_p90, fps, frames, absent_frames, curve (101 success values) and sequences
    (the same figures per sequence).
    """
    from tqdm import tqdm

    clips = [s.head(max_frames) if max_frames else s for s in sequences]
    if not clips:
        raise EvaluationError("no sequences to evaluate")
    total = sum(len(s) - s.first_present() for s in clips)
    scores: list[metrics.FrameScores] = []
    all_times: list[np.ndarray] = []
    per_seq: dict[str, Any] = {}
    with tqdm(total=total, desc=name, unit="frame", disable=not progress, leave=False) as bar:
        for seq in clips:
            bar.set_postfix_str(seq.name)
            tracker = tracker_factory()
            run = run_sequence(tracker, seq, on_frame=lambda: bar.update(1))
            if results_dir is not None:
                write_results(run, Path(results_dir) / name)
            frame_scores = score_run(run, seq, clip_to_image=clip_to_image)
            scores.append(frame_scores)
            all_times.append(run.update_times)
            per_seq[seq.name] = {**metrics.summarize(frame_scores).as_dict(), **_timing(run.update_times)}
    pooled = metrics.summarize(scores)
    entry: dict[str, Any] = {
        **pooled.as_dict(),
        **_timing(np.concatenate(all_times)),
        "curve": metrics.pooled_curve(scores).tolist(),
        "sequences": per_seq,
    }
    result: dict[str, Any] = _clean(entry)
    return result


def evaluate_many(
    names: SequenceOf[str],
    sequences: SequenceOf[Sequence],
    *,
    build: Callable[[str], Tracker],
    max_frames: int | None = None,
    results_dir: Path | None = None,
    progress: bool = True,
) -> tuple[dict[str, Any], dict[str, str]]:
    """Evaluate each named tracker; returns (results by name, skip reasons by name)."""
    results: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    for tracker_name in names:
        try:
            build(tracker_name)  # build once up front so an unavailable tracker is skipped, not crashed on
            results[tracker_name] = evaluate(
                functools.partial(build, tracker_name),
                sequences,
                name=tracker_name,
                max_frames=max_frames,
                results_dir=results_dir,
                progress=progress,
            )
        except TrackerUnavailable as exc:
            skipped[tracker_name] = str(exc)
            log.warning("skipping %s: %s", tracker_name, exc)
        except (EvaluationError, TrackerError) as exc:  # TrackerError: e.g. a parameter the model cannot take
            skipped[tracker_name] = f"failed: {exc}"
            log.error("%s failed: %s", tracker_name, exc)
    return results, skipped


def format_table(results: dict[str, Any], skipped: dict[str, str]) -> str:
    """A fixed-width table of the pooled figures, plus the skipped trackers and why."""
    columns = [
        ("AO", "AO", ".3f"),
        ("SR50", "SR50", ".3f"),
        ("SR75", "SR75", ".3f"),
        ("AUC", "AUC", ".3f"),
        ("P@20", "precision20", ".3f"),
        ("TPR", "TPR", ".3f"),
        ("TNR", "TNR", ".3f"),
        ("F", "F", ".3f"),
        ("wrong", "wrong_lock", ".3f"),
        ("ms", "ms_per_frame", ".2f"),
        ("fps", "fps", ".1f"),
    ]
    width = max([14, *(len(n) + 2 for n in results), *(len(n) + 2 for n in skipped)])
    header = f"{'tracker':<{width}}" + "".join(f"{title:>9}" for title, _, _ in columns)
    lines = [header, "-" * len(header)]
    for name, r in results.items():
        cells = ("-" if r.get(key) is None else format(r[key], spec) for _, key, spec in columns)
        lines.append(f"{name:<{width}}" + "".join(f"{cell:>9}" for cell in cells))
    for name, reason in skipped.items():
        lines.append(f"{name:<{width}}skipped: {reason}")
    return "\n".join(lines)


def environment() -> dict[str, str]:
    """Versions that decide the numbers (recorded in every report)."""
    import cv2

    env = {"python": platform.python_version(), "machine": platform.machine(), "opencv": cv2.__version__}
    try:
        import onnxruntime

        env["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        pass
    return env


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from exc
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value
