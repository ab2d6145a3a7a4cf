"""One run of bobby2 frame by frame (tracker/trace.py): the real shipped model on a drawn clip whose
target is hidden for ten frames, the record read back from its CSV, the timeline PNG decoded, and the
command line refusing bad input (and any test video) in one line."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.datasets import load_got10k_sequence
from tracker.registry import build_tracker
from tracker.trace import FrameTrace, format_trace, main, summary, trace_run, write_csv

H, W = 120, 160
HIDDEN = range(20, 30)


def _clip(root: Path, name: str = "drawn", n: int = 45) -> Path:
    """A bright checkered square drifting right over dark texture, not drawn (annotated absent) on HIDDEN."""
    rng = np.random.default_rng(5)
    folder = root / name
    folder.mkdir(parents=True)
    gt = []
    for i in range(n):
        frame = rng.integers(0, 60, size=(H, W, 3), dtype=np.uint8)
        x, y = 30 + i, 50
        if i in HIDDEN:
            gt.append("nan,nan,nan,nan")
        else:
            frame[y : y + 16, x : x + 18] = (40, 200, 240)
            frame[y : y + 16 : 4, x : x + 18] = (20, 90, 120)  # stripes: a patch with texture to compare
            gt.append(f"{x},{y},18,16")
        cv2.imwrite(str(folder / f"{i + 1:08d}.png"), frame)
    (folder / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return folder


def test_trace_records_every_frame_with_what_the_tracker_said(tmp_path: Path) -> None:
    clip = load_got10k_sequence(_clip(tmp_path))
    rows = trace_run(build_tracker("bobby2"), clip, 0, (30.0, 50.0, 18.0, 16.0))
    assert [r.frame for r in rows] == list(range(1, len(clip)))
    assert [r.frame for r in rows if r.absent] == list(HIDDEN)
    assert all(math.isnan(r.iou) == r.absent and (r.truth is None) == r.absent for r in rows)
    assert all(0.0 <= r.objectness <= 1.0 and r.window[2] > 0 for r in rows)
    early = rows[:15]  # the square in plain view, before it is hidden
    assert all(r.present and r.iou > 0.5 and r.lost_frames == 0 for r in early)
    assert all(r.patch_similarity is not None and r.patch_similarity > 0.5 for r in early)
    assert all(r.colour_score is not None and r.colour_bar is not None and r.colour_score >= r.colour_bar for r in early)
    assert all(r.identity is not None and r.identity_bar is not None and r.identity >= r.identity_bar for r in early)
    hidden = [r for r in rows if r.absent]
    assert sum(not r.present for r in hidden) >= 5  # it says the target went, and the trace shows it
    assert any(r.lost_frames > 0 for r in hidden)
    table = format_trace(rows).splitlines()
    assert len(table) == 2 + len(rows) and table[2 + 20].split()[:2] == ["21", "A"]
    line = summary(rows)
    assert line.startswith(f"{len(rows)} frames (10 annotated absent): TPR ")


def test_csv_reads_back_as_the_trace(tmp_path: Path) -> None:
    clip = load_got10k_sequence(_clip(tmp_path))
    rows = trace_run(build_tracker("bobby2"), clip, 0, (30.0, 50.0, 18.0, 16.0))
    with write_csv(rows, tmp_path / "out" / "trace.csv").open(encoding="utf-8") as fh:
        read = list(csv.DictReader(fh))
    assert len(read) == len(rows)
    for r, d in zip(rows, read, strict=True):
        assert int(d["frame"]) == r.frame and (d["absent"] == "True") == r.absent and (d["present"] == "True") == r.present
        assert float(d["objectness"]) == pytest.approx(r.objectness)
        assert float(d["box_x"]) == pytest.approx(r.box[0]) and float(d["window_side"]) == pytest.approx(r.window[2])
        assert (d["truth_w"] == "") == r.absent


def test_cli_prints_the_trace_and_writes_the_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _clip(tmp_path / "set")
    png = tmp_path / "plots" / "drawn.png"
    assert main(["--dataset", str(tmp_path / "set"), "--video", "drawn", "--set", "patch_check=false",
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("drawn, start as-is at frame 0") and "patch_check=false" in out[0]
    assert any(line.split()[:2] == ["21", "A"] for line in out)
    assert out[-1] == f"plot: {png}"
    image = cv2.imread(str(png))
    assert image is not None and image.shape[0] == 480 and image.shape[1] >= 800


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--video", "elsewhere"], "--video elsewhere"),
        (["--video", "drawn", "--start", "sideways"], "sideways"),
        (["--video", "drawn", "--set", "no_such_setting=1"], "no_such_setting"),
        (["--video", "drawn", "--start", "tre-2/3", "--set", "patch_bar=7"], "patch_bar"),
    ],
)
def test_cli_refuses_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], names: str
) -> None:
    _clip(tmp_path / "set")
    assert main(["--dataset", str(tmp_path / "set"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("trace:") and names in err[0]


def test_a_test_video_is_never_traced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Looking at a test video frame by frame is tuning on it: refused, whatever folder it is in."""
    _clip(tmp_path / "set", name="uav123_person9")
    assert main(["--dataset", str(tmp_path / "set"), "--video", "uav123_person9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--split dev" in err[0]


def test_only_a_bobby2_tracker_is_traced(tmp_path: Path) -> None:
    clip = load_got10k_sequence(_clip(tmp_path))
    with pytest.raises(TypeError, match="Bobby2Tracker"):
        trace_run(object(), clip, 0, (30.0, 50.0, 18.0, 16.0))
    assert FrameTrace.__dataclass_params__.frozen  # type: ignore[attr-defined]
