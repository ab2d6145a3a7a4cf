"""The eval loop and command: pooled figures checked against the got10k toolkit's own report, real CLI runs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from tests.conftest import shared_path
from tests.test_metrics import import_got10k_experiment
from tracker.base import Box, NullTracker, TrackerError, TrackResult, check_box
from tracker.datasets import load_got10k
from tracker.evaluation import evaluate, evaluate_many, format_table

W, H = 64, 48


class DriftTracker:
    """Reports the init box moved 1.5 px right per update: deterministic, imperfect, with a varying score."""

    name = "drift"

    def __init__(self) -> None:
        self.box: Box = (0.0, 0.0, 1.0, 1.0)
        self.n = 0

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.box, self.n = check_box(box, frame), 0

    def update(self, frame: np.ndarray) -> TrackResult:
        self.n += 1
        x, y, w, h = self.box
        return TrackResult((x + 1.5 * self.n, y, w, h), 1.0 / self.n, self.n % 3 != 0)


class BrightnessTracker(NullTracker):
    """Says the target is present only on bright frames (the synthetic absent frames are dark)."""

    def update(self, frame: np.ndarray) -> TrackResult:
        base = super().update(frame)
        return TrackResult(base.box, 1.0, bool(frame.mean() > 50))


def make_val_set(root: Path) -> Path:
    """A GOT-10k 'val' folder both our reader and got10k's GOT10k dataset class accept."""
    val = root / "val"
    specs = {"seqA": (9, {4, 5}), "seqB": (4, set()), "seqC": (15, {7})}
    rng = np.random.default_rng(5)
    for name, (n, absent) in specs.items():
        seq = val / name
        seq.mkdir(parents=True)
        gt = []
        for i in range(n):
            frame = np.full((H, W, 3), 10 if i in absent else 200, np.uint8)
            cv2.imwrite(str(seq / f"{i + 1:08d}.jpg"), frame)
            if i in absent:
                gt.append("NaN,NaN,NaN,NaN")
            else:
                x, y = 5 + 2 * i + rng.uniform(0, 1), 6 + rng.uniform(0, 1)
                gt.append(f"{x:.3f},{y:.3f},{12 + rng.uniform(0, 30):.3f},{10 + rng.uniform(0, 5):.3f}")
        (seq / "groundtruth.txt").write_text("\n".join(gt) + "\n")
        (seq / "absence.label").write_text("".join("1\n" if i in absent else "0\n" for i in range(n)))
        (seq / "cover.label").write_text("".join("0\n" if i in absent else "8\n" for i in range(n)))
        (seq / "cut_by_image.label").write_text("0\n" * n)
        (seq / "meta_info.ini").write_text(f"[METAINFO]\nobject_class: thing\nresolution: ({W}, {H})\n")
    (val / "list.txt").write_text("\n".join(specs) + "\n")
    return val


def test_pooled_and_per_sequence_figures_match_the_got10k_report(tmp_path: Path) -> None:
    experiment_module = import_got10k_experiment()
    val = make_val_set(tmp_path / "data")
    results = tmp_path / "results"
    ours = evaluate(
        DriftTracker, load_got10k(val), name="drift", results_dir=results / "GOT-10k", progress=False
    )

    experiment = experiment_module.ExperimentGOT10k(
        str(tmp_path / "data"), subset="val", result_dir=str(results), report_dir=str(tmp_path / "reports")
    )
    theirs = experiment.report(["drift"])["drift"]
    assert abs(ours["AO"] - theirs["overall"]["ao"]) < 1e-9
    assert abs(ours["SR50"] - theirs["overall"]["sr"]) < 1e-9
    np.testing.assert_allclose(ours["curve"], theirs["overall"]["succ_curve"], atol=1e-12)
    for name, seq in theirs["seq_wise"].items():
        assert abs(ours["sequences"][name]["AO"] - seq["ao"]) < 1e-9
    # pooling weighs frames, so the dataset AO is not the plain mean of the sequence AOs here
    seq_mean = np.mean([s["AO"] for s in ours["sequences"].values()])
    assert abs(ours["AO"] - seq_mean) > 1e-3
    assert 0.0 < ours["AO"] < 1.0 and ours["frames"] == 8 + 3 + 14 - 3


def test_result_files_have_the_got10k_shape(tmp_path: Path) -> None:
    val = make_val_set(tmp_path / "data")
    evaluate(
        DriftTracker, load_got10k(val, ["seqA"]), name="drift", results_dir=tmp_path / "res", progress=False
    )
    seq_dir = tmp_path / "res" / "drift" / "seqA"
    boxes = np.loadtxt(seq_dir / "seqA_001.txt", delimiter=",")
    times = np.loadtxt(seq_dir / "seqA_time.txt")
    presence = (seq_dir / "seqA_presence.txt").read_text().splitlines()
    assert boxes.shape == (9, 4) and times.shape == (9,) and len(presence) == 9
    assert presence[0] == "1,1.000000" and presence[3] == "0,0.333333"  # the 3rd update says absent
    assert np.all(times > 0)


def test_presence_rates_follow_the_trackers_verdict(tmp_path: Path) -> None:
    seqs = load_got10k(make_val_set(tmp_path))
    wise = evaluate(BrightnessTracker, seqs, name="b", progress=False)
    blind = evaluate(NullTracker, seqs, name="n", progress=False)
    assert wise["absent_frames"] == 3 and wise["TNR"] == 1.0 and wise["TPR"] == 1.0
    assert blind["TNR"] == 0.0 and blind["TPR"] == 1.0
    assert wise["sequences"]["seqB"]["TNR"] is None  # no absent frames there
    assert wise["AO"] == blind["AO"]  # presence does not change overlap


class Breaks(NullTracker):
    def __init__(self) -> None:
        super().__init__()
        self.n = 0

    def update(self, frame: np.ndarray) -> TrackResult:
        self.n += 1
        if self.n == 3:
            raise TrackerError("network exploded")
        return super().update(frame)


def test_a_tracker_that_fails_is_reported_with_sequence_and_frame(tmp_path: Path) -> None:
    seqs = load_got10k(make_val_set(tmp_path), ["seqA"])
    results, skipped = evaluate_many(
        ["null", "breaks"], seqs, build=lambda n: Breaks() if n == "breaks" else NullTracker(), progress=False
    )
    assert list(results) == ["null"]
    assert skipped["breaks"] == "failed: seqA frame 4: network exploded"
    assert "breaks" in format_table(results, skipped) and "skipped" in format_table(results, skipped)


def test_eval_command_on_shared_clips(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sot = shared_path("data", "sot")
    report, plot, res = tmp_path / "r.json", tmp_path / "p.png", tmp_path / "res"
    argv = [
        "eval",
        "--dataset",
        str(sot),
        "--trackers",
        "null,kcf,nano",
        "--nano-dir",
        str(tmp_path / "no-nanotrack"),
        "--sequences",
        "person12_1,wakeboard7",
    ]
    argv += ["--max-frames", "12", "--report", str(report), "--plot", str(plot), "--results", str(res)]
    assert main([*argv, "--no-progress"]) == 0
    data = json.loads(report.read_text())
    assert set(data["trackers"]) == {"null", "kcf"}
    assert "no-nanotrack" in data["skipped"]["nano"]  # cannot be built here: skipped with the reason
    assert data["sequences"] == ["person12_1", "wakeboard7"]
    for entry in data["trackers"].values():
        for key in ("AO", "SR50", "SR75", "AUC", "precision20", "TPR", "TNR", "ms_per_frame", "fps"):
            assert key in entry
        assert set(entry["sequences"]) == {"person12_1", "wakeboard7"}
        assert entry["frames"] == 2 * 11 and 0.0 <= entry["AO"] <= 1.0 and entry["ms_per_frame"] > 0
    assert data["trackers"]["kcf"]["AO"] > data["trackers"]["null"]["AO"]  # tracking beats standing still
    assert len((res / "kcf" / "wakeboard7" / "wakeboard7_001.txt").read_text().splitlines()) == 12
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[0] > 100
    out = capsys.readouterr().out
    assert "kcf" in out and "nano" in out and "skipped" in out


def test_eval_command_reports_a_bad_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    argv = [
        "eval",
        "--dataset",
        str(tmp_path / "empty"),
        "--trackers",
        "null",
        "--report",
        str(tmp_path / "r"),
    ]
    assert main(argv) == 2
    assert "unknown dataset layout" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_init_waits_for_the_first_visible_frame(tmp_path: Path) -> None:
    from tests.test_datasets import make_got10k_seq
    from tracker.evaluation import run_sequence

    seq = load_got10k(tmp_path, [make_got10k_seq(tmp_path, "late", n=6, absent={0, 1}).name])[0]
    run = run_sequence(NullTracker(), seq)
    assert run.init_index == 2
    assert np.isnan(run.boxes[:2]).all() and not run.present[:2].any()
    np.testing.assert_array_equal(run.boxes[2:], np.repeat(seq.boxes[2:3], 4, axis=0))
    assert run.update_times.size == 3
    result = evaluate(NullTracker, [seq], name="null", progress=False)
    assert result["frames"] == 3 and result["absent_frames"] == 0  # absent frames before init do not count


def test_eval_runs_bobby2_on_another_model_stem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--bobby2-model: a checkpoint's export is scored exactly like the shipped model; a wrong stem is
    reported as skipped with the missing file named, not a crash."""
    import shutil

    from tracker.bobby2 import MODELS_DIR
    from tracker.model_io import model_paths

    sot = shared_path("data", "sot")
    stem = tmp_path / "copy" / "bobby2_pi"
    stem.parent.mkdir()
    for src, dst in zip(model_paths(MODELS_DIR / "bobby2_pi"), model_paths(stem), strict=True):
        shutil.copy(src, dst)
    reports = {}
    for label, extra in (
        ("shipped", []),
        ("copy", ["--bobby2-model", str(stem)]),
        ("bad", ["--bobby2-model", str(tmp_path / "nope")]),
    ):
        reports[label] = tmp_path / f"{label}.json"
        argv = [
            "eval",
            "--dataset",
            str(sot),
            "--trackers",
            "bobby2",
            "--sequences",
            "wakeboard7",
            "--max-frames",
            "15",
        ]
        expected = 1 if label == "bad" else 0  # nothing evaluated: exit 1, report still written
        assert main([*argv, "--report", str(reports[label]), *extra, "--no-progress"]) == expected
    shipped, copy, bad = (json.loads(reports[k].read_text()) for k in ("shipped", "copy", "bad"))
    assert copy["trackers"]["bobby2"]["AO"] == shipped["trackers"]["bobby2"]["AO"] > 0.3
    assert copy["config"]["bobby2_model"] == str(stem)
    assert "bobby2" in bad["skipped"] and "nope" in bad["skipped"]["bobby2"]


def test_eval_pools_datasets_keeps_one_split_and_runs_bobby2_with_changed_parameters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--dataset twice, --split by the project's fixed split of videos, --set for the bobby2 names."""
    from tests.test_datasets import make_got10k_seq

    a, b = tmp_path / "a", tmp_path / "b"
    for root, names in ((a, ("person12_1", "some_training_clip")), (b, ("otb_Human3", "car16_1"))):
        for name in names:
            make_got10k_seq(root, name, n=5)
    report = tmp_path / "r.json"
    base = ["eval", "--dataset", str(a), "--dataset", str(b), "--trackers", "null", "--report", str(report), "--no-progress"]
    assert main([*base, "--split", "validation"]) == 0
    assert json.loads(report.read_text())["sequences"] == ["person12_1", "car16_1"]
    assert main([*base, "--split", "dev"]) == 0
    assert json.loads(report.read_text())["sequences"] == ["person12_1", "some_training_clip", "car16_1"]
    assert main([*base, "--split", "test"]) == 0
    assert json.loads(report.read_text())["sequences"] == ["otb_Human3"]
    # bobby2 with one of its parameters changed: the report says which; a bad key or value stops first
    shipped = ["eval", "--dataset", str(a), "--trackers", "bobby2", "--report", str(report), "--no-progress"]
    assert main([*shipped, "--set", "anchor_slots=1", "--max-frames", "3"]) == 0
    data = json.loads(report.read_text())
    assert data["config"]["bobby2_params"] == {"anchor_slots": 1} and "bobby2" in data["trackers"]
    capsys.readouterr()
    report.unlink()
    assert main([*shipped, "--set", "anchor_slot=1"]) == 2
    assert main([*shipped, "--set", "anchor_slots=0"]) == 2
    err = capsys.readouterr().err
    assert "'anchor_slot=1'" in err and "anchor_slots=0" in err and "Traceback" not in err
    assert not report.exists()
