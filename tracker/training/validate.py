"""A small pure-torch/numpy tracking loop for validation AO during training (not the flight runtime).

It follows the runtime's rules closely enough to choose checkpoints: NanoTrack-style search (cosine
window, scale/ratio penalty, box smoothing), square padded crops from tracker.crop, and BOBBY2's
buffer: slot 0 pinned to the first exemplar, the other slots refreshed FIFO every ξ frames from
confident frames only. Scored with tracker.metrics (GOT-10k style, pooled over the videos).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from tracker.crop import context_side, crop_square
from tracker.metrics import Summary, score_frames, summarize
from tracker.training.data import SequenceLike
from tracker.training.losses import grid_points
from tracker.training.models import Bobby2Paper, Bobby2Pi

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopParams:
    window_influence: float = 0.46
    penalty_k: float = 0.15
    lr: float = 0.35
    xi: int = 10
    refresh: bool = True
    refresh_obj: float = 0.8
    refresh_score: float = 0.8
    present_threshold: float = 0.5


Features = Callable[[np.ndarray], np.ndarray]  # NCHW raw BGR float32 -> backbone features


def _change(r: np.ndarray) -> np.ndarray:
    return np.maximum(r, 1.0 / r)


def _sz(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray:
    pad = (np.asarray(w) + np.asarray(h)) * 0.5
    return np.sqrt((np.asarray(w) + pad) * (np.asarray(h) + pad))


def _nchw(crop: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(crop.transpose(2, 0, 1)[None], np.float32)


class _Run:
    """What both loops share: the outputs, the belief (centre and size, frame pixels) and the buffer
    (slot 0 = the first present frame's exemplar, the rest refreshed FIFO)."""

    def __init__(self, features: Features, seq: SequenceLike, context: float, exemplar_size: int, beta: int) -> None:
        self.features, self.context, self.Z, self.beta = features, context, exemplar_size, beta
        n = len(seq.absent)
        self.start = int(np.flatnonzero(~np.asarray(seq.absent))[0])
        self.boxes = np.full((n, 4), np.nan)
        self.said = np.zeros(n, bool)
        x, y, w, h = (float(v) for v in seq.boxes[self.start])
        self.cx, self.cy, self.w, self.h = x + w / 2, y + h / 2, w, h
        self.boxes[self.start] = (x, y, w, h)
        self.said[self.start] = True
        zf0 = self.exemplar(seq.read_frame(self.start))
        self.zbuf = torch.zeros(1, beta, *zf0.shape[1:])
        self.zbuf[0, 0] = zf0[0]
        self.zmask = torch.zeros(1, beta)
        self.zmask[0, 0] = 1.0
        self._next_slot = 1

    def exemplar(self, img: np.ndarray) -> torch.Tensor:
        """Backbone features of the exemplar crop around the belief."""
        z, _ = crop_square(img, (self.cx, self.cy), context_side(self.w, self.h, self.context), self.Z)
        return torch.from_numpy(self.features(_nchw(z)))

    def scene(self, img: np.ndarray, search_size: int) -> tuple[torch.Tensor, float]:
        """(backbone features of the search crop around the belief, crop pixels per frame pixel)."""
        s_x = context_side(self.w, self.h, self.context) * search_size / self.Z
        xcrop, _ = crop_square(img, (self.cx, self.cy), s_x, search_size)
        return torch.from_numpy(self.features(_nchw(xcrop))), search_size / s_x

    def refresh(self, img: np.ndarray) -> None:
        """The belief's exemplar into the next non-pinned slot (FIFO over slots 1..β-1)."""
        self.zbuf[0, self._next_slot] = self.exemplar(img)[0]
        self.zmask[0, self._next_slot] = 1.0
        self._next_slot = 1 + self._next_slot % (self.beta - 1)

    def record(self, i: int, present: bool) -> None:
        self.boxes[i] = (self.cx - self.w / 2, self.cy - self.h / 2, self.w, self.h)
        self.said[i] = present


def track_sequence(
    model: Bobby2Pi, features: Features, seq: SequenceLike, params: LoopParams
) -> tuple[np.ndarray, np.ndarray]:
    """Run one sequence from its first present frame; (pred boxes [N,4], said-present [N])."""
    cfg = model.config
    X, beta = cfg.search_size, cfg.beta
    size = model.score_size
    points = grid_points(size, model.stride, model.score_offset).numpy()
    hann = np.hanning(size)
    window = np.outer(hann, hann)
    run = _Run(features, seq, cfg.context_amount, cfg.exemplar_size, beta)
    for i in range(run.start + 1, len(seq.absent)):
        frame = seq.read_frame(i)
        fh, fw = frame.shape[:2]
        w, h = run.w, run.h
        xf, scale = run.scene(frame, X)
        with torch.no_grad():
            out = model.track_features(xf, run.zbuf, run.zmask)
        score = torch.softmax(out.cls_logits, dim=1)[0, 1].numpy()
        loc = out.loc[0].numpy()
        obj = float(torch.sigmoid(out.obj_logit)[0])
        pw, ph = loc[0] + loc[2], loc[1] + loc[3]
        pcx, pcy = points[0] + (loc[2] - loc[0]) / 2, points[1] + (loc[3] - loc[1]) / 2
        s_c = _change(_sz(pw, ph) / _sz(w * scale, h * scale))
        r_c = _change((w / h) / np.maximum(pw / np.maximum(ph, 1e-6), 1e-6))
        penalty = np.exp(-(r_c * s_c - 1) * params.penalty_k)
        pscore = penalty * score * (1 - params.window_influence) + window * params.window_influence
        k = np.unravel_index(int(np.argmax(pscore)), pscore.shape)
        lr = float(penalty[k] * score[k] * params.lr)
        cx = run.cx + (float(pcx[k]) - X / 2) / scale
        cy = run.cy + (float(pcy[k]) - X / 2) / scale
        w = w * (1 - lr) + float(pw[k]) / scale * lr
        h = h * (1 - lr) + float(ph[k]) / scale * lr
        run.cx, run.cy = float(np.clip(cx, 0, fw)), float(np.clip(cy, 0, fh))
        run.w, run.h = float(np.clip(w, 4, fw)), float(np.clip(h, 4, fh))
        run.record(i, obj >= params.present_threshold)
        if (
            params.refresh
            and beta > 1
            and (i - run.start) % params.xi == 0
            and obj >= params.refresh_obj
            and float(score[k]) >= params.refresh_score
        ):
            run.refresh(frame)
    return run.boxes, run.said


def track_paper_sequence(
    model: Bobby2Paper, features: Features, seq: SequenceLike, params: LoopParams
) -> tuple[np.ndarray, np.ndarray]:
    """The paper config's loop (as tracker/bobby2/runtime.py with its box head): crop at the belief,
    the FC box becomes the belief when objectness says present, else the belief stays; slot 0 pinned,
    the others refreshed FIFO every ξ frames from confident frames. (pred boxes [N,4], said-present [N])."""
    cfg = model.config
    X, beta = cfg.search_size, cfg.beta
    run = _Run(features, seq, cfg.context_amount, cfg.exemplar_size, beta)
    for i in range(run.start + 1, len(seq.absent)):
        frame = seq.read_frame(i)
        fh, fw = frame.shape[:2]
        xf, scale = run.scene(frame, X)
        with torch.no_grad():
            out = model.track_features(xf, run.zbuf, run.zmask)
        x1, y1, x2, y2 = (float(v) for v in out.box[0])
        obj = float(torch.softmax(out.obj_logits, dim=1)[0, 1])
        present = obj >= params.present_threshold
        if present:
            run.cx = float(np.clip(run.cx + ((x1 + x2) / 2 - X / 2) / scale, 0, fw))
            run.cy = float(np.clip(run.cy + ((y1 + y2) / 2 - X / 2) / scale, 0, fh))
            run.w = float(np.clip(abs(x2 - x1) / scale, 4, fw))
            run.h = float(np.clip(abs(y2 - y1) / scale, 4, fh))
        run.record(i, present)
        if params.refresh and beta > 1 and present and (i - run.start) % params.xi == 0 and obj >= params.refresh_obj:
            run.refresh(frame)
    return run.boxes, run.said


def validate(
    model: Bobby2Pi | Bobby2Paper,
    features: Features,
    sequences: Sequence[SequenceLike],
    params: LoopParams | None = None,
) -> Summary:
    """Pooled GOT-10k-style summary of the loop over `sequences`."""
    params = params or LoopParams()
    was_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        parts = []
        for seq in sequences:
            if isinstance(model, Bobby2Paper):
                boxes, said = track_paper_sequence(model, features, seq, params)
            else:
                boxes, said = track_sequence(model, features, seq, params)
            start = int(np.flatnonzero(~np.asarray(seq.absent))[0])
            # frames before the first present one never count (they are absent anyway)
            pred = np.where(np.isfinite(boxes), boxes, 0.0)
            parts.append(score_frames(pred, said, np.nan_to_num(seq.boxes), seq.absent, init_index=start))
        return summarize(parts)
    finally:
        cv2.setNumThreads(was_threads)
