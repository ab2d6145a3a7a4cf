"""Turn the track graph's outputs into a box in search-crop pixels.

Map head: the SiamRPN++ / NanoTrack recipe (as in OpenCV's TrackerNano): every location of the
`cls` map proposes the box given by `loc` (left, top, right, bottom distances from the location's
crop pixel); proposals that change the target's scale or aspect ratio are penalised by
exp(-(r*s - 1) * k), a cosine window favours small motions, the best location wins, and the size
follows it with a learning rate lr = penalty * score * size_lr (the centre follows at once).

Box head (the paper's FC head): the box is x1, y1, x2, y2 in crop pixels; no window, no penalty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.base import TrackerError


@dataclass(frozen=True)
class Proposal:
    """The chosen box in search-crop pixels and how much to trust it."""

    cx: float
    cy: float
    w: float
    h: float
    peak: float  # raw cls probability at the chosen location (box head: 1.0)
    lr: float  # size learning rate for this frame, in [0, 1]


def _change(r: np.ndarray) -> np.ndarray:
    return np.maximum(r, 1.0 / r)


def _sz(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
    pad = (np.asarray(w) + np.asarray(h)) * 0.5
    return np.sqrt(np.maximum((np.asarray(w) + pad) * (np.asarray(h) + pad), 1e-12))


class MapDecoder:
    """Map-head decoding with the grid and cosine window computed once per model."""

    def __init__(
        self,
        score_size: int,
        stride: float,
        offset: float,
        penalty_k: float,
        window_influence: float,
        size_lr: float,
    ) -> None:
        if score_size < 1:
            raise TrackerError(f"map head needs score_size >= 1, got {score_size}")
        self.score_size = score_size
        self.penalty_k = penalty_k
        self.window_influence = window_influence
        self.size_lr = size_lr
        coords = offset + stride * np.arange(score_size, dtype=np.float64)
        self.px, self.py = np.meshgrid(coords, coords)  # crop pixel of location (i, j): px[i, j], py[i, j]
        han = np.hanning(score_size) if score_size > 1 else np.ones(1)
        self.window = np.outer(han, han)
        self.window /= max(float(self.window.max()), 1e-12)

    def decode(self, cls: np.ndarray, loc: np.ndarray, target_w: float, target_h: float) -> Proposal:
        """Best proposal given the current target size (in crop pixels)."""
        n = self.score_size
        score = np.asarray(cls, dtype=np.float64).reshape(n, n)
        d = np.asarray(loc, dtype=np.float64).reshape(4, n, n)
        x1 = self.px - d[0]
        y1 = self.py - d[1]
        x2 = self.px + d[2]
        y2 = self.py + d[3]
        w = np.maximum(x2 - x1, 1e-6)
        h = np.maximum(y2 - y1, 1e-6)
        s_c = _change(_sz(w, h) / _sz(max(target_w, 1e-6), max(target_h, 1e-6)))
        r_c = _change((max(target_w, 1e-6) / max(target_h, 1e-6)) / (w / h))
        penalty = np.exp(-(r_c * s_c - 1.0) * self.penalty_k)
        pscore = penalty * score
        pscore = pscore * (1.0 - self.window_influence) + self.window * self.window_influence
        i, j = np.unravel_index(int(np.argmax(pscore)), pscore.shape)
        lr = float(np.clip(penalty[i, j] * score[i, j] * self.size_lr, 0.0, 1.0))
        return Proposal(
            cx=float((x1[i, j] + x2[i, j]) / 2.0),
            cy=float((y1[i, j] + y2[i, j]) / 2.0),
            w=float(w[i, j]),
            h=float(h[i, j]),
            peak=float(score[i, j]),
            lr=lr,
        )


def decode_box(box: np.ndarray) -> Proposal:
    """Box head: x1, y1, x2, y2 in crop pixels, taken as it is (lr = 1)."""
    x1, y1, x2, y2 = (float(v) for v in np.asarray(box, dtype=np.float64).reshape(4))
    if x2 < x1:
        x1, x2 = x2, x1
    if y2 < y1:
        y1, y2 = y2, y1
    return Proposal(cx=(x1 + x2) / 2.0, cy=(y1 + y2) / 2.0, w=max(x2 - x1, 1e-6), h=max(y2 - y1, 1e-6), peak=1.0, lr=1.0)
