"""Turn the track graph's outputs into a box in search-crop pixels.

Map head: the SiamRPN++ / NanoTrack recipe (as in OpenCV's TrackerNano): every location of the
`cls` map proposes the box given by `loc` (left, top, right, bottom distances from the location's
crop pixel); proposals that change the target's scale or aspect ratio are penalised by
exp(-(r*s - 1) * k), a cosine window favours small motions, the best location wins, and the size
follows it with a learning rate lr = penalty * score * size_lr (the centre follows at once).

Box head (the paper's FC head): the box is x1, y1, x2, y2 in crop pixels; no window, no penalty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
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


def _sz(w: float, h: float) -> float:
    """SiamRPN's context size: sqrt((w + p) * (h + p)) with p = (w + h) / 2."""
    pad = (w + h) * 0.5
    return math.sqrt(max((w + pad) * (h + pad), 1e-12))


class MapDecoder:
    """Map-head decoding with everything that depends only on the grid computed once per model.

    `decode` runs on every tracked frame, and on a 12x12 or 16x16 map its cost is numpy's per-call
    overhead, not arithmetic. So the location pixels, the weighted cosine window, every working array
    and every view of one are made here, and `decode` is a fixed run of in-place float64 ufunc calls
    (out passed positionally, which numpy handles faster than `out=`), followed by scalar Python maths
    at the chosen location. The outputs are bit-for-bit those of the plain formulation in the module
    docstring (tests/test_bobby2_postprocess.py keeps it as the reference). The working arrays make a
    decoder unsafe to share between threads; each tracker owns its own.
    """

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
        n = score_size
        coords = offset + stride * np.arange(n, dtype=np.float64)
        self.px, self.py = np.meshgrid(coords, coords)  # crop pixel of location (i, j): px[i, j], py[i, j]
        han = np.hanning(n) if n > 1 else np.ones(1)
        self.window = np.outer(han, han)
        self.window /= max(float(self.window.max()), 1e-12)
        # Grid constants: (px, py, px, py), so that one add of the signed distances (-left, -top,
        # right, bottom) gives every corner (a + -b is a - b exactly), and the window's share of the blend.
        self._pxy = np.stack([self.px, self.py, self.px, self.py])
        self._sign = np.broadcast_to(np.array([-1.0, -1.0, 1.0, 1.0]).reshape(4, 1, 1), (4, n, n)).copy()
        self._keep = np.array(1.0 - window_influence)
        self._window_term = self.window * window_influence
        # Without a window the blend is p * 1.0 + 0.0, which leaves every p (so the argmax) as it is.
        self._blend = window_influence != 0.0
        self._neg_k = np.array(-penalty_k)  # -(x - 1) * k == (x - 1) * -k exactly: IEEE negation is exact
        # Constants as 0-d float64 arrays: numpy takes them faster than Python floats, same values.
        self._eps, self._half, self._one = np.array(1e-6), np.array(0.5), np.array(1.0)
        # Working arrays and their views, reused on every frame. Inputs are made float64 first (a
        # float32 operand against float64 makes each later call about twice as slow); the sign array is
        # full size because a broadcast operand costs more than the memory.
        self._score = np.empty((n, n))
        self._loc = np.empty((4, n, n))  # -left, -top, right, bottom distances
        self._corners = np.empty((4, n, n))  # x1, y1, x2, y2
        self._wh = np.empty((2, n, n))
        self._pad = np.empty((n, n))
        self._tmp2 = np.empty((2, n, n))
        self._change = np.empty((2, n, n))  # scale change, aspect change
        self._pscore = np.empty((n, n))
        self._views = (
            self._corners[:2],
            self._corners[2:],
            self._wh[0],
            self._wh[1],
            self._tmp2[0],
            self._tmp2[1],
            self._change[0],
            self._change[1],
        )

    def decode(self, cls: np.ndarray, loc: np.ndarray, target_w: float, target_h: float) -> Proposal:
        """Best proposal given the current target size (in crop pixels)."""
        n = self.score_size
        score, d, c, wh = self._score, self._loc, self._corners, self._wh
        pad, tmp2, ch, ps = self._pad, self._tmp2, self._change, self._pscore
        c_lt, c_rb, w, h, t0, t1, s_c, r_c = self._views
        np.copyto(score, np.asarray(cls).reshape(n, n))
        np.multiply(np.asarray(loc).reshape(4, n, n), self._sign, d)
        tw = max(float(target_w), 1e-6)
        th = max(float(target_h), 1e-6)
        # Box corners and size of every proposal.
        np.add(self._pxy, d, c)
        np.subtract(c_rb, c_lt, wh)
        np.maximum(wh, self._eps, out=wh)  # maximum/minimum take out= only by keyword (numpy 2.4)
        # Scale ratio sz(w, h) / sz(target), with sz(w, h) = sqrt((w + p) * (h + p)), p = (w + h) / 2.
        # The plain formulation's max(., 1e-12) under the root is left out: with w, h >= 1e-6 the
        # product is >= 4e-12, so it never changes a value (NaN stays NaN either way).
        np.add(w, h, pad)
        np.multiply(pad, self._half, pad)
        np.add(wh, pad, tmp2)
        np.multiply(t0, t1, s_c)
        np.sqrt(s_c, s_c)
        np.divide(s_c, _sz(tw, th), s_c)
        # Aspect ratio (target w / h) / (w / h).
        np.divide(w, h, r_c)
        np.divide(tw / th, r_c, r_c)
        # Both changes at once: max(r, 1 / r).
        np.divide(self._one, ch, tmp2)
        np.maximum(ch, tmp2, out=ch)
        # penalty = exp(-(r_c * s_c - 1) * k), written over r_c.
        penalty = r_c
        np.multiply(r_c, s_c, penalty)
        np.subtract(penalty, self._one, penalty)
        np.multiply(penalty, self._neg_k, penalty)
        np.exp(penalty, penalty)
        np.multiply(penalty, score, ps)
        if self._blend:
            np.multiply(ps, self._keep, ps)
            np.add(ps, self._window_term, ps)
        k = int(ps.argmax())
        i, j = divmod(k, n)
        peak = score.item(k)
        lr = min(max(penalty.item(k) * peak * self.size_lr, 0.0), 1.0)
        x1, y1, x2, y2 = c[:, i, j].tolist()
        return Proposal(
            cx=(x1 + x2) / 2.0,
            cy=(y1 + y2) / 2.0,
            w=w.item(k),
            h=h.item(k),
            peak=peak,
            lr=lr,
        )

    def local_maxima(self, floor: float, limit: int = 5) -> list[tuple[float, float, float]]:
        """After `decode`: the last map's candidates, best first (the chosen location first). A candidate
        is a local maximum (3x3) of the penalised, windowed score whose raw score reaches `floor`;
        each is (cx, cy, raw score) in search-crop pixels."""
        ps = self._pscore.astype(np.float32)
        peaks = np.argwhere((ps >= cv2.dilate(ps, np.ones((3, 3), np.uint8))) & (self._score >= floor))
        order = sorted(peaks.tolist(), key=lambda ij: -float(ps[ij[0], ij[1]]))[:limit]
        c = self._corners
        return [((c[0, i, j] + c[2, i, j]) / 2.0, (c[1, i, j] + c[3, i, j]) / 2.0, float(self._score[i, j])) for i, j in order]


def decode_box(box: np.ndarray) -> Proposal:
    """Box head: x1, y1, x2, y2 in crop pixels, taken as it is (lr = 1)."""
    x1, y1, x2, y2 = (float(v) for v in np.asarray(box, dtype=np.float64).reshape(4))
    if x2 < x1:
        x1, x2 = x2, x1
    if y2 < y1:
        y1, y2 = y2, y1
    return Proposal(cx=(x1 + x2) / 2.0, cy=(y1 + y2) / 2.0, w=max(x2 - x1, 1e-6), h=max(y2 - y1, 1e-6), peak=1.0, lr=1.0)
