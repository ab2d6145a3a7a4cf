"""One run of bobby2, frame by frame: what it saw, what it said, and why it refused.

Every "seen frame by frame" in tracker/models/EXPERIMENTS.md comes from a record like this one: per
frame after the start, the annotation (absent or the box), the verdict and the reported box with its
IoU, objectness, the patch model's relative similarity of the box (tracker/bobby2/patches.py), the
colour model's score of it (tracker/bobby2/colour.py), its cosine with the operator's view and the
identity check's bar (tracker/bobby2/identity.py), how long the target has been lost, the search
window, and the re-lock gate's or the patch check's reason when a detection did not make the target
present. `--plot` draws it as a timeline (annotated absences shaded, the verdict as a strip).

A trace informs a design choice, so like tracker/absence_causes.py it runs only on a non-test split:
looking at a test video frame by frame is tuning on it.

    tu3-follow testset --split dev --pan-away --out runs/devpan
    python -m tracker.trace --dataset runs/devpan --video Crossing_pan --start tre-1/3 --plot out/crossing.png
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from tracker.base import Box
from tracker.datasets import Sequence as Clip
from tracker.metrics import iou

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameTrace:
    """One frame of a run (see the module docstring); numbers are frame pixels."""

    frame: int
    absent: bool  # annotated absent
    present: bool  # the tracker's verdict
    iou: float  # of the reported box with the annotation; nan on an absent frame
    objectness: float
    patch_similarity: float | None  # Sr of the reported box, 0..1 (0.5: as near the surround); None: cannot say
    colour_score: float | None  # mean object likelihood of the box, 0..1; None: the colour model is not informative
    colour_bar: float | None
    identity: float | None  # cosine of the box's pooled core with the operator's view; None: the check is off
    identity_bar: float | None  # the cosine the identity check asks of a tracked box
    lost_frames: int
    box: Box
    truth: Box | None
    window: tuple[float, float, float]  # search window centre x, y and side
    refusal: str  # why a detection did not make the target present ("" when none did or it did)


def trace_run(tracker: object, clip: Clip, index: int, box: Box) -> list[FrameTrace]:
    """Track `clip` from frame `index` with `box`; one `FrameTrace` per later frame. `tracker` is a
    `Bobby2Tracker` (its patch and colour models and its gate's reasons are read, never changed)."""
    from tracker.bobby2.runtime import Bobby2Tracker

    if not isinstance(tracker, Bobby2Tracker):
        raise TypeError(f"a trace is read off a Bobby2Tracker, not {type(tracker).__name__}")
    tracker.init(clip.read_frame(index), box)
    rows = []
    for f in range(index + 1, len(clip)):
        frame = clip.read_frame(f)
        result = tracker.update(frame)
        gt = clip.boxes[f]
        absent = bool(clip.absent[f]) or not bool(np.isfinite(gt).all())
        truth: Box | None = None if absent else (float(gt[0]), float(gt[1]), float(gt[2]), float(gt[3]))
        overlap = math.nan if truth is None else float(iou(np.asarray(result.box), np.asarray(truth))[0])
        colour = tracker.colour
        sr = tracker.patches.similarity(frame, result.box) if tracker.patches is not None else None
        check = tracker.identity
        ident = check.similarity(tracker.exemplar_features(frame, result.box)) if check is not None else None
        (cx, cy), side = tracker.search_center, tracker.search_side
        bx, by, bw, bh = (float(v) for v in result.box)
        rows.append(FrameTrace(
            frame=f, absent=absent, present=bool(result.present), iou=overlap, objectness=float(result.score),
            patch_similarity=sr,
            colour_score=colour.check(frame, result.box).score if colour.informative else None,
            colour_bar=colour.bar if colour.informative else None,
            identity=ident, identity_bar=check.bar() if check is not None else None,
            lost_frames=tracker.lost_frames, box=(bx, by, bw, bh),
            truth=truth, window=(float(cx), float(cy), float(side)), refusal=tracker.last_refusal,
        ))
    return rows


def _num(v: float | None, digits: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def format_trace(rows: Sequence[FrameTrace]) -> str:
    """A table, one line a frame: A = annotated absent, P = called present."""
    head = f"{'frame':>5} {'gt':>2} {'said':>4} {'IoU':>5} {'obj':>5} {'Sr':>5} {'colour':>6} {'ident':>5} {'bar':>5} {'lost':>4} {'box (x,y,w,h)':>22} {'window (cx,cy/side)':>20}  refusal"
    lines = [head, "-" * len(head)]
    for r in rows:
        b = ",".join(f"{v:.0f}" for v in r.box)
        w = f"{r.window[0]:.0f},{r.window[1]:.0f}/{r.window[2]:.0f}"
        lines.append(f"{r.frame:>5} {'A' if r.absent else '':>2} {'P' if r.present else '-':>4} {_num(r.iou):>5} "
                     f"{_num(r.objectness):>5} {_num(r.patch_similarity):>5} {_num(r.colour_score):>6} "
                     f"{_num(r.identity):>5} {_num(r.identity_bar):>5} {r.lost_frames:>4} "
                     f"{b:>22} {w:>20}  {r.refusal}")
    return "\n".join(lines)


def summary(rows: Sequence[FrameTrace]) -> str:
    """One line: frames, then TPR, TNR, wrong (present frames called present with IoU 0) and AO of this
    run, by the eval's own definitions (tracker/metrics.py's `score_frames` and `summarize`)."""
    from tracker.metrics import score_frames, summarize

    if not rows:
        return "0 frames after the start"
    gone = (math.nan,) * 4
    first = rows[0].box  # stands in for the init frame, which the scores leave out
    s = summarize(score_frames(
        np.array([first, *(r.box for r in rows)]), np.array([True, *(r.present for r in rows)]),
        np.array([first, *(r.truth or gone for r in rows)]), np.array([False, *(r.absent for r in rows)]),
        init_index=0,
    ))
    return (f"{len(rows)} frames ({s.absent_frames} annotated absent): TPR {_num(s.TPR, 3)}, TNR {_num(s.TNR, 3)}, "
            f"wrong {_num(s.wrong_lock, 3)}, AO {_num(s.AO, 3)} (the eval's figures, this one run)")


def write_csv(rows: Sequence[FrameTrace], path: Path) -> Path:
    """The trace as CSV (boxes and the window flattened to columns), folders made as needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [f.name for f in fields(FrameTrace)]
    with path.open("w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow([n for n in names if n not in ("box", "truth", "window")]
                     + ["box_x", "box_y", "box_w", "box_h", "truth_x", "truth_y", "truth_w", "truth_h",
                        "window_cx", "window_cy", "window_side"])
        for r in rows:
            d: dict[str, Any] = asdict(r)
            plain = ["" if d[n] is None else d[n] for n in names if n not in ("box", "truth", "window")]
            truth = list(r.truth) if r.truth is not None else ["", "", "", ""]
            out.writerow(plain + list(r.box) + truth + list(r.window))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tracker.trace",
        description="Run bobby2 once over one video of a non-test split and print what it saw and said on "
        "every frame (IoU, objectness, patch similarity, colour score, cosine with the operator's view and "
        "the identity bar, lost frames, search window, why a detection was refused); optionally as CSV and "
        "as a timeline plot.",
        epilog="example: python -m tracker.trace --dataset runs/devpan --video Crossing_pan --start tre-1/3 "
        "--set relock_confirm=2 --plot out/crossing.png",
    )
    parser.add_argument("--dataset", type=Path, action="append", required=True, metavar="DIR",
                        help="GOT-10k-layout folder (repeatable)")
    parser.add_argument("--video", required=True, help="the video's folder name, e.g. Crossing_pan")
    parser.add_argument("--split", default="dev", choices=("train", "validation", "dev"),
                        help="part of the fixed split the video must belong to (never a test set; default dev)")
    parser.add_argument("--start", default="as-is",
                        help="robust-protocol start: as-is, shift-r, scale-0.9, tre-1/3, ... (default as-is)")
    parser.add_argument("--tracker", default="bobby2", choices=("bobby2", "bobby2-int8"), help="shipped model (default bobby2)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a run-time setting (Bobby2Params field), e.g. --set patch_check=false (repeatable)")
    parser.add_argument("--csv", type=Path, help="also write the trace as CSV here")
    parser.add_argument("--plot", type=Path, help="also draw the timeline as PNG here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    from tracker.base import TrackerError, TrackerUnavailable
    from tracker.bobby2.params import Bobby2ParamsError, parse_overrides
    from tracker.datasets import DatasetError, open_dataset
    from tracker.eval_cli import in_split
    from tracker.plots import PlotError, trace_plot
    from tracker.registry import build_tracker
    from tracker.robust.protocol import plan_starts
    from tracker.robust.variants import VariantError, parse_variant

    try:
        overrides = parse_overrides(args.set)
        clips = [c for root in args.dataset for c in open_dataset(root, None)]
        named = [c for c in clips if c.name == args.video]
        if not named:
            raise DatasetError(f"--video {args.video}: not in {', '.join(str(d) for d in args.dataset)} "
                               f"({len(clips)} videos there)")
        try:
            clip = in_split(named, args.split)[0]
        except DatasetError:
            raise DatasetError(f"--video {args.video}: not in --split {args.split} (a test video is never traced: "
                               "looking at it frame by frame would be tuning on it)") from None
        starts, _ = plan_starts([clip], (parse_variant(args.start),))
        if not starts[clip.name]:
            raise VariantError(f"--start {args.start}: does not apply to {clip.name} ({len(clip)} frames)")
        start = starts[clip.name][0]
        tracker = build_tracker(args.tracker, bobby2_params=overrides)
        rows = trace_run(tracker, clip, start.index, start.box)
        print(f"{clip.name}, start {args.start} at frame {start.index} with box "
              f"({', '.join(f'{v:.1f}' for v in start.box)}), {args.tracker}"
              + (f" with {', '.join(args.set)}" if args.set else ""))
        print(format_trace(rows))
        print(summary(rows))
        if args.csv is not None:
            print(f"csv: {write_csv(rows, args.csv)}")
        if args.plot is not None:
            print(f"plot: {trace_plot(rows, args.plot, title=f'{clip.name}, {args.start}, {args.tracker}')}")
    except (DatasetError, TrackerUnavailable, TrackerError, VariantError, Bobby2ParamsError, PlotError, OSError) as exc:
        print(f"trace: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
