"""int8 by measurement (tracker/training/quantize.py) on a real exported BOBBY2 pi model.

The model is NanoTrack v2's pretrained backbone and head with a perturbed fusion, exported at a small
search crop (127 px) to keep the sensitivity sweep short. Crops are real training-clip frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch

from tests.conftest import shared_path
from tracker.bobby2 import Bobby2Params, Bobby2Tracker
from tracker.model_io import METADATA_KEY, ModelSpec, model_paths
from tracker.training.backbone import load_nanotrack_state, read_nanotrack_checkpoint
from tracker.training.export import export_fp32
from tracker.training.models import Bobby2Pi, ModelConfig
from tracker.training.quantize import (
    DEFAULT_RECIPE,
    KEEP_FLOAT_NODES,
    GraphQuantizer,
    QuantizeError,
    buffers,
    calibration_crops,
    int8_stem,
    output_error,
    plan_int8,
    quantize_model,
    run_track,
    track_feeds,
)

torch.set_num_threads(1)
CALIB, HELD, KEEP = 8, 24, 4


@pytest.fixture(scope="module")
def small_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ModelSpec]:
    model = Bobby2Pi(ModelConfig(variant="pi", exemplar_size=127, search_size=127, fusion="shared")).eval()
    state = read_nanotrack_checkpoint(shared_path("peers", "nanotrack", "v2", "pytorch", "nanotrackv2.pth"))
    load_nanotrack_state(model.backbone, model.head, state)
    torch.manual_seed(0)
    for p in [*model.fusion_cls.parameters(), *model.objectness.parameters()]:  # a non-trivial fusion
        p.data.add_(torch.randn_like(p) * 0.05)
    stem = tmp_path_factory.mktemp("q") / "bobby2_small"
    _, _, spec = export_fp32(model, stem, {"note": "test_quantize"})
    return stem, spec


def _float_weight_nodes(path: Path) -> set[str]:
    """Conv/MatMul/Gemm nodes whose second input (the weights) is not dequantised: they run in float.
    (An excluded node may still read a dequantised activation when the node before it is int8.)"""
    graph = onnx.load(str(path)).graph
    dq_out = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return {n.name for n in graph.node if n.op_type in ("Conv", "MatMul", "Gemm") and n.input[1] not in dq_out}


def test_sensitivity_ranking_and_exclusions_lower_the_error_on_fresh_crops(
    small_model: tuple[Path, ModelSpec], sot_dir: Path, tmp_path: Path
) -> None:
    stem, spec = small_model
    plan, q_ex, q_tr = plan_int8(
        stem, sot_dir, tmp_path, recipe=DEFAULT_RECIPE, count=CALIB, held_count=HELD, keep_float=KEEP, progress=False
    )
    ex, tr = model_paths(stem)
    # a ranking of every quantisable node of both graphs, worst first
    n_ex = len(GraphQuantizer(ex, tmp_path / "n", [], DEFAULT_RECIPE).nodes())
    n_tr = len(GraphQuantizer(tr, tmp_path / "n", [], DEFAULT_RECIPE).nodes())
    assert len(plan.ranking) == n_ex + n_tr and {s.graph for s in plan.ranking} == {"exemplar", "track"}
    totals = [s.error.total for s in plan.ranking]
    assert totals == sorted(totals, reverse=True) and totals[0] > totals[-1]
    kept = [s.node for s in plan.ranking[:KEEP]]
    assert sorted(plan.keep_float["exemplar"] + plan.keep_float["track"]) == sorted(kept)
    # the written graphs keep exactly those nodes float and quantise the rest
    assert _float_weight_nodes(q_tr) == set(plan.keep_float["track"])
    assert _float_weight_nodes(q_ex) == set(plan.keep_float["exemplar"])
    assert plan.error_plan.total < plan.error_all_int8.total

    # on crops the procedure never saw (another seed), the exclusions still beat quantising everything
    fresh = calibration_crops(spec, sot_dir, HELD, seed=7)
    calib = calibration_crops(spec, sot_dir, CALIB, seed=0)
    every_ex = GraphQuantizer(ex, tmp_path / "all", [{"z": z[None]} for z in calib.z], DEFAULT_RECIPE)
    every_tr = GraphQuantizer(tr, tmp_path / "all", track_feeds(calib, buffers(ex, calib)), DEFAULT_RECIPE)
    all_ex, all_tr = every_ex.quantize(tmp_path / "all.ex.onnx"), every_tr.quantize(tmp_path / "all.tr.onnx")

    def error(e: Path, t: Path) -> float:
        ref = run_track(tr, track_feeds(fresh, buffers(ex, fresh)))
        return output_error(ref, run_track(t, track_feeds(fresh, buffers(e, fresh))), fresh.positive).total

    assert error(q_ex, q_tr) < error(all_ex, all_tr)


def test_quantized_graphs_keep_the_contract_and_run_in_the_runtime(
    small_model: tuple[Path, ModelSpec], sot_dir: Path
) -> None:
    stem, spec = small_model
    q_ex, q_tr = quantize_model(None, stem, sot_dir, spec, CALIB, held_count=HELD, progress=False)  # as export runs it
    assert (q_ex, q_tr) == model_paths(int8_stem(stem))
    for fp32, q in zip(model_paths(stem), (q_ex, q_tr), strict=True):
        f, g = onnx.load(str(fp32)).graph, onnx.load(str(q)).graph
        assert [(i.name, i.type) for i in g.input] == [(i.name, i.type) for i in f.input]
        assert [o.name for o in g.output] == [o.name for o in f.output]
        types = {n.op_type for n in g.node}
        assert {"QuantizeLinear", "DequantizeLinear"} <= types and "ConvInteger" not in types
        meta = json.loads({p.key: p.value for p in onnx.load(str(q)).metadata_props}[METADATA_KEY])
        assert meta["quantized"] is True
        assert ModelSpec.from_json(json.dumps({**meta, "quantized": False, "extra": spec.extra})) == spec
        kept = meta["extra"]["int8_keep_float"]
        assert {g: tuple(v) for g, v in kept.items()} == KEEP_FLOAT_NODES
        assert set(kept["track" if q == q_tr else "exemplar"]) == _float_weight_nodes(q)
        assert meta["extra"]["int8_error"] < meta["extra"]["int8_error_all_nodes"]
    # the runtime loads it and tracks a real clip's target near its ground truth
    clip = sot_dir / "boat1"
    lines = (clip / "groundtruth.txt").read_text().splitlines()
    boxes = [(float(a), float(b), float(c), float(d)) for a, b, c, d in (ln.split(",") for ln in lines[:6])]
    frames = []
    for i in range(6):
        image = cv2.imread(str(clip / f"{i + 1:08d}.jpg"))
        if image is None:
            pytest.fail(f"cannot read {clip} frame {i + 1}")
        frames.append(image)
    tracker = Bobby2Tracker(Bobby2Params(model=int8_stem(stem)))
    assert tracker.spec.quantized
    tracker.init(frames[0], boxes[0])
    for frame in frames[1:]:
        result = tracker.update(frame)
    x, y, w, h = boxes[5]
    assert result.present
    assert abs(result.box[0] + result.box[2] / 2 - (x + w / 2)) < w / 2
    assert abs(result.box[1] + result.box[3] / 2 - (y + h / 2)) < h / 2


def test_no_training_clip_is_a_clear_error(small_model: tuple[Path, ModelSpec], tmp_path: Path) -> None:
    _, spec = small_model
    with pytest.raises(QuantizeError, match=str(tmp_path)):
        calibration_crops(spec, tmp_path, 4)
    outputs = [[np.zeros(1), np.zeros((1, 1, 2, 2)), np.zeros((1, 4, 2, 2))]]
    with pytest.raises(QuantizeError, match="no crop around the target"):
        output_error(outputs, outputs, np.zeros(1, bool))
