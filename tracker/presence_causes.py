"""Why bobby2 calls an absent target present: a measurement of where TNR goes.

The counterpart of tracker/absence_causes.py. An absent frame called present has one of two causes,
counted per video over the robust protocol's starts:

- ``held``: the tracker never called the target lost since it went: the box slid onto something
  else as the target left, and objectness stayed above the bar there;
- ``relocked``: the tracker did call it lost, and then re-locked onto something (the re-lock gate let
  it through).

The two need different cures: ``held`` frames are objectness's (or the map's) failure while locked,
``relocked`` ones the gate's. Measured 25 Dec 2026 on the 98 dev videos with the pan-away copies
(tracker/panaway.py: the target leaves across the edge of the view for 14-34 frames), as-is starts,
shipped runtime (AMD EPYC with VNNI): 1,851 absent frames, 400 called present (TNR 0.784), **340
``held``** and 60 ``relocked``; the re-locks were truck4_2_cut (26) and truck4_1_pan (25), small
trucks among look-alikes. With the pan labels at 15 % (97 videos, 1,721 absent frames): 336 called
present, 278 held (building4_pan, group1_1_pan, otb_Bolt_pan, otb_CarScale_pan, otb_Ironman_pan,
otb_Surfer_pan; building4_cut, car16_1_cut, Crossing_cut: the donor block's scene). With the patch
check (`Bobby2Params.patch_check`): 238 called present (TNR 0.862), 200 held: car16_1_cut,
group1_1_pan and otb_Bolt_pan (another car, walker, runner), otb_Ironman_pan, otb_Surfer_pan (the
surfer's body under the face that left), truck4_2_cut.

    tu3-follow testset --split dev --pan-away --out runs/devpan
    python -m tracker.presence_causes --dataset runs/devpan --split dev --variants as-is
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

from tracker import dev_measure
from tracker.datasets import Sequence as Clip


@dataclass(frozen=True)
class PresenceCauses:
    """Counts of one video (summed over its runs) or of all of them (see the module docstring)."""

    video: str
    runs: int = 0
    absent: int = 0  # annotated absent frames after the start
    present_called: int = 0  # of those, called present by the tracker
    held: int = 0  # ... without the target being called lost since it went
    relocked: int = 0  # ... after a loss and a re-lock

    def __add__(self, other: PresenceCauses) -> PresenceCauses:
        sums = {f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self) if f.name != "video"}
        return PresenceCauses(self.video if self.video == other.video else "all", **sums)

    @property
    def tnr(self) -> float:
        return 1.0 - self.present_called / self.absent if self.absent else float("nan")


def count_run(tracker: object, clip: Clip, index: int, box: tuple[float, float, float, float]) -> PresenceCauses:
    """Track `clip` from frame `index` with `box` and count why absent frames were called present.
    Any tracker of the `tracker.base.Tracker` protocol: only its verdicts are read."""
    from tracker.base import Tracker

    if not isinstance(tracker, Tracker):
        raise TypeError(f"presence causes need a tracker (init/update), not {type(tracker).__name__}")
    tracker.init(clip.read_frame(index), box)
    counts = {"runs": 1, "absent": 0, "present_called": 0, "held": 0, "relocked": 0}
    lost_since_gone = False
    for f in range(index + 1, len(clip)):
        result = tracker.update(clip.read_frame(f))
        if not clip.absent[f]:
            lost_since_gone = False
            continue
        counts["absent"] += 1
        if not result.present:
            lost_since_gone = True
            continue
        counts["present_called"] += 1
        counts["relocked" if lost_since_gone else "held"] += 1
    return PresenceCauses(clip.name, **counts)


def measure(
    build: Callable[[], object], clips: Sequence[Clip], variants: str,
    progress: Callable[[str], None] | None = None,
) -> list[PresenceCauses]:
    """Counts per video over the starts of `variants` (tracker/robust/variants.py names)."""
    def said(row: PresenceCauses) -> None:
        if progress is not None and row.absent:
            progress(f"{row.video}: TNR {row.tnr:.3f}, {row.present_called} absent frames called present")

    return dev_measure.measure(build, clips, variants, PresenceCauses, count_run, said)


_COLUMNS = ("absent", "present_called", "held", "relocked")
_HEADS = ("absent", "present", "held", "relocked")


def format_table(rows: Sequence[PresenceCauses]) -> str:
    """Per video with any absent frame called present, then all: the counts, and TNR."""
    return dev_measure.format_counts(
        rows, PresenceCauses("all"), _COLUMNS, _HEADS, "TNR", lambda r: r.tnr, lambda r: r.present_called > 0,
        "held = never called lost since the target went (the box slid onto something); relocked = called lost, "
        "then re-locked onto something",
    )


def main(argv: Sequence[str] | None = None) -> int:
    return dev_measure.main(
        argv, "presence_causes",
        "Count why bobby2 called an absent target present: it held on to something as the target left, "
        "or it re-locked onto something after a loss.",
        "python -m tracker.presence_causes --dataset runs/devpan --split dev --variants as-is",
        measure, format_table,
    )


if __name__ == "__main__":
    sys.exit(main())
