"""BOBBY2 training code: NanoTrack modules against the shipped ONNX, the pi/paper models, data rounds,
synthetic sequences, losses, the split, checkpoints/resume and the torch-free CLI imports."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tests.conftest import shared_path
from tracker.crop import context_side, crop_square
from tracker.training import TrainingError
from tracker.training.backbone import (
    BanHead,
    NanoBackbone,
    load_nanotrack_state,
    read_nanotrack_checkpoint,
)
from tracker.training.data import FeatureRound, RoundBuilder, SampleConfig, concat_rounds, load_sequences
from tracker.training.losses import LossConfig, assign_labels, grid_points, iou_loss, pi_loss
from tracker.training.models import (
    PAPER,
    PAPER_FULL,
    PAPER_TORCHVISION,
    PI,
    Bobby2Paper,
    Bobby2Pi,
    count_macs,
    count_params,
    load_alexnet_features,
    load_siamfc_features,
    nanotrack_equivalence_input,
)
from tracker.training.siamfc_net import read_siamfc_state
from tracker.training.split import AERIAL_TEST_VIDEOS, TEST_VIDEOS, VALIDATION_VIDEOS
from tracker.training.synth import SynthConfig, SyntheticSequence

torch.set_num_threads(1)


def _pretrained_pi() -> Bobby2Pi:
    path = shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth")
    model = Bobby2Pi().eval()
    load_nanotrack_state(model.backbone, model.head, read_nanotrack_checkpoint(path))
    return model


def _real_crops(sot: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Exemplar (127) and search (255) crops of bike1 frame 1, as the runtime cuts them."""
    img = cv2.imread(str(sot / "bike1" / "00000001.jpg"))
    if img is None:
        pytest.fail("cannot read bike1 frame 1")
    x, y, w, h = (float(v) for v in (sot / "bike1" / "groundtruth.txt").read_text().splitlines()[0].split(","))
    side = context_side(w, h)
    z, _ = crop_square(img, (x + w / 2, y + h / 2), side, 127)
    s, _ = crop_square(img, (x + w / 2 + 7, y + h / 2 - 4), side * 255 / 127, 255)
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)[None], np.float32))  # noqa: E731
    return as_t(z), as_t(s)


# --------------------------------------------------------------------------------------------- NanoTrack


def test_backbone_and_head_match_shipped_nanotrack_onnx(sot_dir: Path, nanotrack_dir: Path) -> None:
    ort = pytest.importorskip("onnxruntime")
    model = _pretrained_pi()
    z, x = _real_crops(sot_dir)
    with torch.no_grad():
        xf, zf = model.backbone(x), model.backbone(z)
        cls, loc = model.head(zf, xf)
    assert tuple(xf.shape) == (1, 48, 16, 16) and tuple(zf.shape) == (1, 48, 8, 8)
    bb = ort.InferenceSession(str(nanotrack_dir / "nanotrack_backbone_sim.onnx"))
    ref_xf = bb.run(None, {"input": x.numpy()})[0]
    np.testing.assert_allclose(xf.numpy(), ref_xf, atol=1e-4)
    head = ort.InferenceSession(str(nanotrack_dir / "nanotrack_head_sim.onnx"))
    ref_cls, ref_loc = head.run(None, {"input1": zf.numpy(), "input2": xf.numpy()})
    np.testing.assert_allclose(cls.numpy(), ref_cls, atol=1e-4)
    np.testing.assert_allclose(loc.numpy(), ref_loc, rtol=1e-4, atol=1e-3)
    # the target sits near the crop centre: the foreground peak must be within one cell of (8, 8)
    p = torch.softmax(cls, 1)[0, 1]
    i, j = divmod(int(p.argmax()), p.shape[1])
    assert abs(i - 8) <= 1 and abs(j - 8) <= 1


def test_nanotrack_loader_rejects_foreign_files(tmp_path: Path) -> None:
    bad = tmp_path / "x.pth"
    torch.save({"state_dict": {"foo.weight": torch.zeros(1)}}, bad)
    with pytest.raises(TrainingError, match="backbone"):
        read_nanotrack_checkpoint(bad)
    with pytest.raises(TrainingError, match="not found"):
        read_nanotrack_checkpoint(tmp_path / "missing.pth")
    with pytest.raises(TrainingError, match="do not fit"):
        load_nanotrack_state(NanoBackbone(), BanHead(), {"backbone.features.0.0.weight": torch.zeros(1)})


# --------------------------------------------------------------------------------------------- pi model


def test_one_exemplar_buffer_reproduces_nanotrack(sot_dir: Path) -> None:
    model = _pretrained_pi()
    z, x = _real_crops(sot_dir)
    with torch.no_grad():
        zf, xf = model.backbone(z), model.backbone(x)
        cls, loc = model.head(zf, xf)
        zbuf, zmask = nanotrack_equivalence_input(4, zf)
        one = model.track_features(xf, zbuf, zmask)
        same = model.track_features(xf, zf[:, None].repeat(1, 4, 1, 1, 1), torch.ones(1, 4))
    np.testing.assert_allclose(one.cls_logits.numpy(), cls.numpy(), atol=1e-4)
    np.testing.assert_allclose(one.loc.numpy(), loc.numpy(), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(same.cls_logits.numpy(), cls.numpy(), atol=1e-4)


def test_box_from_first_reads_only_the_operators_exemplar(sot_dir: Path) -> None:
    """box_from="first": the loc tower sees slot 0 alone (NanoTrack's box for the operator's exemplar,
    whatever the refreshed slots hold), while cls and objectness still fuse every valid slot."""
    fused = _pretrained_pi()
    first = Bobby2Pi(dataclasses.replace(fused.config, box_from="first")).eval()
    first.load_state_dict(fused.state_dict())
    z, x = _real_crops(sot_dir)
    with torch.no_grad():
        zf, xf = fused.backbone(z), fused.backbone(x)
        _, loc = fused.head(zf, xf)
        others = torch.rand(1, 3, *zf.shape[1:]) * float(zf.abs().max())
        zbuf, zmask = torch.cat([zf[:, None], others[None, 0]], dim=1), torch.ones(1, 4)
        a, b = first.track_features(xf, zbuf, zmask), fused.track_features(xf, zbuf, zmask)
    np.testing.assert_allclose(a.loc.numpy(), loc.numpy(), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(a.cls_logits.numpy(), b.cls_logits.numpy(), atol=1e-5)
    np.testing.assert_allclose(a.obj_logit.numpy(), b.obj_logit.numpy(), atol=1e-5)
    assert not np.allclose(b.loc.numpy(), loc.numpy(), atol=1e-2)  # the fused box does see the others


def test_masked_slots_do_not_change_the_output() -> None:
    torch.manual_seed(0)
    model = Bobby2Pi().eval()
    for p in model.fusion_cls.parameters():  # a non-trivial fusion
        torch.nn.init.normal_(p, std=0.1)
    xf = torch.rand(2, 48, 16, 16)
    zbuf = torch.rand(2, 4, 48, 8, 8)
    zmask = torch.tensor([[1.0, 1.0, 0.0, 0.0], [1.0, 0.0, 1.0, 0.0]])
    other = zbuf.clone()
    other[zmask == 0] = torch.rand(int((zmask == 0).sum()), 48, 8, 8) * 50
    with torch.no_grad():
        a = model.track_features(xf, zbuf, zmask)
        b = model.track_features(xf, other, zmask)
        c = model.track_features(xf, zbuf, torch.ones(2, 4))
    np.testing.assert_allclose(a.cls_logits.numpy(), b.cls_logits.numpy(), atol=1e-5)
    np.testing.assert_allclose(a.obj_logit.numpy(), b.obj_logit.numpy(), atol=1e-5)
    assert c.cls_logits.shape == a.cls_logits.shape
    # at the fusion itself: masked maps are ignored, valid ones count, one valid slot passes through
    fusion = model.fusion_cls
    maps = torch.rand(2, 4, 64, 16, 16)
    noisy = maps.clone()
    noisy[zmask == 0] += 100.0
    with torch.no_grad():
        np.testing.assert_allclose(fusion(maps, zmask).numpy(), fusion(noisy, zmask).numpy(), atol=1e-4)
        assert not np.allclose(fusion(maps, zmask).numpy(), fusion(maps, torch.ones(2, 4)).numpy(), atol=1e-3)
        only = torch.tensor([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
        np.testing.assert_allclose(fusion(maps, only)[0].numpy(), maps[0, 2].numpy(), atol=1e-5)


def test_pi_cost_is_within_the_pi_budget() -> None:
    model = Bobby2Pi().eval()
    z = torch.zeros(1, 3, 127, 127)
    x = torch.zeros(1, 3, 255, 255)
    zbuf, zmask = model.exemplar(z)[:, None].repeat(1, 4, 1, 1, 1), torch.ones(1, 4)

    class Track(torch.nn.Module):
        def forward(self, x: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor) -> torch.Tensor:
            return model.track(x, zbuf, zmask).cls_logits

    macs = count_macs(Track(), x, zbuf, zmask)
    assert 60e6 < macs <= 0.15e9
    assert count_macs(model.backbone, z) < macs / 3
    assert model.score_size == 16 and model.score_offset == -0.5


def test_paper_model_shapes_params_and_alexnet_loader() -> None:
    model = Bobby2Paper(PAPER_TORCHVISION).eval()
    assert 22.0e6 < count_params(model) < 22.5e6  # the paper's Table 1: 22.23 M
    with torch.no_grad():
        zf = model.exemplar(torch.rand(1, 3, 224, 224) * 255)
        out = model.track(torch.rand(2, 3, 224, 224) * 255, zf[:, None].repeat(2, 4, 1, 1, 1), torch.ones(2, 4))
    assert tuple(zf.shape) == (1, 256, 6, 6)
    assert tuple(out.box.shape) == (2, 4) and tuple(out.obj_logits.shape) == (2, 2)
    # a torchvision-style state_dict: features.N.* plus a classifier that must be ignored
    ref = Bobby2Paper(PAPER_TORCHVISION).backbone.state_dict()
    state = {k: torch.full_like(v, 0.5) for k, v in ref.items()}
    state["classifier.1.weight"] = torch.zeros(4096, 9216)
    load_alexnet_features(model, state)
    conv0 = model.backbone.features[0]
    assert isinstance(conv0, torch.nn.Conv2d)
    assert torch.equal(conv0.weight, torch.full_like(conv0.weight, 0.5))
    with pytest.raises(TrainingError):
        load_alexnet_features(model, {"conv1.weight": torch.zeros(1)})
    with pytest.raises(TrainingError):
        load_alexnet_features(model, {"features.0.weight": torch.zeros(3)})


def test_paper_on_siamfc_alexnet_shapes_params_and_loader() -> None:
    """The shipped layout: SiamFC's AlexNet at 127 px gives the paper's 9216 FC inputs; the head is shrunk."""
    full, shipped = Bobby2Paper(PAPER_FULL).eval(), Bobby2Paper(PAPER).eval()
    assert 22.0e6 < count_params(full) < 22.2e6
    assert count_params(shipped.backbone) == 2_336_320
    head = count_params(shipped.mix) + count_params(shipped.fc)
    assert head * 4 < 3.0e6  # the trained head is committed: a few MB at most
    with torch.no_grad():
        zf = shipped.exemplar(torch.rand(1, 3, 127, 127) * 255)
        out = shipped.track(torch.rand(2, 3, 127, 127) * 255, zf[:, None].repeat(2, 4, 1, 1, 1), torch.ones(2, 4))
    assert tuple(zf.shape) == (1, 256, 6, 6) and tuple(out.box.shape) == (2, 4)
    weights = shared_path("peers", "siamfc", "siamfc_alexnet_bertinetto2016_int8dq.pth")
    load_siamfc_features(shipped, weights)
    conv1 = shipped.backbone.conv1[0]
    assert isinstance(conv1, torch.nn.Conv2d)
    assert torch.equal(conv1.weight, read_siamfc_state(weights)["conv1.0.weight"])
    with pytest.raises(TrainingError, match="widths"):
        load_siamfc_features(shipped, shared_path("peers", "siamfc", "FDSiamfc_30.pth"))


# --------------------------------------------------------------------------------------------- losses


def test_labels_and_iou_loss() -> None:
    pts = grid_points(16, 16, -0.5)
    boxes = torch.tensor([[107.5, 97.5, 147.5, 157.5], [0.0, 0.0, 0.0, 0.0]])
    labels, targets = assign_labels(boxes, torch.tensor([1.0, 0.0]), pts, LossConfig())
    assert labels[0, 8, 8] == 1.0  # the centre location (127.5, 127.5) is positive
    assert labels[0, 0, 0] == 0.0 and (labels[1] == 0.0).all()
    np.testing.assert_allclose(targets[0, :, 8, 8].numpy(), [20.0, 30.0, 20.0, 30.0])
    perfect = iou_loss(targets[0, :, 8, 8][None], targets[0, :, 8, 8][None])
    assert float(perfect) == pytest.approx(0.0, abs=1e-6)
    worse = iou_loss(targets[0, :, 8, 8][None] * 2, targets[0, :, 8, 8][None])
    assert float(worse) == pytest.approx(0.75, abs=1e-5)
    cls = torch.zeros(2, 2, 16, 16, requires_grad=True)
    loc = torch.ones(2, 4, 16, 16) * 20
    terms = pi_loss(cls, loc, torch.zeros(2), boxes, torch.tensor([1.0, 0.0]), pts, LossConfig())
    assert float(terms.obj) == pytest.approx(float(np.log(2)), abs=1e-5)
    terms.total.backward()
    assert cls.grad is not None and float(cls.grad.abs().sum()) > 0


# --------------------------------------------------------------------------------------------- data


def _tiny_synthetic(n: int, seed: int = 0, length: int = 25) -> list[SyntheticSequence]:
    rng = np.random.default_rng(seed)
    cfg = SynthConfig(length=length, width=240, height=160, min_size=20, max_size=40)
    out = []
    for k in range(n):
        noise = rng.integers(0, 255, (160, 240, 3), dtype=np.uint8)
        bg = np.asarray(cv2.GaussianBlur(noise, (0, 0), 5), np.uint8)
        target = np.zeros((30, 20, 3), np.uint8)
        target[:] = (40 * k % 255, 200, 30)
        target[10:20, 5:15] = 250
        out.append(SyntheticSequence(f"tiny{k}", bg, target, [target[:, ::-1].copy()], seed * 100 + k, cfg))
    return out


def test_synthetic_sequence_is_deterministic_with_exact_boxes() -> None:
    bg = np.full((160, 240, 3), 90, np.uint8)
    target = np.zeros((30, 20, 3), np.uint8)
    target[:] = (10, 240, 10)
    cfg = SynthConfig(length=30, width=240, height=160, occlusion_prob=0.0, lookalike_prob=0.0, blur_prob=0.0)
    seq = SyntheticSequence("s", bg, target, [], 3, cfg)
    a, b = seq.read_frame(12), seq.read_frame(12)
    assert np.array_equal(a, b)
    for i in (0, 12, 29):
        x, y, w, h = seq.boxes[i]
        assert min(x, y) >= 0 and x + w <= 240 + 1 and y + h <= 160 + 1
        frame = seq.read_frame(i)
        # green where the box says the target is (inner part, away from the soft edge), grey outside it
        gain = frame[2, 2].astype(float) / 90.0
        inner = frame[int(y + h * 0.3) : int(y + h * 0.7), int(x + w * 0.3) : int(x + w * 0.7)].astype(float)
        assert inner[..., 1].mean() > 200 * gain.mean() and inner[..., 0].mean() < 60
    with pytest.raises(IndexError):
        seq.read_frame(30)


def test_synthetic_occlusion_marks_absent_frames() -> None:
    bg = np.full((160, 240, 3), 90, np.uint8)
    target = np.full((30, 20, 3), 200, np.uint8)
    cfg = SynthConfig(length=40, width=240, height=160, occlusion_prob=1.0, absent_occlusion=0.3)
    flagged = [SyntheticSequence("s", bg, target, [], s, cfg) for s in range(6)]
    assert any(seq.absent.any() for seq in flagged)
    for seq in flagged:
        assert np.isnan(seq.boxes[seq.absent]).all() and np.isfinite(seq.boxes[~seq.absent]).all()


def test_round_builder_plans_positives_negatives_and_buffers() -> None:
    seqs = _tiny_synthetic(4)
    model = Bobby2Pi().eval()

    def features(batch: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.backbone(torch.from_numpy(batch)).numpy()

    cfg = SampleConfig(negative_fraction=0.3, background_pool=8)
    builder = RoundBuilder(seqs, [], features, cfg)  # type: ignore[arg-type]
    scenes, bank, slots, boxes, present = builder.plan(200, seed=1)
    assert len(scenes) == 200 and slots.shape == (200, 4)
    assert 0.15 < 1 - present.mean() < 0.5
    assert (slots[:, 0] >= 0).all() and (slots < len(bank)).all()
    assert (slots[:, 1:] == -1).any()  # some empty slots
    pos = boxes[present == 1]
    cx, cy = (pos[:, 0] + pos[:, 2]) / 2, (pos[:, 1] + pos[:, 3]) / 2
    assert ((cx > 0) & (cx < 255) & (cy > 0) & (cy < 255)).all()
    # same seed, same plan (fixed seeds)
    again = builder.plan(200, seed=1)
    assert np.array_equal(again[2], slots) and np.array_equal(again[3], boxes)
    rnd = builder.build(24, seed=2, progress=False)
    xf, zbuf, zmask, box, pres = rnd.batch(torch.arange(8))
    assert tuple(xf.shape) == (8, 48, 16, 16) and tuple(zbuf.shape) == (8, 4, 48, 8, 8)
    assert (zbuf[zmask == 0] == 0).all()
    both = concat_rounds([rnd, rnd])
    assert isinstance(both, FeatureRound) and len(both) == 48
    np.testing.assert_array_equal(both.batch(torch.tensor([30]))[1].numpy(), rnd.batch(torch.tensor([6]))[1].numpy())


def test_look_alikes_are_pasted_beside_the_target_and_change_only_their_patch() -> None:
    """SampleConfig.paste_prob: another clip's target pasted into the scene crop, beside the target in a
    positive (0.6-1.6 sizes from its centre, about its size), the label untouched."""
    seqs = _tiny_synthetic(4)
    builder = RoundBuilder(seqs, [], lambda b: b, SampleConfig(paste_prob=1.0, background_pool=8))  # type: ignore[arg-type]
    scenes, _, _, boxes, present = builder.plan(60, seed=4)
    assert all(c.paste is not None for c in scenes)
    assert all(c.paste[0] != c.seq for c in scenes if present[c.key])  # type: ignore[index]  # another clip's target
    assert builder.plan(60, seed=4)[0] == scenes  # a seed fixes the pastes too
    for c in scenes:
        assert c.paste is not None
        _, _, px, py, pw, ph = c.paste
        assert pw / 2 <= px <= c.size - pw / 2 and ph / 2 <= py <= c.size - ph / 2  # inside the crop
        if present[c.key]:
            x1, y1, x2, y2 = boxes[c.key]
            side = max(x2 - x1, y2 - y1)
            dist = np.hypot(px - (x1 + x2) / 2, py - (y1 + y2) / 2)
            assert dist <= 1.6 * side + 1e-3  # beside the target (clipping into the crop only pulls it in)
            assert 0.7 <= pw / (x2 - x1) <= 1.3
    colours = builder._colours(4)
    c = scenes[0]
    frame = builder._jitter(seqs[c.seq].read_frame(c.frame), colours[c.seq])
    plain, _ = crop_square(frame, (c.cx, c.cy), c.side, c.size)
    pasted = plain.copy()
    builder._paste(pasted, c.paste, colours)  # type: ignore[arg-type]
    _, _, px, py, pw, ph = c.paste  # type: ignore[misc]
    changed = np.argwhere((pasted != plain).any(axis=2))
    assert changed.size > 0
    assert changed[:, 1].min() >= int(round(px - pw / 2)) and changed[:, 1].max() < int(round(px + pw / 2)) + 1
    assert changed[:, 0].min() >= int(round(py - ph / 2)) and changed[:, 0].max() < int(round(py + ph / 2)) + 1
    none = RoundBuilder(seqs, [], lambda b: b, SampleConfig(background_pool=8))  # type: ignore[arg-type]
    assert all(c.paste is None for c in none.plan(60, seed=4)[0])  # off by default


def test_head_parts_cls_trains_the_class_tower_only() -> None:
    model = Bobby2Pi()
    names = {id(p): n for n, p in model.head.named_parameters()}
    groups = model.trainable_groups(0.1, "cls")
    head = [names[id(p)] for p in groups[1]["params"]]  # type: ignore[attr-defined]
    assert head and all(n.startswith(("cls_pw_tower", "cls_pred")) for n in head)
    assert len(model.trainable_groups(0.1)[1]["params"]) == len(list(model.head.parameters()))  # type: ignore[arg-type]
    assert len(model.trainable_groups(0.0, "cls")) == 1  # frozen: no head group at all


def test_scene_windows_are_the_features_and_boxes_of_shifted_crops() -> None:
    """Paper config: a window of a big scene crop's SiamFC features is exactly the features of the
    127 crop at that shift (no padding, stride 8), and its box label is the target in that crop."""
    from tracker.crop import box_to_crop
    from tracker.training.siamfc_net import SiamFCAlexNet

    seqs = _tiny_synthetic(3, seed=5, length=30)
    torch.manual_seed(0)
    net = SiamFCAlexNet().eval()

    def features(batch: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.from_numpy(batch)).numpy()

    cfg = SampleConfig(exemplar_size=127, search_size=127, scene_windows=6, colour_gain=0.0, colour_bias=0.0, gray_prob=0.0)
    builder = RoundBuilder(seqs, [], features, cfg)  # type: ignore[arg-type]
    scenes, bank, slots, boxes, present = builder.plan(40, seed=3)
    assert 0.15 < 1 - present.mean() < 0.5 and (slots[:, 0] >= 0).all()
    big = [c for c in scenes if c.windows]
    assert big and all(c.size == 127 + 2 * 5 * 8 for c in big)
    rnd = builder.build(40, seed=3, progress=False)
    assert tuple(rnd.xf.shape[1:]) == (256, 6, 6)
    shifts = set()
    for c in big[:2]:
        frame = seqs[c.seq].read_frame(c.frame)
        pad = tuple(float(v) for v in cv2.mean(frame)[:3])
        scale = c.size / c.side
        for sample, col, row in c.windows:
            center = (c.cx + 8 * (col - 5) / scale, c.cy + 8 * (row - 5) / scale)
            crop, _ = crop_square(frame, center, c.side * 127 / c.size, 127, pad_color=pad)  # type: ignore[arg-type]
            direct = features(np.ascontiguousarray(crop.transpose(2, 0, 1)[None], np.float32))[0]
            window = rnd.xf[sample].float().numpy()
            assert np.abs(window - direct).max() <= 2e-3 * np.abs(direct).max() + 1e-2  # float16 storage
            bx, by, bw, bh = box_to_crop(tuple(seqs[c.seq].boxes[c.frame]), center, scale, 127)
            np.testing.assert_allclose(rnd.box[sample].numpy(), (bx, by, bx + bw, by + bh), atol=1e-3)
            shifts.add((col, row))
    assert len(shifts) > 1  # the windows are at different shifts


def test_split_keeps_validation_and_test_videos_out_of_training(sot_dir: Path) -> None:
    extra = shared_path("data", "sot_extra")
    train, val = load_sequences(sot_dir, extra)
    names = {s.name for s in train}
    assert not names & VALIDATION_VIDEOS and not names & TEST_VIDEOS
    assert {s.name for s in val} == VALIDATION_VIDEOS
    assert {"Crossing", "bike1", "boat1", "building4", "group1_1", "group1_3", "wakeboard10"} <= names
    assert len(train) == 7 + 12 - len(TEST_VIDEOS)
    assert {p.name for p in extra.iterdir()} >= TEST_VIDEOS


def test_aerial_test_videos_never_train(sot_dir: Path) -> None:
    more = shared_path("data", "sot_more")
    train, val = load_sequences(sot_dir, [shared_path("data", "sot_extra"), more])
    names = {s.name for s in train}
    assert {p.name for p in more.iterdir() if p.is_dir()} >= AERIAL_TEST_VIDEOS
    assert not names & AERIAL_TEST_VIDEOS and not names & TEST_VIDEOS and not names & VALIDATION_VIDEOS
    assert len(train) == 7 + 12 - len(TEST_VIDEOS) + 22 - len(AERIAL_TEST_VIDEOS)
    assert {"votlt_yamaha", "otb_Biker", "uavdt_S1001"} <= names  # real absences and cars from above train


def test_a_copy_of_a_validation_or_test_clip_never_trains(tmp_path: Path) -> None:
    """testset copies (<clip>_cut, <clip>_pan) carry their clip's name in meta_info.ini's testset_clip:
    a copy of person12_1 validates, a copy of a test video is dropped, whatever the folder's name."""
    test_clip = sorted(TEST_VIDEOS)[0]
    root = tmp_path / "copies"
    for name, clip in (("person12_1_pan", "person12_1"), (test_clip + "_pan", test_clip), ("bike1_pan", "bike1")):
        folder = root / name
        folder.mkdir(parents=True)
        cv2.imwrite(str(folder / "00000001.jpg"), np.zeros((20, 20, 3), np.uint8))
        (folder / "groundtruth.txt").write_text("1,2,3,4\n")
        (folder / "meta_info.ini").write_text(f"[METAINFO]\ntestset_clip: {clip}\n")
    train, val = load_sequences(root, None)
    assert [s.name for s in train] == ["bike1_pan"]
    assert [s.name for s in val] == ["person12_1_pan"]


def test_missing_or_malformed_dataset_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="not found"):
        load_sequences(tmp_path / "nope", None)
    seq = tmp_path / "root" / "clip"
    seq.mkdir(parents=True)
    cv2.imwrite(str(seq / "00000001.jpg"), np.zeros((20, 20, 3), np.uint8))
    (seq / "groundtruth.txt").write_text("1,2,3\n")
    with pytest.raises(TrainingError, match="groundtruth.txt"):
        load_sequences(tmp_path / "root", None)


# --------------------------------------------------------------------------------------------- loop


def test_train_checkpoints_and_resumes(tmp_path: Path) -> None:
    from tracker.training.train import TrainConfig, load_checkpoint, model_from_checkpoint, train

    shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth")
    seqs = _tiny_synthetic(5, seed=4, length=10)
    cfg = TrainConfig.for_variant(
        "pi",
        minutes=0.001,
        round_samples=8,
        batch_size=4,
        synthetic_sequences=0,
        keep_rounds=1,
        epochs_per_round=1,
        val_max_frames=0,
    )
    out = tmp_path / "run"
    first = train(cfg, tmp_path, None, out, progress=False, sequences=(list(seqs[:4]), [seqs[4]]))
    assert (out / "last.pt").is_file() and (out / "best.pt").is_file()
    assert first["step"] >= 1 and len(first["history"]) == 2  # step 0 baseline + final
    blob = load_checkpoint(out / "last.pt")
    assert blob["data"]["val"] == [seqs[4].name]
    second = train(cfg, tmp_path, None, out, resume=True, progress=False, sequences=(list(seqs[:4]), [seqs[4]]))
    assert second["step"] > first["step"] and second["round"] > first["round"]
    model, _ = model_from_checkpoint(out / "best.pt")
    assert isinstance(model, Bobby2Pi) and model.config == PI
    (out / "broken.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(TrainingError):
        load_checkpoint(out / "broken.pt")


def test_hold_out_leaves_clips_out_of_training(tmp_path: Path) -> None:
    from tracker.training.train import TrainConfig, load_checkpoint, train

    shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth")
    seqs = _tiny_synthetic(5, seed=4, length=10)
    cfg = TrainConfig.for_variant("pi", minutes=0.001, round_samples=8, batch_size=4, synthetic_sequences=0,
                                  keep_rounds=1, epochs_per_round=1, val_max_frames=0, hold_out=(seqs[1].name,))
    train(cfg, tmp_path, None, tmp_path / "run", progress=False, sequences=(list(seqs[:4]), [seqs[4]]))
    blob = load_checkpoint(tmp_path / "run" / "last.pt")
    assert blob["data"]["train"] == [seqs[0].name, seqs[2].name, seqs[3].name]
    with pytest.raises(TrainingError, match="not a training clip"):
        train(dataclasses.replace(cfg, hold_out=("nowhere",)), tmp_path, None, tmp_path / "run2", progress=False,
              sequences=(list(seqs[:4]), [seqs[4]]))


def test_setup_distributed_single_process_is_a_noop() -> None:
    from tracker.training.train import setup_distributed

    info = setup_distributed({"WORLD_SIZE": "1", "RANK": "0"})
    assert info.world_size == 1 and info.main


def test_train_and_export_commands_import_without_torch() -> None:
    code = (
        "import sys, argparse\n"
        "import tracker.training.cli as c, tracker.training.export_cli as e\n"
        "p = argparse.ArgumentParser(); c.add_arguments(p); e.add_arguments(argparse.ArgumentParser())\n"
        "assert 'torch' not in sys.modules, 'torch imported at module import'\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=60)


def _write_got10k(root: Path, seqs: list[SyntheticSequence]) -> None:
    for seq in seqs:
        d = root / seq.name
        d.mkdir(parents=True)
        for i in range(len(seq)):
            cv2.imwrite(str(d / f"{i + 1:08d}.jpg"), seq.read_frame(i))
        rows = ["NaN,NaN,NaN,NaN" if a else ",".join(f"{v:.2f}" for v in b) for b, a in zip(seq.boxes, seq.absent, strict=True)]
        (d / "groundtruth.txt").write_text("\n".join(rows) + "\n")
        (d / "absence.label").write_text("\n".join("1" if a else "0" for a in seq.absent) + "\n")


@pytest.mark.slow
def test_ddp_two_process_torchrun_trains_a_few_steps(tmp_path: Path) -> None:
    nano = shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth")
    data = tmp_path / "data"
    _write_got10k(data, _tiny_synthetic(3, seed=9, length=10))
    out = tmp_path / "run"
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [
        str(torchrun), "--standalone", "--nproc_per_node=2", "-m", "app.cli", "train", "--config", "pi",
        "--data", str(data), "--out", str(out), "--minutes", "0.001", "--round-samples", "8",
        "--synthetic", "0", "--init", str(nano), "--no-progress",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (out / "last.pt").is_file() and (out / "work_rank1").is_dir()


def test_scale_jitter_widens_the_target_sizes_the_scene_crops_show() -> None:
    """SampleConfig.scale_jitter (`train --scale-jitter`): targets appear between 1/e^J and e^J of
    their usual size in the scene crop; 0.7 reaches the half size a widened re-detection window shows."""
    seqs = _tiny_synthetic(4)

    def sizes(jitter: float) -> np.ndarray:
        builder = RoundBuilder(seqs, [], lambda b: b, SampleConfig(scale_jitter=jitter, background_pool=8))  # type: ignore[arg-type]
        _, _, _, boxes, present = builder.plan(200, seed=3)
        return np.asarray([max(x2 - x1, y2 - y1) for (x1, y1, x2, y2), p in zip(boxes, present, strict=True) if p])

    narrow, wide = sizes(0.3), sizes(0.7)
    assert len(narrow) > 50 and len(wide) > 50
    spread = lambda s: float(np.quantile(s, 0.95) / np.quantile(s, 0.05))  # noqa: E731
    assert spread(wide) > 1.5 * spread(narrow)
    assert wide.min() < 0.8 * narrow.min()  # smaller than any the default shows


def test_shift_sigma_places_targets_out_to_the_window_edge() -> None:
    """SampleConfig.shift_sigma (`train --shift-sigma`): the default 0.12 keeps a positive scene crop's
    target within 0.3 of the side from its centre; 0.2 reaches the edge (0.5), where a small fast target
    is when the tracker's window falls behind it."""
    seqs = _tiny_synthetic(4)

    def offsets(sigma: float) -> np.ndarray:
        cfg = SampleConfig(shift_sigma=sigma, background_pool=8)
        builder = RoundBuilder(seqs, [], lambda b: b, cfg)  # type: ignore[arg-type]
        _, _, _, boxes, present = builder.plan(200, seed=3)
        half = cfg.search_size / 2.0
        return np.asarray([max(abs((x1 + x2) / 2 - half), abs((y1 + y2) / 2 - half)) / cfg.search_size
                           for (x1, y1, x2, y2), p in zip(boxes, present, strict=True) if p])

    default, wide = offsets(0.12), offsets(0.2)
    assert len(default) > 50 and len(wide) > 50
    assert default.max() <= 0.3 + 1e-6
    assert wide.max() > 0.35 and float(np.mean(wide > 0.3)) > 0.02


@pytest.mark.parametrize(("flag", "value"), [("--scale-jitter", "3"), ("--shift-sigma", "0.9")])
def test_train_refuses_a_sample_setting_out_of_range_in_one_line(tmp_path: Path, flag: str, value: str) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "train", "--config", "pi", "--data", str(tmp_path), "--out", str(tmp_path / "run"),
         flag, value],
        capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 2
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line or "error" in line]
    assert len(errors) == 1 and flag in errors[0]
