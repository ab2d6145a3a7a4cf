"""The contract between BOBBY2's training/export code and its onnxruntime runtime.

A BOBBY2 model is two ONNX files that carry their own settings (metadata_props key "bobby2", JSON):

* `<stem>.exemplar.onnx`: input ``z`` float32 [1, 3, Z, Z] raw BGR 0..255 (normalisation is inside
  the graph) -> output ``zf`` float32 [1, C, h, w]. Run only when the buffer is refreshed (every ξ frames).
* `<stem>.track.onnx`: inputs ``x`` float32 [1, 3, X, X] raw BGR 0..255, ``zbuf`` float32
  [1, β, C, h, w] (the exemplar buffer), ``zmask`` float32 [1, β] (1 = slot holds an exemplar) ->
  outputs ``obj`` float32 [1] (scene-objectness probability, target present) and either
  - head "map": ``cls`` float32 [1, 1, H, W] (probability that the target centre is at each location)
    and ``loc`` float32 [1, 4, H, W] (distances left, top, right, bottom from each location's centre
    to the box edges, in search-crop pixels); location (i, j) sits at crop pixel
    (offset + j * stride, offset + i * stride); or
  - head "box": ``box`` float32 [1, 4] (x1, y1, x2, y2 in search-crop pixels), the paper's FC head.

Crops are made with `tracker.crop` (square context crops, padded at borders): exemplar side
s_z = context_side(w, h, context_amount) resized to Z; search side s_x = s_z * X / Z resized to X.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

METADATA_KEY = "bobby2"


@dataclass(frozen=True)
class ModelSpec:
    variant: str  # "pi", "paper", ...
    head: Literal["map", "box"]
    exemplar_size: int  # Z
    search_size: int  # X
    beta: int  # exemplar buffer slots
    feature_shape: tuple[int, int, int]  # (C, h, w) of zf
    context_amount: float = 0.5
    stride: int = 16  # map head only
    score_size: int = 0  # H = W of cls/loc, map head only
    score_offset: float = 0.0  # crop pixel of location (0, 0), map head only
    quantized: bool = False
    extra: dict[str, object] = field(default_factory=dict)  # provenance: training run, metrics

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ModelSpec:
        d = json.loads(text)
        d["feature_shape"] = tuple(d["feature_shape"])
        return cls(**d)


def model_paths(stem: Path) -> tuple[Path, Path]:
    """(exemplar, track) ONNX paths for a model stem such as tracker/models/bobby2_pi."""
    return stem.with_name(stem.name + ".exemplar.onnx"), stem.with_name(stem.name + ".track.onnx")


def fp32_stem(stem: Path) -> Path:
    """The fp32 stem of an export given its fp32 or ``-int8`` stem (tracker/models/bobby2_pi for both)."""
    return stem.with_name(stem.name[: -len("-int8")]) if stem.name.endswith("-int8") else stem


def wide_path(stem: Path) -> Path:
    """The optional wide-look track graph of a model stem: the same track graph at a larger search
    crop (``<stem>.wide.onnx``, made by ``python -m tracker.training.resize --wide``)."""
    return stem.with_name(stem.name + ".wide.onnx")


def read_metadata(source: str | Path | Any) -> ModelSpec | None:
    """The ModelSpec in an ONNX file's metadata_props[METADATA_KEY] (`source`: a path or a loaded
    ModelProto), None when it has none: callers say what to do about that in their own words."""
    import onnx

    proto = source if isinstance(source, onnx.ModelProto) else onnx.load(str(source), load_external_data=False)
    meta = {p.key: p.value for p in proto.metadata_props}
    return ModelSpec.from_json(meta[METADATA_KEY]) if METADATA_KEY in meta else None


def write_metadata(path: str | Path, spec: ModelSpec) -> None:
    """Write `spec` into the ONNX file `path` (metadata_props[METADATA_KEY]), replacing what was there."""
    import onnx

    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key = METADATA_KEY
    entry.value = spec.to_json()
    onnx.save(proto, str(path))
