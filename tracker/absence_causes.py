"""Why bobby2 calls a present target absent: a measurement of where TPR goes.

Issue 26 asks for an absence that ends when the target is back (TPR >= 0.95). A present frame called
absent has one of these causes, counted per video over the robust protocol's starts:

- ``refused``: a detection was there and the re-lock gate refused it, split by the gate's reason
  (``motion``: beyond the plausible disc; ``colour``: the surround's colours, also the wide look's
  check; ``appearance``: unlike the buffered views; ``patches``: the patch check, tracker/bobby2/patches.py,
  also on the frame it or the identity check, tracker/bobby2/identity.py, ended a track as drifted);
- ``confirming``: a candidate is being confirmed (close looks, a wide window's sighting);
- ``unseen``: no detection although the target's centre was inside the search window;
- ``elsewhere``: no detection and the window was somewhere else (the target moved on, the scan
  looked at another part of the frame).

And an upper bound for any better search: ``findable`` counts the absent frames on which a window of
the normal size centred on the target (an oracle: the ground truth places it) would have reached the
objectness bar. ``elsewhere`` frames that are ``findable`` are what a better place to look could win;
``unseen`` ones that are not are the network's misses.

Measured 21 Dec 2026 on the 33 dev videos x 7 quick starts (AMD EPYC with VNNI, shipped runtime):
41,748 present frames, 2,783 called absent (TPR 0.933). Of those, 1,570 ``elsewhere`` and 756
``unseen`` (83 % together); the gate refused 306 (193 ``motion``, 103 ``colour``, 10 ``appearance``);
151 ``confirming``. 2,134 (77 %) were ``findable``: uav123_wakeboard3 583 of 583, dtb70_Gull1 238 of
287, otb_Bird1 524 of 891, otb_Biker 201 of 205, mostly ``elsewhere``. The network would see the target;
the search was not where it was. The search rules tried on that evidence (EXPERIMENTS.md, "Where TPR
goes") did not win it on dev without losing TNR or adding wrong frames.

    python -m tracker.absence_causes --dataset ../shared/data/sot --dataset ../shared/data/sot_extra \\
        --dataset ../shared/data/sot_more --split dev --variants quick
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np

from tracker import dev_measure
from tracker.datasets import Sequence as Clip

#: The gate's reasons (RelockGate.check, the wide look) by the words they start with.
_REFUSALS = (
    ("implausible", "motion"),
    ("colours", "colour"),
    ("wide look", "colour"),
    ("appearance", "appearance"),
    ("patches", "patches"),  # the patch check's: a re-lock candidate, or the track ended as drifted (also by the identity check)
)
_PENDING = ("confirming", "seen in a wide window")


@dataclass(frozen=True)
class AbsenceCauses:
    """Counts of one video (summed over its runs) or of all of them (see the module docstring)."""

    video: str
    runs: int = 0
    present: int = 0  # annotated present frames after the start
    absent_called: int = 0  # of those, called absent by the tracker
    refused_motion: int = 0
    refused_colour: int = 0
    refused_appearance: int = 0
    refused_patches: int = 0
    confirming: int = 0
    unseen: int = 0
    elsewhere: int = 0
    findable: int = 0  # absent-called frames a normal window centred on the target would detect

    def __add__(self, other: AbsenceCauses) -> AbsenceCauses:
        sums = {f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self) if f.name != "video"}
        return AbsenceCauses(self.video if self.video == other.video else "all", **sums)

    @property
    def tpr(self) -> float:
        return 1.0 - self.absent_called / self.present if self.present else float("nan")


def cause_of(reason: str, inside: bool) -> str:
    """The field of `AbsenceCauses` one absent-called frame counts in, from the tracker's refusal
    reason of that frame ("" when nothing was detected) and whether the target was inside the window."""
    for start, name in _REFUSALS:
        if reason.startswith(start):
            return f"refused_{name}"
    if reason.startswith(_PENDING):
        return "confirming"
    if reason:
        raise ValueError(f"unknown re-lock reason {reason!r}")
    return "unseen" if inside else "elsewhere"


def count_run(tracker: object, clip: Clip, index: int, box: tuple[float, float, float, float]) -> AbsenceCauses:
    """Track `clip` from frame `index` with `box` and count why present frames were called absent.

    `tracker` is a `Bobby2Tracker` (it has `last_refusal`, `search_center`, `search_side`,
    `normal_side` and `objectness_at`)."""
    from tracker.bobby2.runtime import Bobby2Tracker

    if not isinstance(tracker, Bobby2Tracker):
        raise TypeError(f"absence causes are read off a Bobby2Tracker, not {type(tracker).__name__}")
    tracker.init(clip.read_frame(index), box)
    counts: dict[str, int] = {"runs": 1, "present": 0, "absent_called": 0, "findable": 0}
    for f in range(index + 1, len(clip)):
        frame = clip.read_frame(f)
        result = tracker.update(frame)
        gt = clip.boxes[f]
        if clip.absent[f] or not np.isfinite(gt).all():
            continue
        counts["present"] += 1
        if result.present:
            continue
        counts["absent_called"] += 1
        gx, gy = float(gt[0] + gt[2] / 2.0), float(gt[1] + gt[3] / 2.0)
        (cx, cy), half = tracker.search_center, tracker.search_side / 2.0
        inside = abs(gx - cx) <= half and abs(gy - cy) <= half
        cause = cause_of(tracker.last_refusal, inside)
        counts[cause] = counts.get(cause, 0) + 1
        # the oracle look last: it reuses the search crop's buffer, which the next update cuts anew
        if tracker.objectness_at(frame, (gx, gy), tracker.normal_side) >= tracker.params.presence_threshold:
            counts["findable"] += 1
    return AbsenceCauses(clip.name, **counts)


def measure(
    build: Callable[[], object], clips: Sequence[Clip], variants: str,
    progress: Callable[[str], None] | None = None,
) -> list[AbsenceCauses]:
    """Counts per video over the starts of `variants` (tracker/robust/variants.py names)."""
    def said(row: AbsenceCauses) -> None:
        if progress is not None:
            progress(f"{row.video}: TPR {row.tpr:.3f}, {row.absent_called} present frames called absent")

    return dev_measure.measure(build, clips, variants, AbsenceCauses, count_run, said)


_COLUMNS = ("present", "absent_called", "refused_motion", "refused_colour", "refused_appearance", "refused_patches",
            "confirming", "unseen", "elsewhere", "findable")
_HEADS = ("present", "absent", "motion", "colour", "appear", "patches", "confirm", "unseen", "elsewhere", "findable")


def format_table(rows: Sequence[AbsenceCauses]) -> str:
    """Per video with any absent-called frame, then all: the counts, and TPR."""
    return dev_measure.format_counts(
        rows, AbsenceCauses("all"), _COLUMNS, _HEADS, "TPR", lambda r: r.tpr, lambda r: r.absent_called > 0,
        "refused = the re-lock gate said no (motion, colour, appearance, patches: also a track the patch or identity check ended); unseen = no detection with the target "
        "in the window; elsewhere = the window was not on it; findable = a normal window centred on the target "
        "would have detected it",
    )


def main(argv: Sequence[str] | None = None) -> int:
    return dev_measure.main(
        argv, "absence_causes",
        "Count why bobby2 called a present target absent (the gate refused it, no detection in the "
        "window, the window elsewhere) and how often a window on the target would have found it.",
        "python -m tracker.absence_causes --dataset ../shared/data/sot --split dev --variants quick",
        measure, format_table,
    )


if __name__ == "__main__":
    sys.exit(main())
