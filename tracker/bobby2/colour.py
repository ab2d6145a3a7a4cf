"""A colour model of the operator's target: does a box hold the target's colours or its surround's?

The network's features and its objectness cannot tell a red shirt from the dirt path the search
window slid onto, nor a dark shirt from the white one it crossed (issue 26: both `present` at
objectness 0.99). Colour can, cheaply and independently of the network, so it is the second opinion
the verdict and the re-lock gate ask for. The model is DAT's object-versus-surroundings likelihood
(Possegger et al., "In Defense of Color-based Model-free Tracking", CVPR 2015): from the init frame,
a colour histogram of the target's box (p_O) and of a ring around it (p_S); a pixel of colour c
votes L(c) = p_O(c) / (p_O(c) + p_S(c) + u), 0.5 for a colour both share, about 0 for a colour
the target never showed (u is the uniform density 1/512: DAT's 0.5 for unseen colours would let a
white shirt pass for a dark one), and a box scores the mean vote of its central part. Built once from the operator's box and never updated, so it cannot drift after
the track (the network's buffer does the adapting).

It is only asked when it can tell: `informative` is False when the target's own box scores hardly
above its surround (a grey car on a grey road) or is too small for a histogram, and then every
check passes. numpy + OpenCV only (one `cv2.calcHist` per histogram, a table lookup per check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tracker.base import Box

#: Levels per BGR channel (8^3 = 512 bins): fine enough to part a white shirt from a grey one, coarse
#: enough that a 20x40-pixel target fills its histogram.
LEVELS = 8
_SHIFT = 8 - int(math.log2(LEVELS))


@dataclass(frozen=True)
class ColourVerdict:
    """What the colour model says of one box."""

    score: float  # mean object likelihood over the box's centre, 0..1 (0.5: colours both share)
    passed: bool  # score >= the bar, or the model is not informative


def box_pixels(frame: np.ndarray, box: Box, shrink: float) -> np.ndarray | None:
    """Pixels of the central (1 - shrink) part of `box`, clipped to the frame; None if empty."""
    H, W = frame.shape[:2]
    x, y, w, h = box
    mx, my = w * shrink / 2.0, h * shrink / 2.0
    x1, y1 = max(int(round(x + mx)), 0), max(int(round(y + my)), 0)
    x2, y2 = min(int(round(x + w - mx)), W), min(int(round(y + h - my)), H)
    if x2 - x1 < 1 or y2 - y1 < 1:
        return None
    return frame[y1:y2, x1:x2]


def _bins(pixels: np.ndarray) -> np.ndarray:
    """Bin index of every pixel (BGR uint8 -> 0..LEVELS^3-1)."""
    q = (pixels >> _SHIFT).astype(np.int32)
    return (q[..., 0] * LEVELS + q[..., 1]) * LEVELS + q[..., 2]


def _histogram(frame: np.ndarray, mask: np.ndarray | None, rect: tuple[int, int, int, int]) -> np.ndarray:
    x1, y1, x2, y2 = rect
    patch = np.ascontiguousarray(frame[y1:y2, x1:x2])
    hist = cv2.calcHist([patch], [0, 1, 2], mask, [LEVELS] * 3, [0, 256] * 3).reshape(-1).astype(np.float64)
    total = float(hist.sum())
    return hist / total if total > 0 else hist


class ColourModel:
    """Object-vs-surround colour likelihood of the init target (see the module docstring)."""

    def __init__(self, *, min_pixels: int = 48, min_contrast: float = 0.15, bar_fraction: float = 0.5,
                 surround: float = 1.0, shrink: float = 0.25) -> None:
        self.min_pixels = min_pixels
        """Smaller boxes (in pixels of their centre part) get no colour model: too few for a histogram."""
        self.min_contrast = min_contrast
        """The init box must score this much above its ring, else the model cannot tell and is off."""
        self.bar_fraction = bar_fraction
        """A box passes at ring + fraction * (target - ring): halfway between the two init scores."""
        self.surround = surround
        """Ring width as a fraction of the box's longer side."""
        self.shrink = shrink
        """Share of the box's width/height left out at its border (the box corners are background)."""
        self.likelihood = np.full(LEVELS**3, 0.5)
        self.target_score = 0.5
        self.surround_score = 0.5
        self.informative = False

    def fit(self, frame: np.ndarray, box: Box) -> None:
        """Build the model from the operator's box in the init frame (BGR uint8)."""
        H, W = frame.shape[:2]
        x, y, w, h = box
        ring = self.surround * max(w, h)
        ox1, oy1 = max(int(round(x - ring)), 0), max(int(round(y - ring)), 0)
        ox2, oy2 = min(int(round(x + w + ring)), W), min(int(round(y + h + ring)), H)
        bx1, by1 = max(int(round(x)), 0), max(int(round(y)), 0)
        bx2, by2 = min(int(round(x + w)), W), min(int(round(y + h)), H)
        inner = box_pixels(frame, box, self.shrink)
        self.informative = False
        self.likelihood = np.full(LEVELS**3, 0.5)
        if frame.ndim != 3 or inner is None or inner.shape[0] * inner.shape[1] < self.min_pixels:
            return
        if ox2 - ox1 < 2 or oy2 - oy1 < 2 or bx2 <= bx1 or by2 <= by1:
            return
        mask = np.full((oy2 - oy1, ox2 - ox1), 255, np.uint8)
        mask[by1 - oy1 : by2 - oy1, bx1 - ox1 : bx2 - ox1] = 0
        if not mask.any():
            return
        p_s = _histogram(frame, mask, (ox1, oy1, ox2, oy2))
        p_o = _histogram(frame, None, (bx1, by1, bx2, by2))
        self.likelihood = p_o / (p_o + p_s + 1.0 / LEVELS**3)
        self.target_score = self.score(frame, box)
        ring_votes = self.likelihood[_bins(frame[oy1:oy2, ox1:ox2][mask > 0])]
        self.surround_score = float(ring_votes.mean()) if ring_votes.size else 0.5
        self.informative = self.target_score - self.surround_score >= self.min_contrast

    @property
    def bar(self) -> float:
        return self.surround_score + self.bar_fraction * (self.target_score - self.surround_score)

    def score(self, frame: np.ndarray, box: Box) -> float:
        """Mean object likelihood over the centre of `box` (0.5 when the box is off the frame)."""
        region = box_pixels(frame, box, self.shrink)
        if region is None or frame.ndim != 3:
            return 0.5
        return float(self.likelihood[_bins(region)].mean())

    def check(self, frame: np.ndarray, box: Box) -> ColourVerdict:
        """Score `box`; it passes when the model is not informative or the score reaches the bar."""
        if not self.informative:
            return ColourVerdict(0.5, True)
        s = self.score(frame, box)
        return ColourVerdict(s, s >= self.bar)
