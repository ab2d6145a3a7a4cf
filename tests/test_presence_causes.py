"""Why bobby2 calls an absent target present (tracker/presence_causes.py): held on to something as
the target left, or re-locked onto something after a loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from tracker.base import Box, TrackResult
from tracker.bobby2 import build_bobby2
from tracker.datasets import Sequence, load_got10k_sequence
from tracker.panaway import PanPlan
from tracker.presence_causes import PresenceCauses, count_run, format_table, main
from tracker.testset import build_testset


class Scripted:
    """A tracker that says present or absent frame by frame as told (the verdicts are all that count)."""

    name = "scripted"

    def __init__(self, verdicts: str) -> None:
        self.verdicts = iter(verdicts)

    def init(self, frame: np.ndarray, box: Box) -> None:
        pass

    def update(self, frame: np.ndarray) -> TrackResult:
        return TrackResult((0.0, 0.0, 1.0, 1.0), 1.0, next(self.verdicts) == "P")


def _clip(tmp_path: Path, absent: str) -> Sequence:
    import cv2

    paths = []
    for i in range(len(absent)):
        path = tmp_path / f"{i + 1:08d}.jpg"
        cv2.imwrite(str(path), np.zeros((8, 8, 3), np.uint8))
        paths.append(path)
    gone = np.array([c == "1" for c in absent])
    boxes = np.where(gone[:, None], np.nan, np.array([1.0, 1.0, 2.0, 2.0]))
    return Sequence("clip", tuple(paths), boxes, gone)


def test_held_and_relocked_are_told_apart(tmp_path: Path) -> None:
    # Frame 0 starts the run; the target is absent on frames 2-5 and 7-8.
    clip = _clip(tmp_path, "0011110110")
    # Verdicts on frames 1-9: present on 2 (held), absent on 3 (lost), present on 4-5 (re-locked onto
    # something), the target back on 6, present on 7-8 (held again: it was not lost since it went).
    counts = count_run(Scripted("PPAPPPPPP"), clip, 0, (1.0, 1.0, 2.0, 2.0))
    assert counts == PresenceCauses("clip", runs=1, absent=6, present_called=5, held=3, relocked=2)
    assert counts.tnr == pytest.approx(1 / 6)
    total = counts + PresenceCauses("other", runs=2, absent=4, present_called=1, relocked=1)
    assert total.video == "all" and total.tnr == pytest.approx(0.4)
    table = format_table([counts, PresenceCauses("quiet", runs=1, absent=3)]).splitlines()
    assert not any(line.startswith("quiet") for line in table)
    assert table[-2].split() == ["all", "2", "9", "5", "3", "2", "0.444"]


def test_counts_on_a_pan_away_copy_of_real_footage(tmp_path: Path) -> None:
    source = shared_path("data", "sot_extra")
    out = tmp_path / "set"
    build_testset(source, out, ["otb_Bolt", "otb_Surfer"], pan=PanPlan(), progress=False)
    clip = load_got10k_sequence(out / "otb_Bolt_pan")
    x, y, w, h = (float(v) for v in clip.boxes[0])
    counts = count_run(build_bobby2("bobby2"), clip, 0, (x, y, w, h))
    assert counts.absent == int(clip.absent[1:].sum()) >= 20
    assert counts.held + counts.relocked == counts.present_called <= counts.absent


def test_cli_refuses_bad_input_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["--dataset", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("presence_causes:")
