"""Tracker specs: a registry name plus run-time overrides, so two configurations of one tracker are one command.

``bobby2:anchor_slots=1:xi=0`` is the tracker ``bobby2`` run with ``Bobby2Params(anchor_slots=1, xi=0)``;
its label in every table is the spec string itself. Overrides use the keys and typing of
``tu3-follow eval --set`` (`tracker.bobby2.params.parse_overrides`) and apply to the BOBBY2 names only:
the peers have no parameters of ours. The global ``--set`` items sit under every bobby2 spec's own.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tracker import registry
from tracker.base import Tracker, TrackerError
from tracker.registry import BOBBY2_NAMES, TRACKER_NAMES, build_tracker, parse_names


class SpecError(ValueError):
    """A tracker spec that does not parse (unknown name, bad override); the message names it."""


@dataclass(frozen=True)
class BuildConfig:
    """What every tracker of one protocol run is built with besides its spec (the eval flags)."""

    threads: int = 1
    nano_dir: Path | None = None
    bobby2_model: Path | None = None


@dataclass(frozen=True)
class TrackerSpec:
    """A tracker name and the BOBBY2 overrides it runs with (sorted, so equal specs hash alike)."""

    label: str
    name: str
    overrides: tuple[tuple[str, Any], ...] = field(default=())
    model: Path | None = None  # ``bobby2:model=<stem>``: this spec's export instead of the shipped one

    @property
    def params(self) -> dict[str, Any]:
        return dict(self.overrides)

    def build(self, config: BuildConfig | None = None) -> Tracker:
        """A fresh tracker (raises TrackerUnavailable/TrackerError like `tracker.registry.build_tracker`)."""
        config = config or BuildConfig()
        return build_tracker(
            self.name,
            threads=config.threads,
            nano_dir=config.nano_dir,
            bobby2_model=self.model if self.model is not None else config.bobby2_model,
            bobby2_params=self.params or None,
        )


def parse_spec(text: str, base: Mapping[str, Any] | None = None) -> TrackerSpec:
    """``name[:key=value...]`` -> TrackerSpec; `base` (the global ``--set``) sits under a bobby2 spec's own."""
    label = text.strip().lower()
    name, *raw = [p.strip() for p in text.strip().split(":")]
    name = name.lower()
    # model=<stem> keeps its case (a path); every other item is a setting, lower-cased like the label
    models = [p.partition("=")[2].strip() for p in raw if p.lower().startswith("model=")]
    items = [p.lower() for p in raw if not p.lower().startswith("model=")]
    model: Path | None = None
    if models:
        if name not in BOBBY2_NAMES or len(models) > 1:
            raise SpecError(f"{text.strip()!r}: model=<stem> is for one bobby2 export per spec ({', '.join(BOBBY2_NAMES)})")
        model = Path(models[0])
        from tracker.model_io import model_paths

        _, track = model_paths(registry.bobby2_stem(name, model))
        if not track.is_file():
            raise SpecError(f"{text.strip()!r}: {track} is missing (model=<stem> names an export's files <stem>.track.onnx ...)")
        label = ":".join([name, f"model={model}", *items])
    if name not in TRACKER_NAMES:
        raise SpecError(f"unknown tracker {name!r} in {text.strip()!r} (known: {', '.join(TRACKER_NAMES)})")
    paper = tuple(getattr(registry, "PAPER_NAMES", ()))
    tunable = (*BOBBY2_NAMES, *paper)
    if items and name not in tunable:
        raise SpecError(f"{text.strip()!r}: only the bobby2 names take key=value overrides ({', '.join(tunable)})")
    overrides: dict[str, Any] = {}
    if name in paper:  # its own runtime maps the keys onto its settings; values are checked when it is built
        from tracker.bobby2.params import parse_overrides

        try:
            overrides = {**(base or {}), **parse_overrides(items)}
        except TrackerError as exc:
            raise SpecError(f"{text.strip()!r}: {exc}") from exc
    elif name in BOBBY2_NAMES:
        from tracker.bobby2.params import variant_params

        try:
            from tracker.bobby2.params import parse_overrides

            overrides = {**(base or {}), **parse_overrides(items)}
            variant_params(name, **overrides)  # range-checked now: a bad value names itself before anything runs
        except TrackerError as exc:
            raise SpecError(f"{text.strip()!r}: {exc}") from exc
    return TrackerSpec(label, name, tuple(sorted(overrides.items())), model)


def parse_specs(text: str, base: Mapping[str, Any] | None = None) -> list[TrackerSpec]:
    """A comma-separated list of specs, in order, duplicate labels dropped."""
    specs = [parse_spec(part, base) for part in parse_names(text)]
    if not specs:
        raise SpecError("no tracker named (give e.g. bobby2,nano or bobby2,bobby2:xi=0)")
    return specs


def spec_list(text: str) -> str:
    """argparse type of ``--trackers``: every spec checked now (exit 2 naming it), the text kept as given."""
    try:
        parse_specs(text)
    except SpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return ",".join(parse_names(text))
