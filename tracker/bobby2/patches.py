"""A nearest-neighbour patch model of the target and of what surrounded it: is a box still the target?

The network's objectness stays at 0.9-1.0 when the box slides off a target that leaves the view onto
the scene or a look-alike (the dev split's pan-away copies: building4, otb_CarScale, group1_1), and
its exemplar features score that box as high as the target (tracker/presence_causes.py). This is
TLD's object model (Kalal et al., "Tracking-Learning-Detection", TPAMI 2012): small normalised grey
patches of the confidently tracked target (positives) and of its surround (negatives), and a box's
*relative similarity* Sr = S+ / (S+ + S-), S being the best normalised cross-correlation (mapped to
0..1) with either set. A box on the target is nearer its own past views; one on the scene the target
was seen against is nearer the negatives. Built from the operator's box (nine views shifted by 5 %,
sixteen surround samples), then learned from every `LEARN_EVERY`-th confidently tracked frame whose
box passes the tracker's bar, so it follows a target that turns or grows; the boxes of a track that
drifted are added as negatives (TLD's N-expert). numpy + OpenCV, about 30 us a question here.

Measured 25 Dec 2026 on the 97 dev videos with their cut and pan copies, one as-is start each
(shipped runtime, the model only watching): Sr of the reported box on the target (IoU >= 0.3, 16,134
frames) q05 0.487, median 0.549; on a box held on something else while the target was out of view
(278 frames) median 0.456; below 0.45: 1.0 % of on-target frames, 49 % of held ones. How the tracker
uses it and what that bought: `Bobby2Params.patch_check`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from tracker.base import Box
from tracker.bobby2.colour import box_pixels

#: Patch side (pixels): TLD's 15x15, small enough that a 10-px target fills it, cheap to compare.
PATCH = 15
#: Learn from every this-many-th tracked frame offered (neighbouring frames add nothing new).
LEARN_EVERY = 5
#: Views kept: the operator's nine for good, the newest learned ones after them.
INIT_VIEWS = 9
MAX_POSITIVES = 50
MAX_NEGATIVES = 200
#: Surround samples per learned frame: a box of the target's size 1-2.5 sizes away, inside the frame.
RING_SAMPLES = 8


def _rows(patches: Sequence[np.ndarray | None]) -> np.ndarray:
    """The patches that exist, one per row."""
    kept = [p for p in patches if p is not None]
    return np.stack(kept) if kept else np.empty((0, PATCH * PATCH), np.float32)


def patch_of(frame: np.ndarray, box: Box) -> np.ndarray | None:
    """`box`'s pixels (clipped to the frame) as a zero-mean unit-norm PATCH x PATCH grey vector;
    None when too little of it is in the frame or it is flat (no texture to correlate)."""
    region = box_pixels(frame, box, 0.0)
    if region is None or min(region.shape[:2]) < 2:
        return None
    grey = cv2.cvtColor(region, cv2.COLOR_BGR2GRAY) if region.ndim == 3 else region
    p = cv2.resize(grey, (PATCH, PATCH), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    p -= p.mean()
    n = float(np.linalg.norm(p))
    return p / n if n > 1e-3 else None


class PatchModel:
    """Positive and negative patches of one target; `similarity` is TLD's relative similarity."""

    def __init__(self, seed: int = 0) -> None:
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        # One row per patch (stacked once per learned frame, not per question: a question is two
        # small matrix-vector products).
        self._pos = np.empty((0, PATCH * PATCH), np.float32)
        self._neg = np.empty((0, PATCH * PATCH), np.float32)
        self._offered = 0

    def fit(self, frame: np.ndarray, box: Box) -> None:
        """Start over from the operator's box in its frame (deterministic: the ring is seeded)."""
        self._rng = np.random.default_rng(self._seed)
        x, y, w, h = box
        shifts = [(dx, dy) for dx in (-0.05, 0.0, 0.05) for dy in (-0.05, 0.0, 0.05)]
        self._pos = _rows([patch_of(frame, (x + dx * w, y + dy * h, w, h)) for dx, dy in shifts])
        self._neg = _rows(self._ring(frame, box, 2 * RING_SAMPLES))
        self._offered = 0

    @property
    def ready(self) -> bool:
        return len(self._pos) > 0 and len(self._neg) > 0

    def similarity(self, frame: np.ndarray, box: Box) -> float | None:
        """Sr of `box` in 0..1 (0.5: as near the surround as the target); None when it cannot say."""
        return self.relative(patch_of(frame, box))

    def relative(self, p: np.ndarray | None) -> float | None:
        """Sr of a patch already cut (`patch_of`); None for no patch or an unfitted model."""
        if p is None or not self.ready:
            return None
        s_pos = (float(np.max(self._pos @ p)) + 1.0) / 2.0
        s_neg = (float(np.max(self._neg @ p)) + 1.0) / 2.0
        return s_pos / (s_pos + s_neg) if s_pos + s_neg > 0 else 0.5

    def learn(self, frame: np.ndarray, box: Box, bar: float) -> bool:
        """Offer a confidently tracked box; every LEARN_EVERY-th offer whose Sr >= `bar` adds it
        and RING_SAMPLES of its surround. True when it learned."""
        self._offered += 1
        if self._offered % LEARN_EVERY:
            return False
        p = patch_of(frame, box)
        sr = self.relative(p)
        if sr is None or p is None or sr < bar:
            return False
        self._pos = np.vstack([self._pos, p[None]])
        if len(self._pos) > MAX_POSITIVES:
            self._pos = np.delete(self._pos, INIT_VIEWS, axis=0)
        self._neg = np.vstack([self._neg, _rows(self._ring(frame, box, RING_SAMPLES))])[-MAX_NEGATIVES:]
        return True

    def add_negatives(self, patches: Sequence[np.ndarray | None]) -> None:
        """Patches (`patch_of`) known not to be the target: the boxes of a track that drifted."""
        self._neg = np.vstack([self._neg, _rows(patches)])[-MAX_NEGATIVES:]

    def _ring(self, frame: np.ndarray, box: Box, n: int) -> list[np.ndarray]:
        """Up to `n` patches of the target's size around `box` (1-2.5 sizes away, inside the frame)."""
        H, W = frame.shape[:2]
        x, y, w, h = box
        out = []
        for _ in range(n):
            a, d = self._rng.uniform(0.0, 2.0 * math.pi), self._rng.uniform(1.0, 2.5)
            nx, ny = x + math.cos(a) * d * w, y + math.sin(a) * d * h
            if nx >= 0 and ny >= 0 and nx + w <= W and ny + h <= H:
                p = patch_of(frame, (nx, ny, w, h))
                if p is not None:
                    out.append(p)
        return out
