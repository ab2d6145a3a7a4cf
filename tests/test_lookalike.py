"""Issue 13: a look-alike passes the target on real footage; frames spent confidently on it, before/after.

otb_Bolt (../shared/data/sot_extra, a training clip): Usain Bolt runs beside other sprinters of the
same build and kit. With the paper's buffer (the init exemplar in 1 of 4 slots) the refreshed views,
taken while the box was sliding onto the next runner, outvote the operator's exemplar and the tracker
ends on that runner, reporting "present" for 84 of the 174 frames with a box that misses Bolt. With
the init exemplar in 2 of 4 slots (the shipped `anchor_slots`) it stays on him. Both with
NanoTrack's cosine-window weight (0.455), which the case was recorded with: at the shipped 0.2 (22 Dec)
the box is no longer pulled onto the next runner, and even the paper's buffer keeps Bolt.
"""

from __future__ import annotations

import numpy as np
from conftest import shared_path

from tracker import metrics
from tracker.bobby2 import Bobby2Params, build_bobby2
from tracker.datasets import load_got10k
from tracker.evaluation import run_sequence, score_run


def confidently_wrong_frames(anchor_slots: int, window_influence: float = 0.455) -> tuple[int, float]:
    """(frames called present whose box misses the target entirely, AO) of the shipped model on otb_Bolt."""
    root = shared_path("data", "sot_extra")
    (seq,) = load_got10k(root, ["otb_Bolt"])
    tracker = build_bobby2("bobby2", params=Bobby2Params(anchor_slots=anchor_slots, window_influence=window_influence))
    scores = score_run(run_sequence(tracker, seq), seq)
    wrong = scores.said_present_on_present & (np.nan_to_num(scores.ious) <= 0.0)
    return int(np.count_nonzero(wrong)), metrics.average_overlap(scores.ious)


def test_anchoring_the_operators_exemplar_keeps_the_tracker_off_a_passing_look_alike() -> None:
    before, ao_before = confidently_wrong_frames(anchor_slots=1)
    after, ao_after = confidently_wrong_frames(anchor_slots=Bobby2Params().anchor_slots)
    assert before >= 40, f"the paper's buffer no longer drifts onto the other runner ({before} frames): the case shows nothing"
    assert after <= before // 10, f"{after} frames confidently on the wrong runner (paper's buffer: {before})"
    assert ao_after > ao_before
    shipped, ao_shipped = confidently_wrong_frames(Bobby2Params().anchor_slots, Bobby2Params().window_influence)
    assert shipped <= before // 10 and ao_shipped > ao_before  # the shipped runtime stays on Bolt too
