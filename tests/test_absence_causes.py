"""Why bobby2 calls a present target absent (tracker/absence_causes.py) and the runtime hooks it reads:
`last_refusal`, `normal_side`, `objectness_at`."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import shared_path

from tracker.absence_causes import AbsenceCauses, cause_of, count_run, format_table, main
from tracker.bobby2 import build_bobby2
from tracker.datasets import load_got10k_sequence
from tracker.robust.variants import parse_variant, start_of


def test_each_gate_reason_has_its_cause() -> None:
    assert cause_of("implausible: 62 px from the predicted position, reach 30 px after 20 lost frames", True) == "refused_motion"
    assert cause_of("colours of the surround, not the target", True) == "refused_colour"
    assert cause_of("wide look: colours of the surround, not the target", False) == "refused_colour"
    assert cause_of("appearance: similarity 0.400 to the target's views < bar 0.600 (12 samples)", True) == "refused_appearance"
    assert cause_of("patches: nearer the surround seen while tracking than the target", True) == "refused_patches"
    assert cause_of("patches: box nearer the surround for 5 frames", True) == "refused_patches"
    assert cause_of("confirming 1/3", True) == "confirming"
    assert cause_of("seen in a wide window: looking closer", False) == "confirming"
    assert cause_of("", True) == "unseen"
    assert cause_of("", False) == "elsewhere"
    with pytest.raises(ValueError, match="unknown re-lock reason"):
        cause_of("a reason nobody wrote", True)


def test_counts_add_and_print() -> None:
    a = AbsenceCauses("a", runs=1, present=100, absent_called=10, refused_motion=2, unseen=3, elsewhere=5, findable=6)
    b = AbsenceCauses("b", runs=2, present=50, absent_called=5, confirming=5, findable=1)
    total = a + b
    assert total == AbsenceCauses("all", runs=3, present=150, absent_called=15, refused_motion=2, confirming=5,
                                  unseen=3, elsewhere=5, findable=7)
    assert total.tpr == pytest.approx(0.9)
    assert a + AbsenceCauses("a") == a  # summing a video's runs keeps its name
    last = format_table([a, b, AbsenceCauses("c", runs=1, present=9)]).splitlines()
    assert not any(line.startswith("c ") for line in last)  # a video with nothing called absent is left out
    assert last[-2].split() == ["all", "4", "159", "15", "2", "0", "0", "0", "5", "3", "5", "7", "0.906"]


def test_a_fast_small_target_lost_on_real_footage() -> None:
    """uav123_wakeboard3 with the first box 10 % large (the robust protocol's scale-1.1): the rider turns
    and accelerates to 12 px a frame at frame 52, the wide look's detection fails the colour check, and
    the window stays behind while the rider moves on; later a detection is refused as too far away."""
    clip = load_got10k_sequence(shared_path("data", "sot_more", "uav123_wakeboard3")).head(100)
    first = clip.read_frame(0)
    start = start_of(parse_variant("scale-1.1"), clip, (first.shape[1], first.shape[0]))
    counts = count_run(build_bobby2("bobby2"), clip, start.index, start.box)
    assert counts.present == 99
    assert 30 <= counts.absent_called <= 60  # locked for about 50 frames, then lost
    assert counts.refused_colour >= 1 and counts.refused_motion >= 1
    assert counts.elsewhere > counts.absent_called / 2  # mostly the window was not on the rider
    causes = (counts.refused_motion + counts.refused_colour + counts.refused_appearance + counts.refused_patches
              + counts.confirming + counts.unseen + counts.elsewhere)
    assert causes == counts.absent_called  # every absent frame has exactly one cause
    assert 0 < counts.findable <= counts.absent_called


def test_the_oracle_look_changes_nothing_the_tracker_does() -> None:
    """`objectness_at` cuts into the search crop's buffer; the next update cuts it anew, so tracking
    with oracle looks between frames gives the same boxes as without."""
    clip = load_got10k_sequence(shared_path("data", "sot", "person12_1")).head(25)
    box = tuple(float(v) for v in clip.boxes[0])
    plain, probed = build_bobby2("bobby2"), build_bobby2("bobby2")
    plain.init(clip.read_frame(0), box)
    probed.init(clip.read_frame(0), box)
    for f in range(1, len(clip)):
        frame = clip.read_frame(f)
        a = plain.update(frame)
        b = probed.update(frame)
        assert a == b
        gx, gy = float(clip.boxes[f][0] + clip.boxes[f][2] / 2), float(clip.boxes[f][1] + clip.boxes[f][3] / 2)
        on = probed.objectness_at(frame, (gx, gy), probed.normal_side)
        off = probed.objectness_at(frame, (5.0, 5.0), probed.normal_side)
        assert 0.0 <= off < 0.5 <= on <= 1.0  # the person is found where they are, not in a corner
    assert probed.last_refusal == ""


def test_cli_refuses_bad_input_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["--dataset", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("absence_causes:")
    assert main(["--dataset", str(shared_path("data", "sot")), "--variants", "sideways"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "variant" in err[0]
