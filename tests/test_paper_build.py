"""The old bobby2-paper box head (tracker/training/paper_build.py) + SiamFC's AlexNet from ../shared, built into
the cache at first use; the registry's bobby2-paper is now tracker/paper/ (tests/test_bobby2_paper.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tests.conftest import shared_path
from tracker.base import TrackerUnavailable
from tracker.bobby2 import PAPER_HEAD, paper_stem
from tracker.model_io import METADATA_KEY, ModelSpec, model_paths
from tracker.training.models import PAPER, Bobby2Paper, load_siamfc_features
from tracker.training.paper_build import HEAD_PREFIXES, save_head
from tracker.training.train import TrainConfig, config_to_dict, save_checkpoint


def _checkpoint(tmp_path: Path, weights: Path) -> tuple[Path, Bobby2Paper]:
    torch.manual_seed(3)
    model = Bobby2Paper(PAPER).eval()
    load_siamfc_features(model, weights)
    path = tmp_path / "last.pt"
    save_checkpoint(
        path,
        {
            "train_config": config_to_dict(TrainConfig.for_variant("paper")),
            "state_dict": model.state_dict(),
            "state": {"step": 7, "round": 1, "elapsed": 60.0},
            "data": {"train": ["a"], "val": ["b"], "synthetic": 0},
        },
    )
    return path, model


def test_head_is_small_and_the_built_graphs_match_torch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    weights = shared_path("peers", "siamfc", "siamfc_alexnet_bertinetto2016_int8dq.pth")
    ckpt, model = _checkpoint(tmp_path, weights)
    models_dir = tmp_path / "models"
    meta = save_head(ckpt, models_dir / PAPER_HEAD)
    assert meta["train"]["steps"] == 7
    head = np.load(models_dir / PAPER_HEAD)
    assert all(k.startswith(HEAD_PREFIXES) or k == "__meta__" for k in head.files)  # no research-use backbone
    assert (models_dir / PAPER_HEAD).stat().st_size < 4e6

    monkeypatch.setenv("TU3_CACHE_DIR", str(tmp_path / "cache"))
    stem = paper_stem(models_dir)  # runs the converter subprocess into the cache
    assert stem.parent == tmp_path / "cache" / "bobby2"
    ex_path, tr_path = model_paths(stem)
    meta_props = ort.InferenceSession(str(tr_path), providers=["CPUExecutionProvider"]).get_modelmeta().custom_metadata_map
    spec = ModelSpec.from_json(meta_props[METADATA_KEY])
    assert spec.head == "box" and spec.exemplar_size == 127 and spec.feature_shape == (256, 6, 6)

    rng = np.random.default_rng(0)
    z = (rng.random((1, 3, 127, 127)) * 255).astype(np.float32)
    x = (rng.random((1, 3, 127, 127)) * 255).astype(np.float32)
    zf = ort.InferenceSession(str(ex_path), providers=["CPUExecutionProvider"]).run(None, {"z": z})[0]
    zbuf = np.repeat(zf[:, None], 4, axis=1)
    zmask = np.array([[1, 1, 0, 1]], np.float32)
    obj, box = ort.InferenceSession(str(tr_path), providers=["CPUExecutionProvider"]).run(
        None, {"x": x, "zbuf": zbuf, "zmask": zmask}
    )
    with torch.no_grad():
        out = model.track(torch.from_numpy(x), torch.from_numpy(zbuf), torch.from_numpy(zmask))
    np.testing.assert_allclose(box, out.box.numpy(), rtol=1e-3, atol=1e-2)
    np.testing.assert_allclose(obj, torch.softmax(out.obj_logits, 1)[:, 1].numpy(), atol=1e-4)
    assert paper_stem(models_dir) == stem  # cached: the second call converts nothing


def test_missing_head_names_the_command(tmp_path: Path) -> None:
    with pytest.raises(TrackerUnavailable, match="paper_build head"):
        paper_stem(tmp_path)


def test_the_committed_head_follows_a_shifted_target() -> None:
    """The shipped head (+ SiamFC's AlexNet) on validation frames: when the scene crop is cut 16 px
    (a quarter of the target's context) off the target, its box moves with the target, closer than
    the 'target stays in the middle' answer a head that ignores the scene gives (as the first, 129-step head did)."""
    from tracker.crop import box_to_crop, context_side, crop_square
    from tracker.datasets import open_dataset
    from tracker.training.paper_build import build_model

    weights = shared_path("peers", "siamfc", "siamfc_alexnet_bertinetto2016_int8dq.pth")
    sot = shared_path("data", "sot")
    model, _ = build_model(Path(__file__).resolve().parents[1] / "tracker" / "models" / PAPER_HEAD, weights)
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)[None], np.float32))  # noqa: E731
    errors, priors = [], []
    for seq in open_dataset(sot, ["person12_1", "truck4_1", "car16_2"]):
        for i in (5, 40):
            frame, nxt = seq.read_frame(i), seq.read_frame(i + 3)
            x, y, w, h = (float(v) for v in seq.boxes[i])
            side = context_side(w, h)
            z, _ = crop_square(frame, (x + w / 2, y + h / 2), side, 127)
            with torch.no_grad():
                zf = model.exemplar(as_t(z))
            zbuf = torch.zeros(1, 4, *zf.shape[1:])
            zbuf[0, 0] = zf[0]
            zmask = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
            bx, by, bw, bh = (float(v) for v in seq.boxes[i + 3])
            for dx, dy in ((16, 0), (-16, 0), (0, 16), (0, -16)):
                center = (bx + bw / 2 - dx * side / 127, by + bh / 2 - dy * side / 127)
                crop, scale = crop_square(nxt, center, side, 127)
                tx, ty, tw, th = box_to_crop((bx, by, bw, bh), center, scale, 127)
                with torch.no_grad():
                    p = model.track(as_t(crop), zbuf, zmask).box[0].numpy()
                pc = np.array([(p[0] + p[2]) / 2, (p[1] + p[3]) / 2])
                tc = np.array([tx + tw / 2, ty + th / 2])
                errors.append(float(np.linalg.norm(pc - tc)))
                priors.append(float(np.linalg.norm(np.array([63.5, 63.5]) - tc)))
    # the 8,632-step head: 10.5 px against the middle answer's 16.0 (the first, 129-step head: 15.8)
    assert np.mean(errors) < 0.8 * np.mean(priors), (np.mean(errors), np.mean(priors))


def test_the_old_head_keeps_the_settings_validation_chose() -> None:
    """The 8,632-step box head (still what `tu3-follow experiment --tracker bobby2-paper` runs through
    tracker.bobby2) keeps its own presence bar and no refresh (params.VARIANT_DEFAULTS); the registry's
    bobby2-paper is now SiamFC + the paper's parts (tracker/paper/, tests/test_bobby2_paper.py)."""
    from tracker.bobby2 import Bobby2Params, Bobby2Tracker, build_bobby2

    shared_path("peers", "siamfc", "siamfc_alexnet_bertinetto2016_int8dq.pth")
    paper = build_bobby2("bobby2-paper")
    assert isinstance(paper, Bobby2Tracker)
    assert (paper.params.presence_threshold, paper.params.xi) == (0.2, 0)
    pi = build_bobby2("bobby2")
    assert isinstance(pi, Bobby2Tracker) and pi.params.presence_threshold == Bobby2Params().presence_threshold
