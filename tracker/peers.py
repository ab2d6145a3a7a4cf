"""OpenCV's trackers behind our `Tracker` protocol, so they can be scored against BOBBY2.

KCF, CSRT, MIL, Nano and Vit come from ``cv2.Tracker*_create``; MOSSE and MedianFlow only from ``cv2.legacy``
(opencv-contrib). NanoTrack needs its two ONNX files (backbone and neck/head), VitTrack its one
(``../shared/peers/vittrack/vitTracker.onnx``).

Conventions shared by all peers:
- a new OpenCV tracker object is built at every `init()` (OpenCV trackers do not support re-init);
- the init box is clipped to the frame and truncated to whole pixels (OpenCV's modern API takes cv::Rect);
- when OpenCV reports failure the peer keeps its last box with ``present=False`` and score 0;
- score is ``getTrackingScore()`` for Nano and Vit (clipped to [0, 1]) and 1.0 on success for the others.
- the present/absent verdict is OpenCV's own success flag. Nano's is always True (it has no verdict:
  TNR 0); Vit's is False when its score is under ``TrackerVit_Params.tracking_score_threshold``, kept
  at OpenCV's default 0.2 (`VITTRACK_SCORE_THRESHOLD`; not tuned on any of our clips, so VitTrack is
  scored as an OpenCV user would fly it). While under it, OpenCV itself holds its last good box.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tracker.base import Box, TrackerError, TrackerUnavailable, TrackResult, check_box, check_frame

log = logging.getLogger(__name__)

NANO_BACKBONE = "nanotrack_backbone_sim.onnx"
NANO_NECKHEAD = "nanotrack_head_sim.onnx"
VITTRACK_MODEL = "vitTracker.onnx"
#: OpenCV's default TrackerVit_Params.tracking_score_threshold (checked at build time, see build_vittrack).
VITTRACK_SCORE_THRESHOLD = 0.2

#: peer name -> (module path under cv2, factory attribute) in the order they are looked up.
OPENCV_FACTORIES: dict[str, tuple[tuple[str, str], ...]] = {
    "kcf": (("", "TrackerKCF_create"), ("legacy", "TrackerKCF_create")),
    "csrt": (("", "TrackerCSRT_create"), ("legacy", "TrackerCSRT_create")),
    "mil": (("", "TrackerMIL_create"), ("legacy", "TrackerMIL_create")),
    "mosse": (("legacy", "TrackerMOSSE_create"),),
    "medianflow": (("legacy", "TrackerMedianFlow_create"),),
}


def _find_factory(name: str) -> Callable[[], Any]:
    """The first OpenCV factory that exists for `name`, or TrackerUnavailable saying what is missing."""
    tried = []
    for module_name, attr in OPENCV_FACTORIES[name]:
        module = getattr(cv2, module_name, None) if module_name else cv2
        factory = getattr(module, attr, None) if module is not None else None
        if callable(factory):
            return factory
        tried.append(f"cv2.{module_name + '.' if module_name else ''}{attr}")
    raise TrackerUnavailable(
        f"{name}: OpenCV {cv2.__version__} has no {' or '.join(tried)} "
        "(needs opencv-contrib-python-headless instead of opencv-python-headless)"
    )


def _to_cv_rect(box: Box, frame: np.ndarray) -> tuple[int, int, int, int]:
    """Clip a float box to the frame and truncate it to a cv::Rect of at least 1x1 pixels.

    Truncation (``int()`` of each of x, y, w, h) is what OpenCV's own samples and the reference peer
    figures in ``../shared/data/sot/PEERS.md`` use; NanoTrack in particular is sensitive to a one-pixel
    change of the init box on some clips, so the convention matters for reproducing those figures.
    """
    H, W = frame.shape[:2]
    x, y, w, h = box
    x0, y0 = max(0.0, x), max(0.0, y)
    x1, y1 = min(float(W), x + w), min(float(H), y + h)
    ix, iy = int(x0), int(y0)
    iw = max(1, min(int(x1 - x0), W - ix))
    ih = max(1, min(int(y1 - y0), H - iy))
    return (ix, iy, iw, ih)


class OpenCVTracker:
    """One OpenCV tracker (built by `factory`) speaking the `Tracker` protocol."""

    def __init__(self, name: str, factory: Callable[[], Any], *, scored: bool = False) -> None:
        self.name = name
        self._factory = factory
        self._scored = scored
        self._cv: Any = None
        self._box: Box | None = None

    def init(self, frame: np.ndarray, box: Box) -> None:
        check_frame(frame)
        box = check_box(box, frame)
        try:
            self._cv = self._factory()
            self._cv.init(frame, _to_cv_rect(box, frame))
        except cv2.error as exc:
            raise TrackerError(f"{self.name}: OpenCV init failed for box {box}: {exc}") from exc
        self._box = box

    def update(self, frame: np.ndarray) -> TrackResult:
        check_frame(frame)
        if self._cv is None or self._box is None:
            raise TrackerError(f"{self.name}: update() before init()")
        try:
            ok, rect = self._cv.update(frame)
        except cv2.error as exc:
            # Some OpenCV trackers throw instead of reporting failure (e.g. a box that left the frame).
            log.debug("%s: OpenCV update raised, treated as failure: %s", self.name, exc)
            ok, rect = False, None
        if not ok or rect is None:
            return TrackResult(self._box, 0.0, False)
        box = tuple(float(v) for v in rect)
        if len(box) != 4 or not all(math.isfinite(v) for v in box) or box[2] <= 0 or box[3] <= 0:
            return TrackResult(self._box, 0.0, False)
        self._box = (box[0], box[1], box[2], box[3])
        score = 1.0
        if self._scored:
            raw = float(self._cv.getTrackingScore())
            score = min(1.0, max(0.0, raw)) if math.isfinite(raw) else 0.0
        return TrackResult(self._box, score, True)


@dataclass(frozen=True)
class NanoModel:
    """Paths of the two NanoTrack v2 ONNX files in one folder."""

    backbone: Path
    neckhead: Path

    @classmethod
    def from_dir(cls, model_dir: Path) -> NanoModel:
        model = cls(model_dir / NANO_BACKBONE, model_dir / NANO_NECKHEAD)
        for path in (model.backbone, model.neckhead):
            if not path.is_file():
                raise TrackerUnavailable(
                    f"nano: model file {path} not found (set --nano-dir or TU3_NANOTRACK_DIR to the folder "
                    f"holding {NANO_BACKBONE} and {NANO_NECKHEAD})"
                )
        return model


def build_opencv_peer(name: str) -> OpenCVTracker:
    """KCF, CSRT, MIL, MOSSE or MedianFlow."""
    if name not in OPENCV_FACTORIES:
        raise TrackerUnavailable(f"{name}: not an OpenCV peer (have {', '.join(OPENCV_FACTORIES)})")
    return OpenCVTracker(name, _find_factory(name))


def build_nano(model_dir: Path) -> OpenCVTracker:
    """OpenCV's TrackerNano on the NanoTrack v2 models in `model_dir`."""
    if not hasattr(cv2, "TrackerNano_create") or not hasattr(cv2, "TrackerNano_Params"):
        raise TrackerUnavailable(f"nano: OpenCV {cv2.__version__} has no cv2.TrackerNano")
    model = NanoModel.from_dir(model_dir)

    def factory() -> Any:
        params = getattr(cv2, "TrackerNano_Params")()  # noqa: B009 (absent from OpenCV's type stubs)
        params.backbone = str(model.backbone)
        params.neckhead = str(model.neckhead)
        return getattr(cv2, "TrackerNano_create")(params)  # noqa: B009

    try:
        factory()  # fail now, at build time, if OpenCV cannot load the networks
    except cv2.error as exc:
        raise TrackerUnavailable(
            f"nano: OpenCV cannot load {model.backbone} / {model.neckhead}: {exc}"
        ) from exc
    return OpenCVTracker("nano", factory, scored=True)


def build_vittrack(model: Path) -> OpenCVTracker:
    """OpenCV's TrackerVit (VitTrack) on the ONNX file `model`, with OpenCV's default score threshold.

    The threshold is set explicitly to `VITTRACK_SCORE_THRESHOLD` so that a later OpenCV changing its
    default does not silently change the verdict being scored.
    """
    if not hasattr(cv2, "TrackerVit_create") or not hasattr(cv2, "TrackerVit_Params"):
        raise TrackerUnavailable(f"vittrack: OpenCV {cv2.__version__} has no cv2.TrackerVit (needs OpenCV >= 4.9)")
    if not Path(model).is_file():
        raise TrackerUnavailable(
            f"vittrack: model file {model} not found (set TU3_VITTRACK_MODEL to {VITTRACK_MODEL}, "
            "or put it in ../shared/peers/vittrack/)"
        )

    def factory() -> Any:
        params = getattr(cv2, "TrackerVit_Params")()  # noqa: B009 (absent from OpenCV's type stubs)
        params.net = str(model)
        params.tracking_score_threshold = VITTRACK_SCORE_THRESHOLD
        return getattr(cv2, "TrackerVit_create")(params)  # noqa: B009

    try:
        factory()  # fail now, at build time, if OpenCV cannot load the network
    except cv2.error as exc:
        raise TrackerUnavailable(f"vittrack: OpenCV cannot load {model}: {exc}") from exc
    return OpenCVTracker("vittrack", factory, scored=True)
