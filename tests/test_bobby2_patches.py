"""The patch model (tracker/bobby2/patches.py) and the BOBBY2 patch check that uses it: a box on the
target is nearer its own views than its surround's, the model learns only from boxes it believes,
the re-lock gate refuses what the model calls the surround, and on real footage the box that slid
onto the scene as the target left the view is no longer reported `present` for the whole absence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from tracker.bobby2.params import Bobby2Params, Bobby2ParamsError
from tracker.bobby2.patches import LEARN_EVERY, PatchModel, patch_of
from tracker.bobby2.runtime import RelockGate
from tracker.datasets import load_got10k_sequence
from tracker.panaway import PanPlan
from tracker.presence_causes import count_run
from tracker.registry import build_tracker
from tracker.testset import build_testset

H, W = 120, 200
TARGET = (40.0, 40.0, 30.0, 30.0)


def _scene(seed: int = 0) -> np.ndarray:
    """Horizontal stripes (the surround) with a checkerboard target at TARGET."""
    rng = np.random.default_rng(seed)
    frame = np.zeros((H, W, 3), np.uint8)
    frame[::6] = 200
    frame[1::6] = 200
    x, y, w, h = (int(v) for v in TARGET)
    yy, xx = np.mgrid[0:h, 0:w]
    frame[y : y + h, x : x + w] = np.where(((yy // 5 + xx // 5) % 2 == 0)[..., None], 230, 20)
    noise = rng.integers(0, 12, frame.shape, dtype=np.uint8)
    return np.clip(frame.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def test_target_is_nearer_its_views_and_the_surround_nearer_its_own() -> None:
    frame = _scene()
    model = PatchModel()
    model.fit(frame, TARGET)
    on = model.similarity(_scene(seed=1), TARGET)
    off = model.similarity(_scene(seed=1), (120.0, 60.0, 30.0, 30.0))  # stripes only
    assert on is not None and off is not None
    assert on > 0.6 and off < 0.45


def test_nothing_to_say_of_a_flat_or_outside_box() -> None:
    frame = _scene()
    model = PatchModel()
    assert model.similarity(frame, TARGET) is None  # not fitted yet
    model.fit(frame, TARGET)
    assert model.similarity(frame, (W + 5.0, 10.0, 20.0, 20.0)) is None
    assert patch_of(np.full((H, W, 3), 90, np.uint8), TARGET) is None


def test_learns_every_few_offers_and_never_from_the_surround() -> None:
    frame = _scene()
    model = PatchModel()
    model.fit(frame, TARGET)
    learned = [model.learn(frame, TARGET, 0.5) for _ in range(2 * LEARN_EVERY)]
    assert learned.count(True) == 2 and learned[LEARN_EVERY - 1] and learned[-1]
    stripes = (120.0, 60.0, 30.0, 30.0)
    before = model.similarity(frame, stripes)
    assert not any(model.learn(frame, stripes, 0.5) for _ in range(2 * LEARN_EVERY))
    assert model.similarity(frame, stripes) == before


def test_a_drifted_box_becomes_a_negative() -> None:
    frame = _scene()
    model = PatchModel()
    model.fit(frame, TARGET)
    elsewhere = (120.0, 45.0, 30.0, 30.0)
    before = model.similarity(frame, elsewhere)
    model.add_negatives([patch_of(frame, elsewhere), None])
    after = model.similarity(frame, elsewhere)
    assert before is not None and after is not None and after < before
    assert after <= 0.5


def test_fit_is_deterministic() -> None:
    frame = _scene()
    a, b = PatchModel(), PatchModel()
    a.fit(frame, TARGET)
    b.fit(frame, TARGET)
    box = (100.0, 50.0, 30.0, 30.0)
    assert a.similarity(frame, box) == b.similarity(frame, box)


def test_gate_refuses_what_the_patch_model_calls_the_surround() -> None:
    gate = RelockGate(Bobby2Params())
    gate.lose((100.0, 100.0), (20.0, 20.0))
    for dip in (True, False):
        verdict = gate.check((102.0, 101.0), 1, lambda: 1.0, dip=dip, patches=lambda: False)
        assert not verdict.accept and verdict.reason.startswith("patches")
    assert gate.check((102.0, 101.0), 1, lambda: 1.0, dip=True, patches=lambda: True).accept


def test_patch_params_are_checked() -> None:
    with pytest.raises(Bobby2ParamsError, match="patch_bar"):
        Bobby2Params(patch_bar=1.5)
    with pytest.raises(Bobby2ParamsError, match="patch_drift_frames"):
        Bobby2Params(patch_drift_frames=0)


def test_box_held_on_the_scene_after_the_target_left_is_let_go(tmp_path: Path) -> None:
    """building4's pan-away copy: the building leaves the view to the right and the box stays on the
    roofs at the edge with objectness ~1.0 for the whole absence; with the patch check it does not."""
    out = tmp_path / "set"
    build_testset(shared_path("data", "sot"), out, ["building4", "building5"], pan=PanPlan(), progress=False)
    clip = load_got10k_sequence(out / "building4_pan")
    x, y, w, h = (float(v) for v in clip.boxes[0])
    off = count_run(build_tracker("bobby2", bobby2_params={"patch_check": False}), clip, 0, (x, y, w, h))
    on = count_run(build_tracker("bobby2"), clip, 0, (x, y, w, h))
    assert off.absent == on.absent >= 25
    assert off.held >= 0.9 * off.absent  # what the patch check is for
    assert on.held <= 0.3 * on.absent, on
