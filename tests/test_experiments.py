"""The paper's experiments end to end on a synthetic GOT-10k folder with the toy BOBBY2 model.

The toy model's objectness is the scene's peak brightness times how bright (target-like) the
buffered exemplars are, so distractor patches really lower it: with 3 of 4 slots dark the target
reads as absent and the tracker stops following, which the SR columns must show.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_bobby2_runtime import box_of, scene, write_toy_model

from tracker import experiments
from tracker.bobby2 import Bobby2Params, Bobby2Tracker

N_FRAMES = 30


def write_dataset(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    names = []
    for s, (start, step) in enumerate([((80.0, 60.0), (5.0, 3.0)), ((250.0, 180.0), (-4.0, 2.0))]):
        name = f"clip{s}"
        names.append(name)
        d = root / name
        d.mkdir()
        lines = []
        for i in range(N_FRAMES):
            c = (start[0] + step[0] * i, start[1] + step[1] * i)
            cv2.imwrite(str(d / f"{i + 1:08d}.png"), scene(c, shape=(240, 320)))
            lines.append(",".join(f"{v:.2f}" for v in box_of(c)))
        (d / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    (root / "list.txt").write_text("\n".join(names) + "\n")
    return root


@pytest.fixture(scope="module")
def setup_dirs(tmp_path_factory):
    base = tmp_path_factory.mktemp("exp")
    return write_toy_model(base, "map"), write_dataset(base / "data")


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    experiments.add_arguments(parser)
    return parser.parse_args(argv)


def test_distractor_experiment_report(setup_dirs, tmp_path, capsys):
    stem, data = setup_dirs
    report = tmp_path / "d.json"
    md = tmp_path / "d.md"
    args = parse(["distractors", "--dataset", str(data), "--model", str(stem), "--report", str(report), "--markdown", str(md), "--no-progress"])
    assert experiments.run(args) == 0
    rep = json.loads(report.read_text())
    rows = {r["distractor_pct"]: r for r in rep["rows"]}
    assert sorted(rows) == [0, 25, 50, 75] and rep["sequences"] == ["clip0", "clip1"]
    assert [rows[p]["distractor_slots"] for p in (0, 25, 50, 75)] == [0, 1, 2, 3]
    assert rows[0]["SR50"] > 0.9 and rows[0]["SR25"] >= rows[0]["SR50"] >= rows[0]["SR75"] >= rows[0]["SR90"]
    # 75 %: objectness 1/4 < presence threshold -> the toy tracker never moves its box.
    assert rows[75]["TPR"] == 0.0 and rows[75]["SR50"] < 0.3
    out = capsys.readouterr().out
    assert "SR@0.90" in out and "| 75 | 3 |" in out
    assert md.read_text().startswith("| % distractor")


def test_distractors_really_sit_in_the_buffer(setup_dirs):
    stem, _ = setup_dirs
    t = experiments.DistractorBufferTracker(Bobby2Tracker(Bobby2Params(model=stem, xi=2, refresh_obj_threshold=0.4)), 2, seed=1)
    c = (150.0, 120.0)
    frame = scene(c, shape=(240, 320))
    t.init(frame, box_of(c))
    buf = t.inner.buffer
    assert buf.filled == 4
    np.testing.assert_array_equal(buf.zbuf[0, 1], buf.zbuf[0, 0])  # positives: copies of the init exemplar
    dark = [float(buf.zbuf[0, k].mean()) for k in (2, 3)]
    assert all(v < 0.1 for v in dark)  # background patches of a dark frame, not the bright target
    for b in t.distractor_boxes:  # and placed away from the target
        assert b[0] + b[2] < box_of(c)[0] or b[0] > box_of(c)[0] + 40 or b[1] + b[3] < box_of(c)[1] or b[1] > box_of(c)[1] + 30
    for _ in range(6):  # refreshes shift the FIFO; the distractors are put back in the last slots
        t.update(frame)
    assert t.inner.buffer.refresh_count >= 1
    assert [float(buf.zbuf[0, k].mean()) for k in (2, 3)] == pytest.approx(dark)


def test_dropping_experiment_report(setup_dirs, tmp_path):
    stem, data = setup_dirs
    report = tmp_path / "e.json"
    args = parse(["dropping", "--dataset", str(data), "--model", str(stem), "--report", str(report), "--etas", "off,5,2", "--no-progress"])
    assert experiments.run(args) == 0
    rows = json.loads(report.read_text())["rows"]
    assert [r["eta"] for r in rows] == [None, 5, 2]
    assert [r["speedup_formula"] for r in rows] == [1.0, 1.25, 2.0]
    assert rows[0]["dropped_share"] == 0.0 and rows[0]["speedup_measured"] == pytest.approx(1.0)
    # 29 updates per clip: frames 5,10,...,25 (5 per clip) and every second frame (14 per clip) dropped.
    assert rows[1]["dropped_share"] == pytest.approx(10 / 58)
    assert rows[2]["dropped_share"] == pytest.approx(28 / 58)
    assert all(r["speedup_measured"] > 0 for r in rows)
    assert all(r["AO"] > 0.7 for r in rows)  # linear motion: constant-velocity prediction keeps up


def test_bad_options_and_missing_data(setup_dirs, tmp_path, capsys):
    stem, data = setup_dirs
    with pytest.raises(SystemExit):
        parse(["dropping", "--dataset", str(data), "--report", "x.json", "--etas", "1"])
    with pytest.raises(SystemExit):
        parse(["distractors", "--dataset", str(data), "--report", "x.json", "--percents", "100"])
    args = parse(["dropping", "--dataset", str(tmp_path / "none"), "--model", str(stem), "--report", str(tmp_path / "r.json")])
    assert experiments.run(args) == 2
    assert "does not exist" in capsys.readouterr().err
    args = parse(["distractors", "--dataset", str(data), "--model", str(tmp_path / "nomodel"), "--report", str(tmp_path / "r.json")])
    assert experiments.run(args) == 2
    assert "nomodel.exemplar.onnx" in capsys.readouterr().err


def test_parameter_overrides_are_typed_and_checked():
    got = experiments.parse_overrides(["presence_threshold=0.3", "beta_max=2", "drop_budget_ms=off"])
    assert got == {"presence_threshold": 0.3, "beta_max": 2, "drop_budget_ms": None}
    assert isinstance(got["beta_max"], int)
    with pytest.raises(experiments.ExperimentError, match="presence_treshold"):
        experiments.parse_overrides(["presence_treshold=0.3"])
    with pytest.raises(experiments.ExperimentError, match="not a number"):
        experiments.parse_overrides(["penalty_k=abc"])
    assert experiments.parse_overrides(["relock_buffer_views=false"]) == {"relock_buffer_views": False}
    assert experiments.parse_overrides(["relock_buffer_views=True"]) == {"relock_buffer_views": True}
    with pytest.raises(experiments.ExperimentError, match="true/false"):
        experiments.parse_overrides(["relock_buffer_views=maybe"])
