"""Static QDQ int8 quantisation of the BOBBY2 graphs, with the nodes that matter kept float by measurement.

Recipe (`DEFAULT_RECIPE`): onnxruntime ``quantize_static``, QDQ, per-channel 7-bit int8 weights
(``reduce_range``), uint8 activations, percentile-99.999 ranges on 64 calibration crops, Conv/MatMul/Gemm
only. Never dynamic quantisation: it turns convolutions into ConvInteger, 4-5x slower than fp32 here.

Why reduce_range (17 Dec 2026, issue 14): the u8s8 recipe with full 8-bit weights tracked within 0.001
AO of fp32 on an x86 with VNNI and on emulated Cortex-A72/A76, and collapsed on x86 without VNNI: there
onnxruntime's u8s8 kernels (vpmaddubsw) add two uint8 x int8 products into a saturating int16, and
255 * 127 * 2 > 32767. With 7-bit weights a pair is at most 2 * 255 * 64 < 32768: no kernel saturates,
so every CPU computes the same integers. Measured on the 7 validation videos (`tu3-follow eval`,
shipped step-1465 model, fp32 AO 0.676), Intel Xeon Skylake-SP, AVX-512 without VNNI:
- u8s8, 8-bit weights (the recipe before): AO 0.093; box branch 12.7 % small on 96 held-out crops.
- u8s8, reduce_range (this default): AO 0.666; box branch 0.05 % off.
- u8u8 (uint8 weights): AO 0.657; box branch 0.3 % off.
- s8s8 (int8 symmetric activations): box branch 58 % small: broken too.
- reduce_range with per-tensor weights: cls map 1.1 relative L1: broken (per-channel stays).
The same graphs on AVX2 without VNNI (qemu-x86_64 -cpu Haswell) and on emulated Cortex-A72/A76: see
README.md ("int8 per CPU").

Which nodes stay float is measured, not guessed (`sensitivity`): every quantisable node of both graphs
(113 for pi at 191 px) is quantised on its own, all others float, and the error it alone causes on the
track outputs (cls map values and peak, loc at the peak, objectness; `OutputError`) is measured on
held-out crops. `plan_int8` keeps the `KEEP_FLOAT` worst float; `export --int8` uses the list it
produced, stored in `KEEP_FLOAT_NODES` (re-measure with ``python -m tracker.training.quantize``).
Calibration and held-out crops both come from training clips only (split.VALIDATION_VIDEOS and
split.TEST_VIDEOS are never read), cut with tracker.crop as the runtime cuts them, from different
random frames and shifts (seeds 0 and 1).

What was measured before (14 Dec 2026, 8-bit weights, on an x86 with VNNI/AMX; validation AO from the onnxruntime runtime on the 7 validation
videos, all variants in one run; the shipped pi model: 191 px, mean fusion, runs/pi191/best.pt =
step 1215; fp32 AO 0.676, and `tu3-follow eval` gave bobby2 0.676 / bobby2-int8 (this default) 0.675):
- The ranking had the same top on every checkpoint tried (the 255-px 23:44 model, 191-px steps 0 and
  1215): the first convolutions of the backbone, in both graphs, dominate (features.0 conv, then
  features.1 conv.0), then a few early-stage convs. Their inputs have the widest ranges (raw 0..255
  pixels, BatchNorm folded); the head and objectness rank low.
- All 113 nodes int8: AO 0.644. 8 kept float (this default): 0.675; 16: 0.676; 24: 0.664 (car16_1
  0.48, noise). The 23:44 recipe (track backbone float, percentile 99.99): 0.673.
- With the same 8 kept float: percentile 99.99 0.672, MinMax 0.672, symmetric int8 activations 0.675,
  asymmetric int8 activations 0.663, per-tensor weights 0.515. Entropy gave the same ranges as MinMax
  (identical results on the step-0 model) and is slow. Differences below about 0.01 are noise: car16_1
  alone moves between 0.47 and 0.63 across variants whose output errors differ little.
- truck4_1 (a 4x3-px truck) made the 23:44 gap (0.509 fp32 -> 0.021 int8) and is not a quantisation
  question: the fp32 model itself loses or keeps it by chance (the 191-px model loses it in fp32, 0.028). fp32 copies of the 255-px model with every weight scaled by
  (1 + 1e-4 N(0,1)) scored truck4_1 0.02 / 0.48 / 0.31 (AO 0.671 / 0.731 / 0.708) against 0.509
  unperturbed; with 1e-3, 0.02-0.24. Its objectness sits at the 0.5 presence threshold for most of
  the clip, so any change, int8 included, decides whether it is re-found. Judge int8 on the other six
  videos too.
- Speed (`tracker.bench`, 1 thread, this 2-core x86 with VNNI/AMX, median ms per update, two runs):
  fp32 2.6 / 2.6, this default 3.4 / 2.9, all int8 4.4 / 3.9, 16 float 3.3 / 2.9, 23:44 recipe 2.7 / 2.4.
  int8 is slower here: QLinearConv on these small depthwise/SE blocks plus the Q/DQ and layout
  transposes around the float HardSwish/SE ops cost more than fp32's NCHWc convs; quantising
  Add/Mul/GlobalAveragePool/Concat too saved about 10 % and raised the error. Whether int8 pays on the
  Pi (Cortex-A72 without dot-product instructions, A76 with) must be measured there (`tu3-follow bench`).
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from tracker.crop import context_side, crop_square
from tracker.model_io import ModelSpec, model_paths, write_metadata
from tracker.training import TrainingError

if TYPE_CHECKING:
    import onnxruntime as ort

    from tracker.training.models import Bobby2Paper, Bobby2Pi

log = logging.getLogger(__name__)

QUANTIZED_OPS = ("Conv", "MatMul", "Gemm")
Graph = Literal["exemplar", "track"]


class QuantizeError(TrainingError):
    """int8 quantisation failed: no usable calibration crops, a graph without its metadata, ...
    (a TrainingError, so `tu3-follow export` reports it as one line and exits 2)."""


def int8_stem(stem: Path) -> Path:
    return stem.with_name(stem.name + "-int8")


@dataclass(frozen=True)
class QuantRecipe:
    """How activations and weights are calibrated and stored (the onnxruntime options that matter)."""

    method: Literal["minmax", "percentile", "entropy"] = "percentile"
    percentile: float = 99.99
    """Percentile of |activation| kept in range (method "percentile" only)."""
    per_channel: bool = True
    """One weight scale per output channel (depthwise convs need it)."""
    activations: Literal["uint8", "int8"] = "uint8"
    symmetric_activations: bool = False
    weights: Literal["int8", "uint8"] = "int8"
    """Weight type: int8 gives onnxruntime's u8s8 kernels, uint8 its u8u8 ones."""
    reduce_range: bool = False
    """7-bit weights (onnxruntime's ``reduce_range``): a u8s8 product pair then fits the 16-bit
    intermediate sum of x86 kernels without VNNI (2 * 255 * 64 < 32768)."""
    op_types: tuple[str, ...] = QUANTIZED_OPS
    """Operator types given QDQ pairs; more types keep more of the graph in int8 between convs."""

    def describe(self) -> str:
        how = f"percentile {self.percentile}" if self.method == "percentile" else self.method
        bits = "7-bit " if self.reduce_range else ""
        return (
            f"{how}, {'per-channel' if self.per_channel else 'per-tensor'} {bits}{self.weights} weights, "
            f"{'symmetric ' if self.symmetric_activations else ''}{self.activations} activations"
        )

    def ort_options(self) -> dict[str, object]:
        """Keyword arguments for onnxruntime.quantization.quantize_static."""
        from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType

        method = {
            "minmax": CalibrationMethod.MinMax,
            "percentile": CalibrationMethod.Percentile,
            "entropy": CalibrationMethod.Entropy,
        }[self.method]
        extra: dict[str, object] = {"ActivationSymmetric": self.symmetric_activations}
        if self.method == "percentile":
            extra["CalibPercentile"] = self.percentile
        return {
            "quant_format": QuantFormat.QDQ,
            "per_channel": self.per_channel,
            "activation_type": QuantType.QUInt8 if self.activations == "uint8" else QuantType.QInt8,
            "weight_type": QuantType.QInt8 if self.weights == "int8" else QuantType.QUInt8,
            "reduce_range": self.reduce_range,
            "op_types_to_quantize": list(self.op_types),
            "calibrate_method": method,
            "extra_options": extra,
        }


#: The export default (see the module docstring for how it was chosen).
DEFAULT_RECIPE = QuantRecipe(percentile=99.999, reduce_range=True)
#: Nodes kept float: the most sensitive ones by `sensitivity` (of about 113 in both graphs).
KEEP_FLOAT = 8
#: Held-out crops the sensitivity is measured on (training clips, another seed than calibration).
HELD_OUT_CROPS = 96
_BB = "/backbone/features/features."
#: What `export --int8` keeps float: the KEEP_FLOAT worst nodes by `plan_int8` (DEFAULT_RECIPE, 64
#: calibration + 96 held-out crops), measured with ``python -m tracker.training.quantize`` on the
#: shipped 191-px model (runs/pi191/best.pt, step 1215; the same 8 on its step 0). A name missing from
#: a graph (the architecture changed) makes export measure the list instead.
KEEP_FLOAT_NODES: dict[str, tuple[str, ...]] = {
    "exemplar": (f"{_BB}0/features.0.0/Conv", f"{_BB}1/conv/conv.0/Conv"),
    "track": (
        f"{_BB}0/features.0.0/Conv",
        f"{_BB}1/conv/conv.0/Conv",
        f"{_BB}5/conv/conv.0/Conv",
        f"{_BB}7/conv/conv.3/Conv",
        f"{_BB}2/conv/conv.0/Conv",
        f"{_BB}5/conv/conv.3/Conv",
    ),
}


# --------------------------------------------------------------------------- crops


@dataclass(frozen=True)
class CropSet:
    """Real crops cut as the runtime cuts them: per sample the exemplar crop of frame t, the β buffer
    exemplar crops (t-1, t-1-ξ, ...), which slots are valid, and a search crop around frame t."""

    z: np.ndarray  # [N, 3, Z, Z] float32 raw BGR
    buffer: np.ndarray  # [N, β, 3, Z, Z]
    zmask: np.ndarray  # [N, β] 1 = valid slot
    x: np.ndarray  # [N, 3, X, X]
    positive: np.ndarray  # [N] bool: the search crop is centred near the target (else 0.6-side shifts)

    def __len__(self) -> int:
        return int(self.x.shape[0])


def calibration_crops(spec: ModelSpec, root: Path, count: int, seed: int = 0) -> CropSet:
    """`count` samples from the training clips of the GOT-10k folder `root` (30 % off-target search crops)."""
    from tracker.datasets import DatasetError, open_dataset
    from tracker.training.split import is_test, is_validation

    try:
        train = [s for s in open_dataset(root) if not is_validation(s.name) and not is_test(s.name)]
    except DatasetError as exc:
        raise QuantizeError(f"calibration data {root}: {exc}") from exc
    if not any(int(np.count_nonzero(~np.asarray(s.absent))) >= 2 for s in train):
        raise QuantizeError(f"no training clip with 2+ visible frames in {root}")
    return crops_from(spec, train, count, seed)


def crops_from(spec: ModelSpec, sequences: Sequence[object], count: int, seed: int = 0) -> CropSet:
    """`count` samples from `sequences` (tracker.datasets.Sequence-like: boxes, absent, read_frame)."""
    train = [s for s in sequences if int(np.count_nonzero(~np.asarray(s.absent))) >= 2]  # type: ignore[attr-defined]
    if not train or count < 1:
        raise QuantizeError(f"no sequence with 2+ visible frames (or count {count} < 1)")
    X, Z, beta = spec.search_size, spec.exemplar_size, spec.beta
    rng = np.random.default_rng(seed)

    def crop(seq: object, i: int, side_scale: float, size: int, shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        frame = seq.read_frame(i)  # type: ignore[attr-defined]
        x, y, w, h = (float(v) for v in seq.boxes[i])  # type: ignore[attr-defined]
        side = context_side(w, h, spec.context_amount) * side_scale
        c, _ = crop_square(frame, (x + w / 2 + shift[0] * side, y + h / 2 + shift[1] * side), side, size)
        return np.ascontiguousarray(c.transpose(2, 0, 1), np.float32)

    zs: list[np.ndarray] = []
    bufs: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    xs: list[np.ndarray] = []
    pos: list[bool] = []
    while len(xs) < count:
        seq = train[int(rng.integers(0, len(train)))]
        present = np.flatnonzero(~np.asarray(seq.absent))  # type: ignore[attr-defined]
        t = int(rng.choice(present[1:]))
        zs.append(crop(seq, t, 1.0, Z))
        negative = rng.random() < 0.3
        pos.append(not negative)
        sx, sy = (float(v) for v in rng.normal(0, 0.6 if negative else 0.1, 2))
        xs.append(crop(seq, t, X / Z * float(np.exp(rng.uniform(-0.2, 0.2))), X, (sx, sy)))
        slots = []
        for k in range(beta):
            f = int(present[max(0, int(np.searchsorted(present, t - 1 - 10 * k)) - 1)])
            slots.append(crop(seq, f, 1.0, Z))
        bufs.append(np.stack(slots))
        valid = int(rng.integers(1, beta + 1))
        mask = np.zeros(beta, np.float32)
        mask[:valid] = 1.0
        masks.append(mask)
    return CropSet(np.stack(zs), np.stack(bufs), np.stack(masks), np.stack(xs), np.asarray(pos, bool))


# --------------------------------------------------------------------------- running graphs


def _session(path: Path) -> ort.InferenceSession:
    import onnxruntime as ort

    from tracker.bobby2.runtime import session_options

    return ort.InferenceSession(str(path), session_options(1), providers=["CPUExecutionProvider"])


def buffers(exemplar: Path, crops: CropSet) -> np.ndarray:
    """[N, β, C, h, w] buffers made by the exemplar graph at `exemplar` (empty slots zero, as the runtime)."""
    sess = _session(exemplar)
    n, beta = crops.zmask.shape
    out: np.ndarray | None = None
    for i in range(n):
        for k in range(beta):
            if crops.zmask[i, k] == 0:
                continue
            zf = sess.run(None, {"z": crops.buffer[i, k][None]})[0][0]
            if out is None:
                out = np.zeros((n, beta, *zf.shape), np.float32)
            out[i, k] = zf
    if out is None:
        raise QuantizeError("crop set has no valid buffer slot")
    return out


def track_feeds(crops: CropSet, zbuf: np.ndarray) -> list[dict[str, np.ndarray]]:
    return [{"x": crops.x[i][None], "zbuf": zbuf[i][None], "zmask": crops.zmask[i][None]} for i in range(len(crops))]


def run_track(track: Path, feeds: Sequence[dict[str, np.ndarray]]) -> list[list[np.ndarray]]:
    sess = _session(track)
    return [sess.run(["obj", "cls", "loc"], f) for f in feeds]


@dataclass(frozen=True)
class OutputError:
    """How far int8 track outputs are from fp32 ones, averaged over crops; every term is dimensionless.

    On crops around the target: peak, how much fp32 score is lost where int8 puts the cls peak
    (1 - cls_fp32[argmax cls_int8] / max cls_fp32: 0 when the peak stays or moves to an equally good
    cell, up to 1 when it jumps to background; the tracker's box centre), and loc, the mean |Δ| of l/t/r/b at fp32's peak relative to their mean (its size). On all
    crops: cls, the L1 of the cls map relative to fp32's, and obj, the mean |Δ objectness|.
    """

    peak: float
    cls: float
    loc: float
    obj: float

    @property
    def total(self) -> float:
        return self.peak + self.cls + self.loc + self.obj

    def __str__(self) -> str:
        return (
            f"total {self.total:.4f} (peak {self.peak:.4f}, cls {self.cls:.4f}, "
            f"loc {self.loc:.4f}, obj {self.obj:.4f})"
        )


def output_error(
    ref: Sequence[Sequence[np.ndarray]], got: Sequence[Sequence[np.ndarray]], positive: np.ndarray
) -> OutputError:
    """Compare (obj, cls, loc) outputs crop by crop; `positive` marks crops around the target."""
    peak_e, cls_e, loc_e, obj_e = [], [], [], []
    for (obj_f, cls_f, loc_f), (obj_q, cls_q, loc_q), pos in zip(ref, got, positive, strict=True):
        cls_e.append(float(np.abs(cls_q - cls_f).sum() / max(float(np.abs(cls_f).sum()), 1e-6)))
        obj_e.append(float(abs(float(obj_q.ravel()[0]) - float(obj_f.ravel()[0]))))
        if not pos:
            continue
        p_f = np.unravel_index(int(np.argmax(cls_f)), cls_f.shape)
        p_q = np.unravel_index(int(np.argmax(cls_q)), cls_q.shape)
        peak_e.append(float(1.0 - cls_f[p_q] / max(float(cls_f[p_f]), 1e-6)))
        at_f, at_q = loc_f[0, :, p_f[2], p_f[3]], loc_q[0, :, p_f[2], p_f[3]]
        loc_e.append(float(np.abs(at_q - at_f).mean() / max(float(np.abs(at_f).mean()), 1e-6)))
    if not peak_e:
        raise QuantizeError("no crop around the target to measure the peak on")
    return OutputError(*(float(np.mean(v)) for v in (peak_e, cls_e, loc_e, obj_e)))


# --------------------------------------------------------------------------- quantising


class _Feeds:
    """onnxruntime CalibrationDataReader over a list of feeds."""

    def __init__(self, feeds: Sequence[dict[str, np.ndarray]]) -> None:
        self._it = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)


@dataclass
class GraphQuantizer:
    """One fp32 graph, pre-processed and calibrated once; `quantize()` then writes int8 variants fast.

    Calibration (the slow part) runs on the first `quantize()` and its tensor ranges are cached in
    `work`, so variants that differ only in which nodes stay float share identical ranges.
    """

    fp32: Path
    work: Path
    feeds: Sequence[dict[str, np.ndarray]]
    recipe: QuantRecipe
    _pre: Path | None = field(default=None, init=False)

    @property
    def pre(self) -> Path:
        if self._pre is None:
            from onnxruntime.quantization.shape_inference import quant_pre_process

            self.work.mkdir(parents=True, exist_ok=True)
            self._pre = self.work / f"{self.fp32.stem}.pre.onnx"
            quant_pre_process(str(self.fp32), str(self._pre), skip_symbolic_shape=True)
        return self._pre

    def nodes(self) -> list[str]:
        """Names of the quantisable nodes, in graph order."""
        import onnx

        return [n.name for n in onnx.load(str(self.pre)).graph.node if n.op_type in QUANTIZED_OPS]

    def quantize(self, out: Path, *, exclude: Sequence[str] = (), only: Sequence[str] = ()) -> Path:
        """Write an int8 graph to `out`: all quantisable nodes but `exclude`, or just `only` if given."""
        from onnxruntime.quantization import quantize_static

        cache = self.work / f"{self.fp32.stem}.calib.json"
        quantize_static(
            str(self.pre),
            str(out),
            _Feeds(self.feeds),  # type: ignore[arg-type]
            nodes_to_exclude=list(exclude),
            nodes_to_quantize=list(only),
            calibration_cache_path=str(cache),
            **self.recipe.ort_options(),  # type: ignore[arg-type]
        )
        return out


@dataclass(frozen=True)
class NodeSensitivity:
    graph: Graph
    node: str
    error: OutputError  # track-output error with only this node quantised


@dataclass(frozen=True)
class Int8Plan:
    """What `plan_int8` found: the ranking, what stays float, and the errors that justify it."""

    ranking: tuple[NodeSensitivity, ...]
    keep_float: dict[str, tuple[str, ...]]  # graph -> node names kept float
    error_all_int8: OutputError
    error_plan: OutputError


class _Pair:
    """Both graphs of a model with cached fp32 reference outputs on the held-out crops."""

    def __init__(self, exemplar: GraphQuantizer, track: GraphQuantizer, held: CropSet) -> None:
        self.q = {"exemplar": exemplar, "track": track}
        self.held = held
        self.zbuf_fp32 = buffers(exemplar.fp32, held)
        self.ref = run_track(track.fp32, track_feeds(held, self.zbuf_fp32))

    def error(self, exemplar: Path, track: Path) -> OutputError:
        zbuf = self.zbuf_fp32 if exemplar == self.q["exemplar"].fp32 else buffers(exemplar, self.held)
        return output_error(self.ref, run_track(track, track_feeds(self.held, zbuf)), self.held.positive)


def sensitivity(pair: _Pair, work: Path, progress: Callable[[str], None] | None = None) -> list[NodeSensitivity]:
    """Each quantisable node quantised alone; sorted by the track-output error it causes, worst first."""
    ranking: list[NodeSensitivity] = []
    ex, tr = pair.q["exemplar"], pair.q["track"]
    for graph, gq in (("exemplar", ex), ("track", tr)):
        for node in gq.nodes():
            out = gq.quantize(work / "one.onnx", only=[node])
            err = pair.error(out, tr.fp32) if graph == "exemplar" else pair.error(ex.fp32, out)
            ranking.append(NodeSensitivity(graph, node, err))  # type: ignore[arg-type]
            if progress:
                progress(node)
    ranking.sort(key=lambda s: s.error.total, reverse=True)
    return ranking


def _quantize_both(pair: _Pair, work: Path, keep: dict[str, tuple[str, ...]]) -> tuple[Path, Path]:
    return (
        pair.q["exemplar"].quantize(work / "plan.exemplar.onnx", exclude=keep.get("exemplar", ())),
        pair.q["track"].quantize(work / "plan.track.onnx", exclude=keep.get("track", ())),
    )


# --------------------------------------------------------------------------- the export-time procedure


def _read_spec(path: Path) -> ModelSpec:
    from tracker.model_io import METADATA_KEY, read_metadata

    spec = read_metadata(path)
    if spec is None:
        raise QuantizeError(f"{path}: no metadata_props[{METADATA_KEY!r}]; export the fp32 graphs first")
    if spec.head != "map":
        raise QuantizeError(f"{path}: int8 is measured on the map head (obj, cls, loc); this head is {spec.head!r}")
    return spec


def _setup(stem: Path, calib_root: Path, work: Path, recipe: QuantRecipe, count: int, held_count: int) -> _Pair:
    """Calibration crops (seed 0) and held-out crops (seed 1) from training clips, fp32 references."""
    ex, tr = model_paths(stem)
    spec = _read_spec(tr)
    calib = calibration_crops(spec, calib_root, count, seed=0)
    held = calibration_crops(spec, calib_root, held_count, seed=1)
    exq = GraphQuantizer(ex, work, [{"z": z[None]} for z in calib.z], recipe)
    trq = GraphQuantizer(tr, work, track_feeds(calib, buffers(ex, calib)), recipe)
    return _Pair(exq, trq, held)


def _plan(pair: _Pair, work: Path, ranking: Sequence[NodeSensitivity], keep: dict[str, tuple[str, ...]]) -> tuple[Int8Plan, Path, Path]:
    all_int8 = pair.error(*_quantize_both(pair, work, {"exemplar": (), "track": ()}))
    q_ex, q_tr = _quantize_both(pair, work, keep)
    planned = pair.error(q_ex, q_tr)
    log.info("int8: all nodes %s; %d kept float %s", all_int8, sum(map(len, keep.values())), planned)
    plan = Int8Plan(tuple(ranking), keep, all_int8, planned)
    return plan, q_ex, q_tr


def plan_int8(
    stem: Path,
    calib_root: Path,
    work: Path,
    *,
    recipe: QuantRecipe = DEFAULT_RECIPE,
    count: int = 64,
    held_count: int = HELD_OUT_CROPS,
    keep_float: int = KEEP_FLOAT,
    progress: bool = True,
) -> tuple[Int8Plan, Path, Path]:
    """Measure every node's sensitivity on the fp32 graphs at `stem`, keep the worst `keep_float`
    float, and write the int8 graphs into `work`; returns (plan, exemplar path, track path)."""
    from tqdm import tqdm

    pair = _setup(stem, calib_root, work, recipe, count, held_count)
    total = len(pair.q["exemplar"].nodes()) + len(pair.q["track"].nodes())
    with tqdm(total=total, desc="int8 sensitivity", unit="node", disable=not progress, leave=False) as bar:
        ranking = sensitivity(pair, work, progress=lambda _node: bar.update(1))
    worst = ranking[:keep_float]
    keep = {g: tuple(s.node for s in worst if s.graph == g) for g in ("exemplar", "track")}
    return _plan(pair, work, ranking, keep)


def quantize_model(
    model: Bobby2Pi | Bobby2Paper | None,
    stem: Path,
    calib_root: Path,
    spec: ModelSpec,
    count: int = 64,
    *,
    recipe: QuantRecipe = DEFAULT_RECIPE,
    keep_float: dict[str, tuple[str, ...]] | None = None,
    measure: int | None = None,
    held_count: int | None = None,
    progress: bool = True,
) -> tuple[Path, Path]:
    """Quantise the fp32 graphs at `stem` into `<stem>-int8.*.onnx` (what `export --int8` runs).

    Kept float: `keep_float` (default KEEP_FLOAT_NODES, measured), or, with `measure=k`, the k worst
    nodes by `sensitivity` measured now; if a stored node name is not in the graph (the architecture
    changed), the list is measured now with k = KEEP_FLOAT. Either way the int8 and all-nodes-int8
    errors on `held_count` (default `count`) held-out crops go into the spec's `extra`, with what was
    kept float. `model` is not needed (crops and buffers come from the fp32 ONNX graphs); it stays
    in the signature the export CLI calls.
    """

    del model
    if spec.head != "map":
        return _quantize_unmeasured(stem, calib_root, spec, count, recipe)
    held = held_count or count
    ex_q, tr_q = model_paths(int8_stem(stem))
    with tempfile.TemporaryDirectory(prefix="tu3-int8-") as tmp:
        work = Path(tmp)
        keep = keep_float if keep_float is not None else KEEP_FLOAT_NODES
        if measure is None:
            pair = _setup(stem, calib_root, work, recipe, count, held)
            missing = [n for g, names in keep.items() for n in names if n not in pair.q[g].nodes()]
            if missing:
                log.warning("int8: %s not in %s (graph changed); measuring the sensitivity instead", missing, stem)
                measure = KEEP_FLOAT
        if measure is None:
            plan, q_ex, q_tr = _plan(pair, work, (), keep)
            rule = "stored list KEEP_FLOAT_NODES (tracker/training/quantize.py, how it was measured is there)"
        else:
            plan, q_ex, q_tr = plan_int8(
                stem, calib_root, work, recipe=recipe, count=count, held_count=held, keep_float=measure, progress=progress
            )
            rule = f"the {measure} nodes whose lone quantisation moved the track outputs most on {held} held-out crops"
        ex_q.write_bytes(q_ex.read_bytes())
        tr_q.write_bytes(q_tr.read_bytes())
    _write_int8_spec(
        spec,
        (ex_q, tr_q),
        recipe,
        f"{count} real crops from training clips of {calib_root}",
        {g: list(nodes) for g, nodes in plan.keep_float.items()},
        rule,
        {
            "int8_error_all_nodes": round(plan.error_all_int8.total, 4),
            "int8_error": round(plan.error_plan.total, 4),
            "int8_error_crops": f"{held} held-out training-clip crops (OutputError.total)",
        },
    )
    return ex_q, tr_q


def _write_int8_spec(
    spec: ModelSpec,
    paths: tuple[Path, Path],
    recipe: QuantRecipe,
    calibration: str,
    keep_float: dict[str, list[str]],
    rule: str,
    more: dict[str, object] | None = None,
) -> None:
    """The fp32 spec marked quantized, with what was quantised and how, into both int8 graphs."""
    qspec = replace(
        spec,
        quantized=True,
        extra={
            **spec.extra,
            "int8_recipe": f"static QDQ, {recipe.describe()}, {'/'.join(recipe.op_types)} only",
            "calibration": calibration,
            "int8_keep_float": keep_float,
            "int8_keep_float_rule": rule,
            **(more or {}),
        },
    )
    for path in paths:
        write_metadata(path, qspec)


def _quantize_unmeasured(stem: Path, calib_root: Path, spec: ModelSpec, count: int, recipe: QuantRecipe) -> tuple[Path, Path]:
    """The paper's box head has no cls map to measure sensitivity on: both graphs quantised whole."""

    ex, tr = model_paths(stem)
    ex_q, tr_q = model_paths(int8_stem(stem))
    calib = calibration_crops(spec, calib_root, count, seed=0)
    with tempfile.TemporaryDirectory(prefix="tu3-int8-") as tmp:
        GraphQuantizer(ex, Path(tmp), [{"z": z[None]} for z in calib.z], recipe).quantize(ex_q)
        GraphQuantizer(tr, Path(tmp), track_feeds(calib, buffers(ex, calib)), recipe).quantize(tr_q)
    _write_int8_spec(
        spec,
        (ex_q, tr_q),
        recipe,
        f"{count} real crops from training clips of {calib_root}",
        {"exemplar": [], "track": []},
        f"head {spec.head!r}: not measured (no cls map), everything quantised",
    )
    return ex_q, tr_q


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tracker.training.quantize --stem S --calib DIR``: measure the ranking and the plan for an
    exported fp32 model, print them, and optionally write them as JSON (how KEEP_FLOAT_NODES is made)."""
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m tracker.training.quantize", description=main.__doc__)
    parser.add_argument("--stem", type=Path, required=True, help="fp32 model stem (from tu3-follow export)")
    parser.add_argument("--calib", type=Path, required=True, help="GOT-10k root; only its training clips are read")
    parser.add_argument("--keep-float", type=int, default=KEEP_FLOAT, help="nodes kept float")
    parser.add_argument("--count", type=int, default=64, help="calibration crops")
    parser.add_argument("--held", type=int, default=HELD_OUT_CROPS, help="held-out crops")
    parser.add_argument("--json", type=Path, default=None, help="write ranking and plan here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        with tempfile.TemporaryDirectory(prefix="tu3-int8-") as tmp:
            plan, _, _ = plan_int8(
                args.stem, args.calib, Path(tmp), count=args.count, held_count=args.held, keep_float=args.keep_float
            )
    except QuantizeError as exc:
        log.error("%s", exc)
        return 2
    for i, s in enumerate(plan.ranking[: max(20, args.keep_float)]):
        print(f"{i:3d} {s.graph:8s} {s.node:60s} {s.error}")
    print(f"all nodes int8: {plan.error_all_int8}")
    print(f"{args.keep_float} kept float: {plan.error_plan}")
    print(json.dumps(plan.keep_float, indent=1))
    if args.json:
        rows = [{"graph": s.graph, "node": s.node, **vars(s.error), "total": s.error.total} for s in plan.ranking]
        args.json.write_text(
            json.dumps(
                {
                    "keep_float": plan.keep_float,
                    "error_all_int8": vars(plan.error_all_int8),
                    "error_plan": vars(plan.error_plan),
                    "ranking": rows,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
