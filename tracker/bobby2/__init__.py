"""BOBBY2 on onnxruntime: the runtime tracker, its parameters and its exemplar buffer.

`build_bobby2(variant)` is what `tracker.registry.build_tracker` calls for the names "bobby2"
(shipped pi model, fp32), "bobby2-int8" (pi, static int8) and "bobby2-paper" (the paper's AlexNet
configuration). Models live in tracker/models/ as `<stem>.exemplar.onnx` + `<stem>.track.onnx`.
"bobby2-paper" ships only its trained head (tracker/models/bobby2_paper.head.npz): its graphs hold
SiamFC's research-use AlexNet, so they are built at first use into the research cache
(tracker/research_cache.py) from the head and ../shared/peers/siamfc, never committed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tracker.base import TrackerUnavailable
from tracker.bobby2.buffer import BufferError, ExemplarBuffer
from tracker.bobby2.params import Bobby2Params, Bobby2ParamsError, variant_defaults, variant_params
from tracker.bobby2.runtime import Bobby2Tracker, ModelFileError
from tracker.model_io import model_paths

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"

# Tracker name -> model stems tried in order in tracker/models/ (bobby2-paper: then the research cache).
VARIANT_STEMS: dict[str, tuple[str, ...]] = {
    "bobby2": ("bobby2_pi",),
    "bobby2-int8": ("bobby2_pi-int8",),
    "bobby2-paper": ("bobby2_paper",),
}
PAPER_HEAD = "bobby2_paper.head.npz"
PAPER_BACKBONE = "siamfc_alexnet_bertinetto2016_int8dq.pth"

_PRODUCE = {
    "bobby2": "tu3-follow train --config pi --data ../shared/data/sot --out runs/pi && "
    "tu3-follow export --checkpoint runs/pi/best.pt --out tracker/models/bobby2_pi",
    "bobby2-int8": "tu3-follow export --checkpoint runs/pi/best.pt --out tracker/models/bobby2_pi --int8 --calib ../shared/data/sot",
    "bobby2-paper": "tu3-follow train --config paper --data ../shared/data/sot --out runs/paper && "
    "python -m tracker.training.paper_build head --checkpoint runs/paper/last.pt --out tracker/models/bobby2_paper.head.npz",
}


def paper_stem(models_dir: Path | None = None) -> Path:
    """The bobby2-paper graphs in the research cache, built once from the committed head + SiamFC's AlexNet."""
    from tracker.research_cache import cache_dir, convert, default_siamfc_dir, digest

    head = (models_dir or MODELS_DIR) / PAPER_HEAD
    weights = default_siamfc_dir() / PAPER_BACKBONE
    if not head.is_file():
        raise TrackerUnavailable(f"bobby2-paper: trained head {head} is missing; produce it with `{_PRODUCE['bobby2-paper']}`")
    if not weights.is_file():
        raise TrackerUnavailable(
            f"bobby2-paper: SiamFC AlexNet weights {weights} not found (../shared/peers/siamfc beside the project)"
        )
    stem = cache_dir() / "bobby2" / f"bobby2_paper-{digest(head, weights)}"
    paths = model_paths(stem)
    if not all(p.is_file() for p in paths):
        args = ["build", "--head", str(head), "--weights", str(weights), "--out", str(stem)]
        convert("bobby2-paper", "tracker.training.paper_build", args, paths)
    return stem


def model_stem(variant: str, models_dir: Path | None = None) -> Path:
    """The model stem for a tracker name; raises TrackerUnavailable naming the missing file and its command."""
    if variant not in VARIANT_STEMS:
        raise TrackerUnavailable(f"unknown BOBBY2 variant {variant!r}; known: {', '.join(VARIANT_STEMS)}")
    root = models_dir or MODELS_DIR
    stems = [root / s for s in VARIANT_STEMS[variant]]
    for stem in stems:
        if all(p.is_file() for p in model_paths(stem)):
            return stem
    if variant == "bobby2-paper":
        return paper_stem(root)
    missing = [p for p in model_paths(stems[0]) if not p.is_file()]
    raise TrackerUnavailable(
        f"{variant}: model file {missing[0]} is missing; produce it with `{_PRODUCE[variant]}`"
    )


def build_bobby2(variant: str, threads: int = 1, params: Bobby2Params | None = None) -> Bobby2Tracker:
    """A ready BOBBY2 tracker for "bobby2", "bobby2-int8" or "bobby2-paper".

    `params` (default: Bobby2Params() with the variant's own settings, params.VARIANT_DEFAULTS) may name its own model stem in `params.model`; otherwise the
    variant's shipped model in tracker/models/ is used. `threads` always wins over `params.threads`.
    """
    base = params or variant_params(variant)
    if variant not in VARIANT_STEMS:
        raise TrackerUnavailable(f"unknown BOBBY2 variant {variant!r}; known: {', '.join(VARIANT_STEMS)}")
    stem = Path(base.model) if base.model is not None else model_stem(variant)
    return Bobby2Tracker(dataclasses.replace(base, model=stem, threads=threads), name=variant)


__all__ = [
    "MODELS_DIR",
    "VARIANT_STEMS",
    "Bobby2Params",
    "Bobby2ParamsError",
    "Bobby2Tracker",
    "BufferError",
    "ExemplarBuffer",
    "ModelFileError",
    "build_bobby2",
    "model_stem",
    "paper_stem",
    "variant_defaults",
    "variant_params",
]
