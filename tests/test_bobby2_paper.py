"""bobby2-paper (tracker/paper/): SiamFC plus the paper's buffer, objectness verdict and frame dropping.

The test the issue asked for: with β = 1, ξ = 0, the verdict off and no dropping, bobby2-paper's boxes
are `siamfc`'s on real clips (both backbones), so whatever the parts add or cost is measured against
SiamFC itself. The other tests pin the parts' mechanics on a real clip and the operator-facing errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import shared_path
from tracker import registry
from tracker.base import TrackerUnavailable
from tracker.datasets import load_got10k_sequence
from tracker.paper import HEAD_FILES, MODELS_DIR, PaperParams, PaperParamsError, build_paper, paper_params
from tracker.paper.objectness import FEATURES, ObjectnessHead
from tracker.siamfc import build_siamfc

SIAMFC_ITSELF = {"beta_max": 1, "xi": 0, "presence_threshold": 0.0, "refresh_obj_threshold": 0.0}
CLIPS = ("car16_1", "person12_1")
FRAMES = 30


def _run(tracker, seq, frames: int = FRAMES) -> np.ndarray:
    i = seq.first_present()
    tracker.init(seq.read_frame(i), tuple(float(v) for v in seq.boxes[i]))
    return np.array([tracker.update(seq.read_frame(j)).box for j in range(i + 1, min(i + 1 + frames, len(seq)))])


@pytest.mark.parametrize("peer,name", [("siamfc-fd30", "bobby2-paper-fd30"), ("siamfc", "bobby2-paper")])
def test_beta_1_without_the_parts_is_siamfc(peer: str, name: str) -> None:
    folder = shared_path("peers", "siamfc")
    for clip in CLIPS:
        seq = load_got10k_sequence(shared_path("data", "sot", clip))
        ref = _run(build_siamfc(peer, weights_dir=folder), seq)
        paper = registry.build_tracker(name, bobby2_params=SIAMFC_ITSELF)
        got = _run(paper, seq)
        assert np.abs(got - ref).max() <= 1.0, (clip, np.abs(got - ref).max())


def test_the_buffer_fills_its_rotating_slots_and_keeps_the_init_exemplar() -> None:
    shared_path("peers", "siamfc")
    seq = load_got10k_sequence(shared_path("data", "sot", "car16_1"))
    p = PaperParams(backbone="siamfc-fd30", beta=3, xi=4, presence_threshold=0.0, refresh_threshold=0.0)
    tracker = build_paper("bobby2-paper-fd30", params=p)
    i = seq.first_present()
    tracker.init(seq.read_frame(i), tuple(float(v) for v in seq.boxes[i]))
    assert tracker._kernels is not None
    first = tracker._kernels[0].copy()
    for j in range(1, 21):
        tracker.update(seq.read_frame(i + j))
    assert tracker.refreshes == 5 and tracker._filled == 3  # every 4th frame, slots 1, 2, 1, 2, 1
    assert np.array_equal(tracker._kernels[0], first)


def test_dropping_runs_no_network_on_every_eta_th_frame() -> None:
    shared_path("peers", "siamfc")
    seq = load_got10k_sequence(shared_path("data", "sot", "car16_1"))
    tracker = registry.build_tracker("bobby2-paper-fd30", bobby2_params={**SIAMFC_ITSELF, "eta": 3})
    i = seq.first_present()
    tracker.init(seq.read_frame(i), tuple(float(v) for v in seq.boxes[i]))
    dropped = []
    for j in range(1, 10):
        tracker.update(seq.read_frame(i + j))
        dropped.append("dropped" in tracker.last_timings)  # type: ignore[attr-defined]
    assert dropped == [j % 3 == 0 for j in range(1, 10)]


@pytest.mark.parametrize("backbone", sorted(HEAD_FILES))
def test_the_committed_heads_read_the_runtimes_features(backbone: str) -> None:
    head = ObjectnessHead(MODELS_DIR / HEAD_FILES[backbone])
    assert tuple(head.meta["features"]) == FEATURES and head.meta["backbone"] == backbone
    assert not set(head.meta["train"]["clips"]) & set(head.meta["validation"]["clips"])
    p = head(np.ones(len(FEATURES)))
    assert 0.0 <= p <= 1.0


def test_the_verdict_calls_a_spliced_in_other_scene_absent() -> None:
    """car16_1 tracked 20 frames, then frames of another clip: the head says present on the first part,
    absent on most of the foreign frames (validation clips: neither trains the head)."""
    shared_path("peers", "siamfc")
    seq = load_got10k_sequence(shared_path("data", "sot", "car16_1"))
    other = load_got10k_sequence(shared_path("data", "sot", "wakeboard7"))
    tracker = build_paper("bobby2-paper-fd30")
    i = seq.first_present()
    frame0 = seq.read_frame(i)
    tracker.init(frame0, tuple(float(v) for v in seq.boxes[i]))
    on = [tracker.update(seq.read_frame(i + j)).present for j in range(1, 21)]
    import cv2

    size = frame0.shape[1::-1]
    off = [tracker.update(cv2.resize(other.read_frame(20 + j), size)).present for j in range(15)]
    assert np.mean(on) >= 0.8 and np.mean(off) <= 0.3, (on, off)


def test_settings_it_cannot_honour_are_refused_by_name() -> None:
    with pytest.raises(PaperParamsError, match="understands beta_max"):
        paper_params("bobby2-paper", {"relock_confirm": 2})
    with pytest.raises(TrackerUnavailable, match="relock_confirm"):
        registry.build_tracker("bobby2-paper", bobby2_params={"relock_confirm": 2})
    with pytest.raises(PaperParamsError, match="eta"):
        PaperParams(eta=1)
    with pytest.raises(PaperParamsError, match="backbone"):
        PaperParams(backbone="resnet")
    assert paper_params("bobby2-paper-fd30", {"beta_max": None, "xi": 5}).beta == PaperParams().beta
    assert paper_params("bobby2-paper-fd30").backbone == "siamfc-fd30"
