"""bobby2-paper: the paper's BOBBY2 (Lee, Tai, Phang, WACV) built on SiamFC as its baseline.

`build_paper(name)` is what `tracker.registry.build_tracker` calls for "bobby2-paper" (the authors'
SiamFC AlexNet, the paper's backbone family) and "bobby2-paper-fd30" (the 30 %-width FDSiamFC
student: the light backbone that fits the Pi). Both nets are research-use weights read from
../shared/peers/siamfc; their graphs are built once into the research cache
(tracker/research_cache.py) by ``python -m tracker.training.siamfc_net``, never committed. What is
committed is each backbone's small objectness head, tracker/models/bobby2_paper.<backbone>.objectness.npz.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from tracker.base import TrackerUnavailable
from tracker.paper.objectness import ObjectnessHead
from tracker.paper.params import PaperParams, PaperParamsError, from_overrides
from tracker.paper.runtime import PaperTracker

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"

#: tracker name -> the SiamFC net it runs on
PAPER_BACKBONES: dict[str, str] = {"bobby2-paper": "siamfc", "bobby2-paper-fd30": "siamfc-fd30"}
#: SiamFC net -> its committed objectness head (file name in tracker/models/)
HEAD_FILES: dict[str, str] = {
    "siamfc": "bobby2_paper.alexnet.objectness.npz",
    "siamfc-fd30": "bobby2_paper.fd30.objectness.npz",
}

#: Run-time settings per name, chosen on the validation videos (tracker/models/EXPERIMENTS.md
#: "bobby2-paper on SiamFC"); everything else is PaperParams' defaults.
NAME_DEFAULTS: dict[str, dict[str, Any]] = {"bobby2-paper": {}, "bobby2-paper-fd30": {}}


#: tracker/training/siamfc_net.py export_paper_search's layout (channels padded to blocks of 16)
PAPER_GRAPH_LAYOUT = "pad16"


def head_path(backbone: str, models_dir: Path | None = None) -> Path:
    return (models_dir or MODELS_DIR) / HEAD_FILES[backbone]


def ensure_paper_graphs(backbone: str, weights_dir: Path | None = None) -> tuple[Path, Path]:
    """(exemplar, paper search) ONNX paths for a SiamFC net, converting once into the research cache."""
    from tracker.research_cache import convert
    from tracker.siamfc import ensure_graphs

    exemplar, search = ensure_graphs(backbone, weights_dir)  # the peer's own exemplar graph, reused as is
    # the converter's layout is part of the name: a graph from an older converter is never reused
    paper = search.with_name(search.name.replace(".search.onnx", f"-{PAPER_GRAPH_LAYOUT}.paper.onnx"))
    if not paper.is_file():
        from tracker.research_cache import default_siamfc_dir
        from tracker.siamfc import SIAMFC_WEIGHTS

        weights = (weights_dir if weights_dir is not None else default_siamfc_dir()) / SIAMFC_WEIGHTS[backbone]
        stem = paper.name[: -len(".paper.onnx")]
        args = ["--weights", str(weights), "--out", str(paper.parent), "--name", stem, "--paper"]
        convert(f"bobby2-paper ({backbone})", "tracker.training.siamfc_net", args, (paper,))
    return exemplar, paper


def paper_params(name: str, overrides: Mapping[str, Any] | None = None) -> PaperParams:
    """The parameters `name` runs with: its own settings (NAME_DEFAULTS), then ``--set`` overrides."""
    if name not in PAPER_BACKBONES:
        raise TrackerUnavailable(f"{name}: not a bobby2-paper name (have {', '.join(PAPER_BACKBONES)})")
    base = PaperParams(backbone=PAPER_BACKBONES[name], **NAME_DEFAULTS[name])
    try:
        return from_overrides(base, overrides or {})
    except TypeError as exc:
        raise PaperParamsError(f"{name}: {exc}") from exc


def build_paper(
    name: str,
    *,
    threads: int = 1,
    overrides: Mapping[str, Any] | None = None,
    params: PaperParams | None = None,
    weights_dir: Path | None = None,
    record: bool = False,
) -> PaperTracker:
    """A ready bobby2-paper tracker. `params` wins over `name`'s defaults + `overrides`; `threads` always
    wins; `record` makes it compute its objectness features on every frame (training-data collection)."""
    p = replace(params or paper_params(name, overrides), threads=threads)
    exemplar, search = ensure_paper_graphs(p.backbone, weights_dir)
    head = None
    if p.verdict_on:
        head = ObjectnessHead(p.objectness or head_path(p.backbone))
    return PaperTracker(name, exemplar, search, p, head, record=record)


__all__ = [
    "HEAD_FILES",
    "NAME_DEFAULTS",
    "PAPER_BACKBONES",
    "PaperParams",
    "PaperParamsError",
    "PaperTracker",
    "build_paper",
    "ensure_paper_graphs",
    "head_path",
    "paper_params",
]
