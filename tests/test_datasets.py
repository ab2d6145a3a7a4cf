"""Dataset readers on synthetic GOT-10k / OTB / UAV123 layouts written to tmp_path, and on ../shared."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tracker.datasets import (
    DatasetError,
    Sequence,
    detect_layout,
    load_got10k,
    load_got10k_sequence,
    load_otb,
    load_uav123,
    open_dataset,
)


def write_frames(folder: Path, n: int, *, digits: int = 8, start: int = 1) -> list[Path]:
    """Write n small PNG frames (lossless) whose pixel (0, 0) encodes the frame index."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        image = np.full((24, 32, 3), (10 * i) % 256, dtype=np.uint8)
        image[0, 0] = (i, 255 - i, 7)
        path = folder / f"{start + i:0{digits}d}.png"
        assert cv2.imwrite(str(path), image)
        paths.append(path)
    return paths


def gt_lines(n: int, absent: frozenset[int] | set[int] = frozenset(), sep: str = ",") -> str:
    rows = []
    for i in range(n):
        if i in absent:
            rows.append(sep.join(["NaN"] * 4))
        else:
            rows.append(sep.join(f"{v:g}" for v in (1 + i, 2 + i, 10.5, 8)))
    return "\n".join(rows) + "\n"


def make_got10k_seq(
    root: Path, name: str, n: int = 6, absent: frozenset[int] | set[int] = frozenset()
) -> Path:
    seq = root / name
    write_frames(seq, n)
    (seq / "groundtruth.txt").write_text(gt_lines(n, absent))
    (seq / "absence.label").write_text("".join("1\n" if i in absent else "0\n" for i in range(n)))
    (seq / "meta_info.ini").write_text("[METAINFO]\nobject_class: person\nresolution: 32x24\n")
    return seq


def test_got10k_sequence_reads_boxes_absence_meta_and_frames(tmp_path: Path) -> None:
    seq_dir = make_got10k_seq(tmp_path, "walk", n=6, absent={0, 3})
    seq = load_got10k_sequence(seq_dir)
    assert seq.name == "walk" and len(seq) == 6
    assert seq.absent.tolist() == [True, False, False, True, False, False]
    assert np.isnan(seq.boxes[3]).all()
    np.testing.assert_allclose(seq.boxes[1], [2, 3, 10.5, 8])
    assert seq.meta["object_class"] == "person" and seq.meta["resolution"] == "32x24"
    assert seq.first_present() == 1
    frame = seq.read_frame(4)
    assert frame.dtype == np.uint8 and frame.shape == (24, 32, 3)
    assert tuple(frame[0, 0]) == (4, 251, 7)
    with pytest.raises(ValueError):
        seq.boxes[0, 0] = 5.0  # shared sequences are read-only


def test_head_keeps_the_first_frames(tmp_path: Path) -> None:
    seq = load_got10k_sequence(make_got10k_seq(tmp_path, "s", n=6))
    short = seq.head(3)
    assert len(short) == 3 and short.frame_paths == seq.frame_paths[:3]
    np.testing.assert_array_equal(short.boxes, seq.boxes[:3])


def test_load_got10k_follows_list_txt_order_and_filters_names(tmp_path: Path) -> None:
    for name in ("b", "a", "c"):
        make_got10k_seq(tmp_path, name)
    (tmp_path / "list.txt").write_text("c\na\n")
    assert [s.name for s in load_got10k(tmp_path)] == ["c", "a"]
    assert [s.name for s in load_got10k(tmp_path, names=["a"])] == ["a"]
    with pytest.raises(DatasetError, match="no sequence named zzz"):
        load_got10k(tmp_path, names=["zzz"])


def test_without_list_txt_every_folder_with_groundtruth_is_a_sequence(tmp_path: Path) -> None:
    for name in ("b", "a"):
        make_got10k_seq(tmp_path, name)
    (tmp_path / "notes").mkdir()
    assert [s.name for s in load_got10k(tmp_path)] == ["a", "b"]


def test_list_txt_naming_a_missing_folder_names_the_line(tmp_path: Path) -> None:
    make_got10k_seq(tmp_path, "a")
    (tmp_path / "list.txt").write_text("a\nghost\n")
    with pytest.raises(DatasetError, match=r"list\.txt:2: .*ghost"):
        load_got10k(tmp_path)


def test_missing_frame_is_named(tmp_path: Path) -> None:
    seq = make_got10k_seq(tmp_path, "s", n=6)
    (seq / "00000004.png").unlink()
    with pytest.raises(DatasetError, match=r"00000004\.png: missing frame"):
        load_got10k_sequence(seq)


def test_groundtruth_line_count_mismatch_names_the_file(tmp_path: Path) -> None:
    seq = make_got10k_seq(tmp_path, "s", n=6)
    (seq / "groundtruth.txt").write_text(gt_lines(5))
    (seq / "absence.label").unlink()
    with pytest.raises(DatasetError, match=r"groundtruth\.txt: 5 ground-truth lines but 6 frames"):
        load_got10k_sequence(seq)


@pytest.mark.parametrize(
    ("bad_line", "message"),
    [
        ("1,2,three,4", r"groundtruth\.txt:3: unparsable number"),
        ("1,2,3", r"groundtruth\.txt:3: expected 4 numbers"),
        ("1,2,-3,4", r"groundtruth\.txt:3: negative width or height"),
        ("1,NaN,3,4", r"groundtruth\.txt:3: partly NaN"),
        ("", r"groundtruth\.txt:3: expected 4 numbers"),
    ],
)
def test_bad_groundtruth_lines_name_file_and_line(tmp_path: Path, bad_line: str, message: str) -> None:
    seq = make_got10k_seq(tmp_path, "s", n=6)
    lines = gt_lines(6).splitlines()
    lines[2] = bad_line
    (seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    (seq / "absence.label").unlink()
    with pytest.raises(DatasetError, match=message):
        load_got10k_sequence(seq)


def test_absence_label_must_agree_with_nan_rows(tmp_path: Path) -> None:
    seq = make_got10k_seq(tmp_path, "s", n=6, absent={3})
    (seq / "absence.label").write_text("0\n0\n0\n0\n0\n0\n")
    with pytest.raises(
        DatasetError, match=r"absence\.label:4: label says present but groundtruth line 4 has NaN"
    ):
        load_got10k_sequence(seq)
    (seq / "absence.label").write_text("0\n1\n0\n1\n0\n0\n")
    with pytest.raises(DatasetError, match=r"absence\.label:2: label says absent"):
        load_got10k_sequence(seq)


def test_unreadable_frame_is_named_when_read(tmp_path: Path) -> None:
    seq_dir = make_got10k_seq(tmp_path, "s", n=3)
    (seq_dir / "00000002.png").write_bytes(b"not an image")
    seq = load_got10k_sequence(seq_dir)
    with pytest.raises(DatasetError, match=r"00000002\.png: cannot read image"):
        seq.read_frame(1)


def test_sequence_rejects_mismatched_arrays() -> None:
    with pytest.raises(DatasetError, match="boxes shape"):
        Sequence("x", (Path("a.png"),), np.zeros((2, 4)), np.zeros(1, bool))


@pytest.mark.parametrize("sep", [",", "\t", " "])
def test_otb_layout_with_any_separator(tmp_path: Path, sep: str) -> None:
    write_frames(tmp_path / "Bolt" / "img", 5, digits=4)
    (tmp_path / "Bolt" / "groundtruth_rect.txt").write_text(gt_lines(5, sep=sep))
    [seq] = load_otb(tmp_path)
    assert seq.name == "Bolt" and len(seq) == 5
    np.testing.assert_allclose(seq.boxes[4], [5, 6, 10.5, 8])
    assert seq.frame_paths[0].name == "0001.png"


def test_otb_two_target_sequences_become_two_sequences(tmp_path: Path) -> None:
    write_frames(tmp_path / "Jogging" / "img", 4, digits=4)
    (tmp_path / "Jogging" / "groundtruth_rect.1.txt").write_text(gt_lines(4))
    (tmp_path / "Jogging" / "groundtruth_rect.2.txt").write_text(gt_lines(4, sep="\t"))
    assert [s.name for s in load_otb(tmp_path)] == ["Jogging-1", "Jogging-2"]


def make_uav123(root: Path) -> None:
    write_frames(root / "data_seq" / "UAV123" / "car1", 5, digits=6)
    write_frames(root / "data_seq" / "UAV123" / "bird1", 10, digits=6)
    anno = root / "anno" / "UAV123"
    anno.mkdir(parents=True)
    (anno / "car1.txt").write_text(gt_lines(5, absent={2}))
    (anno / "bird1_2.txt").write_text(gt_lines(4))
    table = {"UAV123": {"bird1_2": {"start_frame": 6, "end_frame": 9, "folder_name": "bird1"}}}
    (root / "uav123.json").write_text(json.dumps(table))


def test_uav123_layout_with_split_sequences(tmp_path: Path) -> None:
    make_uav123(tmp_path)
    seqs = {s.name: s for s in load_uav123(tmp_path)}
    assert sorted(seqs) == ["bird1_2", "car1"]
    assert seqs["car1"].absent.tolist() == [False, False, True, False, False]
    assert [p.name for p in seqs["bird1_2"].frame_paths] == [
        "000006.png",
        "000007.png",
        "000008.png",
        "000009.png",
    ]
    assert tuple(seqs["bird1_2"].read_frame(0)[0, 0]) == (5, 250, 7)


def test_uav123_split_sequence_without_ranges_is_an_error(tmp_path: Path) -> None:
    write_frames(tmp_path / "data_seq" / "UAV123" / "bird1", 10, digits=6)
    (tmp_path / "anno" / "UAV123").mkdir(parents=True)
    (tmp_path / "anno" / "UAV123" / "bird1_9.txt").write_text(gt_lines(4))
    with pytest.raises(DatasetError, match=r"bird1_9\.txt: split sequence bird1_9 needs its frame range"):
        load_uav123(tmp_path)


def test_open_dataset_detects_each_layout(tmp_path: Path) -> None:
    got = tmp_path / "got"
    make_got10k_seq(got, "a")
    otb = tmp_path / "otb"
    write_frames(otb / "Bolt" / "img", 3, digits=4)
    (otb / "Bolt" / "groundtruth_rect.txt").write_text(gt_lines(3))
    uav = tmp_path / "uav"
    make_uav123(uav)
    assert detect_layout(got) == "got10k" and [s.name for s in open_dataset(got)] == ["a"]
    assert detect_layout(got / "a") == "got10k-seq" and [s.name for s in open_dataset(got / "a")] == ["a"]
    assert detect_layout(otb) == "otb" and [s.name for s in open_dataset(otb)] == ["Bolt"]
    assert detect_layout(uav) == "uav123" and len(open_dataset(uav, ["car1"])) == 1
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="unknown dataset layout"):
        open_dataset(tmp_path / "empty")
    with pytest.raises(DatasetError, match="does not exist"):
        open_dataset(tmp_path / "nowhere")


def test_shared_clips_load_cleanly() -> None:
    root = shared_path("data", "sot")
    seqs = open_dataset(root)
    names = [line.strip() for line in (root / "list.txt").read_text().splitlines() if line.strip()]
    assert [s.name for s in seqs] == names
    for seq in seqs:
        assert len(seq) == len(seq.boxes) > 1
        assert not np.isnan(seq.boxes[seq.first_present()]).any()
    first = seqs[0].read_frame(0)
    w, h = (int(v) for v in seqs[0].meta["resolution"].split("x"))
    assert first.shape == (h, w, 3)
