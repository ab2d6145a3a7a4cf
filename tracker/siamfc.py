"""SiamFC (Bertinetto et al., ECCV-W 2016) as a peer: the classic pipeline on onnxruntime.

`siamfc` runs the original colour AlexNet, `siamfc-fd30` the feature-distilled 30 %-width student
(FDSiamFC, 213,950 parameters); both from ../shared/peers/siamfc (research-use weights, read from
there, never committed). The ONNX graphs are built once, at first use, by a converter subprocess
(``python -m tracker.training.siamfc_net``, the only place torch is used) into the research cache
(tracker/research_cache.py: ``$TU3_CACHE_DIR`` or ``~/.cache/tu3-follow``).

Pipeline (siamfc-pytorch's `TrackerSiamFC`, the authors' hyper-parameters): 127-px exemplar with
context 0.5, 255-px search at 3 scales 1.0375^{-1,0,1}, response 17x17 upsampled x16 (bicubic),
off-centre scales x0.9745, the best scale's map normalised and blended with a Hann window (0.176),
displacement = peak offset x stride 8 / 16 x search side / 255, size updated with lr 0.59 toward the
chosen scale. Crops pad with the frame's mean colour at init (SiamFC's `avg_color`). SiamFC has no
presence output: it always reports the target present; its score is the raw peak through a logistic
(diagnostic only, nothing gates on it).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tracker.base import Box, TrackerError, TrackerUnavailable, TrackResult, check_box, check_frame
from tracker.crop import context_side, crop_square
from tracker.research_cache import SIAMFC_DIR_ENV, cache_dir, convert, default_siamfc_dir, digest

log = logging.getLogger(__name__)

#: peer name -> weights file in the SiamFC folder
SIAMFC_WEIGHTS: dict[str, str] = {
    "siamfc": "siamfc_alexnet_bertinetto2016_int8dq.pth",
    "siamfc-fd30": "FDSiamfc_30.pth",
}


@dataclass(frozen=True)
class SiamFCParams:
    """SiamFC's hyper-parameters (Bertinetto et al. 2016; siamfc-pytorch's defaults)."""

    exemplar_size: int = 127
    search_size: int = 255
    context: float = 0.5
    scale_num: int = 3
    scale_step: float = 1.0375
    scale_penalty: float = 0.9745
    scale_lr: float = 0.59
    window_influence: float = 0.176
    response_size: int = 17
    response_up: int = 16
    total_stride: int = 8
    min_size: float = 4.0  # smallest box side reported, frame pixels

    @property
    def scale_factors(self) -> np.ndarray:
        half = self.scale_num // 2
        return np.asarray(self.scale_step ** np.linspace(-half, half, self.scale_num), dtype=np.float64)


def ensure_graphs(name: str, weights_dir: Path | None = None) -> tuple[Path, Path]:
    """(exemplar, search) ONNX paths for peer `name`, converting the .pth once if they are not cached."""
    if name not in SIAMFC_WEIGHTS:
        raise TrackerUnavailable(f"{name}: not a SiamFC peer (have {', '.join(SIAMFC_WEIGHTS)})")
    folder = weights_dir if weights_dir is not None else default_siamfc_dir()
    weights = folder / SIAMFC_WEIGHTS[name]
    if not weights.is_file():
        raise TrackerUnavailable(
            f"{name}: weights {weights} not found (../shared/peers/siamfc beside the project, or set {SIAMFC_DIR_ENV})"
        )
    stem = f"{name}-{digest(weights)}"
    out = cache_dir() / "siamfc"
    exemplar, search = out / f"{stem}.exemplar.onnx", out / f"{stem}.search.onnx"
    if not (exemplar.is_file() and search.is_file()):
        args = ["--weights", str(weights), "--out", str(out), "--name", stem]
        convert(name, "tracker.training.siamfc_net", args, (exemplar, search))
    return exemplar, search


class SiamFCTracker:
    """SiamFC on two onnxruntime sessions: exemplar once at init, search (3 scales + xcorr) per frame."""

    def __init__(self, name: str, exemplar: Path, search: Path, *, threads: int = 1, params: SiamFCParams | None = None) -> None:
        import onnxruntime as ort

        from tracker.bobby2.runtime import session_options

        self.name = name
        self.params = params or SiamFCParams()
        opts = session_options(threads)
        try:
            self._exemplar = ort.InferenceSession(str(exemplar), opts, providers=["CPUExecutionProvider"])
            self._search = ort.InferenceSession(str(search), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise TrackerUnavailable(f"{name}: cannot load {exemplar} / {search}: {exc}") from exc
        p = self.params
        self.upscale_size = p.response_up * p.response_size
        hann = np.hanning(self.upscale_size)
        window = np.outer(hann, hann)
        self._window = (window / window.sum()).astype(np.float32)
        self._kernel: np.ndarray | None = None
        self._center = (0.0, 0.0)
        self._size = (0.0, 0.0)
        self._z_side = self._x_side = 0.0
        self._pad: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._x = np.empty((p.scale_num, p.search_size, p.search_size, 3), np.uint8)
        self.last_timings: dict[str, float] = {}

    def init(self, frame: np.ndarray, box: Box) -> None:
        check_frame(frame)
        x, y, w, h = check_box(box, frame)
        p = self.params
        self._center = (x + w / 2.0, y + h / 2.0)
        self._size = (w, h)
        self._z_side = context_side(w, h, p.context)
        self._x_side = self._z_side * p.search_size / p.exemplar_size
        mean = frame.reshape(-1, 3).mean(axis=0)
        self._pad = (float(mean[0]), float(mean[1]), float(mean[2]))
        z, _ = crop_square(frame, self._center, self._z_side, p.exemplar_size, self._pad)
        self._kernel = np.asarray(self._exemplar.run(None, {"z": _nchw(z[None])})[0])

    def response_maps(self, frame: np.ndarray) -> np.ndarray:
        """Raw 17x17 responses [scales, 17, 17] around the current belief (tests and diagnostics)."""
        if self._kernel is None:
            raise TrackerError(f"{self.name}: update() before init()")
        p = self.params
        for i, f in enumerate(p.scale_factors):
            crop_square(frame, self._center, self._x_side * float(f), p.search_size, self._pad, out=self._x[i])
        out = self._search.run(None, {"x": _nchw(self._x), "kernel": self._kernel})[0]
        return np.asarray(out)[:, 0]

    def update(self, frame: np.ndarray) -> TrackResult:
        check_frame(frame)
        p = self.params
        t0 = time.perf_counter()
        raw = self.response_maps(frame)
        t1 = time.perf_counter()
        up = self.upscale_size
        # cv2.resize is typed as returning an integer-or-float Mat; the maps are float (annotated so numpy's
        # stubs accept the in-place scale penalty below)
        responses: np.ndarray = np.stack(
            [cv2.resize(r, (up, up), interpolation=cv2.INTER_CUBIC) for r in raw]
        )
        half = p.scale_num // 2
        responses[:half] *= p.scale_penalty
        responses[half + 1 :] *= p.scale_penalty
        scale_id = int(np.argmax(responses.reshape(p.scale_num, -1).max(axis=1)))
        peak = float(raw[scale_id].max())
        response = responses[scale_id] - responses[scale_id].min()
        response /= response.sum() + 1e-16
        response = (1.0 - p.window_influence) * response + p.window_influence * self._window
        row, col = np.unravel_index(int(np.argmax(response)), response.shape)
        factor = float(p.scale_factors[scale_id])
        # response pixel -> search-crop pixel -> frame pixel, as in siamfc-pytorch
        disp = (np.array([col, row], np.float64) - (up - 1) / 2.0) * p.total_stride / p.response_up
        disp *= self._x_side * factor / p.search_size
        cx, cy = self._center[0] + float(disp[0]), self._center[1] + float(disp[1])
        scale = (1.0 - p.scale_lr) + p.scale_lr * factor
        w, h = max(self._size[0] * scale, p.min_size), max(self._size[1] * scale, p.min_size)
        self._z_side *= scale
        self._x_side *= scale
        H, W = frame.shape[:2]
        self._center = (min(max(cx, 0.0), float(W)), min(max(cy, 0.0), float(H)))
        self._size = (w, h)
        t2 = time.perf_counter()
        self.last_timings = {"inference": t1 - t0, "postprocess": t2 - t1}
        score = 1.0 / (1.0 + math.exp(-peak)) if math.isfinite(peak) else 0.0
        box = (self._center[0] - w / 2.0, self._center[1] - h / 2.0, w, h)
        return TrackResult(box, min(max(score, 0.0), 1.0), True)


def _nchw(crops: np.ndarray) -> np.ndarray:
    """uint8 [N,H,W,3] BGR -> float32 [N,3,H,W] (the graphs flip to RGB inside)."""
    return np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32)


def build_siamfc(name: str, *, threads: int = 1, weights_dir: Path | None = None) -> SiamFCTracker:
    """The `siamfc` or `siamfc-fd30` peer, converting its weights to ONNX on first use."""
    exemplar, search = ensure_graphs(name, weights_dir)
    return SiamFCTracker(name, exemplar, search, threads=threads)
