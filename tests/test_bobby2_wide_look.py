"""BOBBY2's wide look (issue 26): the frame the target seems to vanish is looked at again, wider.

On real footage first: otb_Surfer's surfer (../shared/data/sot_extra, a training clip; 25 px) jumps 31 px up between frames 7 and 8; the 191-px
window loses it there and, without the wide look, the tracker said "gone" for 6 frames and then locked
onto the wave (frames 14-24, `present` on the wrong thing). With the wide look it stays on the surfer.
Then the contract on drawn frames with the shipped graphs: the wide graph is the track graph at 255 px
(same weights: on a crop it sees whole, the two agree), a model without one still tracks (as before),
a file that is not a wide copy is refused naming it, and the robust cache keys on the wide file.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import shared_path
from tracker.base import Box
from tracker.bobby2 import Bobby2Params, Bobby2Tracker, ModelFileError, model_stem
from tracker.datasets import load_got10k_sequence
from tracker.metrics import iou
from tracker.model_io import model_paths, wide_path


def _run(params: Bobby2Params, frames: list[np.ndarray], box: Box) -> list[tuple[bool, Box]]:
    tracker = Bobby2Tracker(params)
    tracker.init(frames[0], box)
    return [(r.present, r.box) for r in (tracker.update(f) for f in frames[1:])]


@pytest.mark.parametrize("variant", ["bobby2", "bobby2-int8"])
def test_a_fast_small_target_is_kept_through_its_jump(variant: str) -> None:
    seq = load_got10k_sequence(shared_path("data", "sot_extra", "otb_Surfer"))
    frames = [seq.read_frame(i) for i in range(26)]
    x, y, w, h = (float(v) for v in seq.boxes[0])
    box = (x, y, w, h)
    stem = model_stem(variant)
    with_wide = _run(Bobby2Params(model=stem), frames, box)
    without = _run(Bobby2Params(model=stem, wide_look=False), frames, box)
    truth = seq.boxes[1:26]
    on_target = [present and v > 0.3 for (present, _), v in zip(with_wide, iou(np.array([b for _, b in with_wide]), truth), strict=True)]
    wrong = [present and v == 0.0 for (present, _), v in zip(without, iou(np.array([b for _, b in without]), truth), strict=True)]
    # Frames 8-24 (indices 7-23): the jump and the 17 frames after it.
    assert all(on_target[7:24]), f"{variant} with the wide look lost the surfer: {on_target}"
    assert not all(p for p, _ in without[7:24]), f"{variant} without the wide look kept it too: the test shows nothing"
    assert sum(wrong) > 0 or not any(p for p, _ in without[7:13]), "without it: gone, or on something else"


def _field(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    frame = np.full((360, 480, 3), (60, 120, 60), np.uint8)
    noise = rng.integers(-8, 9, frame.shape)
    return np.clip(frame.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def _with_target(frame: np.ndarray, x: int, y: int) -> np.ndarray:
    out = frame.copy()
    out[y : y + 36, x : x + 18] = (40, 40, 210)
    out[y + 4 : y + 12, x + 4 : x + 14] = (200, 200, 230)
    return out


def _shipped_copy(tmp_path: Path, with_wide: bool) -> Path:
    src = model_stem("bobby2")
    stem = tmp_path / src.name
    for p in model_paths(src):
        shutil.copyfile(p, tmp_path / p.name)
    if with_wide:
        shutil.copyfile(wide_path(src), wide_path(stem))
    return stem


def test_the_wide_graph_is_the_track_graph_at_255_px() -> None:
    tracker = Bobby2Tracker(Bobby2Params(model=model_stem("bobby2")))
    assert tracker.wide is not None
    assert tracker.wide.spec.search_size == 255 and tracker.spec.search_size == 191
    frame = _with_target(_field(0), 231, 162)
    tracker.init(frame, (231.0, 162.0, 18.0, 36.0))
    normal_side = tracker.normal_side
    # The same scene through both graphs, each at its own window: same weights, same scale, so both
    # find the target on its own pixels and agree on how sure they are.
    w_obj, w_prop, w_scale = tracker.wide.look(frame, (240.0, 180.0), normal_side, tracker._pad, tracker.buffer, tracker._size)
    r = tracker.update(frame)
    assert r.present and w_obj > 0.5 and abs(w_obj - r.score) < 0.1
    cx = 240.0 + (w_prop.cx - 127.5) / w_scale
    cy = 180.0 + (w_prop.cy - 127.5) / w_scale
    assert abs(cx - 240.0) < 3 and abs(cy - 180.0) < 3


def test_a_model_without_a_wide_graph_tracks_as_before(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    stem = _shipped_copy(tmp_path, with_wide=False)
    with caplog.at_level(logging.WARNING, logger="tracker.bobby2.runtime"):
        tracker = Bobby2Tracker(Bobby2Params(model=stem))
    assert tracker.wide is None
    assert "no wide look" in caplog.text and "--wide" in caplog.text
    off = Bobby2Tracker(Bobby2Params(model=model_stem("bobby2"), wide_look=False))
    frames = [_with_target(_field(i), 200 + 2 * i, 150) for i in range(6)]
    a = _run(dataclasses.replace(tracker.params), frames, (200.0, 150.0, 18.0, 36.0))
    b = _run(dataclasses.replace(off.params), frames, (200.0, 150.0, 18.0, 36.0))
    assert a == b


def test_a_wide_file_that_is_not_a_wider_copy_is_refused_by_name(tmp_path: Path) -> None:
    stem = _shipped_copy(tmp_path, with_wide=False)
    shutil.copyfile(model_paths(stem)[1], wide_path(stem))  # the 191-px track graph itself
    with pytest.raises(ModelFileError, match=r"wide\.onnx: search size 191 is not wider"):
        Bobby2Tracker(Bobby2Params(model=stem))


def test_the_robust_cache_keys_on_the_wide_graph(tmp_path: Path) -> None:
    from tracker.robust.cache import tracker_fingerprint
    from tracker.robust.specs import BuildConfig, parse_spec

    stem = _shipped_copy(tmp_path, with_wide=True)
    spec, config = parse_spec("bobby2"), BuildConfig(bobby2_model=stem)
    before = tracker_fingerprint(spec, config)
    data = bytearray(wide_path(stem).read_bytes())
    data[-1] ^= 1  # one bit of the metadata string: another file
    wide_path(stem).write_bytes(bytes(data))
    assert tracker_fingerprint(spec, config) != before


def test_the_cache_keys_on_the_runtime_source_not_the_self_check() -> None:
    from tracker.robust.cache import _source_files
    from tracker.robust.specs import parse_spec

    names = {p.name for p in _source_files(parse_spec("bobby2"))}
    assert {"runtime.py", "colour.py", "buffer.py", "postprocess.py", "params.py", "evaluation.py", "crop.py"} <= names
    assert "selfcheck.py" not in names  # it judges graphs before a flight; an edit there changes no box


def test_the_frame_after_a_wide_look_is_never_dropped() -> None:
    """With frame dropping on (η = 2, the paper's), a target found only through the wide look has just
    jumped: dead reckoning on its old velocity would throw it away again, so the next frame is tracked."""
    seq = load_got10k_sequence(shared_path("data", "sot_extra", "otb_Surfer"))
    tracker = Bobby2Tracker(Bobby2Params(model=model_stem("bobby2"), eta=2))
    x, y, w, h = (float(v) for v in seq.boxes[0])
    tracker.init(seq.read_frame(0), (x, y, w, h))
    wide_frames, dropped_after_wide = 0, 0
    after_wide = False
    for i in range(1, 60):
        tracker.update(seq.read_frame(i))
        dropped = tracker.last_timings.get("dropped", 0.0) == 1.0
        dropped_after_wide += int(after_wide and dropped)
        after_wide = not dropped and tracker._looked_wide
        wide_frames += int(after_wide)
    assert wide_frames > 0, "no wide look on these frames: the test shows nothing"
    assert dropped_after_wide == 0
