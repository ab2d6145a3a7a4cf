"""bobby2-paper's knobs in one typed, frozen, validated object, and how eval's ``--set`` names map onto it.

Why a separate object from `tracker.bobby2.params.Bobby2Params`: bobby2-paper is SiamFC plus the
paper's three parts (exemplar buffer, objectness verdict, frame dropping), not the pi runtime, so
most of Bobby2Params (map-head post-processing, re-lock gate, widening re-detection) has no meaning
here. The few knobs both share keep Bobby2Params' names on the command line (`from_overrides`), so
``tu3-follow eval --set beta_max=1 --set xi=0`` reads the same for either tracker.

The degenerate case is SiamFC exactly: ``beta=1, xi=0, presence_threshold=0, refresh_threshold=0,
eta=None`` runs `siamfc`'s own localisation on the same net and gives its boxes (tests/test_bobby2_paper.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from tracker.base import TrackerError
from tracker.settings import typed_value
from tracker.siamfc import SIAMFC_WEIGHTS, SiamFCParams


class PaperParamsError(TrackerError):
    """A bobby2-paper parameter is out of range or unknown; the message names it."""


@dataclass(frozen=True)
class PaperParams:
    """Run-time parameters of `tracker.paper.runtime.PaperTracker` (defaults: the full paper configuration)."""

    backbone: str = "siamfc"
    """Which SiamFC net (tracker/siamfc.py SIAMFC_WEIGHTS): "siamfc" = the authors' AlexNet,
    "siamfc-fd30" = the 30 %-width FDSiamFC student, the light backbone for the Pi."""

    beta: int = 4
    """Buffer slots β_max (paper: 4). Slot 0 holds the operator's init exemplar for good; refreshes
    rotate through the others. The β responses are fused by their mean (the paper concatenates the
    exemplars for a learned classifier; a mean of SiamFC maps is the parameter-free version of that,
    and with β = 1 it is SiamFC's map)."""

    anchor_slots: int = 1
    """How many of the β votes the init exemplar has in the fused map (weights a, 1, 1, ... over the
    filled slots, normalised): 1 = the plain mean; 2 of 4 is what the pi runtime settled on
    (Bobby2Params.anchor_slots) so refreshed views never outvote the operator's own."""

    xi: int = 10
    """Refresh interval ξ: a new exemplar is taken every ξ tracked frames (paper's sparse exemplar
    branch); 0 = never refresh."""

    presence_threshold: float = 0.5
    """The objectness verdict: present when the head's probability is >= this; 0 = verdict off
    (always present, SiamFC's own behaviour)."""

    refresh_threshold: float = 0.8
    """A refresh happens only on a frame whose objectness is >= this (the paper's confident
    frames); 0 = ungated (every ξ-th frame refreshes, whatever the tracker is looking at).
    Chosen on the cut-away validation set with bobby2-paper-fd30 (EXPERIMENTS.md): AO 0.317 at 0.5,
    0.374 at 0.8, 0.359 at 0.9; presence 0.3 instead of 0.5 scored 0.354 (0.361 with 0.8 here)."""

    hold_when_absent: bool = True
    """When the verdict says absent, keep the last belief instead of following the response onto
    whatever the search window now shows, so a target that comes back where it left is searched
    for there."""

    eta: int | None = None
    """Drop every η-th frame (paper section 3.3): no network run, the box moves on at the last
    measured velocity. None or 0 = off; η >= 2."""

    objectness: Path | None = None
    """Objectness head (.npz); None = the committed one for `backbone` (tracker/models/)."""

    threads: int = 1
    """onnxruntime intra-op threads (FACTS: 1 was fastest on 2 shared cores)."""

    siamfc: SiamFCParams = field(default_factory=SiamFCParams)
    """SiamFC's own hyper-parameters (scales, window, penalty, lr): unchanged from the peer."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> PaperParamsError:
            return PaperParamsError(f"bobby2-paper {name}={getattr(self, name)!r}: {why}")

        if self.backbone not in SIAMFC_WEIGHTS:
            raise bad("backbone", f"must be one of {', '.join(SIAMFC_WEIGHTS)}")
        if self.beta < 1:
            raise bad("beta", "must be >= 1 (1 = SiamFC's single exemplar)")
        if self.xi < 0:
            raise bad("xi", "must be >= 0 (0 = never refresh)")
        if not (1 <= self.anchor_slots <= self.beta):
            raise bad("anchor_slots", f"must be in 1..beta ({self.beta})")
        for name in ("presence_threshold", "refresh_threshold"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0) or math.isnan(v):
                raise bad(name, "must be in [0, 1] (0 = off)")
        if self.eta is not None and self.eta != 0 and self.eta < 2:
            raise bad("eta", "must be >= 2, or 0/None for off (eta=1 would drop every frame)")
        if self.threads < 1:
            raise bad("threads", "must be >= 1")

    @property
    def verdict_on(self) -> bool:
        """Whether the objectness head runs at all (it does when it decides presence or gates refresh)."""
        return self.presence_threshold > 0.0 or (self.refresh_threshold > 0.0 and self.beta > 1 and self.xi > 0)

    @property
    def drop_interval(self) -> int:
        return int(self.eta or 0)


#: eval/experiment ``--set`` names (Bobby2Params' vocabulary) -> PaperParams fields.
OVERRIDE_NAMES: dict[str, str] = {
    "beta_max": "beta",
    "xi": "xi",
    "anchor_slots": "anchor_slots",
    "eta": "eta",
    "presence_threshold": "presence_threshold",
    "refresh_obj_threshold": "refresh_threshold",
    "threads": "threads",
}


def from_overrides(base: PaperParams, overrides: Mapping[str, Any]) -> PaperParams:
    """`base` with ``--set`` overrides (Bobby2Params names, see OVERRIDE_NAMES) applied.

    An override bobby2-paper has no use for is refused, naming the ones it understands, rather than
    silently ignored: a table row labelled with a setting must have run with it.
    """
    changes: dict[str, Any] = {}
    own = {f.name for f in fields(PaperParams)}
    for key, value in overrides.items():
        target = OVERRIDE_NAMES.get(key, key if key in own else None)
        if target is None:
            raise PaperParamsError(
                f"--set {key}: bobby2-paper has no such setting (it understands {', '.join(OVERRIDE_NAMES)})"
            )
        if target == "beta" and value is None:
            continue  # Bobby2Params' "the model's β": here the default
        changes[target] = value
    return replace(base, **changes)


#: PaperParams fields no ``--set`` reaches: the tracker's name picks the backbone, SiamFC's own
#: hyper-parameters stay the peer's (the parts are measured against SiamFC itself), and the head file
#: is a path (eval's ``--model`` names it).
NOT_SETTABLE: tuple[str, ...] = ("backbone", "siamfc", "objectness")


def settable_names(reserved: Iterable[str] = ()) -> dict[str, str]:
    """``--set`` name -> PaperParams field: OVERRIDE_NAMES (Bobby2Params' vocabulary), then the fields'
    own names, minus `reserved` (a name or field a command has a flag of its own for)."""
    banned = set(reserved)
    out = {k: v for k, v in OVERRIDE_NAMES.items() if k not in banned and v not in banned}
    for f in fields(PaperParams):
        if f.name not in NOT_SETTABLE and f.name not in banned and f.name not in out.values():
            out[f.name] = f.name
    return out


def parse_overrides(items: Iterable[str], reserved: Iterable[str] = ("threads",)) -> dict[str, Any]:
    """``key=value`` strings (a CLI's ``--set``) -> overrides for `from_overrides`, typed from the fields.

    Keys are `settable_names(reserved)`; an unknown one is refused naming it and the known ones. The
    values are not range-checked here (PaperParams does that when it is built).
    """
    known = settable_names(reserved)
    types = {f.name: str(f.type) for f in fields(PaperParams)}  # strings: from __future__ import annotations
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if key not in known:
            raise PaperParamsError(f"--set {key}: bobby2-paper has no such setting (it understands {', '.join(known)})")
        if not sep:
            raise PaperParamsError(f"--set {item!r}: expected {key}=VALUE")
        out[key] = typed_value(item, text, types[known[key]], PaperParamsError)
    return out
