"""The runs of the robust protocol: where and with which box each run of a clip starts (OTB SRE/TRE).

One run per video decides little: an operator's first box is never the ground truth's, and a tracker
that is lucky or unlucky on the first frames carries that through the clip. OTB (Wu et al., "Object
tracking benchmark", TPAMI 2015) therefore also starts each video from perturbed boxes (SRE) and from
later frames (TRE). Here:

- ``as-is``: the ground-truth box on the first present frame (what ``tu3-follow eval`` does);
- ``shift-<dir>``: that box moved by 10 % of its width in x and/or 10 % of its height in y, in the 8
  directions of OTB (``l r u d ul ur dl dr``; ``u`` is up, towards y = 0);
- ``scale-<f>``: that box scaled by f about its centre (OTB: 0.8, 0.9, 1.1, 1.2; any 0.1 <= f <= 4);
- ``tre-<k>/<n>``: the ground-truth box on the first present frame at or after k/n of the clip
  (frame index ``floor(len * k / n)``; OTB spreads its starts evenly, here 1/3 and 2/3 by default).

Every shifted or scaled box is clipped to the frame (``as-is`` and TRE get the ground truth untouched,
so the ``as-is`` run is exactly the run of plain ``tu3-follow eval``). A TRE start that finds no present frame with at
least one frame after it does not apply to that clip; it is left out for every tracker alike.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from tracker.base import Box
from tracker.datasets import Sequence

#: OTB's spatial shift: this share of the box's width (x) and height (y).
SHIFT = 0.1
_DIRECTIONS: dict[str, tuple[int, int]] = {
    "l": (-1, 0),
    "r": (1, 0),
    "u": (0, -1),
    "d": (0, 1),
    "ul": (-1, -1),
    "ur": (1, -1),
    "dl": (-1, 1),
    "dr": (1, 1),
}
_SHIFTS = tuple(f"shift-{d}" for d in _DIRECTIONS)
_SCALES = ("scale-0.8", "scale-0.9", "scale-1.1", "scale-1.2")
_TRES = ("tre-1/3", "tre-2/3")

#: Named sets of variants (``--variants``). ``quick`` is the 7 runs per video issue 22 first measured with.
PRESETS: dict[str, tuple[str, ...]] = {
    "robust": ("as-is", *_SHIFTS, *_SCALES, *_TRES),
    "quick": ("as-is", "shift-r", "shift-u", "scale-0.9", "scale-1.1", *_TRES),
    "sre": (*_SHIFTS, *_SCALES),
    "tre": _TRES,
}
_SCALE = re.compile(r"^scale-(?P<f>\d+(\.\d+)?)$")
_TRE = re.compile(r"^tre-(?P<k>\d+)/(?P<n>\d+)$")


class VariantError(ValueError):
    """A variant name that does not parse; the message says what would."""


@dataclass(frozen=True)
class Variant:
    """One way of starting a clip: a shift (fractions of w, h), a scale, or a later start (k/n)."""

    name: str
    dx: float = 0.0
    dy: float = 0.0
    scale: float = 1.0
    tre: tuple[int, int] | None = None


@dataclass(frozen=True)
class Start:
    """Where one run of one clip is initialised: frame index and the (clipped) box it is given."""

    variant: Variant
    index: int
    box: Box


def parse_variant(name: str) -> Variant:
    """One variant from its name (see the module docstring); VariantError says what is valid."""
    key = name.strip().lower()
    if key == "as-is":
        return Variant("as-is")
    if key.startswith("shift-") and key[6:] in _DIRECTIONS:
        sx, sy = _DIRECTIONS[key[6:]]
        return Variant(key, dx=SHIFT * sx, dy=SHIFT * sy)
    if m := _SCALE.match(key):
        f = float(m.group("f"))
        if not 0.1 <= f <= 4.0:
            raise VariantError(f"{name!r}: scale must be in [0.1, 4]")
        return Variant(f"scale-{f:g}", scale=f)
    if m := _TRE.match(key):
        k, n = int(m.group("k")), int(m.group("n"))
        if not 0 < k < n:
            raise VariantError(f"{name!r}: tre-k/n needs 0 < k < n")
        return Variant(f"tre-{k}/{n}", tre=(k, n))
    raise VariantError(
        f"unknown variant {name.strip()!r} (presets: {', '.join(PRESETS)}; or a list of as-is, "
        f"shift-{{{','.join(_DIRECTIONS)}}}, scale-F, tre-K/N)"
    )


def parse_variants(text: str) -> tuple[Variant, ...]:
    """A preset name or a comma-separated list of presets and variant names, in order, duplicates dropped."""
    names: list[str] = []
    for part in text.split(","):
        key = part.strip().lower()
        if not key:
            continue
        names.extend(PRESETS.get(key, (key,)))
    out: dict[str, Variant] = {}
    for name in names:
        v = parse_variant(name)
        out.setdefault(v.name, v)
    if not out:
        raise VariantError("no variant named (give e.g. robust, quick, or as-is,shift-r,tre-1/3)")
    return tuple(out.values())


def clip_box(box: Box, image_size: tuple[int, int]) -> Box:
    """`box` cut to the ``(W, H)`` frame, at least one pixel each way (what an operator could draw)."""
    W, H = float(image_size[0]), float(image_size[1])
    x, y, w, h = box
    x0, y0 = min(max(0.0, x), W - 1.0), min(max(0.0, y), H - 1.0)
    x1, y1 = min(W, x + w), min(H, y + h)
    return (x0, y0, max(1.0, x1 - x0), max(1.0, y1 - y0))


def start_of(variant: Variant, seq: Sequence, image_size: tuple[int, int]) -> Start | None:
    """Where `variant` starts on `seq` (frames of `image_size` = (W, H)); None if it does not apply."""
    if variant.tre is not None:
        k, n = variant.tre
        at = (len(seq) * k) // n
        later = [i for i in range(max(at, seq.first_present()), len(seq) - 1) if not seq.absent[i]]
        if not later:
            return None
        index = later[0]
    else:
        index = seq.first_present()
    x, y, w, h = (float(v) for v in seq.boxes[index])
    if variant.dx == 0.0 and variant.dy == 0.0 and variant.scale == 1.0:
        return Start(variant, index, (x, y, w, h))  # the ground truth as it is, as `tu3-follow eval` gives it
    cx, cy = x + w / 2.0, y + h / 2.0
    cx += variant.dx * w
    cy += variant.dy * h
    w, h = w * variant.scale, h * variant.scale
    box = clip_box((cx - w / 2.0, cy - h / 2.0, w, h), image_size)
    if not all(math.isfinite(v) for v in box):  # pragma: no cover - boxes of present frames are finite
        return None
    return Start(variant, index, box)
