"""The identity check (tracker/bobby2/identity.py): is the tracked box still the operator's target?

Its reference and bar on made-up features, the tracker's params, and two real dev clips with the
shipped model: group1_1's pan copy, where the box moves onto another walker as the target leaves the
view (let go with the check), and wakeboard7, whose rider grows from 4 to 18 px (the check must not
end that track)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from tracker.bobby2.identity import QUANTILE, IdentityCheck, cosine, pooled_core
from tracker.bobby2.params import Bobby2Params, Bobby2ParamsError
from tracker.datasets import load_got10k_sequence
from tracker.panaway import PanPlan
from tracker.registry import build_tracker
from tracker.robust.protocol import plan_starts
from tracker.robust.variants import parse_variant
from tracker.testset import build_testset
from tracker.trace import FrameTrace, trace_run


def _map(centre: np.ndarray, ring: float) -> np.ndarray:
    """A [1, C, 8, 8] feature map: `centre` (C,) in the central 4x4, `ring` everywhere else."""
    f = np.full((1, centre.size, 8, 8), ring, np.float32)
    f[0, :, 2:6, 2:6] = centre[:, None, None]
    return f


def test_pooled_core_is_the_central_half_only() -> None:
    centre = np.arange(1.0, 5.0, dtype=np.float32)
    core = pooled_core(_map(centre, ring=100.0))
    assert core.shape == (4,)
    np.testing.assert_allclose(core, centre)
    assert cosine(core, -core) == pytest.approx(-1.0)
    assert cosine(core, np.zeros(4)) == 0.0


def test_bar_follows_the_history_and_doubts_what_is_unlike_the_operator() -> None:
    rng = np.random.default_rng(0)
    target = rng.normal(size=16).astype(np.float32)
    other = rng.normal(size=16).astype(np.float32)
    check = IdentityCheck(ratio=0.9)
    jittered = [_map(target + 0.2 * rng.normal(size=16).astype(np.float32), 0.0) for _ in range(8)]
    check.reset(_map(target, ring=5.0), jittered)  # the ring is context: it must not count
    sims = [cosine(pooled_core(v), target) for v in jittered]
    assert check.bar() == pytest.approx(0.9 * float(np.quantile(sims, QUANTILE)))
    assert not check.doubts(_map(target, ring=-5.0))
    assert check.doubts(_map(other, ring=5.0))
    # the tracker remembers only boxes it tracked confidently; remembered, a lower cosine lowers the bar
    bar = check.bar()
    check.remember()
    assert check.bar() < bar
    check.reset(_map(target, 5.0), jittered)
    check.remember()  # nothing judged since reset: nothing to remember
    assert check.bar() == pytest.approx(bar)
    with pytest.raises(RuntimeError, match="before reset"):
        IdentityCheck(0.9).similarity(_map(target, 0.0))


def test_a_slow_change_is_not_doubted_a_sudden_one_is() -> None:
    """With `recent`, a box below the bar is doubted only if it is unlike the last remembered box too."""
    rng = np.random.default_rng(1)
    target = rng.normal(size=16).astype(np.float32)
    grown = target + 1.5 * rng.normal(size=16).astype(np.float32)  # far from the operator's view
    check = IdentityCheck(ratio=0.9, recent=0.9)
    check.reset(_map(target, 0.0), [_map(target + 0.1 * rng.normal(size=16).astype(np.float32), 0.0) for _ in range(8)])
    assert cosine(grown, target) < check.bar()
    assert check.doubts(_map(grown, 0.0))  # sudden: unlike the operator's view and the last remembered box
    below = []
    for k in range(1, 11):  # the same change, a tenth at a time, each step remembered as tracked
        assert not check.doubts(_map(target + (k / 10.0) * (grown - target), 0.0)), k
        below.append(check.last is not None and check.last < check.bar())
        check.remember()
    assert any(below)  # the bar alone would have doubted it: the last remembered box kept it


def test_identity_params_are_checked() -> None:
    assert build_tracker("bobby2").identity is not None  # on by default
    assert build_tracker("bobby2", bobby2_params={"id_check": 0.0}).identity is None
    assert build_tracker("bobby2", bobby2_params={"patch_check": False}).identity is None
    for key, value in (("id_check", -0.1), ("id_check", 1.5), ("id_every", 0), ("id_follow", -1), ("id_recent", 1.5)):
        with pytest.raises(Bobby2ParamsError, match=key):
            Bobby2Params(**{key: value})


#: The shipped identity settings: the tracker as built by default.
ON: dict[str, object] = {}


def _wrong(rows: list[FrameTrace]) -> int:
    """Frames the target is there and the tracker says present with its box on something else."""
    return sum(1 for r in rows if not r.absent and r.present and r.iou == 0.0)


def _with_and_without(clip_dir: Path, variant: str) -> tuple[list[FrameTrace], list[FrameTrace]]:
    clip = load_got10k_sequence(clip_dir)
    start = plan_starts([clip], (parse_variant(variant),))[0][clip.name][0]
    runs = []
    for params in ({"id_check": 0.0}, ON):
        tracker = build_tracker("bobby2", bobby2_params=params)
        runs.append(trace_run(tracker, clip, start.index, start.box))
    return runs[0], runs[1]


def test_box_moved_onto_another_walker_is_let_go(tmp_path: Path) -> None:
    """group1_1's pan copy: as the target walks out of view the box jumps to the next walker
    (IoU 0, objectness and patches as high as on the target) and stays there; the identity check
    ends that track within its drift frames."""
    out = tmp_path / "set"
    build_testset(shared_path("data", "sot"), out, ["group1_1", "group1_3"], pan=PanPlan(), progress=False)
    off, on = _with_and_without(out / "group1_1_pan", "as-is")
    assert _wrong(off) >= 150, _wrong(off)
    assert _wrong(on) <= 0.1 * _wrong(off), (_wrong(off), _wrong(on))


def test_growing_target_is_kept() -> None:
    """wakeboard7 with the first box 10 % up and left: the rider grows from 9 to 15 px wide in 8
    frames and its cosine with the operator's view falls 0.94 -> 0.80, below the bar; like the box
    remembered a few frames before it stays (0.90-0.98), so the track is not ended (with the bar
    alone it was, at frame 43, and the rider was lost for the rest of the clip)."""
    off, on = _with_and_without(shared_path("data", "sot") / "wakeboard7", "shift-ul")
    assert not any("operator's view" in r.refusal for r in on)
    assert sum(r.present for r in on) >= sum(r.present for r in off) - 2
