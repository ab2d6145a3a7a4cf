"""BOBBY2's home look (issue 26, "absence that ends when the target is back"), on real footage.

The case, from the dev split's cut-away copies (`tu3-follow testset --split dev`): otb_CarScale (a
training clip of ../shared/data/sot_more) with 25 frames of otb_DragonBaby spliced in after frame 50,
as if the camera turned away and back. The car is back exactly where it was lost. By then the
search window has widened for 15 frames; without the home look its peak is another thing 60 px
above the car, which the re-lock gate confirms and follows, `present`, for the rest of the clip.
With the home look the normal window at the last position sees the car, and it is re-locked within
a few frames of its return.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import shared_path
from tracker.bobby2 import Bobby2Params, Bobby2Tracker, model_stem
from tracker.datasets import Sequence, load_got10k_sequence
from tracker.metrics import iou
from tracker.testset import build_testset


@pytest.fixture(scope="module")
def carscale_cut(tmp_path_factory: pytest.TempPathFactory) -> Sequence:
    root = tmp_path_factory.mktemp("home") / "source"
    root.mkdir()
    for name, where in (("otb_CarScale", "sot_more"), ("otb_DragonBaby", "sot_extra")):
        (root / name).symlink_to(shared_path("data", where, name), target_is_directory=True)
    out = root.parent / "set"
    build_testset(root, out, ["otb_CarScale", "otb_DragonBaby"], progress=False)
    return load_got10k_sequence(out / "otb_CarScale_cut")


def _after_return(clip: Sequence, params: Bobby2Params, frames: int) -> list[tuple[bool, float]]:
    """(present, IoU) on the `frames` frames after the absent block."""
    tracker = Bobby2Tracker(params)
    tracker.init(clip.read_frame(0), tuple(float(v) for v in clip.boxes[0]))  # type: ignore[arg-type]
    back = int(np.flatnonzero(clip.absent)[-1]) + 1
    results = [tracker.update(clip.read_frame(i)) for i in range(1, back + frames)][back - 1 :]
    overlaps = iou(np.array([r.box for r in results]), clip.boxes[back : back + frames])
    return [(r.present, float(v)) for r, v in zip(results, overlaps, strict=True)]


@pytest.mark.parametrize("variant", ["bobby2", "bobby2-int8"])
def test_the_car_is_re_found_where_it_was_lost(carscale_cut: Sequence, variant: str) -> None:
    assert int(carscale_cut.absent.sum()) == 25
    after = _after_return(carscale_cut, Bobby2Params(model=model_stem(variant), home_look=True), 40)
    first = next(k for k, (present, _) in enumerate(after) if present)
    assert first <= 5, f"re-locked {first} frames after the car came back"
    assert all(iou > 0.5 for present, iou in after if present), "re-locked on something else"
    assert sum(present for present, _ in after) >= 30


def test_without_it_the_wide_window_hands_the_track_to_something_else(carscale_cut: Sequence) -> None:
    after = _after_return(carscale_cut, Bobby2Params(model=model_stem("bobby2"), home_look=False), 40)
    wrong = sum(present and iou == 0.0 for present, iou in after)
    assert wrong >= 20, f"{wrong} frames present on the wrong object (the case this test was recorded on: 38)"


def _runs_per_frame(
    clip: Sequence, params: Bobby2Params, frames: int, *, colour_informative: bool | None = None
) -> list[tuple[int, int]]:
    """(lost frames before the update, runs of the track graph in it) for frames 1..frames-1;
    `colour_informative` overrides, once lost past the patience, what the colour model concluded
    from the init box (earlier, the colour gate is part of what loses the car at the cut)."""
    tracker = Bobby2Tracker(params)
    runs = {"n": 0}
    original = tracker._run_track

    def counting(xin: np.ndarray) -> list[np.ndarray]:
        runs["n"] += 1
        return original(xin)

    tracker._run_track = counting  # type: ignore[method-assign]
    tracker.init(clip.read_frame(0), tuple(float(v) for v in clip.boxes[0]))  # type: ignore[arg-type]
    out = []
    for i in range(1, frames):
        lost_before, runs["n"] = tracker.lost_frames, 0
        if lost_before > params.redetect_patience and colour_informative is not None:
            tracker.colour.informative = colour_informative
        tracker.update(clip.read_frame(i))
        out.append((lost_before, runs["n"]))
    return out


def test_a_home_look_happens_only_while_lost_past_the_patience(carscale_cut: Sequence) -> None:
    """Tracked frames and the first `redetect_patience` lost frames cost one run of the track graph;
    later lost frames at most two (home, then the planned window when home shows nothing)."""
    params = Bobby2Params(model=model_stem("bobby2"), home_look=True)
    counts = _runs_per_frame(carscale_cut, params, 90)
    for i, (lost_before, n) in enumerate(counts, start=1):
        if lost_before <= params.redetect_patience:
            assert n == 1, f"frame {i}: {n} runs while tracked or lost {lost_before} frames"
        else:
            assert n in (1, 2), f"frame {i}: {n} runs"
    assert sum(n == 2 for _, n in counts) >= 10  # the block's frames past the patience looked home first


@pytest.mark.parametrize("needs_colour", [True, False])
def test_no_home_look_without_a_colour_model_that_can_tell(carscale_cut: Sequence, needs_colour: bool) -> None:
    """`home_look_needs_colour`: where the colours cannot tell the target from its surround (truck4_1,
    a 6x4-px truck among look-alikes on a grey road), a detection at home has no second opinion
    besides the look, and the home look re-locked on other trucks (dev, 25 Dec: 715 frames `present`
    on another truck over 7 runs against 624 without it). The CarScale car's colours can tell."""
    params = Bobby2Params(model=model_stem("bobby2"), home_look=True, home_look_needs_colour=needs_colour)
    probe = Bobby2Tracker(params)
    probe.init(carscale_cut.read_frame(0), tuple(float(v) for v in carscale_cut.boxes[0]))  # type: ignore[arg-type]
    assert probe.colour.informative
    doubled = sum(n == 2 for _, n in _runs_per_frame(carscale_cut, params, 90, colour_informative=False))
    if needs_colour:
        assert doubled == 0, f"{doubled} home looks with a colour model that cannot tell"
    else:
        assert doubled >= 10  # the same frames look home when the condition is off (14 when written)
