"""Pan-away copies (tracker/panaway.py): the written frames show the target where the labels say, and
it is out of view exactly on the frames labelled absent. Synthetic clips (a bright square on noise),
so the target's true position in every written frame is found by looking, not by the module's maths."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.datasets import Sequence, load_got10k_sequence
from tracker.panaway import PanError, PanPlan, plan_pan, view_of
from tracker.testset import MARKER, build_testset

W, H, N = 320, 180, 100


def _square_clip(
    root: Path, name: str, side: int = 10, start: tuple[int, int] = (200, 90), drift: float = 0.4
) -> Path:
    """A clip whose target, a white square, drifts right `drift` px a frame over dark noise."""
    rng = np.random.default_rng(0)
    folder = root / name
    folder.mkdir(parents=True)
    lines = []
    for i in range(N):
        image = rng.integers(0, 60, (H, W, 3), dtype=np.uint8)
        x, y = int(start[0] + drift * i), start[1]
        image[y : y + side, x : x + side] = 255
        cv2.imwrite(str(folder / f"{i + 1:08d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 98])
        lines.append(f"{x},{y},{side},{side}")
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (folder / "meta_info.ini").write_text("[METAINFO]\nobject_class: square\n", encoding="utf-8")
    return folder


def _white_fraction(image: np.ndarray, box: np.ndarray) -> float:
    """Share of the bright square's pixels in `image` that fall inside `box`."""
    white = image.min(axis=2) > 180
    total = int(white.sum())
    if total == 0:
        return 0.0
    x, y, w, h = (int(round(v)) for v in box)
    return float(white[max(y, 0) : y + h, max(x, 0) : x + w].sum()) / total


def test_labels_match_what_the_view_shows(tmp_path: Path) -> None:
    seq = load_got10k_sequence(_square_clip(tmp_path, "square"))
    plan = PanPlan()
    path = plan_pan(seq, (W, H), plan)
    assert path.view == (160, 90)
    assert not path.absent[0]
    away = np.flatnonzero(path.absent)
    # One contiguous turn away, after 40 % of the clip, no longer than the plan's hold plus its ramps.
    assert away.size == path.added >= 10
    assert np.all(np.diff(away) == 1)
    assert away[0] >= int(0.4 * N)
    assert away.size <= min(30, int(0.2 * N)) + 2 * plan.ramp_frames
    for i in range(N):
        image = view_of(seq.read_frame(i), path.origins[i], path.view)
        assert image.shape[:2] == (path.view[1], path.view[0])
        white = int((image.min(axis=2) > 180).sum())
        if path.absent[i]:
            assert white < plan.visible_fraction * 100, f"frame {i}: labelled absent but {white} target pixels in view"
        else:
            assert _white_fraction(image, path.boxes[i]) > 0.9, f"frame {i}: the box misses the square"


def test_written_copy_reads_back_with_its_absent_frames(tmp_path: Path) -> None:
    source = tmp_path / "src"
    _square_clip(source, "a_square")
    _square_clip(source, "b_square", start=(150, 60))
    _square_clip(source, "c_huge", side=120, start=(20, 20))  # does not fit a half-frame view
    out = tmp_path / "runs" / "set"
    names = build_testset(source, out, ["a_square", "b_square", "c_huge"], pan=PanPlan(), progress=False)
    assert "a_square_pan" in names and "b_square_pan" in names and "c_huge_pan" not in names
    marker = json.loads((out / MARKER).read_text(encoding="utf-8"))
    assert "does not fit" in marker["pan_skipped"]["c_huge"]
    copy = load_got10k_sequence(out / "a_square_pan")
    assert len(copy) == N and copy.absent.sum() >= 10
    assert copy.meta["image_size"] == "160x90"
    for i in np.flatnonzero(~copy.absent)[::7]:
        assert _white_fraction(copy.read_frame(int(i)), copy.boxes[i]) > 0.9


def test_a_clip_too_short_or_without_room_is_refused_with_the_reason(tmp_path: Path) -> None:
    seq = load_got10k_sequence(_square_clip(tmp_path, "square"))
    short = Sequence("short", seq.frame_paths[:12], seq.boxes[:12], seq.absent[:12])
    with pytest.raises(PanError, match="too short"):
        plan_pan(short, (W, H), PanPlan())
    # A view as large as the frame cannot turn anything out of it.
    with pytest.raises(PanError, match="no room"):
        plan_pan(seq, (W, H), PanPlan(view_fraction=1.0))
    # A large target near the middle: the best turn (left) still leaves a quarter of it in view, which
    # is a target partly in view, not an absent one (under 15 %, GOT-10k's cover level 0-1, is absent).
    middle = load_got10k_sequence(_square_clip(tmp_path, "middle", side=40, start=(150, 70), drift=0.0))
    with pytest.raises(PanError, match="no room"):
        plan_pan(middle, (W, H), PanPlan())
    with pytest.raises(PanError, match="view_fraction"):
        PanPlan(view_fraction=0.0)
