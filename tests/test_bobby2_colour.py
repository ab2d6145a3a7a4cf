"""BOBBY2's colour model (tracker/bobby2/colour.py) and the colour gate on re-locks (issue 26).

The model on drawn frames (exact colours, so every verdict is known), then the gate where it matters:
the real app with the real tracker against the mock ArduCopter, in the scenario the gate was made for
(the target sprints out of view; without the gate the fp32 model re-locked on a dirt path and the app
ended ENGAGED on the AMD EPYC with VNNI) and the occlusion scenario, with both shipped models.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_harness.runner import RunOptions
from sim_harness.scenarios import get_scenario
from tracker.bobby2.colour import ColourModel

GREEN, RED, GREY, WHITE, DARK = (40, 140, 40), (30, 30, 200), (128, 128, 128), (235, 235, 235), (30, 30, 30)


def field(colour: tuple[int, int, int] = GREEN, size: tuple[int, int] = (240, 320)) -> np.ndarray:
    rng = np.random.default_rng(0)
    frame = np.empty((*size, 3), np.uint8)
    frame[:] = colour
    noise = rng.integers(-6, 7, frame.shape)
    return np.clip(frame.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def paint(frame: np.ndarray, box: tuple[int, int, int, int], colour: tuple[int, int, int]) -> np.ndarray:
    x, y, w, h = box
    frame[y : y + h, x : x + w] = colour
    return frame


TARGET = (100, 80, 20, 40)


def test_the_target_passes_and_its_surround_and_another_colour_fail() -> None:
    frame = paint(field(), TARGET, RED)
    model = ColourModel()
    model.fit(frame, TARGET)
    assert model.informative
    assert model.target_score > 0.9 and model.surround_score < 0.1
    assert model.check(frame, TARGET).passed
    assert model.check(frame, (100 + 2, 80 + 4, 20, 40)).passed  # a re-detection's few pixels off
    assert not model.check(frame, (200, 150, 20, 40)).passed  # the grass it sat in
    other = paint(field(), (200, 150, 20, 40), WHITE)
    assert not model.check(other, (200, 150, 20, 40)).passed  # someone in another shirt
    again = paint(field(), (30, 20, 20, 40), RED)
    assert model.check(again, (30, 20, 20, 40)).passed  # the target, back somewhere else


def test_dark_and_white_shirts_are_told_apart() -> None:
    """The issue's crossing: two people in dark and white shirts on one background."""
    frame = paint(paint(field(GREY), TARGET, DARK), (130, 80, 20, 40), WHITE)
    model = ColourModel()
    model.fit(frame, TARGET)
    assert model.informative
    assert model.check(frame, TARGET).passed
    assert not model.check(frame, (130, 80, 20, 40)).passed


def test_a_model_that_cannot_tell_passes_everything() -> None:
    """A grey car on a grey road, or a target of a few pixels: no colour verdict at all."""
    model = ColourModel()
    model.fit(field(GREY), TARGET)  # the "target" is a patch of the same noisy grey
    assert not model.informative
    assert model.check(field(GREEN), (10, 10, 20, 40)).passed
    tiny = (100, 80, 4, 3)
    model.fit(paint(field(), tiny, RED), tiny)
    assert not model.informative
    # Half off the frame, or entirely: neutral, never an exception.
    model.fit(paint(field(), TARGET, RED), TARGET)
    assert model.score(field(), (-30, -30, 20, 20)) == 0.5
    assert 0.0 <= model.score(field(), (310, 230, 40, 40)) <= 1.0


SIM = RunOptions(tracker="bobby2", progress=False, fallback=False)


@pytest.mark.slow
@pytest.mark.parametrize("tracker", ["bobby2", "bobby2-int8"])
@pytest.mark.parametrize("scenario", ["leaves-view", "occlusion"])
def test_the_real_tracker_stops_commanding_when_the_target_is_gone(tracker: str, scenario: str) -> None:
    sc = get_scenario(scenario)
    result = sc.run(dataclasses.replace(SIM, tracker=tracker))
    report = sc.report(result)
    assert result.tracker == tracker
    assert report.unsafe_setpoints == 0
    assert report.passed, "\n".join(report.summary_lines())
