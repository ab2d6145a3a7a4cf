"""Could associating the score map's candidates keep the target through crossings? A measurement.

Issue 26 asks for KeepTrack-style association: when the map holds more than one candidate, follow each
from frame to frame and never hand the track to one that is another object. That can only pay where
the map does hold another candidate, and where the target is one of the candidates the tracker did not
choose. This module counts both, per video, on the robust protocol's starts:

- ``frames``: tracked frames in the normal window while locked (where an association would act);
- ``multi``: of those, frames whose map has more than one candidate (local maxima, raw score >= floor);
- ``off``: frames whose chosen box is off the target (IoU < 0.1: the identity is lost or the box drifted);
- ``missed``: off frames where another candidate lies on the target (IoU >= 0.3): what association could
  have won, at most.

Measured 21 Dec 2026 on the 33 dev videos x 3 starts (as-is, shift-u, scale-1.1; AMD EPYC with VNNI):
19,573 frames, 45 multi (0.2 %), 990 off, 2 missed. The map is one blob: a look-alike beside the target
merges with it, and the identity is lost by that blob sliding onto the look-alike (otb_Bolt: the box
grows over the neighbouring runners, then follows them), not by the argmax hopping between peaks.

    python -m tracker.candidates --dataset ../shared/data/sot --dataset ../shared/data/sot_extra \\
        --dataset ../shared/data/sot_more --split dev --variants as-is,shift-u,scale-1.1
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tracker import dev_measure
from tracker.datasets import Sequence as Clip
from tracker.metrics import iou as _ious

#: A chosen box this far off the ground truth has left the target.
OFF_IOU = 0.1
#: Another candidate this close to the ground truth was the target.
ON_IOU = 0.3


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """IoU of two (x, y, w, h) boxes."""
    return float(_ious(np.asarray([a], dtype=np.float64), np.asarray([b], dtype=np.float64))[0])


@dataclass(frozen=True)
class CandidateCounts:
    """The counts of one video (summed over its runs) or of all of them (see the module docstring)."""

    video: str
    runs: int
    frames: int
    multi: int
    off: int
    missed: int

    def __add__(self, other: CandidateCounts) -> CandidateCounts:
        name = self.video if self.video == other.video else "all"
        return CandidateCounts(name, self.runs + other.runs, self.frames + other.frames, self.multi + other.multi,
                               self.off + other.off, self.missed + other.missed)


def count_run(tracker: object, clip: Clip, index: int, box: tuple[float, float, float, float], floor: float) -> CandidateCounts:
    """Track `clip` from frame `index` with `box` and count its frames (see the module docstring).

    `tracker` is a `Bobby2Tracker` (it has `map_candidates`); the frames counted are those it tracked
    in the normal window while locked and where the target is annotated present."""
    from tracker.bobby2.runtime import Bobby2Tracker

    if not isinstance(tracker, Bobby2Tracker):
        raise TypeError(f"map candidates are read off a Bobby2Tracker, not {type(tracker).__name__}")
    tracker.init(clip.read_frame(index), box)
    frames = multi = off = missed = 0
    for f in range(index + 1, len(clip)):
        result = tracker.update(clip.read_frame(f))
        cands = tracker.map_candidates(floor)
        gt = clip.boxes[f]
        if not cands or clip.absent[f] or not np.isfinite(gt).all():
            continue
        frames += 1
        multi += len(cands) > 1
        if iou(result.box, tuple(gt)) < OFF_IOU:
            off += 1
            missed += any(iou(b, tuple(gt)) >= ON_IOU for b, _ in cands[1:])
    return CandidateCounts(clip.name, 1, frames, multi, off, missed)


def measure(
    build: Callable[[], object], clips: Sequence[Clip], variants: str, floor: float = 0.3,
    progress: Callable[[str], None] | None = None,
) -> list[CandidateCounts]:
    """Counts per video over the starts of `variants` (tracker/robust/variants.py names)."""
    def said(row: CandidateCounts) -> None:
        if progress is not None:
            progress(f"{row.video}: {row}")

    return dev_measure.measure(
        build, clips, variants, lambda name: CandidateCounts(name, 0, 0, 0, 0, 0),
        lambda tracker, clip, index, box: count_run(tracker, clip, index, box, floor), said,
    )


def format_table(rows: Sequence[CandidateCounts]) -> str:
    """Per video, then all: frames, multi-candidate frames, off-target frames, and of those the ones
    where another candidate was the target."""
    head = f"{'video':<28}{'runs':>6}{'frames':>8}{'multi':>7}{'off':>7}{'missed':>8}"
    lines = [head, "-" * len(head)]
    total = CandidateCounts("all", 0, 0, 0, 0, 0)
    for r in rows:
        total = total + r
        lines.append(f"{r.video:<28}{r.runs:>6}{r.frames:>8}{r.multi:>7}{r.off:>7}{r.missed:>8}")
    lines.append(f"{'all':<28}{total.runs:>6}{total.frames:>8}{total.multi:>7}{total.off:>7}{total.missed:>8}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tracker.candidates",
        description="Count how often bobby2's score map holds more than one candidate, and how often the "
        "target was a candidate it did not choose (what associating candidates could win at most).",
        epilog="example: python -m tracker.candidates --dataset ../shared/data/sot --split dev --variants as-is,shift-u",
    )
    dev_measure.add_arguments(parser, variants="as-is,shift-u,scale-1.1")
    parser.add_argument("--floor", type=float, default=0.3, help="smallest raw map score of a candidate, 0..1 (default 0.3)")
    args = parser.parse_args(argv)
    if not 0.0 <= args.floor <= 1.0:
        print(f"--floor must be within 0..1, got {args.floor}", file=sys.stderr)
        return 2
    return dev_measure.run(
        args, "candidates",
        lambda build, clips, variants: measure(build, clips, variants, args.floor,
                                               progress=lambda line: print(line, file=sys.stderr)),
        format_table,
    )


if __name__ == "__main__":
    sys.exit(main())
