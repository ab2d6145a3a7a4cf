"""Trackers by name: the one place the CLI, eval, bench, app and harness get a tracker from.

`build_tracker("csrt")` returns a ready `Tracker` or raises `TrackerUnavailable` with the reason (missing
OpenCV contrib module, missing model file, unknown name): callers report it, never drop it silently.
The BOBBY2 names are delegated lazily to ``tracker.bobby2.build_bobby2`` so that importing the registry
stays cheap and works before that package exists.
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tracker.base import NullTracker, Tracker, TrackerUnavailable

log = logging.getLogger(__name__)

OPENCV_PEERS = ("kcf", "csrt", "mil", "mosse", "medianflow")
SIAMFC_PEERS = ("siamfc", "siamfc-fd30")
BOBBY2_NAMES = ("bobby2", "bobby2-int8")
#: The paper's BOBBY2 built on SiamFC (tracker/paper/): its own runtime, not the pi one of BOBBY2_NAMES.
PAPER_NAMES = ("bobby2-paper", "bobby2-paper-fd30")
TRACKER_NAMES: tuple[str, ...] = (*OPENCV_PEERS, "nano", "vittrack", *SIAMFC_PEERS, "null", *BOBBY2_NAMES, *PAPER_NAMES)

#: Environment variable overriding the NanoTrack v2 model folder.
NANO_DIR_ENV = "TU3_NANOTRACK_DIR"
#: Environment variable overriding the VitTrack ONNX file.
VITTRACK_MODEL_ENV = "TU3_VITTRACK_MODEL"
PROJECT_ROOT = Path(__file__).resolve().parents[1]


def default_nano_dir() -> Path:
    """``$TU3_NANOTRACK_DIR`` if set, else ``../shared/peers/nanotrack/v2`` beside the project root."""
    env = os.environ.get(NANO_DIR_ENV)
    if env:
        return Path(env).expanduser()
    return PROJECT_ROOT.parent / "shared" / "peers" / "nanotrack" / "v2"


def default_vittrack_model() -> Path:
    """``$TU3_VITTRACK_MODEL`` if set, else ``../shared/peers/vittrack/vitTracker.onnx`` beside the project root."""
    env = os.environ.get(VITTRACK_MODEL_ENV)
    if env:
        return Path(env).expanduser()
    return PROJECT_ROOT.parent / "shared" / "peers" / "vittrack" / "vitTracker.onnx"


def check_name(text: str, extra: tuple[str, ...] = ()) -> str:
    """A tracker name from the command line, lower-cased; an unknown one is an argparse error (exit 2
    before anything runs), so a typo never quietly flies another tracker. `extra`: names a command adds."""
    import argparse

    key = text.strip().lower()
    if key not in TRACKER_NAMES and key not in extra:
        known = ", ".join((*TRACKER_NAMES, *extra))
        raise argparse.ArgumentTypeError(f"unknown tracker {text.strip()!r} (known: {known})")
    return key


def name_list(text: str) -> str:
    """A comma-separated tracker list from the command line, each name checked (`check_name`)."""
    import argparse

    names = parse_names(text)
    if not names:
        raise argparse.ArgumentTypeError("no tracker named (give e.g. bobby2,csrt)")
    for name in names:
        check_name(name)
    return ",".join(names)


def parse_names(text: str, *, lower: bool = True) -> list[str]:
    """Split a ``kcf,csrt,nano`` list, keeping order and dropping duplicates and blanks."""
    names: list[str] = []
    for part in text.split(","):
        name = part.strip().lower() if lower else part.strip()
        if name and name not in names:
            names.append(name)
    return names


def set_opencv_threads(threads: int) -> None:
    """OpenCV's thread pool is process-wide: the last tracker built decides it for all OpenCV peers."""
    import cv2

    cv2.setNumThreads(threads)


def build_tracker(
    name: str,
    *,
    threads: int = 1,
    nano_dir: Path | None = None,
    bobby2_model: Path | None = None,
    bobby2_params: Mapping[str, Any] | None = None,
) -> Tracker:
    """Build the tracker called `name` (see `TRACKER_NAMES`) using `threads` CPU threads.

    `bobby2_model`: a model stem (``<stem>.exemplar.onnx`` + ``<stem>.track.onnx``) that the BOBBY2
    names run instead of the shipped one, e.g. a training checkpoint's export being compared.
    `bobby2_params`: Bobby2Params fields the BOBBY2 names run with (e.g. ``{"anchor_slots": 1}``).
    """
    key = name.strip().lower()
    if threads < 1:
        raise TrackerUnavailable(f"{name}: threads must be >= 1, got {threads}")
    if key == "null":
        return NullTracker()
    if key in OPENCV_PEERS:
        from tracker import peers

        set_opencv_threads(threads)
        return peers.build_opencv_peer(key)
    if key == "nano":
        from tracker import peers

        set_opencv_threads(threads)
        return peers.build_nano(Path(nano_dir) if nano_dir is not None else default_nano_dir())
    if key == "vittrack":
        from tracker import peers

        set_opencv_threads(threads)
        return peers.build_vittrack(default_vittrack_model())
    if key in SIAMFC_PEERS:
        from tracker.siamfc import build_siamfc

        return build_siamfc(key, threads=threads)
    if key in BOBBY2_NAMES:
        return _build_bobby2(key, threads, bobby2_model, bobby2_params or {})
    if key in PAPER_NAMES:
        return _build_paper(key, threads, bobby2_model, bobby2_params or {})
    raise TrackerUnavailable(f"{name}: unknown tracker (known: {', '.join(TRACKER_NAMES)})")


def bobby2_stem(variant: str, model: Path) -> Path:
    """The stem `variant` loads from an export named `model`: fp32 and -int8 graphs sit side by side,
    so ``bobby2-int8`` with ``runs/x/bobby2_pi`` loads ``runs/x/bobby2_pi-int8``."""
    stem = Path(model)
    if variant == "bobby2-int8" and not stem.name.endswith("-int8"):
        return stem.with_name(stem.name + "-int8")
    return stem


def _build_bobby2(variant: str, threads: int, model: Path | None = None, overrides: Mapping[str, Any] | None = None) -> Tracker:
    try:
        module = importlib.import_module("tracker.bobby2")
    except ModuleNotFoundError as exc:
        if exc.name not in ("tracker.bobby2",):
            raise
        raise TrackerUnavailable(f"{variant}: the BOBBY2 runtime (tracker/bobby2/) is not built yet") from exc
    build = getattr(module, "build_bobby2", None)
    if build is None:
        raise TrackerUnavailable(f"{variant}: tracker.bobby2 has no build_bobby2() yet")
    extra = dict(overrides or {})
    if model is None and not extra:
        tracker: Tracker = build(variant, threads=threads)  # with the variant's own settings (build_bobby2)
        return tracker
    from tracker.bobby2 import variant_params

    if model is not None:
        extra["model"] = bobby2_stem(variant, model)
    custom: Tracker = build(variant, threads=threads, params=variant_params(variant, **extra))
    return custom


def _build_paper(name: str, threads: int, model: Path | None, overrides: Mapping[str, Any]) -> Tracker:
    """bobby2-paper(-fd30): SiamFC + the paper's parts; `bobby2_params` (eval's ``--set``) map onto its own
    few settings (tracker/paper/params.py OVERRIDE_NAMES), `bobby2_model` names an objectness head."""
    from dataclasses import replace

    from tracker.paper import PaperParamsError, build_paper, paper_params

    try:
        params = paper_params(name, overrides)
    except PaperParamsError as exc:  # a --set it cannot honour: skip this tracker with the reason, run the rest
        raise TrackerUnavailable(str(exc)) from exc
    if model is not None:
        params = replace(params, objectness=Path(model))
    paper: Tracker = build_paper(name, threads=threads, params=params)
    return paper
