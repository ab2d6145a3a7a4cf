"""Tracking accuracy metrics as pure numpy functions (GOT-10k / OTB conventions).

Boxes are (N, 4) arrays of x, y, w, h in pixels. The conventions follow the ``got10k`` toolkit
(``got10k/experiments/got10k.py`` and ``got10k/utils/metrics.py``), so numbers are comparable with
published GOT-10k figures:

- the initialisation frame is excluded (the tracker was told the answer there), and so is every frame
  before it;
- frames where the target is absent are excluded from overlap (they score presence instead);
- boxes may be clipped to the image (``bound=(W, H)``) exactly as ``rect_iou(..., bound=...)`` does;
- success at threshold t counts IoU strictly greater than t, over 101 thresholds 0, 0.01, ... 1; the
  AUC is the mean of that curve (OTB's success score), and AO the mean IoU;
- precision counts centre errors <= 20 px, centres at ``x + (w - 1) / 2`` like the toolkit;
- over a dataset, frames are POOLED (all valid frames concatenated, then averaged), which weights long
  sequences more, as ``ExperimentGOT10k.report`` does; per-sequence figures are reported beside.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

#: IoU thresholds of the success curve.
THRESHOLDS = np.linspace(0.0, 1.0, 101)
PRECISION_PX = 20.0
_EPS = float(np.finfo(float).eps)


class MetricsError(ValueError):
    """Inputs of a metric do not fit together (shapes, lengths)."""


def _as_boxes(boxes: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise MetricsError(f"{what} must be (N, 4) x,y,w,h boxes, got shape {arr.shape}")
    return arr


def clip_boxes(boxes: np.ndarray, bound: tuple[float, float]) -> np.ndarray:
    """Clip boxes to an image of size ``bound = (W, H)`` the way got10k's ``rect_iou`` does.

    The corner is clipped into the image first, then the size to what remains right/below of it (a box
    sticking out on the left keeps its full width; this matches the toolkit, on purpose).
    """
    out = _as_boxes(boxes, "boxes").copy()
    W, H = float(bound[0]), float(bound[1])
    out[:, 0] = np.clip(out[:, 0], 0, W)
    out[:, 1] = np.clip(out[:, 1], 0, H)
    out[:, 2] = np.clip(out[:, 2], 0, W - out[:, 0])
    out[:, 3] = np.clip(out[:, 3], 0, H - out[:, 1])
    return out


def iou(boxes1: np.ndarray, boxes2: np.ndarray, bound: tuple[float, float] | None = None) -> np.ndarray:
    """Intersection over union of paired boxes, (N,) in [0, 1]; NaN where either box is NaN."""
    a = _as_boxes(boxes1, "boxes1")
    b = _as_boxes(boxes2, "boxes2")
    if a.shape != b.shape:
        raise MetricsError(f"box arrays differ in shape: {a.shape} vs {b.shape}")
    if bound is not None:
        a, b = clip_boxes(a, bound), clip_boxes(b, bound)
    x1 = np.maximum(a[:, 0], b[:, 0])
    y1 = np.maximum(a[:, 1], b[:, 1])
    x2 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2])
    y2 = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    result: np.ndarray = np.clip(inter / (union + _EPS), 0.0, 1.0)
    return result


def center_error(boxes1: np.ndarray, boxes2: np.ndarray) -> np.ndarray:
    """Euclidean distance between box centres in pixels, (N,)."""
    a = _as_boxes(boxes1, "boxes1")
    b = _as_boxes(boxes2, "boxes2")
    if a.shape != b.shape:
        raise MetricsError(f"box arrays differ in shape: {a.shape} vs {b.shape}")
    ca = a[:, :2] + (a[:, 2:] - 1) / 2
    cb = b[:, :2] + (b[:, 2:] - 1) / 2
    result: np.ndarray = np.sqrt(np.sum((ca - cb) ** 2, axis=1))
    return result


def average_overlap(ious: np.ndarray) -> float:
    """AO: mean IoU (NaN for no frames)."""
    ious = np.asarray(ious, dtype=np.float64)
    return float(np.mean(ious)) if ious.size else float("nan")


def success_rate(ious: np.ndarray, threshold: float) -> float:
    """SR@t: share of frames with IoU strictly above `threshold`."""
    ious = np.asarray(ious, dtype=np.float64)
    return float(np.mean(ious > threshold)) if ious.size else float("nan")


def success_curve(ious: np.ndarray, thresholds: np.ndarray = THRESHOLDS) -> np.ndarray:
    """Share of frames with IoU above each threshold (the success plot)."""
    ious = np.asarray(ious, dtype=np.float64)
    if ious.size == 0:
        return np.full(len(thresholds), np.nan)
    curve: np.ndarray = np.mean(ious[:, None] > thresholds[None, :], axis=0)
    return curve


def auc(curve: np.ndarray) -> float:
    """Area under the success curve, as OTB computes it: the mean over the 101 thresholds."""
    return float(np.mean(curve))


def precision(errors: np.ndarray, threshold: float = PRECISION_PX) -> float:
    """Share of frames whose centre error is at most `threshold` pixels."""
    errors = np.asarray(errors, dtype=np.float64)
    return float(np.mean(errors <= threshold)) if errors.size else float("nan")


def _rate(flags: np.ndarray) -> float | None:
    return float(np.mean(flags)) if flags.size else None


@dataclass(frozen=True, eq=False)
class FrameScores:
    """Per-frame scores of one sequence on the frames that count (after init).

    `ious` and `errors` cover the frames where the target is present; `said_present_on_present` and
    `said_present_on_absent` are the tracker's presence verdicts on present and absent frames.
    """

    ious: np.ndarray
    errors: np.ndarray
    said_present_on_present: np.ndarray
    said_present_on_absent: np.ndarray


def score_frames(
    pred_boxes: np.ndarray,
    pred_present: np.ndarray,
    gt_boxes: np.ndarray,
    absent: np.ndarray,
    *,
    init_index: int = 0,
    bound: tuple[float, float] | None = None,
) -> FrameScores:
    """Compare a tracker's output with ground truth on the frames after `init_index`."""
    pred = _as_boxes(pred_boxes, "pred_boxes")
    gt = _as_boxes(gt_boxes, "gt_boxes")
    present_pred = np.asarray(pred_present, dtype=bool)
    absent = np.asarray(absent, dtype=bool)
    n = len(gt)
    if pred.shape != gt.shape or present_pred.shape != (n,) or absent.shape != (n,):
        raise MetricsError(
            f"lengths differ: pred {pred.shape}, present {present_pred.shape}, gt {gt.shape}, absent {absent.shape}"
        )
    if not 0 <= init_index < n:
        raise MetricsError(f"init_index {init_index} outside 0..{n - 1}")
    after = np.zeros(n, dtype=bool)
    after[init_index + 1 :] = True
    visible = after & ~absent
    hidden = after & absent
    return FrameScores(
        ious=iou(pred[visible], gt[visible], bound=bound) if visible.any() else np.zeros(0),
        errors=center_error(pred[visible], gt[visible]) if visible.any() else np.zeros(0),
        said_present_on_present=present_pred[visible],
        said_present_on_absent=present_pred[hidden],
    )


@dataclass(frozen=True)
class Summary:
    """Accuracy figures over some frames (one sequence, or a dataset pooled).

    TPR: share of present frames the tracker called present; TNR: share of absent frames it called
    absent (None when there were no such frames). F: the VOT long-term tracking F-score at the
    tracker's own presence verdict (see `lt_fscore`), which, unlike AO, also charges a tracker for
    boxes it reports while the target is gone and credits nothing it reports while calling it absent.
    """

    AO: float
    SR50: float
    SR75: float
    AUC: float
    precision20: float
    TPR: float | None
    TNR: float | None
    frames: int
    absent_frames: int
    F: float | None = None
    wrong_lock: float | None = None
    """Share of the present frames on which the tracker said "present" with a box that does not touch
    the target at all (IoU 0): confidently on something else, the failure that makes a drone follow a
    stranger while reporting all is well. None when there are no present frames."""

    def as_dict(self) -> dict[str, float | int | None]:
        return {
            "AO": self.AO,
            "SR50": self.SR50,
            "SR75": self.SR75,
            "AUC": self.AUC,
            "precision20": self.precision20,
            "TPR": self.TPR,
            "TNR": self.TNR,
            "frames": self.frames,
            "absent_frames": self.absent_frames,
            "F": self.F,
            "wrong_lock": self.wrong_lock,
        }


def lt_fscore(ious: np.ndarray, said_on_present: np.ndarray, said_on_absent: np.ndarray) -> float | None:
    """VOT long-term tracking F-score (Lukezic et al., "Now you see me", 2020) at one presence verdict.

    Precision = mean IoU over the frames the tracker called present (a frame without the target counts
    0); recall = mean IoU over the frames with the target (a frame called absent counts 0);
    F = 2 Pr Re / (Pr + Re). `ious` and `said_on_present` are over the present frames, in the same
    order. None when there are no present frames.
    """
    if ious.size == 0:
        return None
    credited = float(np.sum(np.where(said_on_present, np.nan_to_num(ious), 0.0)))
    said = int(np.count_nonzero(said_on_present)) + int(np.count_nonzero(said_on_absent))
    precision = credited / said if said else 0.0
    recall = credited / ious.size
    return 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0


def summarize(scores: FrameScores | Iterable[FrameScores]) -> Summary:
    """Summary of one sequence's scores, or of several pooled over all their frames (GOT-10k style)."""
    parts = [scores] if isinstance(scores, FrameScores) else list(scores)
    ious = np.concatenate([p.ious for p in parts]) if parts else np.zeros(0)
    errors = np.concatenate([p.errors for p in parts]) if parts else np.zeros(0)
    on_present = np.concatenate([p.said_present_on_present for p in parts]) if parts else np.zeros(0, bool)
    on_absent = np.concatenate([p.said_present_on_absent for p in parts]) if parts else np.zeros(0, bool)
    tnr = _rate(~on_absent)
    return Summary(
        AO=average_overlap(ious),
        SR50=success_rate(ious, 0.5),
        SR75=success_rate(ious, 0.75),
        AUC=auc(success_curve(ious)),
        precision20=precision(errors),
        TPR=_rate(on_present),
        TNR=tnr,
        frames=int(ious.size),
        absent_frames=int(on_absent.size),
        F=lt_fscore(ious, on_present, on_absent),
        wrong_lock=wrong_lock_rate(ious, on_present),
    )


def wrong_lock_mask(ious: np.ndarray, said_on_present: np.ndarray) -> np.ndarray:
    """Present frames called present with a box that misses the target entirely (IoU 0, or no box)."""
    return np.asarray(said_on_present, dtype=bool) & (np.nan_to_num(ious) <= 0.0)


def wrong_lock_rate(ious: np.ndarray, said_on_present: np.ndarray) -> float | None:
    """Share of present frames called present with a box that misses the target entirely (IoU 0)."""
    if ious.size == 0:
        return None
    return float(np.mean(wrong_lock_mask(ious, said_on_present)))


def pooled_curve(scores: Iterable[FrameScores]) -> np.ndarray:
    """Success curve over all frames of several sequences (for the success plot)."""
    parts = list(scores)
    return success_curve(np.concatenate([p.ious for p in parts]) if parts else np.zeros(0))
