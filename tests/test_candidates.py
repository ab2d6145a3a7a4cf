"""The score map's candidates (MapDecoder.local_maxima, Bobby2Tracker.map_candidates) and the
measurement built on them (tracker/candidates.py): whether associating candidates could keep the target."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from tracker.bobby2 import Bobby2Params, build_bobby2
from tracker.bobby2.postprocess import MapDecoder
from tracker.candidates import CandidateCounts, count_run, format_table, iou, main
from tracker.datasets import load_got10k_sequence

N, STRIDE, OFFSET = 12, 16, -0.5  # the shipped 191-px map


def _maps(peaks: list[tuple[int, int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """A cls map (background/target logits-as-probabilities, [1, 2, N, N] with the target in channel 1)
    with the given (row, col, score) peaks on a 0.05 floor, and l/t/r/b distances of a 20-px box."""
    score = np.full((N, N), 0.05, np.float32)
    for i, j, s in peaks:
        score[i, j] = s
    cls = np.stack([1 - score, score])[None]
    loc = np.full((1, 4, N, N), 10.0, np.float32)
    return cls, loc


def _decoder() -> MapDecoder:
    return MapDecoder(N, STRIDE, OFFSET, 0.15, 0.0, 0.37)  # no window: the scores alone rank the peaks


def test_local_maxima_lists_every_peak_above_the_floor_best_first() -> None:
    dec = _decoder()
    cls, loc = _maps([(3, 3, 0.9), (8, 9, 0.6), (10, 1, 0.2)])
    prop = dec.decode(cls[0, 1], loc, 20.0, 20.0)
    cands = dec.local_maxima(floor=0.3)
    assert len(cands) == 2  # the 0.2 peak is below the floor
    (x0, y0, s0), (x1, y1, s1) = cands
    assert (x0, y0) == pytest.approx((prop.cx, prop.cy))  # the chosen location comes first
    assert (x0, y0) == pytest.approx((OFFSET + STRIDE * 3, OFFSET + STRIDE * 3))
    assert (x1, y1) == pytest.approx((OFFSET + STRIDE * 9, OFFSET + STRIDE * 8))
    assert s0 == pytest.approx(0.9) and s1 == pytest.approx(0.6)
    assert len(dec.local_maxima(floor=0.1)) == 3
    assert len(dec.local_maxima(floor=0.1, limit=1)) == 1


def test_a_plateau_next_to_its_peak_is_one_candidate() -> None:
    dec = _decoder()
    cls, loc = _maps([(5, 5, 0.9), (5, 6, 0.7), (6, 5, 0.7)])  # one blob, not three objects
    dec.decode(cls[0, 1], loc, 20.0, 20.0)
    assert len(dec.local_maxima(floor=0.3)) == 1


def test_iou_of_boxes() -> None:
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert iou((0, 0, 10, 10), (5, 0, 10, 10)) == pytest.approx(50 / 150)
    assert iou((0, 0, 10, 10), (20, 20, 5, 5)) == 0.0


def test_counts_add_and_print() -> None:
    a = CandidateCounts("a", 1, 100, 3, 10, 1)
    b = CandidateCounts("b", 2, 50, 1, 5, 0)
    assert a + b == CandidateCounts("all", 3, 150, 4, 15, 1)
    table = format_table([a, b])
    assert table.splitlines()[-1].split() == ["all", "3", "150", "4", "15", "1"]


def test_the_shipped_model_on_real_crossings() -> None:
    """otb_Bolt from the first box shifted up by a tenth (the robust protocol's shift-u). With
    NanoTrack's cosine-window weight (0.455, shipped until 22 Dec) the box slides from Bolt onto the
    runners beside him while the map never shows him as a second candidate, so an association of
    candidates has nothing to choose from; the counts say that. With the shipped weight (0.2) the box
    is not pulled back onto the runners and stays on Bolt."""
    clip = load_got10k_sequence(shared_path("data", "sot_extra", "otb_Bolt")).head(120)
    x, y, w, h = (float(v) for v in clip.boxes[0])
    start = (x, y - 0.1 * h, w, h)
    before = build_bobby2("bobby2", params=Bobby2Params(window_influence=0.455))
    counts = count_run(before, clip, 0, start, floor=0.3)
    assert counts.frames > 100  # locked in the normal window on almost every frame
    assert counts.off >= 20  # the identity is lost: the box is off Bolt on the last third
    assert counts.missed == 0  # and Bolt was never a candidate it passed over
    assert counts.multi <= 0.05 * counts.frames
    for box, raw in before.map_candidates(0.3):
        assert 0.3 <= raw <= 1.0 and box[2] > 0 and box[3] > 0
    shipped = count_run(build_bobby2("bobby2"), clip, 0, start, floor=0.3)
    assert shipped.frames > 100 and shipped.off == 0


def test_map_candidates_are_empty_while_the_target_is_lost() -> None:
    clip = load_got10k_sequence(shared_path("data", "sot", "person12_1")).head(3)
    tracker = build_bobby2("bobby2")
    x, y, w, h = (float(v) for v in clip.boxes[0])
    tracker.init(clip.read_frame(0), (x, y, w, h))
    tracker.update(clip.read_frame(1))
    assert tracker.map_candidates(0.0)  # locked: the chosen location at least
    black = np.zeros_like(clip.read_frame(2))
    assert not tracker.update(black).present  # lost on this frame (it was still locked when it came)
    tracker.update(black)
    assert tracker.lost_frames == 2
    assert tracker.map_candidates(0.0) == []  # searching for a lost target: no locked window to measure


def test_cli_refuses_bad_input_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["--dataset", str(tmp_path), "--floor", "2"]) == 2
    assert "--floor" in capsys.readouterr().err
    assert main(["--dataset", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("candidates:")
