"""The robust protocol (tracker/robust/): starts exactly as specified, a bootstrap that is 0 against
itself, a cache that is re-used, one-line exit-2 errors, and a real run on a shared clip."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from tests.conftest import shared_path
from tracker import metrics
from tracker.datasets import Sequence, load_got10k, load_got10k_sequence
from tracker.robust import (
    PRESETS,
    paired_bootstrap,
    parse_spec,
    parse_variants,
    run_protocol,
    start_of,
    video_counts,
)
from tracker.robust.specs import SpecError
from tracker.robust.variants import VariantError, parse_variant

W, H = 64, 48


def fake_sequence(n: int, boxes: list[tuple[float, float, float, float]] | None = None,
                  absent: set[int] | None = None) -> Sequence:
    """A sequence whose frames are never read (start_of needs only the annotations)."""
    absent = absent or set()
    rows = [(np.nan,) * 4 if i in absent else (boxes[i] if boxes else (10.0, 12.0, 20.0, 10.0)) for i in range(n)]
    return Sequence("fake", tuple(Path(f"{i:08d}.jpg") for i in range(n)), np.array(rows),
                    np.array([i in absent for i in range(n)]))


def make_clips(root: Path, names: dict[str, int]) -> list[Sequence]:
    """Small GOT-10k clips on disk: a bright square drifting over a dark textured background."""
    rng = np.random.default_rng(3)
    for name, n in names.items():
        seq = root / name
        seq.mkdir(parents=True)
        gt = []
        for i in range(n):
            frame = rng.integers(0, 60, size=(H, W, 3), dtype=np.uint8)
            x, y = 8 + i, 10 + (i % 3)
            frame[y : y + 14, x : x + 16] = (40, 200, 240)
            cv2.imwrite(str(seq / f"{i + 1:08d}.png"), frame)
            gt.append(f"{x},{y},16,14")
        (seq / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return load_got10k(root)


def test_presets_hold_the_runs_the_issue_names() -> None:
    assert len(parse_variants("robust")) == 15  # as-is + 8 shifts + 4 scales + 2 TRE
    assert [v.name for v in parse_variants("quick")] == [
        "as-is", "shift-r", "shift-u", "scale-0.9", "scale-1.1", "tre-1/3", "tre-2/3"
    ]
    assert [v.name for v in parse_variants("as-is,sre")][1:] == list(PRESETS["sre"])
    assert [v.name for v in parse_variants("quick,as-is,tre-1/3")] == [v.name for v in parse_variants("quick")]


def test_sre_boxes_are_shifted_by_a_tenth_and_scaled_about_the_centre() -> None:
    seq = fake_sequence(30)  # gt (10, 12, 20, 10): w 20 -> 2 px, h 10 -> 1 px
    size = (W, H)

    def box(name: str) -> tuple[float, ...]:
        s = start_of(parse_variant(name), seq, size)
        assert s is not None and s.index == 0
        return tuple(round(v, 9) for v in s.box)

    assert box("as-is") == (10, 12, 20, 10)
    assert box("shift-r") == (12, 12, 20, 10)
    assert box("shift-l") == (8, 12, 20, 10)
    assert box("shift-u") == (10, 11, 20, 10)  # up is towards y = 0
    assert box("shift-d") == (10, 13, 20, 10)
    assert box("shift-ul") == (8, 11, 20, 10)
    assert box("shift-ur") == (12, 11, 20, 10)
    assert box("shift-dl") == (8, 13, 20, 10)
    assert box("shift-dr") == (12, 13, 20, 10)
    assert box("scale-0.8") == (12, 13, 16, 8)  # centre (20, 17) kept
    assert box("scale-1.2") == (8, 11, 24, 12)
    assert box("scale-0.9") == (11, 12.5, 18, 9)
    assert box("scale-1.1") == (9, 11.5, 22, 11)


def test_sre_boxes_are_clipped_to_the_frame_but_as_is_is_the_ground_truth() -> None:
    seq = fake_sequence(10, boxes=[(-4.0, 40.0, 20.0, 10.0)] * 10)  # sticks out left and below (H = 48)
    as_is = start_of(parse_variant("as-is"), seq, (W, H))
    assert as_is is not None and as_is.box == (-4.0, 40.0, 20.0, 10.0)
    grown = start_of(parse_variant("scale-1.2"), seq, (W, H))
    assert grown is not None
    x, y, w, h = grown.box
    assert (x, y) == (0.0, 39.0) and x + w == pytest.approx(18.0) and y + h == H


def test_tre_starts_on_the_first_present_frame_at_or_after_its_point() -> None:
    seq = fake_sequence(30, absent={0, 1, 10, 11, 12})
    one_third = start_of(parse_variant("tre-1/3"), seq, (W, H))
    two_thirds = start_of(parse_variant("tre-2/3"), seq, (W, H))
    assert one_third is not None and one_third.index == 13  # 30 // 3 = 10, absent to 12
    assert two_thirds is not None and two_thirds.index == 20
    assert one_third.box == (10.0, 12.0, 20.0, 10.0)
    assert start_of(parse_variant("as-is"), seq, (W, H)).index == 2  # type: ignore[union-attr]
    # nothing present (with a frame after it) from 2/3 on: the variant does not apply to the clip
    assert start_of(parse_variant("tre-2/3"), fake_sequence(30, absent=set(range(20, 29))), (W, H)) is None


@pytest.mark.parametrize("bad", ["shift-x", "scale-9", "tre-3/3", "tre-0/2", "fancy"])
def test_bad_variant_names_say_what_is_valid(bad: str) -> None:
    with pytest.raises(VariantError, match="variant|scale|tre"):
        parse_variants(f"as-is,{bad}")


def test_specs_carry_overrides_and_the_global_set_sits_under_them() -> None:
    spec = parse_spec("bobby2:anchor_slots=1:xi=0", {"xi": 5, "presence_threshold": 0.4})
    assert spec.label == "bobby2:anchor_slots=1:xi=0" and spec.name == "bobby2"
    assert spec.params == {"anchor_slots": 1, "xi": 0, "presence_threshold": 0.4}
    assert parse_spec("nano").params == {}
    with pytest.raises(SpecError, match="only the bobby2 names"):
        parse_spec("kcf:xi=0")
    with pytest.raises(SpecError, match="xi"):
        parse_spec("bobby2:xi=-1")
    with pytest.raises(SpecError, match="unknown tracker"):
        parse_spec("bobby3")


def test_a_spec_can_name_its_own_export_and_the_cache_keys_on_its_files(tmp_path: Path) -> None:
    """``bobby2:model=<stem>`` runs another export beside the shipped one in the same protocol run (a
    checkpoint against the shipped model, paired): the stem keeps its case, int8 adds -int8, a missing
    file is named, and the run's key changes with the export's files."""
    import shutil

    from tracker.bobby2 import model_stem
    from tracker.robust.cache import tracker_fingerprint
    from tracker.robust.specs import BuildConfig

    shipped = model_stem("bobby2")
    stem = tmp_path / "Copy" / "bobby2_pi"
    stem.parent.mkdir()
    for suffix in (".exemplar.onnx", ".track.onnx", ".wide.onnx", "-int8.exemplar.onnx", "-int8.track.onnx", "-int8.wide.onnx"):
        shutil.copy(shipped.with_name(shipped.name + suffix), stem.with_name(stem.name + suffix))
    spec = parse_spec(f"bobby2:model={stem}:xi=5")
    assert spec.model == stem and spec.params == {"xi": 5} and spec.label == f"bobby2:model={stem}:xi=5"
    assert parse_spec(f"bobby2-int8:model={stem}").model == stem
    same = tracker_fingerprint(parse_spec(f"bobby2:model={stem}"), BuildConfig())
    assert same == tracker_fingerprint(parse_spec(f"bobby2:model={stem}"), BuildConfig())
    stem.with_name(stem.name + ".wide.onnx").write_bytes(b"other")
    assert tracker_fingerprint(parse_spec(f"bobby2:model={stem}"), BuildConfig()) != same
    tracker = parse_spec(f"bobby2-int8:model={stem}").build()
    assert Path(tracker.track_path).name == "bobby2_pi-int8.track.onnx"  # type: ignore[attr-defined]
    with pytest.raises(SpecError, match="missing"):
        parse_spec(f"bobby2:model={tmp_path / 'nowhere'}")
    with pytest.raises(SpecError, match="model=<stem> is for"):
        parse_spec(f"nano:model={stem}")


def test_frames_on_the_wrong_object_are_counted_per_video() -> None:
    from tracker.robust.report import RunScore, summarize_tracker, wrong_frames

    # 6 present frames: on the target, off it while "present" (twice: one IoU 0, one NaN box), off it
    # and called absent, on it and called absent, on it.
    fs = metrics.FrameScores(np.array([0.7, 0.0, np.nan, 0.0, 0.4, 0.6]), np.zeros(6),
                             np.array([True, True, True, False, False, True]), np.zeros(0, bool))
    assert wrong_frames(fs) == 2
    clean = metrics.FrameScores(np.array([0.7, 0.5]), np.zeros(2), np.array([True, True]), np.zeros(0, bool))

    def run(video: str, scores: metrics.FrameScores) -> tuple[RunScore, metrics.FrameScores, np.ndarray]:
        return RunScore(video, "as-is", 0, (0.0, 0.0, 1.0, 1.0), metrics.summarize(scores), False), scores, np.zeros(1)

    t = summarize_tracker("x", [run("a", fs), run("a", fs), run("b", clean)], ["a", "b"])
    assert t.video("a").wrong_frames == 4 and t.video("b").wrong_frames == 0
    assert t.pooled.wrong_lock == pytest.approx(4 / 14)  # the pooled "wrong" column counts the same frames


def test_bootstrap_of_a_tracker_against_itself_is_exactly_zero() -> None:
    rng = np.random.default_rng(1)

    def scores(n: int) -> metrics.FrameScores:
        ious = rng.uniform(0, 1, n)
        return metrics.FrameScores(ious, rng.uniform(0, 30, n), rng.uniform(0, 1, n) > 0.2, rng.uniform(0, 1, 5) > 0.5)

    counts = video_counts({f"v{i}": [scores(40 + i), scores(20)] for i in range(6)})
    same = paired_bootstrap(counts, counts, tracker="a", baseline="a")
    for i in same.intervals:
        assert (i.delta, i.low, i.high) == (0.0, 0.0, 0.0), i
    other = video_counts({f"v{i}": [scores(40 + i), scores(20)] for i in range(6)})
    diff = paired_bootstrap(other, counts)
    assert any(i.low < i.high for i in diff.intervals)
    again = paired_bootstrap(other, counts)
    assert diff == again  # fixed seed: the same intervals every time


def test_protocol_caches_runs_and_a_rerun_computes_none(tmp_path: Path) -> None:
    clips = make_clips(tmp_path / "data", {"a": 12, "b": 9, "c": 15})
    cache = tmp_path / "cache"
    first = run_protocol(["null", "kcf"], clips, variants="quick", baseline="null", cache_dir=cache)
    assert first.runs_due == 2 * 3 * 7 and first.runs_computed == first.runs_due and first.runs_cached == 0
    second = run_protocol(["null", "kcf"], clips, variants="quick", baseline="null", cache_dir=cache)
    assert second.runs_computed == 0 and second.runs_cached == second.runs_due
    assert second.tracker("kcf").pooled == first.tracker("kcf").pooled
    assert second.as_dict()["comparisons"] == first.as_dict()["comparisons"]  # (NaN TNR: no absent frames)
    # one more variant: only its runs are computed
    third = run_protocol(["null", "kcf"], clips, variants="quick,scale-1.2", cache_dir=cache)
    assert third.runs_computed == 2 * 3 and third.runs_cached == second.runs_due
    # per-video rows: mean, min, max over the runs, and the as-is run is plain eval's
    row = first.tracker("null").video("c")
    assert row.runs == 7 and row.ao_min <= row.ao_mean <= row.ao_max
    as_is = next(r for r in first.tracker("null").runs if r.video == "c" and r.variant == "as-is")
    assert as_is.start == 0 and as_is.box == (8.0, 10.0, 16.0, 14.0)


def test_workers_give_the_same_runs_as_one_process(tmp_path: Path) -> None:
    clips = make_clips(tmp_path / "data", {"a": 10, "b": 8})
    one = run_protocol(["kcf"], clips, variants="as-is,shift-r,tre-1/3", use_cache=False)
    two = run_protocol(["kcf"], clips, variants="as-is,shift-r,tre-1/3", use_cache=False, workers=2)
    assert [r.summary for r in one.tracker("kcf").runs] == [r.summary for r in two.tracker("kcf").runs]
    assert two.cache_dir is None


def test_robust_eval_command_prints_tables_and_writes_report_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    make_clips(tmp_path / "data", {"a": 12, "b": 9})
    report = tmp_path / "out" / "robust.json"
    argv = ["eval", "--dataset", str(tmp_path / "data"), "--robust", "--variants", "as-is,shift-r,tre-1/3",
            "--trackers", "null,kcf", "--baseline", "null", "--report", str(report), "--cache", str(tmp_path / "c"),
            "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "AO per video" in out and "minus null" in out and "runs: 12 due, 0 from cache" in out
    assert "present frames called absent (1 - TPR)" in out and "present on the wrong object (IoU 0)" in out
    data = json.loads(report.read_text())
    for label in ("null", "kcf"):  # the JSON's per-video wrong frames add up to the pooled wrong share
        t = data["trackers"][label]
        present = t["frames"] - t["absent_frames"]
        assert sum(v["wrong_frames"] for v in t["videos"].values()) == round(t["wrong_lock"] * present)
    # null says "absent" on every frame with the init box held: lost + unsure is all of 1 - TPR
    null = data["trackers"]["null"]
    assert null["gone_lost"] + null["gone_unsure"] == pytest.approx(1.0 - null["TPR"])
    assert data["comparisons"]["kcf"]["AO"]["low"] <= data["comparisons"]["kcf"]["AO"]["high"]
    assert set(data["trackers"]["kcf"]["videos"]) == {"a", "b"}
    assert (tmp_path / "out" / "robust.runs.png").stat().st_size > 10_000
    assert main(argv) == 0
    assert "runs: 12 due, 12 from cache, 0 computed" in capsys.readouterr().out


def test_gone_while_there_splits_one_minus_tpr_by_where_the_box_was() -> None:
    from tracker.robust.report import gone_while_there

    fs = metrics.FrameScores(
        ious=np.array([0.8, 0.0, 0.3, 0.0, 0.6]),
        errors=np.zeros(5),
        said_present_on_present=np.array([True, False, False, True, True]),
        said_present_on_absent=np.zeros(0, bool),
    )
    lost, unsure = gone_while_there([fs])
    assert (lost, unsure) == (pytest.approx(1 / 5), pytest.approx(1 / 5))  # frame 2 off the target, frame 3 on it
    assert all(np.isnan(v) for v in gone_while_there([]))


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--robust", "--variants", "quick,shift-x"], "argument --variants: unknown variant 'shift-x'"),
        (["--robust", "--trackers", "bobby2:nope=1"], "argument --trackers:"),
        (["--robust", "--trackers", "kcf:xi=0"], "argument --trackers:"),
        (["--robust", "--trackers", "null,kcf", "--baseline", "nano"], "--baseline 'nano'"),
        (["--workers", "2"], "--workers needs --robust"),
    ],
)
def test_bad_robust_input_exits_2_with_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], named: str
) -> None:
    make_clips(tmp_path / "data", {"a": 6})
    argv = ["eval", "--dataset", str(tmp_path / "data"), "--report", str(tmp_path / "r.json"), "--no-progress", *extra]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own checks exit; the later ones return
        code = exc.code  # type: ignore[assignment]
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert named in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_robust_protocol_on_a_shared_clip_with_the_real_peers(tmp_path: Path) -> None:
    shared_path("peers", "nanotrack", "v2")
    seq = load_got10k_sequence(shared_path("data", "sot", "person12_1")).head(40)
    report = run_protocol(["nano", "vittrack"], [seq], variants="quick", baseline="nano", cache_dir=tmp_path)
    nano, vit = report.tracker("nano"), report.tracker("vittrack")
    assert len(nano.runs) == 7 and nano.pooled.AO > 0.4 and vit.pooled.AO > 0.4
    tre = next(r for r in nano.runs if r.variant == "tre-2/3")
    assert tre.start == 26 and tre.summary.frames == 13  # 40 * 2 // 3, every frame present
    assert report.comparison("vittrack").videos == 1


def test_the_as_is_run_is_plain_evals_run_and_a_changed_clip_is_recomputed(tmp_path: Path) -> None:
    import functools

    from tracker.evaluation import evaluate
    from tracker.registry import build_tracker

    clips = make_clips(tmp_path / "data", {"a": 12, "b": 9})
    report = run_protocol(["kcf"], clips, variants="as-is,shift-r", cache_dir=tmp_path / "c")
    plain = evaluate(functools.partial(build_tracker, "kcf"), clips, name="kcf", progress=False)
    for seq in clips:
        as_is = next(r for r in report.tracker("kcf").runs if r.video == seq.name and r.variant == "as-is")
        assert abs(as_is.summary.AO - plain["sequences"][seq.name]["AO"]) < 1e-12
    gt = tmp_path / "data" / "b" / "groundtruth.txt"
    gt.write_text(gt.read_text().replace("8,10,16,14", "9,10,16,14", 1))  # one box of clip b edited
    again = run_protocol(["kcf"], load_got10k(tmp_path / "data"), variants="as-is,shift-r", cache_dir=tmp_path / "c")
    assert again.runs_computed == 2 and again.runs_cached == 2  # b's two runs only


def test_split_aerial_keeps_the_aerial_test_videos_only() -> None:
    from tracker.eval_cli import in_split
    from tracker.training.split import AERIAL_TEST_VIDEOS

    name = sorted(AERIAL_TEST_VIDEOS)[0]
    seqs = [fake_sequence(3), Sequence(name, (Path("1.jpg"),), np.zeros((1, 4)), np.zeros(1, bool))]
    assert [s.name for s in in_split(seqs, "aerial")] == [name]


def test_split_judges_a_copy_by_the_clip_it_was_made_from() -> None:
    """A cut-away or pan-away copy of a test video is test data: `--split dev` must drop it."""
    from tracker.eval_cli import in_split
    from tracker.training.split import AERIAL_TEST_VIDEOS

    test_clip = sorted(AERIAL_TEST_VIDEOS)[0]
    frame, box, gone = (Path("1.jpg"),), np.zeros((1, 4)), np.zeros(1, bool)
    seqs = [
        Sequence("person12_1_pan", frame, box, gone, {"testset_clip": "person12_1"}),
        Sequence(test_clip + "_pan", frame, box, gone, {"testset_clip": test_clip}),
        Sequence(test_clip + "_cut", frame, box, gone, {"testset_clip": test_clip}),
    ]
    assert [s.name for s in in_split(seqs, "dev")] == ["person12_1_pan"]
    assert [s.name for s in in_split(seqs, "aerial")] == [test_clip + "_pan", test_clip + "_cut"]
    assert [s.name for s in in_split(seqs, "validation")] == ["person12_1_pan"]  # a validation clip's copy
