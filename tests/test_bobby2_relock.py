"""The BOBBY2 re-lock gate: a lost target is re-locked only where it could be, when it looks like the
target, and after agreeing detections (tracker.bobby2.runtime.RelockGate).

Three layers: the gate's logic on small numbers; the gate inside the runtime on the toy models of
test_bobby2_runtime (exact geometry, so positions and frame counts are exact); and real footage with
the shipped model, where a cut to another clip shows a real look-alike (a red traffic cone for a red
car; another car on the same kind of road), which the runtime without the gate locks onto.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from conftest import shared_path
from test_bobby2_runtime import box_of, iou, scene, write_toy_model

from tracker.base import TrackerUnavailable
from tracker.bobby2 import Bobby2Params, Bobby2ParamsError, Bobby2Tracker, ExemplarBuffer, build_bobby2
from tracker.bobby2.runtime import RelockGate

NO_GATE: dict[str, Any] = {"relock_motion_base": None, "relock_confirm": 1, "relock_appearance": None}


def gate(**kw: Any) -> RelockGate:
    g = RelockGate(Bobby2Params(**kw))
    g.lose((100.0, 100.0), (20.0, 40.0))  # longest side 40 px: the unit of the motion reach
    return g


def never() -> float:
    raise AssertionError("the similarity must not be computed here")


# ------------------------------------------------------------------ gate logic on numbers
def test_confirmation_needs_k_agreeing_detections():
    g = gate(relock_confirm=3, relock_motion_base=None, relock_appearance=None)
    assert g.check((100, 100), 20, never).reason == "confirming 1/3"
    assert g.check((110, 95), 21, never).pending  # 11 px apart: within 1 size (40 px), agrees
    v = g.check((105, 100), 22, never)
    assert v.accept and not v.pending and g.candidate is None
    # A detection elsewhere restarts the count; so does a frame without one.
    assert g.check((100, 100), 30, never).reason == "confirming 1/3"
    assert g.check((200, 100), 31, never).reason == "confirming 1/3"  # 100 px > 40 px: a new candidate
    assert g.candidate == (200.0, 100.0)
    g.miss()
    assert g.candidate is None
    assert g.check((200, 100), 32, never).reason == "confirming 1/3"


def test_motion_reach_grows_with_lost_frames():
    g = gate(relock_confirm=1, relock_motion_base=1.0, relock_motion_speed=0.75, frame_rate=15.0, relock_appearance=None)
    assert g.reach(0) == pytest.approx(40.0) and g.reach(20) == pytest.approx(80.0)
    far = (160.0, 100.0)  # 60 px from the last position: reachable after (60 / 40 - 1) / 0.05 = 10 frames
    for lost in range(10):
        v = g.check(far, lost, never)  # refused before any similarity is computed
        assert not v.accept and not v.pending and "implausible" in v.reason
    assert g.check(far, 10, never).accept
    assert not gate(relock_motion_base=1.0).window_reachable((400.0, 100.0), 100.0, 0)  # 250 px off
    assert gate(relock_motion_base=1.0).window_reachable((180.0, 100.0), 100.0, 0)  # its edge is 30 px off
    assert gate(relock_motion_base=None).reach(0) == float("inf")
    # The growth is physical (sizes per second): at 30 fps the same 10 frames cover half the distance.
    fast = gate(relock_confirm=1, relock_motion_base=1.0, relock_motion_speed=0.75, frame_rate=30.0)
    assert fast.reach(20) == pytest.approx(g.reach(10))


def test_appearance_bar_is_calibrated_from_the_trackers_history():
    g = gate(relock_confirm=1, relock_motion_base=None, relock_appearance=0.8, relock_quantile=0.1)
    assert g.bar is None  # nothing calibrated it: no check (never a made-up constant)
    assert g.check((100, 100), 20, never).accept
    history = [0.9, 0.88, 0.86, 0.84, 0.82, 0.8, 0.78, 0.76, 0.74, 0.5]
    for s in history:
        g.calibrate(s)
    bar = 0.8 * float(np.quantile(history, 0.1))
    assert g.bar == pytest.approx(bar) and g.samples == len(history)
    v = g.check((100, 100), 20, lambda: bar - 0.01)
    assert not v.accept and "appearance" in v.reason
    assert g.check((100, 100), 20, lambda: bar + 0.01).accept
    # The bar follows the model's own scale: features half as similar give a bar half as high.
    h = gate(relock_appearance=0.8, relock_quantile=0.1)
    for s in history:
        h.calibrate(s / 2)
    assert h.bar == pytest.approx(bar / 2)
    h.calibrate(float("nan"))  # a broken sample does not poison the bar
    assert h.samples == len(history)


def test_coarse_sighting_only_says_where_to_look_and_a_dip_relocks_at_once():
    g = gate(relock_confirm=2, relock_motion_base=1.0, relock_appearance=0.8)
    g.calibrate(0.9)
    v = g.check((120, 100), 15, never, coarse=True)  # wide window: no appearance, no count
    assert v.pending and g.candidate == (120.0, 100.0)
    assert g.check((118, 100), 16, lambda: 0.95).reason == "confirming 1/2"
    assert g.check((119, 101), 17, lambda: 0.95).accept
    # A dip (lost within the patience, normal window): motion only, then at once.
    assert g.check((110, 100), 3, never, dip=True).accept
    assert "implausible" in g.check((300, 100), 3, never, dip=True).reason


def test_colours_refuse_a_close_look_and_a_dip_but_not_a_coarse_sighting():
    g = gate(relock_confirm=2, relock_motion_base=1.0, relock_appearance=0.8)
    g.calibrate(0.9)

    def no_colour() -> bool:
        raise AssertionError("a coarse sighting or an implausible one is not colour-checked")

    assert g.check((120, 100), 15, never, coarse=True, colours=no_colour).pending  # rough position: later
    assert "implausible" in g.check((300, 100), 3, never, dip=True, colours=no_colour).reason
    g.check((120, 100), 15, never, coarse=True)
    v = g.check((118, 100), 16, never, colours=lambda: False)  # refused before the similarity runs
    assert not v.accept and not v.pending and "colours" in v.reason and g.candidate is None
    assert "colours" in g.check((110, 100), 3, never, dip=True, colours=lambda: False).reason
    assert g.check((110, 100), 3, never, dip=True, colours=lambda: True).accept
    assert g.check((118, 100), 16, lambda: 0.95, colours=lambda: True).reason == "confirming 1/2"


def test_gate_params_are_validated():
    for bad in ({"relock_confirm": 0}, {"relock_agree": 0.0}, {"relock_motion_base": 0.0},
                {"relock_motion_speed": -0.1}, {"frame_rate": 0.0}, {"relock_appearance": 1.5}, {"relock_quantile": -0.1},
                {"relock_history": 0}):
        name = next(iter(bad))
        with pytest.raises(Bobby2ParamsError, match=name):
            Bobby2Params(**bad)


def test_restart_cadence_postpones_the_next_refresh():
    b = ExemplarBuffer(4, (2, 1, 1), xi=3)
    b.reset(np.ones((2, 1, 1), np.float32))
    for _ in range(3):
        b.tick()
    assert b.refresh_due()
    b.restart_cadence()
    assert not b.refresh_due() and b.refresh_count == 0 and b.filled == 1


# ------------------------------------------------------------------ the gate in the runtime (toy models)
@pytest.fixture(scope="module")
def toy_stem(tmp_path_factory) -> Path:
    return write_toy_model(tmp_path_factory.mktemp("toy_relock"), "map")


def toy(stem: Path, **kw: Any) -> Bobby2Tracker:
    return Bobby2Tracker(Bobby2Params(model=stem, **kw))


def lose_target(t: Bobby2Tracker, c: tuple[float, float], frames: int) -> None:
    t.init(scene(c), box_of(c))
    for _ in range(3):
        assert t.update(scene(c)).present
    for _ in range(frames):
        assert not t.update(scene(None)).present


@pytest.mark.parametrize("home_look", [True, False])
def test_a_far_twin_is_refused_and_the_real_target_relocked(toy_stem, home_look):
    """Lost at (200, 240); an identical twin at (560, 240), 9 target sizes away, is refused while the
    plausible disc (1 + 0.75 sizes/s at 15 fps) is smaller; the target coming back near its last
    place is re-locked after three agreeing detections: at once in the home look (the normal window
    at the last position), after the scan reaches it without one."""
    t = toy(toy_stem, redetect_patience=0, home_look=home_look)
    c = (200.0, 240.0)
    lose_target(t, c, 2)
    twin = (560.0, 240.0)
    for _ in range(30):  # reach after 32 lost frames: 40 * 2.6 = 104 px < 360 px
        r = t.update(scene(twin))
        assert not r.present and t.gate.candidate is None
    back = (230.0, 240.0)
    states = [t.update(scene(back)).present for _ in range(8)]
    assert True in states, "the real target was never re-locked"
    if home_look:  # seen at home on its first frame back: 3 agreeing detections
        assert states.index(True) == 2, states
    else:  # the scan reaches it (a frame or two), one coarse sighting, then 3 agreeing detections
        assert 3 <= states.index(True) <= 6, states
    assert all(states[states.index(True):])
    r = t.update(scene(back))
    assert iou(r.box, box_of(back)) > 0.7


@pytest.mark.parametrize("home_look", [True, False])
def test_present_stays_false_until_confirmed_and_the_candidate_is_shown(toy_stem, home_look):
    t = toy(toy_stem, redetect_patience=0, relock_confirm=3, home_look=home_look)
    c = (320.0, 240.0)
    lose_target(t, c, 3)
    results = [t.update(scene(c)) for _ in range(6)]
    first = [r.present for r in results].index(True)
    # back where it was lost: 3 agreeing looks at home; without the home look, a widened window's
    # sighting first, then 3 agreeing close looks
    assert first == (2 if home_look else 3)
    assert not any(r.present for r in results[:first])
    assert iou(results[first - 1].box, box_of(c)) > 0.5  # a pending candidate is shown (absent) where it is
    # With relock_confirm=1 the first close look re-locks (the widened window's sighting is one frame
    # earlier): the gate's count is the only difference.
    t1 = toy(toy_stem, redetect_patience=0, relock_confirm=1, home_look=home_look)
    lose_target(t1, c, 3)
    assert [t1.update(scene(c)).present for _ in range(3)] == ([True] * 3 if home_look else [False, True, True])


def test_gate_off_relocks_on_the_twin(toy_stem):
    """The same far twin with the gate switched off is re-locked: the refusal above is the gate's."""
    t = toy(toy_stem, redetect_patience=0, **NO_GATE)
    lose_target(t, (200.0, 240.0), 2)
    assert any(t.update(scene((560.0, 240.0))).present for _ in range(30))


# ------------------------------------------------------------------ real footage, shipped model
def shipped(**kw: Any) -> Bobby2Tracker:
    try:
        return build_bobby2("bobby2", threads=1, params=dataclasses.replace(Bobby2Params(), **kw))
    except TrackerUnavailable as exc:
        pytest.skip(f"shipped model not there yet: {exc}")


def cut_run(tracker: Bobby2Tracker, target: str, other: str, cut: range, back: int) -> tuple[list[bool], list[float], int | None]:
    """Track `target` 40 frames, show `other` (resized) for `cut`, then `target` from frame `back`.

    Returns (present on each cut frame, IoU with the other clip's annotated object on each cut
    frame, frames after the return until the target was re-locked with IoU > 0.5 or None)."""
    from tracker.datasets import open_dataset

    a, b = open_dataset(shared_path("data", "sot"), [target, other])
    first = a.read_frame(0)
    size = (first.shape[1], first.shape[0])
    tracker.init(first, tuple(a.boxes[0]))
    for i in range(1, 40):
        assert tracker.update(a.read_frame(i)).present
    present, on_other = [], []
    for j in cut:
        r = tracker.update(cv2.resize(b.read_frame(j), size))
        present.append(r.present)
        on_other.append(iou(r.box, b.boxes[j]) if r.present else 0.0)
    for k, i in enumerate(range(back, back + 30)):
        r = tracker.update(a.read_frame(i))
        if r.present and iou(r.box, a.boxes[i]) > 0.5:
            return present, on_other, k
    return present, on_other, None


@pytest.mark.shared
def test_a_cut_to_another_road_is_called_absent_and_the_red_car_is_refound_on_its_return():
    """car16_2's red car, then 60 frames of car16_1 (the same kind of road, no red car, red traffic
    cones), then car16_2 again: no cut frame may be called present, and the car must be re-found
    within 15 frames of its return (1.5 s at 10 fps). Until 17 Dec the runtime without the gate
    re-locked on a red cone about 170 px from where the car was lost (37 of 60 frames present) and the
    motion check refused it; the 17 Dec model no longer takes the cone even without the gate, so what
    is left to hold is that the gate neither reports the other road nor keeps the real car out."""
    present, _, found = cut_run(shipped(), "car16_2", "car16_1", range(0, 60), 100)
    assert sum(present) == 0, present
    assert found is not None and found <= 15, found


@pytest.mark.shared
def test_another_car_on_the_same_road_is_refused_by_its_appearance():
    """car16_1's white car, then 30 frames of car16_2 (frames 120-149) where its red car drives about
    50 px (3 car lengths) from the white car's last place, then car16_1 again. Without the gate the
    tracker re-locks on the red car (measured: 15 of 30 frames with the 255-px model of 23:44 UTC,
    6 with the 191-px model of 01:13 UTC); with only the appearance check on (no motion check, no
    confirmation) the red car is refused: the bar calibrated from the white car's own history is
    above the red car's similarity."""
    cut = range(120, 150)
    _, on_red, _ = cut_run(shipped(**NO_GATE), "car16_1", "car16_2", cut, 45)
    if sum(v > 0.3 for v in on_red) < 3:
        pytest.skip("this model no longer takes the red car for the white one: the case shows nothing")
    appearance_only = {"relock_motion_base": None, "relock_confirm": 1}
    present, _, _ = cut_run(shipped(**appearance_only), "car16_1", "car16_2", cut, 45)
    assert sum(present) == 0, present
    present, _, found = cut_run(shipped(), "car16_1", "car16_2", cut, 45)
    assert sum(present) == 0, present
    assert found is not None and found <= 15, found
