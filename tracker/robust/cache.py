"""The robust protocol's run cache: a re-run computes only the runs whose inputs changed.

A run is keyed by everything that decides its output: the tracker spec (name and overrides) and the
build flags, the hashes of the model files it loads and of the Python source that runs them (so the
cache notices a changed runtime, not only a changed model), the OpenCV and onnxruntime versions, the
clip (name, ground truth, absence flags, frame names and sizes, ``--max-frames``) and the start
(variant, frame, box). The raw run (boxes, verdicts, scores, times) is stored, not its scores, so a
change of the metrics never needs a re-run. One ``.npz`` per run under ``~/.cache/tu3-follow/robust/``
(``$TU3_CACHE_DIR`` honoured), written atomically, so an interrupted protocol keeps what it finished.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from tracker.datasets import Sequence
from tracker.evaluation import SequenceRun
from tracker.robust.specs import BuildConfig, TrackerSpec
from tracker.robust.variants import Start

log = logging.getLogger(__name__)

#: Bump when what a cached run means changes (the run loop, the stored fields).
CACHE_VERSION = 1
_TRACKER_DIR = Path(__file__).resolve().parents[1]


def default_cache_dir() -> Path:
    """``<cache>/robust`` with ``<cache>`` = ``$TU3_CACHE_DIR`` or ``~/.cache/tu3-follow``."""
    from tracker.research_cache import cache_dir

    return cache_dir() / "robust"


@functools.lru_cache(maxsize=256)
def _file_hash(path: Path, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_hash(path: Path) -> str:
    """sha256 of a file ("missing" when absent), memoised on its size and mtime."""
    try:
        st = path.stat()
    except OSError:
        return "missing"
    return _file_hash(path.resolve(), st.st_size, st.st_mtime_ns)


def _model_files(spec: TrackerSpec, config: BuildConfig) -> list[Path]:
    """The model files `spec` loads (what its output depends on besides code and input)."""
    from tracker import registry

    if spec.name in registry.BOBBY2_NAMES:
        from tracker.bobby2 import model_stem
        from tracker.model_io import model_paths, wide_path

        model = spec.model if spec.model is not None else config.bobby2_model
        stem = registry.bobby2_stem(spec.name, Path(model)) if model is not None else model_stem(spec.name)
        return [*model_paths(stem), wide_path(stem)]  # file_hash says "missing" for a model without a wide graph
    if spec.name in getattr(registry, "PAPER_NAMES", ()):
        from tracker.research_cache import default_siamfc_dir

        extra = [Path(config.bobby2_model)] if config.bobby2_model is not None else []
        return [*extra, *sorted((_TRACKER_DIR / "models").glob("bobby2_paper*")), *sorted(default_siamfc_dir().glob("*.pth"))]
    if spec.name == "nano":
        from tracker.peers import NANO_BACKBONE, NANO_NECKHEAD

        root = Path(config.nano_dir) if config.nano_dir is not None else registry.default_nano_dir()
        return [root / NANO_BACKBONE, root / NANO_NECKHEAD]
    if spec.name == "vittrack":
        return [registry.default_vittrack_model()]
    if spec.name in registry.SIAMFC_PEERS:
        from tracker.research_cache import default_siamfc_dir

        return sorted(default_siamfc_dir().glob("*.pth"))
    return []


def _source_files(spec: TrackerSpec) -> list[Path]:
    """The Python that turns frames into boxes for `spec` (the run loop and the tracker's own package).

    The registry and the Tracker protocol only dispatch, so they are left out: an edit there (a new
    tracker name) must not throw away every cached run.
    """
    from tracker import registry

    loop = [_TRACKER_DIR / "evaluation.py"]
    if spec.name in registry.BOBBY2_NAMES:
        # selfcheck.py judges the graphs before a flight and never touches a box: left out.
        runtime = sorted(p for p in (_TRACKER_DIR / "bobby2").glob("*.py") if p.name != "selfcheck.py")
        return [*loop, _TRACKER_DIR / "model_io.py", _TRACKER_DIR / "crop.py", *runtime]
    if spec.name in getattr(registry, "PAPER_NAMES", ()):
        return [*loop, _TRACKER_DIR / "siamfc.py", *sorted((_TRACKER_DIR / "paper").glob("*.py"))]
    if spec.name in registry.SIAMFC_PEERS:
        return [*loop, _TRACKER_DIR / "siamfc.py"]
    return [*loop, _TRACKER_DIR / "peers.py"]


def tracker_fingerprint(spec: TrackerSpec, config: BuildConfig) -> str:
    """A hash of what decides a tracker's output apart from the clip: spec, flags, models, code, libraries."""
    import cv2

    try:
        import onnxruntime

        ort = onnxruntime.__version__
    except ImportError:  # pragma: no cover - onnxruntime is a runtime dependency
        ort = "none"
    parts = {
        "name": spec.name,
        "overrides": [[k, repr(v)] for k, v in spec.overrides],
        "threads": config.threads,
        "bobby2_model": str(config.bobby2_model) if config.bobby2_model else None,
        "models": [[p.name, file_hash(p)] for p in _model_files(spec, config)],
        "source": [[str(p.relative_to(_TRACKER_DIR)), file_hash(p)] for p in _source_files(spec)],
        "opencv": cv2.__version__,
        "onnxruntime": ort,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def clip_fingerprint(seq: Sequence) -> str:
    """A hash of a clip as a run sees it: name, ground truth, absence, frame names and file sizes."""
    h = hashlib.sha256(seq.name.encode())
    h.update(np.ascontiguousarray(seq.boxes).tobytes())
    h.update(np.ascontiguousarray(seq.absent).tobytes())
    for p in seq.frame_paths:
        try:
            size = p.stat().st_size
        except OSError:
            size = -1
        h.update(f"{p.name}:{size};".encode())
    return h.hexdigest()


def run_key(tracker_fp: str, clip_fp: str, start: Start, max_frames: int | None) -> str:
    """The cache key of one run."""
    parts = {
        "version": CACHE_VERSION,
        "tracker": tracker_fp,
        "clip": clip_fp,
        "variant": start.variant.name,
        "index": start.index,
        "box": [round(v, 6) for v in start.box],
        "max_frames": max_frames,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


class RunCache:
    """Runs stored by key under `root` (None: a cache that never hits and never writes)."""

    def __init__(self, root: Path | None) -> None:
        self.root = Path(root) if root is not None else None

    def _path(self, key: str) -> Path:
        assert self.root is not None
        return self.root / key[:2] / f"{key}.npz"

    def load(self, key: str, name: str) -> SequenceRun | None:
        """The stored run, or None (absent, unreadable: then it is simply computed again)."""
        if self.root is None:
            return None
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path) as data:
                return SequenceRun(
                    name,
                    int(data["init_index"]),
                    data["boxes"],
                    data["present"],
                    data["scores"],
                    data["times"],
                    (int(data["image_size"][0]), int(data["image_size"][1])),
                )
        except (OSError, KeyError, ValueError) as exc:
            log.warning("robust cache: ignoring unreadable %s (%s)", path, exc)
            return None

    def store(self, key: str, run: SequenceRun, meta: dict[str, str]) -> None:
        """Write one run (atomically); a cache that cannot be written is a warning, never a failure."""
        if self.root is None:
            return
        path = self._path(key)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as fh:
                np.savez(
                    fh,
                    init_index=np.array(run.init_index),
                    boxes=run.boxes,
                    present=run.present,
                    scores=run.scores,
                    times=run.times,
                    image_size=np.array(run.image_size),
                    meta=np.array(json.dumps(meta)),
                )
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("robust cache: cannot write %s (%s)", path, exc)
