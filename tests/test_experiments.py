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

from tests.conftest import shared_path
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


# ----------------------------------------------------------------------------- bobby2-paper (PaperTracker)
# Real clips of ../shared/data/sot and SiamFC's nets from ../shared/peers/siamfc (skipped when absent);
# bobby2-paper-fd30 (the 30 %-width student) on a few frames keeps them cheap.
PAPER = "bobby2-paper-fd30"
PAPER_CLIP = "car16_1"
PAPER_FRAMES = 12


def _paper_data() -> Path:
    shared_path("peers", "siamfc")
    return shared_path("data", "sot")


def test_paper_names_run_the_paper_tracker_not_the_box_head():
    from tracker.paper import PaperTracker

    _paper_data()
    setup = experiments.ExperimentSetup(model=None, name=PAPER, xi=7, overrides={"beta_max": 3})
    t = setup.tracker(eta=2)
    assert isinstance(t, PaperTracker)
    assert (t.paper.backbone, t.paper.beta, t.paper.xi, t.paper.eta) == ("siamfc-fd30", 3, 7, 2)
    assert experiments.exemplar_slots(t) is t


def _paper_args(experiment: str, report: Path, *extra: str):
    """The experiment's CLI arguments for the paper tracker on PAPER_CLIP's first PAPER_FRAMES frames."""
    return parse(
        [experiment, "--dataset", str(_paper_data()), "--sequences", PAPER_CLIP, "--tracker", PAPER, "--max-frames",
         str(PAPER_FRAMES), *extra, "--report", str(report), "--no-progress"]
    )


def test_paper_dropping_drops_frames_at_eta_2_and_none_when_off(tmp_path):
    report = tmp_path / "drop.json"
    args = _paper_args("dropping", report, "--etas", "off,2")
    assert experiments.run(args) == 0
    rep = json.loads(report.read_text())
    assert rep["tracker"] == PAPER and rep["model"] == f"{PAPER} (siamfc-fd30)"
    assert rep["config"]["paper_params"]["backbone"] == "siamfc-fd30"
    off, two = rep["rows"]
    assert (off["eta"], two["eta"]) == (None, 2)
    assert off["dropped_share"] == 0.0
    # 11 updates after the init frame: frames 2, 4, ..., 10 of them dropped
    assert two["frames"] == PAPER_FRAMES - 1 and two["dropped_share"] == pytest.approx(5 / 11)
    assert two["AO"] is not None and off["AO"] > 0.3


def test_paper_distractors_sit_in_the_buffer_and_survive_refreshes():
    from tracker.datasets import load_got10k_sequence

    seq = load_got10k_sequence(_paper_data() / PAPER_CLIP)
    # xi=2 and no objectness gate on refreshes: the buffer refreshes every other frame
    setup = experiments.ExperimentSetup(model=None, name=PAPER, xi=2, overrides={"refresh_obj_threshold": 0.0})
    t = experiments.DistractorBufferTracker(setup.tracker(), 2, seed=0)  # 50 % of beta=4
    i = seq.first_present()
    frame0, box0 = seq.read_frame(i), tuple(float(v) for v in seq.boxes[i])
    t.init(frame0, box0)
    inner = t.inner
    assert inner.active_slots == 4 and inner.filled_slots == 4
    k0 = inner.slot_kernel(0)
    np.testing.assert_array_equal(inner.slot_kernel(1), k0)  # the positive: a copy of the init exemplar
    distractors = [inner.slot_kernel(k) for k in (2, 3)]
    for d, b in zip(distractors[::-1], t.distractor_boxes, strict=True):  # slot 3 = first box, slot 2 = second
        assert not np.allclose(d, k0)
        np.testing.assert_allclose(d, inner.exemplar_kernel(frame0, b), rtol=1e-5, atol=1e-5)
        x, y, w, h = box0
        assert b[0] + b[2] < x or b[0] > x + w or b[1] + b[3] < y or b[1] > y + h  # away from the target
    for j in range(1, 7):
        t.update(seq.read_frame(i + j))
    assert inner.refreshes >= 2
    assert not np.array_equal(inner.slot_kernel(1), k0)  # the refreshes went into the positive slot ...
    for k, d in zip((2, 3), distractors, strict=True):  # ... and the distractors are still there
        np.testing.assert_array_equal(inner.slot_kernel(k), d)
    np.testing.assert_array_equal(inner.slot_kernel(0), k0)


def test_paper_distractor_experiment_completes(tmp_path, capsys):
    report = tmp_path / "dist.json"
    args = _paper_args("distractors", report, "--percents", "50")
    assert experiments.run(args) == 0
    (row,) = json.loads(report.read_text())["rows"]
    assert (row["distractor_pct"], row["distractor_slots"], row["beta"]) == (50, 2, 4)
    assert row["AO"] is not None and row["SR25"] >= row["SR50"] >= row["SR75"] >= row["SR90"]
    assert "| 50 | 2 |" in capsys.readouterr().out


def test_paper_options_are_checked_in_one_line(tmp_path, capsys):
    data = tmp_path / "no-data-needed"  # refused before any data or model is touched
    base = ["--dataset", str(data), "--tracker", PAPER, "--report", str(tmp_path / "r.json"), "--no-progress"]
    args = parse(["dropping", *base, "--set", "presence_treshold=0.3"])
    assert experiments.run(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "presence_treshold" in err and "presence_threshold" in err
    args = parse(["distractors", *base, "--model", str(tmp_path / "stem")])
    assert experiments.run(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--model" in err
    assert not (tmp_path / "r.json").exists()


def test_paper_overrides_are_typed_and_reserved_flags_refused():
    got = experiments.parse_overrides(["beta_max=3", "presence_threshold=0", "hold_when_absent=no"], PAPER)
    assert got == {"beta_max": 3, "presence_threshold": 0.0, "hold_when_absent": False}
    assert isinstance(got["beta_max"], int)
    for item in ("xi=5", "eta=2", "threads=2", "drop_budget_ms=off", "backbone=siamfc"):  # flags / not the paper's
        with pytest.raises(experiments.ExperimentError, match=item.split("=")[0]):
            experiments.parse_overrides([item], PAPER)
    with pytest.raises(experiments.ExperimentError, match="not an integer"):
        experiments.parse_overrides(["beta_max=two"], PAPER)
