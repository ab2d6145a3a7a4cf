"""A training checkpoint -> the two BOBBY2 ONNX graphs (tracker/model_io.py).

Writes ``<stem>.exemplar.onnx`` (z -> zf) and ``<stem>.track.onnx`` (x, zbuf, zmask -> obj + cls/loc
for the map head, obj + box for the paper head), opset 17, legacy TorchScript exporter
(``dynamo=False``), BatchNorm folded, ModelSpec metadata under metadata_props["bobby2"] with the
provenance (checkpoint, training steps, validation AO, MACs, parameters). With ``--int8`` also
``<stem>-int8.*.onnx``: static QDQ int8, per-channel weights, calibrated on real crops (quantize.py).
torch is imported inside the helpers, never at module import. The `tu3-follow export` command
(select a snapshot, export it, quantise it) is tracker/training/export_cli.py, above this module,
select.py and quantize.py, which both use the export.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tracker.model_io import ModelSpec, model_paths, write_metadata

if TYPE_CHECKING:
    import torch

    from tracker.training.models import Bobby2Paper, Bobby2Pi

log = logging.getLogger(__name__)
OPSET = 17


class ExportError(Exception):
    """Export failed: bad checkpoint, unwritable output, or an ONNX graph that disagrees with torch."""


def _graphs(model: Bobby2Pi | Bobby2Paper) -> tuple[torch.nn.Module, torch.nn.Module, list[str]]:
    """Export wrappers, in eval mode: torch.onnx.export restores the wrapper's mode on every child
    afterwards, and a wrapper left in train mode would switch the model's BatchNorms to training."""
    import torch
    from torch import nn

    from tracker.training.models import Bobby2Pi

    class Exemplar(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, z: torch.Tensor) -> torch.Tensor:
            return self.model.exemplar(z)

    if isinstance(model, Bobby2Pi):
        pi = model

        class PiTrack(nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.model = pi

            def forward(
                self, x: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
                out = self.model.track(x, zbuf, zmask)
                cls = torch.softmax(out.cls_logits, dim=1)[:, 1:2]
                return torch.sigmoid(out.obj_logit), cls, out.loc

        return Exemplar().eval(), PiTrack().eval(), ["obj", "cls", "loc"]

    paper = model

    class PaperTrack(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = paper

        def forward(self, x: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            out = self.model.track(x, zbuf, zmask)
            return torch.softmax(out.obj_logits, dim=1)[:, 1], out.box

    return Exemplar().eval(), PaperTrack().eval(), ["obj", "box"]


def spec_for(model: Bobby2Pi | Bobby2Paper, extra: dict[str, object]) -> ModelSpec:
    import torch

    from tracker.training.models import Bobby2Pi

    cfg = model.config
    with torch.no_grad():
        zf = model.exemplar(torch.zeros(1, 3, cfg.exemplar_size, cfg.exemplar_size))
    c, h, w = (int(v) for v in zf.shape[1:])
    spec = ModelSpec(
        variant=cfg.variant,
        head="box",
        exemplar_size=cfg.exemplar_size,
        search_size=cfg.search_size,
        beta=cfg.beta,
        feature_shape=(c, h, w),
        context_amount=cfg.context_amount,
        extra=extra,
    )
    if isinstance(model, Bobby2Pi):  # the map head adds where its score map sits in the search crop
        spec = replace(spec, head="map", stride=model.stride, score_size=model.score_size, score_offset=model.score_offset)
    return spec


def example_inputs(model: Bobby2Pi | Bobby2Paper, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(z, x, zbuf, zmask) random raw-BGR-range inputs of the right shapes."""
    import torch

    cfg = model.config
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(1, 3, cfg.exemplar_size, cfg.exemplar_size, generator=g) * 255
    x = torch.rand(1, 3, cfg.search_size, cfg.search_size, generator=g) * 255
    with torch.no_grad():
        zf = model.exemplar(z)
    zbuf = zf.unsqueeze(1).repeat(1, cfg.beta, 1, 1, 1)
    zmask = torch.ones(1, cfg.beta)
    return z, x, zbuf, zmask


def export_fp32(model: Bobby2Pi | Bobby2Paper, stem: Path, extra: dict[str, object]) -> tuple[Path, Path, ModelSpec]:
    """Write the two fp32 graphs with metadata; returns their paths and the spec."""
    import torch

    model = model.eval()
    exemplar, track, outputs = _graphs(model)
    z, x, zbuf, zmask = example_inputs(model)
    ex_path, tr_path = model_paths(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        torch.onnx.export(
            exemplar, (z,), str(ex_path), dynamo=False, opset_version=OPSET, input_names=["z"], output_names=["zf"]
        )
        torch.onnx.export(
            track,
            (x, zbuf, zmask),
            str(tr_path),
            dynamo=False,
            opset_version=OPSET,
            input_names=["x", "zbuf", "zmask"],
            output_names=outputs,
        )
    model.eval()
    spec = spec_for(model, extra)
    write_metadata(ex_path, spec)
    write_metadata(tr_path, spec)
    return ex_path, tr_path, spec


def track_macs(model: Bobby2Pi | Bobby2Paper) -> int:
    """Multiply-accumulates of one run of the exported track graph (one tracked frame)."""
    from tracker.training.models import count_macs

    _, x, zbuf, zmask = example_inputs(model)
    _, track, _ = _graphs(model)
    return count_macs(track, x, zbuf, zmask)


def provenance(blob: dict[str, Any], checkpoint: Path, model: Bobby2Pi | Bobby2Paper) -> dict[str, object]:
    import torch

    from tracker.training.models import count_macs, count_params

    state = blob.get("state", {})
    history = state.get("history", [])
    best = max(history, key=lambda h: h.get("AO", -1.0)) if history else {}
    cfg = model.config
    z = torch.zeros(1, 3, cfg.exemplar_size, cfg.exemplar_size)
    return {
        "checkpoint": str(checkpoint),
        "train_steps": int(state.get("step", 0)),
        "train_minutes": round(float(state.get("elapsed", 0.0)) / 60.0, 1),
        "val_videos": blob.get("data", {}).get("val", []),
        "val_AO_training_loop": best.get("AO"),
        "val_step_of_best": best.get("step"),
        "macs_track": track_macs(model),
        "macs_exemplar": count_macs(model.backbone, z) if hasattr(model, "backbone") else None,
        "params": count_params(model),
        "box_from": getattr(cfg, "box_from", "fused"),
        "weights_source": "NanoTrack v2 (Apache-2.0), see LICENSE.nanotrack / NOTICE.nanotrack" if cfg.variant == "pi" else "trained here",
        "created_by": "tu3-follow export",
    }


def quantized_spec(spec: ModelSpec) -> ModelSpec:
    return replace(spec, quantized=True)
