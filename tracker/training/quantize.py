"""Static QDQ int8 quantisation of the BOBBY2 graphs, calibrated on real crops from training clips.

Per-channel int8 weights, uint8 activations, QDQ format (onnxruntime.quantization.quantize_static),
only Conv/MatMul/Gemm quantised: the softmaxes, sigmoids and the exp of the box branch stay float.
Activation ranges: 99.99th percentile. The NanoTrack backbone (hard-swish, SE, depthwise convs) is
quantisation-sensitive on the search branch, so the track graph quantises only what follows the
backbone (correlation, fusion, towers, objectness); the exemplar graph (run once per refresh) is
quantised whole. Measured with `tu3-follow eval`'s evaluate() on the 7 validation videos (interim pi
model, fp32 AO 0.671): everything int8 0.617; fp32 exemplar + int8 track 0.615; depthwise convs kept
float 0.633; backbone-only int8 0.618; head-only int8 (this choice) 0.654.
Never dynamic quantisation: it turns convolutions into ConvInteger, 4-5x slower than fp32 here.
Calibration crops come from training clips only (split.VALIDATION_VIDEOS are excluded), cut with
tracker.crop exactly as the runtime cuts them.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tracker.crop import context_side, crop_square
from tracker.model_io import ModelSpec, model_paths

if TYPE_CHECKING:
    from tracker.training.models import Bobby2Paper, Bobby2Pi

log = logging.getLogger(__name__)

QUANTIZED_OPS = ["Conv", "MatMul", "Gemm"]
# ONNX node-name prefixes kept float in the track graph: the search-branch backbone.
TRACK_FLOAT_PREFIXES = ("/backbone/", "/normalize/")


def int8_stem(stem: Path) -> Path:
    return stem.with_name(stem.name + "-int8")


def calibration_crops(
    model: Bobby2Pi | Bobby2Paper, root: Path, count: int, seed: int = 0
) -> tuple[list[dict[str, np.ndarray]], list[dict[str, np.ndarray]]]:
    """(exemplar feeds, track feeds) from real training-clip frames."""
    import torch

    from tracker.training.data import load_sequences

    train, _ = load_sequences(root, None)
    cfg = model.config
    X, Z, beta = cfg.search_size, cfg.exemplar_size, cfg.beta
    rng = np.random.default_rng(seed)
    ex_feeds: list[dict[str, np.ndarray]] = []
    tr_feeds: list[dict[str, np.ndarray]] = []

    def crop(seq: object, i: int, side_scale: float, size: int, shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        frame = seq.read_frame(i)  # type: ignore[attr-defined]
        x, y, w, h = (float(v) for v in seq.boxes[i])  # type: ignore[attr-defined]
        side = context_side(w, h, cfg.context_amount) * side_scale
        c, _ = crop_square(frame, (x + w / 2 + shift[0] * side, y + h / 2 + shift[1] * side), side, size)
        return np.ascontiguousarray(c.transpose(2, 0, 1)[None], np.float32)

    while len(tr_feeds) < count:
        seq = train[int(rng.integers(0, len(train)))]
        present = np.flatnonzero(~np.asarray(seq.absent))
        if present.size < 2:
            continue
        t = int(rng.choice(present[1:]))
        z = crop(seq, t, 1.0, Z)
        ex_feeds.append({"z": z})
        negative = rng.random() < 0.3
        shift = tuple(rng.normal(0, 0.6 if negative else 0.1, 2))
        x = crop(seq, t, X / Z * float(np.exp(rng.uniform(-0.2, 0.2))), X, (float(shift[0]), float(shift[1])))
        zs = []
        for k in range(beta):
            f = int(present[max(0, int(np.searchsorted(present, t - 1 - 10 * k)) - 1)])
            with torch.no_grad():
                zs.append(model.exemplar(torch.from_numpy(crop(seq, f, 1.0, Z))).numpy())
        zbuf = np.stack(zs, axis=1).astype(np.float32)
        valid = int(rng.integers(1, beta + 1))
        zmask = np.zeros((1, beta), np.float32)
        zmask[0, :valid] = 1.0
        zbuf[:, valid:] = 0.0
        tr_feeds.append({"x": x, "zbuf": zbuf, "zmask": zmask})
    return ex_feeds, tr_feeds


class _Feeds:
    """onnxruntime CalibrationDataReader over a list of feeds."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]) -> None:
        self._it = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)


def quantize_graph(
    fp32: Path, out: Path, feeds: list[dict[str, np.ndarray]], keep_float_prefixes: tuple[str, ...] = ()
) -> None:
    """Static QDQ int8 of one graph; nodes whose name starts with a prefix in `keep_float_prefixes` stay float."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
        keep = [n.name for n in onnx.load(str(pre)).graph.node if n.name.startswith(keep_float_prefixes)]
        quantize_static(
            str(pre),
            str(out),
            _Feeds(feeds),  # type: ignore[arg-type]
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            op_types_to_quantize=QUANTIZED_OPS,
            calibrate_method=CalibrationMethod.Percentile,
            extra_options={"CalibPercentile": 99.99},
            nodes_to_exclude=keep,
        )


def quantize_model(
    model: Bobby2Pi | Bobby2Paper, stem: Path, calib_root: Path, spec: ModelSpec, count: int = 64
) -> tuple[Path, Path]:
    """Quantise the fp32 graphs at `stem` into `<stem>-int8.*.onnx` with the spec marked quantized."""
    from tracker.training.export import write_metadata

    ex_fp32, tr_fp32 = model_paths(stem)
    ex_q, tr_q = model_paths(int8_stem(stem))
    ex_feeds, tr_feeds = calibration_crops(model, calib_root, count)
    quantize_graph(ex_fp32, ex_q, ex_feeds)
    quantize_graph(tr_fp32, tr_q, tr_feeds, keep_float_prefixes=TRACK_FLOAT_PREFIXES)
    qspec = replace(
        spec,
        quantized=True,
        extra={
            **spec.extra,
            "calibration": f"{count} real crops from training clips of {calib_root}, percentile 99.99",
            "int8_scope": "exemplar graph whole; track graph all but the backbone",
        },
    )
    write_metadata(ex_q, qspec)
    write_metadata(tr_q, qspec)
    return ex_q, tr_q
