"""The held-out test set: built from ../shared/data/sot_extra, read back by the dataset readers, scored.

The expected cut place is computed here from the documented rule (cut after floor(0.4 N) frames, block
of min(30, floor(0.2 N)) frames), not taken from the module, so a change of the rule shows up here.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tracker.datasets import load_got10k_sequence, open_dataset
from tracker.evaluation import evaluate
from tracker.registry import build_tracker
from tracker.testset import MARKER, TestsetError, build_testset, cover_resize, run
from tracker.training.split import TEST_VIDEOS


def expected_cut(n: int) -> tuple[int, int]:
    """(source frames before the block, block length) for a video of n frames, per the module docstring."""
    return math.floor(0.4 * n), min(30, math.floor(0.2 * n))


@pytest.fixture(scope="module")
def source_root() -> Path:
    return shared_path("data", "sot_extra")


@pytest.fixture(scope="module")
def built(source_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    out = tmp_path_factory.mktemp("testset") / "set"
    return out, build_testset(source_root, out, progress=False)


def linked_source(source_root: Path, tmp_path: Path, names: list[str]) -> Path:
    """A source root holding symlinks to some shared clips (nothing under ../shared is touched)."""
    root = tmp_path / "source"
    root.mkdir()
    for name in names:
        (root / name).symlink_to(source_root / name, target_is_directory=True)
    return root


def test_ten_sequences_listed(built: tuple[Path, list[str]]) -> None:
    out, names = built
    assert len(names) == 10
    assert (out / "list.txt").read_text(encoding="utf-8").split() == names
    assert {n for n in names if not n.endswith("_cut")} == set(TEST_VIDEOS)
    assert {n[: -len("_cut")] for n in names if n.endswith("_cut")} == set(TEST_VIDEOS)
    assert (out / MARKER).is_file()


@pytest.mark.parametrize("video", sorted(TEST_VIDEOS))
def test_cut_copy_has_the_absent_block_where_the_rule_puts_it(
    built: tuple[Path, list[str]], source_root: Path, video: str
) -> None:
    out, _ = built
    src = load_got10k_sequence(source_root / video)
    cut, length = expected_cut(len(src))
    gt_lines = (out / f"{video}_cut" / "groundtruth.txt").read_text(encoding="utf-8").splitlines()
    labels = (out / f"{video}_cut" / "absence.label").read_text(encoding="utf-8").split()
    assert len(gt_lines) == len(labels) == len(src) + length
    nan_rows = [i for i, line in enumerate(gt_lines) if line.lower().startswith("nan")]
    assert nan_rows == list(range(cut, cut + length))
    assert [i for i, v in enumerate(labels) if v == "1"] == nan_rows
    seq = load_got10k_sequence(out / f"{video}_cut")
    kept = np.delete(seq.boxes, nan_rows, axis=0)
    np.testing.assert_array_equal(kept, src.boxes)
    assert not seq.absent[0]
    assert seq.meta["absent_block"] == f"{cut + 1}-{cut + length}"


@pytest.mark.parametrize("video", sorted(TEST_VIDEOS))
def test_frames_are_the_source_frames_and_the_block_is_another_video(
    built: tuple[Path, list[str]], source_root: Path, video: str
) -> None:
    out, _ = built
    src = load_got10k_sequence(source_root / video)
    cut, length = expected_cut(len(src))
    size = src.read_frame(0).shape
    plain = load_got10k_sequence(out / video)
    cutaway = load_got10k_sequence(out / f"{video}_cut")
    assert len(plain) == len(src)
    # copied frames are byte-equal to the source's files (so pixel-equal and of the same size)
    for i, original in enumerate(src.frame_paths):
        j = i if i < cut else i + length
        data = original.read_bytes()
        assert plain.frame_paths[i].read_bytes() == data
        assert cutaway.frame_paths[j].read_bytes() == data
    np.testing.assert_array_equal(cutaway.read_frame(cut + length), src.read_frame(cut))
    donor_name = cutaway.meta["block_source"]
    assert donor_name in TEST_VIDEOS and donor_name != video
    donor = load_got10k_sequence(source_root / donor_name)
    first_donor = int(cutaway.meta["block_source_frames"].split("-")[0]) - 1
    for k in range(length):
        frame = cutaway.read_frame(cut + k)
        assert frame.shape == size
        expected = cover_resize(donor.read_frame(first_donor + k), (size[1], size[0])).astype(np.int16)
        # the JPEG re-encode of the donor frame, not a frame of this video
        assert np.abs(frame.astype(np.int16) - expected).mean() < 3.0
        assert np.abs(frame.astype(np.int16) - src.read_frame(cut).astype(np.int16)).mean() > 15.0


def test_block_source_is_another_object_class(built: tuple[Path, list[str]]) -> None:
    out, _ = built
    for video in TEST_VIDEOS:
        meta = load_got10k_sequence(out / f"{video}_cut").meta
        donor_meta = load_got10k_sequence(out / meta["block_source"]).meta
        assert meta["object_class"].split()[0] != donor_meta["object_class"].split()[0]
        assert meta["testset_clip"] == video


def test_open_dataset_reads_absent_frames(built: tuple[Path, list[str]], source_root: Path) -> None:
    out, names = built
    sequences = open_dataset(out)
    assert [s.name for s in sequences] == names
    for seq in sequences:
        video = seq.name.removesuffix("_cut")
        n = len(load_got10k_sequence(source_root / video))
        expected = np.zeros(len(seq), dtype=bool)
        if seq.name.endswith("_cut"):
            cut, length = expected_cut(n)
            expected[cut : cut + length] = True
        np.testing.assert_array_equal(seq.absent, expected)


def test_evaluate_reports_a_tnr_on_a_cut_sequence(built: tuple[Path, list[str]], source_root: Path) -> None:
    out, _ = built
    (seq,) = open_dataset(out, ["otb_Jogging1_cut"])
    cut, length = expected_cut(len(load_got10k_sequence(source_root / "otb_Jogging1")))
    report = evaluate(
        lambda: build_tracker("kcf"), [seq], name="kcf", max_frames=cut + length + 10, progress=False
    )
    assert report["absent_frames"] == length
    assert isinstance(report["TNR"], float) and 0.0 <= report["TNR"] <= 1.0
    assert report["frames"] == cut + 10 - 1  # present frames after the init frame


def test_rebuild_replaces_the_old_set(source_root: Path, tmp_path: Path) -> None:
    source = linked_source(source_root, tmp_path, ["otb_Jogging1", "vot_car1"])
    out = tmp_path / "set"
    first = build_testset(source, out, ["otb_Jogging1", "vot_car1"], progress=False)
    (out / "otb_Jogging1" / "stray.txt").write_text("left over", encoding="utf-8")
    (out / "old_sequence").mkdir()
    second = build_testset(source, out, ["otb_Jogging1", "vot_car1"], progress=False)
    assert first == second == ["otb_Jogging1", "otb_Jogging1_cut", "vot_car1", "vot_car1_cut"]
    assert not (out / "otb_Jogging1" / "stray.txt").exists()
    assert sorted(p.name for p in out.iterdir()) == sorted([*second, "list.txt", MARKER])
    assert not any(p.name.startswith(".set.") for p in tmp_path.iterdir())


def test_missing_clip_is_named(source_root: Path, tmp_path: Path) -> None:
    present = sorted(TEST_VIDEOS - {"vot_car1"})
    source = linked_source(source_root, tmp_path, present)
    out = tmp_path / "set"
    with pytest.raises(TestsetError, match="vot_car1"):
        build_testset(source, out, progress=False)
    assert not out.exists()


def test_output_inside_the_source_is_refused(source_root: Path, tmp_path: Path) -> None:
    source = linked_source(source_root, tmp_path, sorted(TEST_VIDEOS))
    with pytest.raises(TestsetError, match="inside the source root"):
        build_testset(source, source / "set", progress=False)
    assert not (source / "set").exists()
    with pytest.raises(TestsetError, match="inside"):
        build_testset(source_root, source_root.parent / "testset", progress=False)


def test_unrelated_folder_is_not_replaced(source_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "notes"
    out.mkdir()
    (out / "todo.txt").write_text("keep me", encoding="utf-8")
    with pytest.raises(TestsetError, match="not a test set"):
        build_testset(source_root, out, progress=False)
    assert [p.name for p in out.iterdir()] == ["todo.txt"]
    assert (out / "todo.txt").read_text(encoding="utf-8") == "keep me"


def test_cli_run(source_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = linked_source(source_root, tmp_path, ["otb_Jogging1", "seq_Biker470", "vot_car1"])
    out = tmp_path / "notes"
    out.mkdir()
    (out / "todo.txt").write_text("keep me", encoding="utf-8")
    assert run(argparse.Namespace(out=out, source=source, no_progress=True)) == 2
    assert "not a test set" in capsys.readouterr().err
    assert run(argparse.Namespace(out=tmp_path / "gone", source=source, no_progress=True)) == 2
    assert "otb_Human3 is missing" in capsys.readouterr().err
    assert not (tmp_path / "gone").exists()
    assert run(argparse.Namespace(out=tmp_path / "ok", source=source_root, no_progress=True)) == 0
    printed = capsys.readouterr().out
    assert f"{(tmp_path / 'ok').resolve()} (10 sequences)" in printed
    assert f"tu3-follow eval --dataset {(tmp_path / 'ok').resolve()}" in printed
    assert len(open_dataset(tmp_path / "ok")) == 10


def test_cover_resize_fills_without_distortion() -> None:
    image = np.zeros((100, 200, 3), np.uint8)
    image[:, 50:150] = 255  # a centred white square of 100x100
    portrait = cover_resize(image, (60, 120))
    assert portrait.shape == (120, 60, 3)
    assert portrait.min() == 255  # the centre crop of the upscaled square: all white
    landscape = cover_resize(image, (400, 100))
    assert landscape.shape == (100, 400, 3)
    assert cv2.countNonZero(landscape[:, :, 0]) == pytest.approx(100 * 200, rel=0.02)


def test_dev_split_spans_several_roots_and_leaves_the_test_videos_out(tmp_path: Path) -> None:
    """`--split dev`: every non-test clip of the roots, each with a cut-away copy whose block comes from
    another dev clip, whichever root it is in; a test clip among the sources is never read."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    sot = linked_source(shared_path("data", "sot"), tmp_path / "a", ["building5", "wakeboard7"])
    extra = linked_source(shared_path("data", "sot_extra"), tmp_path / "b", ["otb_Bolt", "otb_Human3"])
    out = tmp_path / "dev"
    args = argparse.Namespace(out=out, source=[sot, extra], split="dev", no_progress=True)
    assert run(args) == 0
    listed = (out / "list.txt").read_text(encoding="utf-8").split()
    assert listed == ["building5", "building5_cut", "otb_Bolt", "otb_Bolt_cut", "wakeboard7", "wakeboard7_cut"]
    for name in ("building5", "otb_Bolt", "wakeboard7"):
        cut = load_got10k_sequence(out / f"{name}_cut")
        assert cut.meta["block_source"] in {"building5", "otb_Bolt", "wakeboard7"} - {name}
        assert cut.meta["testset_clip_root"] == str((extra if name == "otb_Bolt" else sot).resolve())
        assert int(cut.absent.sum()) == expected_cut(len(load_got10k_sequence(out / name)))[1]
    # a donor of the receiver's kind would make "absent" wrong in spirit: wakeboard7 (a person) must not
    # take Bolt's (a person) frames
    assert load_got10k_sequence(out / "wakeboard7_cut").meta["block_source"] == "building5"
