"""The model self-check: stored reference crops through the BOBBY2 graphs on this CPU, against stored fp32 outputs.

Why: int8 accuracy depends on the CPU's integer kernels. The u8s8 graphs shipped until 17 Dec 2026 tracked
within 0.001 AO of fp32 on an x86 with VNNI and on emulated Cortex-A72/A76, and collapsed (AO 0.09 against
0.68) on x86 without VNNI, where onnxruntime's 16-bit intermediate sums saturate: the box branch came out
12.5 % small on every crop, and the error compounds frame after frame. Nothing showed it before a flight.
So before the tracker is trusted, `check_model` runs the reference crops through the graphs the way the
runtime does and compares the track outputs with the fp32 ones the export stored.

Reference file: ``<fp32 stem>.selfcheck.npz`` next to the models (both the fp32 and the ``-int8`` graphs of
an export use the fp32 one), written by ``tu3-follow export`` (`write_reference`) from the crops in
``tracker/models/selfcheck_crops.npz``: crops of the project's procedural scene (sim_harness/scene.py, a
person in red walking on grass; no research data), made by ``python -m sim_harness.selfcheck_crops``.
On those crops the broken u8s8 graphs showed the same 12.5 % box shrink as on real footage.

The wide-look graph (``<stem>.wide.onnx``) is judged the same way: its fp32 outputs on the same crops
are stored in the reference as ``wide_obj``/``wide_cls``/``wide_loc`` (`add_wide_reference`, run by
``python -m tracker.training.resize --wide``), so neither graph needs the fp32 wide graph run at
start-up. A reference made before those keys existed still checks the int8 wide graph against the
fp32 wide graph run live, as before.

Tolerances (`FP32_TOLERANCE`, `INT8_TOLERANCE`) and why they are where they are:

- fp32 must match the stored fp32 outputs to 1e-3 (relative L1 of the cls map and of the box branch, |Δ|
  objectness). The same graph on another CPU or onnxruntime build differs only by float summation
  order, about 1e-6 here (x86 AVX-512 against the emulated aarch64 kernels); 1e-3 is 1000x that and far
  below anything that changes a box. A larger gap means the runtime itself computes something else: the
  service then refuses to follow.
- int8 against fp32: the box branch's mean within 3 % (a good int8 graph: 0.3 % on every CPU measured;
  the saturating one: 12.5 %), the cls map's relative L1 within 0.15 (good: 0.05; per-tensor weights,
  which also track badly: 0.2-0.5), the cls peak on the same cell, objectness within 0.05. Off: the
  service logs why and runs the fp32 graphs instead.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime as ort

from tracker.model_io import METADATA_KEY, ModelSpec, fp32_stem, model_paths, wide_path

log = logging.getLogger(__name__)

REFERENCE_SUFFIX = ".selfcheck.npz"
#: The committed input crops (procedural scene), cut at the shipped model's sizes.
CROPS_FILE = Path(__file__).resolve().parents[1] / "models" / "selfcheck_crops.npz"


class SelfCheckError(Exception):
    """The self-check could not run: reference file missing or unreadable, graphs that do not load."""


@dataclass(frozen=True)
class Tolerance:
    """Largest allowed difference from the stored fp32 outputs (all dimensionless)."""

    loc: float
    """|mean(box branch) / mean(fp32 box branch) - 1|: the box size the tracker reads off it."""
    cls: float
    """Relative L1 of the cls map (sum |Δ| / sum |fp32|)."""
    obj: float
    """|Δ objectness| (0..1)."""
    peak_may_move: bool
    """Whether the cls peak may leave fp32's cell."""


FP32_TOLERANCE = Tolerance(loc=1e-3, cls=1e-3, obj=1e-3, peak_may_move=False)
INT8_TOLERANCE = Tolerance(loc=0.03, cls=0.15, obj=0.05, peak_may_move=False)


@dataclass(frozen=True)
class SelfCheck:
    """The verdict on one model on this CPU; loc, cls and obj are the worst over the crops (see Tolerance)."""

    model: str
    quantized: bool
    ok: bool
    reason: str
    loc: float
    cls: float
    obj: float
    peak_moved: bool

    def summary(self) -> str:
        kind = "int8" if self.quantized else "fp32"
        verdict = "ok" if self.ok else f"OFF ({self.reason})"
        return (
            f"{kind} self-check {verdict}: box branch {self.loc * 100:.2f} %, cls {self.cls:.4f}, "
            f"obj {self.obj:.4f} from fp32 on {Path(self.model).name}"
        )


def reference_path(stem: Path) -> Path:
    """``<fp32 stem>.selfcheck.npz`` for the fp32 or ``-int8`` stem of an export."""
    fp32 = fp32_stem(stem)
    return fp32.with_name(fp32.name + REFERENCE_SUFFIX)


def _session(path: Path) -> ort.InferenceSession:
    from tracker.bobby2.runtime import session_options

    try:
        return ort.InferenceSession(str(path), session_options(1), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises untyped errors for a broken file
        raise SelfCheckError(f"{path}: onnxruntime cannot load it: {exc}") from exc


def _spec(session: ort.InferenceSession, path: Path) -> ModelSpec:
    meta = session.get_modelmeta().custom_metadata_map
    if METADATA_KEY not in meta:
        raise SelfCheckError(f"{path}: no metadata_props[{METADATA_KEY!r}]; re-export the model")
    return ModelSpec.from_json(meta[METADATA_KEY])


def _chw(images: np.ndarray, size: int) -> np.ndarray:
    """[K, H, W, 3] uint8 -> [K, 3, size, size] float32 raw BGR (resized with INTER_AREA if needed)."""
    out = [img if img.shape[0] == size else cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA) for img in images]
    return np.ascontiguousarray(np.stack(out).transpose(0, 3, 1, 2), np.float32)


def _run(stem: Path, z: np.ndarray, x: np.ndarray, track_path: Path | None = None) -> tuple[ModelSpec, list[list[np.ndarray]]]:
    """(spec, [[obj, cls, loc] per search crop]): exemplar features of all z crops fill the buffer
    (slot k = crop (i + k) mod K, all slots valid) for search crop i, as the runtime's buffer does.
    `track_path`: another track graph of the stem (its wide one) instead of ``<stem>.track.onnx``."""
    ex_path, tr_path = model_paths(stem)
    tr_path = track_path or tr_path
    for p in (ex_path, tr_path):
        if not p.is_file():
            raise SelfCheckError(f"{p} is missing")
    exemplar, track = _session(ex_path), _session(tr_path)
    spec = _spec(track, tr_path)
    if spec.head != "map":
        raise SelfCheckError(f"{tr_path}: the self-check reads the map head (obj, cls, loc); this head is {spec.head!r}")
    zin, xin = _chw(z, spec.exemplar_size), _chw(x, spec.search_size)
    zf = [exemplar.run(["zf"], {"z": zi[None]})[0][0] for zi in zin]
    outs = []
    for i in range(len(xin)):
        zbuf = np.stack([zf[(i + k) % len(zf)] for k in range(spec.beta)])[None]
        outs.append(track.run(["obj", "cls", "loc"], {"x": xin[i][None], "zbuf": zbuf, "zmask": np.ones((1, spec.beta), np.float32)}))
    return spec, outs


def _crops(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(z, x, sha256 of both) from the committed crops file."""
    try:
        data = np.load(path)
        z, x = np.ascontiguousarray(data["z"], np.uint8), np.ascontiguousarray(data["x"], np.uint8)
    except (OSError, KeyError, ValueError) as exc:
        raise SelfCheckError(f"self-check crops {path}: {exc} (made by `python -m sim_harness.selfcheck_crops`)") from exc
    return z, x, hashlib.sha256(z.tobytes() + x.tobytes()).hexdigest()


_WIDE = "wide_"  # key prefix of the wide graph's outputs in the reference file


_OUTPUTS = ("obj", "cls", "loc")


def _arrays(outs: list[list[np.ndarray]], prefix: str = "") -> dict[str, np.ndarray]:
    """[[obj, cls, loc] per crop] -> the reference file's arrays, keys `prefix` + output name."""
    return {f"{prefix}{k}": np.stack([o[i] for o in outs]) for i, k in enumerate(_OUTPUTS)}


def _refs(ref: dict[str, Any], prefix: str = "") -> list[list[np.ndarray]]:
    """The inverse of `_arrays`: [[obj, cls, loc] per crop] from the reference file's arrays."""
    return [list(t) for t in zip(*(ref[f"{prefix}{k}"] for k in _OUTPUTS), strict=True)]


def _load_reference(stem: Path, crops: Path) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """(reference arrays, z crops, x crops) of `stem`, the reference checked to be made from `crops`."""
    ref_path = reference_path(stem)
    try:
        ref = dict(np.load(ref_path))
        missing = [f"no {k!r}" for k in ("crops_sha256", *_OUTPUTS) if k not in ref]
    except (OSError, ValueError) as exc:
        missing, ref = [str(exc)], {}
    if missing:
        raise SelfCheckError(
            f"self-check reference {ref_path}: {', '.join(missing)} (made by `tu3-follow export`; see tracker/bobby2/selfcheck.py)"
        )
    z, x, have = _crops(crops)
    if str(ref["crops_sha256"]) != have:
        raise SelfCheckError(f"self-check reference {ref_path} was made from other crops than {crops}; re-export the model")
    return ref, z, x


def write_reference(stem: Path, crops: Path = CROPS_FILE) -> Path:
    """Run the fp32 graphs at `stem` on `crops`; store their outputs (and the crops' hash) in
    `reference_path(stem)`, the wide graph's too when the export has one."""
    z, x, digest = _crops(crops)
    _, outs = _run(stem, z, x)
    arrays = _arrays(outs)
    if wide_path(stem).is_file():
        arrays.update(_arrays(_run(stem, z, x, wide_path(stem))[1], _WIDE))
    out = reference_path(stem)
    stored: dict[str, Any] = {"crops_sha256": np.array(digest), **arrays}
    np.savez_compressed(out, **stored)
    return out


def add_wide_reference(stem: Path, crops: Path = CROPS_FILE) -> Path:
    """Add the fp32 wide graph's outputs to the existing reference of `stem` (the track graph's stay
    as they are): what ``resize --wide`` runs after writing ``<stem>.wide.onnx``."""
    fp32 = fp32_stem(stem)
    ref, z, x = _load_reference(stem, crops)
    if not wide_path(fp32).is_file():
        raise SelfCheckError(f"{wide_path(fp32)} is missing")
    ref.update(_arrays(_run(fp32, z, x, wide_path(fp32))[1], _WIDE))
    np.savez_compressed(reference_path(stem), **ref)
    return reference_path(stem)


def check_model(stem: Path, crops: Path = CROPS_FILE) -> SelfCheck:
    """Run the reference crops through the graphs at `stem` on this CPU and judge them against fp32.

    Raises SelfCheckError when it cannot run (no reference file, graphs that do not load).
    """
    ref, z, x = _load_reference(stem, crops)
    spec, outs = _run(stem, z, x)
    refs = _refs(ref)
    _check_fit(outs, refs, stem, stem, "re-export it")
    tol = INT8_TOLERANCE if spec.quantized else FP32_TOLERANCE
    loc, cls, obj, moved, bad = _judge(outs, refs, tol, "")
    fp32 = fp32_stem(stem)
    w_refs: list[list[np.ndarray]] | None = None
    if wide_path(stem).is_file() and f"{_WIDE}loc" in ref:
        w_refs = _refs(ref, _WIDE)
    elif spec.quantized and wide_path(stem).is_file() and wide_path(fp32).is_file():
        # An older reference without the wide graph's outputs: the fp32 wide graph run here on the same
        # crops stands in (fp32 on this CPU is what the check above holds to 1e-3 of the export's).
        w_refs = _run(fp32, z, x, wide_path(fp32))[1]
    if w_refs is not None:
        _, w_outs = _run(stem, z, x, wide_path(stem))
        _check_fit(w_outs, w_refs, stem, wide_path(stem), "re-run resize --wide")
        w = _judge(w_outs, w_refs, tol, "wide graph: ")
        loc, cls, obj, moved = max(loc, w[0]), max(cls, w[1]), max(obj, w[2]), moved or w[3]
        bad += w[4]
    return SelfCheck(str(stem), spec.quantized, not bad, "; ".join(bad) or "within tolerance", loc, cls, obj, moved)


def _check_fit(outs: list[list[np.ndarray]], refs: list[list[np.ndarray]], stem: Path, graph: Path, remedy: str) -> None:
    """The reference of `stem` holds as many crops as `graph` ran, with a box branch of the same shape."""
    if len(outs) != len(refs) or outs[0][2].shape != refs[0][2].shape:
        raise SelfCheckError(f"self-check reference {reference_path(stem)} does not fit {graph} (another model?); {remedy}")


def _judge(
    outs: list[list[np.ndarray]], refs: list[list[np.ndarray]], tol: Tolerance, what: str
) -> tuple[float, float, float, bool, list[str]]:
    """(loc, cls, obj, peak moved, what is out of tolerance) of [obj, cls, loc] outputs against references."""
    loc = max(abs(float(o[2].mean()) / max(float(r[2].mean()), 1e-9) - 1.0) for o, r in zip(outs, refs, strict=True))
    cls = max(float(np.abs(o[1] - r[1]).sum()) / max(float(np.abs(r[1]).sum()), 1e-9) for o, r in zip(outs, refs, strict=True))
    obj = max(float(np.abs(o[0] - r[0]).max()) for o, r in zip(outs, refs, strict=True))
    moved = any(int(np.argmax(o[1])) != int(np.argmax(r[1])) for o, r in zip(outs, refs, strict=True))
    bad = []
    if not loc <= tol.loc:
        bad.append(f"{what}box branch {loc * 100:.2f} % from fp32 (limit {tol.loc * 100:g} %)")
    if not cls <= tol.cls:
        bad.append(f"{what}cls map {cls:.4f} from fp32 (limit {tol.cls:g})")
    if not obj <= tol.obj:
        bad.append(f"{what}objectness {obj:.4f} from fp32 (limit {tol.obj:g})")
    if moved and not tol.peak_may_move:
        bad.append(f"{what}cls peak moved")
    return loc, cls, obj, moved, bad
